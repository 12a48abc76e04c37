"""
Subnormal floats in CEM-RL's gradient steps: how many there are, what flushing them costs and changes.

CEM-RL gives every improved actor a fresh Adam for a whole generation's worth of updates. Weights whose
gradient becomes exactly zero during that phase (a unit whose ReLU died) keep a first moment that decays by
beta1 = 0.9 per update and spends its last ~150 updates below float32's smallest normal number (1.2e-38),
where x86 CPUs compute slowly. ``CEMTD3(flush_denormal=True)`` (the default) flushes subnormals to zero during
the gradient steps.

For each variant below, the same model (same seed) is trained twice on QuadrupedFlat-v0, with
``flush_denormal=False`` and ``True``, interleaved (off, on, off, on, ... over ``--repeats``). Reported: the
seconds spent in the gradient steps (median over repeats), their ratio, whether both runs end with bitwise
equal policies and CEM states, and the fraction of subnormal entries in the actors' Adam first moments (all
improved actors pooled) at the end of each gradient phase, the largest over the run.

    sequential    gradient_schedule="sequential" (the reference's), float32
    batched       gradient_schedule="batched", float32
    batched_bf16  gradient_schedule="batched", update_dtype="bfloat16"

    python benchmarks/subnormals.py                      # writes benchmarks/results/subnormals.{txt,json}
    python benchmarks/subnormals.py --smoke --out /tmp/s  # seconds, tiny networks, for the tests
"""

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from runs import write_json_atomically
from torch.optim.optimizer import register_optimizer_step_post_hook

import quadruped_env  # noqa: F401  (registers the ids)
from sb3_cem import CEMTD3

VARIANTS = {
    "sequential": {"gradient_schedule": "sequential"},
    "batched": {"gradient_schedule": "batched"},
    "batched_bf16": {"gradient_schedule": "batched", "update_dtype": "bfloat16"},
}
SMALLEST_NORMAL = th.finfo(th.float32).tiny


def subnormal_fraction(optimizers: list[th.optim.Optimizer]) -> float:
    """
    :param optimizers: Adam-like optimizers
    :return: the fraction of all their first-moment (``exp_avg``) entries that are subnormal, pooled (so that the
        sequential schedule's one optimizer per actor and the batched schedule's one over the stacked actors
        give the same statistic)
    """
    moments = [state["exp_avg"] for opt in optimizers for state in opt.state.values() if "exp_avg" in state]
    if not moments:
        return 0.0
    subnormal = sum(int(((m != 0) & (m.abs() < SMALLEST_NORMAL)).sum()) for m in moments)
    return subnormal / sum(m.numel() for m in moments)


class GradientPhaseMeter:
    """
    Times ``model._improve_by_gradient`` and, after each call, reads the subnormal fraction of the actor
    optimizers stepped during it (every optimizer but the critic's).

    :param model: the model to watch
    """

    def __init__(self, model: CEMTD3):
        self.model, self.seconds, self.fractions = model, 0.0, []
        self._stepped: dict[int, th.optim.Optimizer] = {}
        original = model._improve_by_gradient

        def timed(population: np.ndarray) -> dict[str, Any]:
            self._stepped.clear()
            start = time.perf_counter()
            result = original(population)
            self.seconds += time.perf_counter() - start
            actors = [opt for opt in self._stepped.values() if opt is not model.critic.optimizer]
            if actors:
                self.fractions.append(subnormal_fraction(actors))
            self._stepped.clear()
            return result

        model._improve_by_gradient = timed  # type: ignore[method-assign]

    def stepped(self, optimizer: th.optim.Optimizer) -> None:
        """:param optimizer: an optimizer that just took a step"""
        self._stepped[id(optimizer)] = optimizer


def train(variant: str, flush: bool, args: argparse.Namespace) -> dict[str, Any]:
    """
    :param variant: key of :data:`VARIANTS`
    :param flush: ``flush_denormal`` of the model
    :param args: the command line
    :return: gradient-step seconds, subnormal fractions, and the final state for the equality check
    """
    env = gym.make("QuadrupedFlat-v0", episode_length=args.episode_length, terminate_when_fallen=False)
    model = CEMTD3(
        "MlpPolicy",
        env,
        learning_starts=args.learning_starts,
        buffer_size=args.steps,
        pop_size=args.pop_size,
        n_grad=args.pop_size // 2,
        policy_kwargs={"net_arch": args.net_arch},
        seed=0,
        flush_denormal=flush,
        **VARIANTS[variant],
    )
    meter = GradientPhaseMeter(model)
    hook = register_optimizer_step_post_hook(lambda optimizer, *_: meter.stepped(optimizer))
    try:
        start = time.perf_counter()
        model.learn(args.steps)
        seconds = time.perf_counter() - start
    finally:
        hook.remove()
    state = [tensor.detach().clone() for tensor in model.policy.state_dict().values()]
    return {
        "gradient_seconds": meter.seconds,
        "total_seconds": seconds,
        "subnormal_fractions": meter.fractions,
        "state": state,
        "cem_mean": model.cem.mean.copy(),
    }


def bitwise_equal(first: dict[str, Any], second: dict[str, Any]) -> bool:
    """:param first: a :func:`train` result; :param second: another; :return: whether they end in the same state"""
    same_policy = all(th.equal(a, b) for a, b in zip(first["state"], second["state"], strict=True))
    return same_policy and np.array_equal(first["cem_mean"], second["cem_mean"])


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """
    :param argv: command-line arguments (None: ``sys.argv[1:]``)
    :return: the parsed arguments; bad values exit with status 2 and a one-line message
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), help="what to train")
    parser.add_argument("--steps", type=int, default=6000, help="env steps per run")
    parser.add_argument("--learning-starts", type=int, default=2000, help="env steps before the gradient steps")
    parser.add_argument("--episode-length", type=int, default=100, help="QuadrupedFlat-v0 episode length")
    parser.add_argument("--pop-size", type=int, default=10, help="CEM-RL population (n_grad is half of it)")
    parser.add_argument("--net-arch", type=int, nargs="+", default=[400, 300], help="hidden layers of both networks")
    parser.add_argument("--repeats", type=int, default=2, help="off/on pairs per variant")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--smoke", action="store_true", help="tiny run for the test suite")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results", help="folder for the results")
    args = parser.parse_args(argv)
    if args.smoke:
        args.steps, args.learning_starts, args.episode_length = 300, 100, 50
        args.pop_size, args.net_arch, args.repeats = 2, [16, 16], 1
    for name in ("steps", "episode_length", "repeats", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}={getattr(args, name)} must be >= 1")
    if args.pop_size < 2:
        parser.error(f"--pop-size={args.pop_size} must be >= 2")
    if not 0 <= args.learning_starts < args.steps:
        parser.error(f"--learning-starts={args.learning_starts} must be in [0, --steps={args.steps}) to reach gradient steps")
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """
    :param argv: command-line arguments (None: ``sys.argv[1:]``)
    :return: what was measured (also written to ``--out``)
    """
    args = parse_args(argv)
    th.set_num_threads(args.threads)
    summary = {}
    for variant in args.variants:
        runs: dict[bool, list[dict[str, Any]]] = {False: [], True: []}
        for _ in range(args.repeats):
            for flush in (False, True):
                runs[flush].append(train(variant, flush, args))
        off = statistics.median(run["gradient_seconds"] for run in runs[False])
        on = statistics.median(run["gradient_seconds"] for run in runs[True])
        summary[variant] = {
            "gradient_seconds_no_flush": off,
            "gradient_seconds_flush": on,
            "speedup": off / on if on > 0 else float("nan"),
            "gradient_seconds_raw": {str(flush): [r["gradient_seconds"] for r in rs] for flush, rs in runs.items()},
            "bitwise_equal": all(bitwise_equal(runs[False][0], run) for run in runs[False][1:] + runs[True]),
            "max_subnormal_fraction_no_flush": max(runs[False][0]["subnormal_fractions"], default=0.0),
            "max_subnormal_fraction_flush": max(runs[True][0]["subnormal_fractions"], default=0.0),
            "gradient_phases": len(runs[False][0]["subnormal_fractions"]),
        }
    result = {
        "command": " ".join(["python", "benchmarks/subnormals.py", *(argv if argv is not None else sys.argv[1:])]),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {th.__version__}",
        "settings": {key: value for key, value in vars(args).items() if key not in ("out", "smoke", "variants")},
        "summary": summary,
    }
    write_report(result, args.out)
    return result


def write_report(result: dict[str, Any], out: Path) -> None:
    """
    :param result: what :func:`main` measured
    :param out: folder for subnormals.json and subnormals.txt (each replaced atomically)
    """
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# {result['command']}", f"# {result['machine']}; settings {result['settings']}"]
    lines.append(
        f"{'variant':<14} {'grad s, no flush':>16} {'grad s, flush':>13} {'speedup':>8} {'bitwise equal':>13}"
        f" {'subnormal m, no flush':>21} {'subnormal m, flush':>18}"
    )
    for variant, s in result["summary"].items():
        lines.append(
            f"{variant:<14} {s['gradient_seconds_no_flush']:16.1f} {s['gradient_seconds_flush']:13.1f}"
            f" {s['speedup']:8.2f} {s['bitwise_equal']!s:>13} {s['max_subnormal_fraction_no_flush']:21.1%}"
            f" {s['max_subnormal_fraction_flush']:18.1%}"
        )
    write_json_atomically(out / "subnormals.json", result)
    temporary = out / "subnormals.txt.tmp"
    temporary.write_text("\n".join(lines) + "\n")
    os.replace(temporary, out / "subnormals.txt")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
