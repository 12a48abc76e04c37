"""
What makes CEM-TD3 learn: the reference preset, each candidate of the learning issue and SB3's TD3, trained on
QuadrupedFlat-v0 and HalfCheetah-v5 at the same env-step budget from the hyperparams/ files plus each
configuration's overrides, across seeds. Each final policy (CEM-TD3: the CEM mean actor) is tested with 10
deterministic rollouts (the quadruped: on flat and on unseen rough ground, with the terrain-invariant metrics);
the runs' TensorBoard logs give how often the gradient-trained actors were in the elite.

Resumable like benchmarks/paper.py (see benchmarks/runs.py). Writes to --out (default
benchmarks/results/cem_ablation/): tables.md and summary.json (or --tables NAME: NAME.md, NAME.json),
learning_curves_<env>.png and runs/<env>/<config>/seed_<n>/result.json.

    python benchmarks/cem_ablation.py --envs QuadrupedFlat-v0 --seeds 3 --timesteps 50000 --jobs 2
    python benchmarks/cem_ablation.py --smoke --out /tmp/ablation      # seconds, for the tests
"""

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from runs import (
    SMOKE_BOOTSTRAP_REPS,
    RunSpec,
    check_run_arguments,
    finished_specs,
    gradient_path,
    load_model,
    read_state,
    run_all,
    run_arguments,
    run_seeds,
    tables_file,
    train_run,
    write_json_atomically,
)
from stable_baselines3 import TD3
from stats import iqm_with_interval, plot_learning_curves

from sb3_cem.evaluation import evaluate_env, summarize
from sb3_cem.policies import MlpPolicy

# rl-zoo takes a policy by its name only: SB3's TD3 gets ours (separate actor and critic activations) as one more
# alias, for the td3_ln control (this module is imported by every worker process that trains a run).
TD3.policy_aliases = {**TD3.policy_aliases, "SplitActivationMlpPolicy": MlpPolicy}
FLAT, ROUGH, CHEETAH = "QuadrupedFlat-v0", "QuadrupedRough-v0", "HalfCheetah-v5"
#: The reference's networks (apourchot/CEM-RL models.py): tanh actor, leaky-ReLU critic, 400-300.
REFERENCE_NETS = "dict(net_arch=[400, 300], actor_activation_fn=nn.Tanh, critic_activation_fn=nn.LeakyReLU)"
#: Each configuration: its algorithm and what it changes in that algorithm's hyperparams/ entry. Each CEM row
#: adds one candidate to the one above it, but "learner_only" (the persistent learner without the gradient
#: phase of the CEM samples) and "time" (observe_time, a change of the env, for TD3 too).
#: The reference's networks with a layer-normalised critic (sb3_cem.policies.LayerNormLeakyReLU).
LAYER_NORM_NETS = (
    "dict(net_arch=[400, 300], actor_activation_fn=nn.Tanh, critic_activation_fn=sb3_cem.policies.LayerNormLeakyReLU)"
)
#: A persistent learner trained as the env steps come in, with 3 noisy exploration episodes per generation.
ONLINE_LEARNER = {
    "warmup": "random",
    "policy_delay": 2,
    "rl_learner": True,
    "n_grad": 0,
    "learner_updates": "online",
    "learner_episodes": 3,
}
#: The reference's block schedule runs on the batched bf16 path (about 2x faster here, learning inside the
#: sequential path's spread: benchmarks/README.md, "Training speed"); the interleaved phase and the learner are sequential.
BATCHED_BF16 = {"gradient_schedule": "batched", "update_dtype": "bfloat16"}
#: The online learner's exploration sized in env steps: as many as the population's (half the data).
LEARNER_STEPS: dict[str, Any] = {
    "policy_kwargs": LAYER_NORM_NETS,
    **ONLINE_LEARNER,
    "learner_episodes": 0,
    "learner_steps": 10_000,
}
#: The learner with its own 10,000 env steps per generation, the 200-step fitness horizon and TD3's updates
#: (rl-zoo's minibatch, SB3's target schedule): the improved preset with the reference's networks.
H200_TD3_UPDATES: dict[str, Any] = {
    **LEARNER_STEPS,
    "fitness_horizon": 200,
    "deploy": "mean_or_latest_learner",
    "batch_size": 256,
    "critic_target_update": "with_actor",
}
#: The same with SB3's TD3 networks (ReLU actor and critic, 400-300): the improved preset.
H200_TD3_UPDATES_RELU: dict[str, Any] = {**H200_TD3_UPDATES, "policy_kwargs": "dict(net_arch=[400, 300])"}
LEARNER_STEPS_POP5: dict[str, Any] = {**LEARNER_STEPS, "learner_steps": 5_000, "pop_size": 5}
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "td3": ("td3", {}),
    # the hyperparams entry as it was when these were measured: SB3's ReLU networks (the entry now has the reference's)
    "reference": ("cem_td3", {**BATCHED_BF16, "policy_kwargs": "dict(net_arch=[400, 300])"}),
    "reference_nets": ("cem_td3", {**BATCHED_BF16, "policy_kwargs": REFERENCE_NETS}),
    # hyperparams/cem_td3.yml as it is (the reference's networks, the sequential float32 path): the reference row of
    # the 200k comparison, for CPUs without native bf16, where the batched bf16 path is emulated and slower
    "reference_preset": ("cem_td3", {}),
    "warmup": ("cem_td3", {**BATCHED_BF16, "policy_kwargs": REFERENCE_NETS, "warmup": "random"}),
    "interleaved": (
        "cem_td3",
        {"policy_kwargs": REFERENCE_NETS, "warmup": "random", "gradient_phase": "interleaved", "policy_delay": 2},
    ),
    # the interleaved phase with actors 10x slower than the critic (ERL, PDERL): they stay near the CEM's samples
    "interleaved_slow": (
        "cem_td3",
        {
            "policy_kwargs": REFERENCE_NETS,
            "warmup": "random",
            "gradient_phase": "interleaved",
            "policy_delay": 2,
            "actor_learning_rate": 1e-4,
        },
    ),
    "learner": (
        "cem_td3",
        {
            "policy_kwargs": REFERENCE_NETS,
            "warmup": "random",
            "gradient_phase": "interleaved",
            "policy_delay": 2,
            "rl_learner": True,
            "n_grad": 4,
        },
    ),
    "learner_only": (
        "cem_td3",
        {"policy_kwargs": REFERENCE_NETS, "warmup": "random", "policy_delay": 2, "rl_learner": True, "n_grad": 0},
    ),
    "learner_ln": (
        "cem_td3",
        {
            "policy_kwargs": LAYER_NORM_NETS,
            "warmup": "random",
            "gradient_phase": "interleaved",
            "policy_delay": 2,
            "rl_learner": True,
            "n_grad": 4,
        },
    ),
    "online": ("cem_td3", {"policy_kwargs": REFERENCE_NETS, **ONLINE_LEARNER}),
    "online_ln": ("cem_td3", {"policy_kwargs": LAYER_NORM_NETS, **ONLINE_LEARNER}),
    "online_ln_grad": (
        "cem_td3",
        {"policy_kwargs": LAYER_NORM_NETS, **ONLINE_LEARNER, "n_grad": 4, "gradient_phase": "interleaved"},
    ),
    # the online learner's exploration sized in env steps, not episodes: a learner that falls early kept a few
    # percent of the data with 3 episodes; here it takes as many steps as the population (half the data)
    "learner_steps": ("cem_td3", LEARNER_STEPS),
    # the same, deploying the fitter of the CEM mean and the learner by training fitness (ERL's champion)
    "learner_steps_deploy": ("cem_td3", {**LEARNER_STEPS, "deploy": "mean_or_learner"}),
    # the same, and the CEM mean moves onto the learner whenever it beats the mean (ERL's migration): the
    # population then samples around the learner
    "learner_steps_migrate": (
        "cem_td3",
        {**LEARNER_STEPS, "deploy": "mean_or_learner", "learner_migration": True},
    ),
    # the same with half the population: twice the generations for the same env steps
    "learner_steps_pop5": ("cem_td3", LEARNER_STEPS_POP5),
    # the same, deploying the fitter of the CEM mean and the learner by training fitness (ERL's champion)
    "learner_steps_pop5_deploy": ("cem_td3", {**LEARNER_STEPS_POP5, "deploy": "mean_or_learner"}),
    # the same, and the CEM mean moves onto the learner whenever it beats the mean (ERL's migration)
    "learner_steps_pop5_migrate": (
        "cem_td3",
        {**LEARNER_STEPS_POP5, "deploy": "mean_or_learner", "learner_migration": True},
    ),
    # four fifths of the env steps to the learner's own exploration (TD3 learns from its own data only; with half of
    # it the learner trails TD3 at the same budget), deploying the fitter of the CEM mean and the learner
    "learner_share80_pop5_deploy": (
        "cem_td3",
        {**LEARNER_STEPS_POP5, "learner_steps": 20_000, "deploy": "mean_or_learner"},
    ),
    # learner_steps_deploy with ERL-Re2's H-step fitness: the population scored on 200-step rollouts and the critic,
    # 2,000 env steps for 10 individuals instead of 10,000 (the learner's own exploration is then 4/5 of the data)
    "learner_steps_h200_deploy": (
        "cem_td3",
        {**LEARNER_STEPS, "fitness_horizon": 200, "deploy": "mean_or_learner"},
    ),
    # the same, deploying the learner as it is at the generation's end (not as it was evaluated, a generation earlier)
    "learner_steps_h200_latest": (
        "cem_td3",
        {**LEARNER_STEPS, "fitness_horizon": 200, "deploy": "mean_or_latest_learner"},
    ),
    # the same with TD3's minibatch (rl-zoo's 256, where CEM-RL's is 100): the learner makes as many updates as TD3
    # (one per env step), each on 2.56x the transitions
    "learner_steps_h200_latest_b256": (
        "cem_td3",
        {**LEARNER_STEPS, "fitness_horizon": 200, "deploy": "mean_or_latest_learner", "batch_size": 256},
    ),
    # the same with SB3's TD3 target schedule: the critic target moves with each actor update (every policy_delay-th
    # critic update), not after every critic update as in the reference; td3_ln's learner does this
    "learner_steps_h200_latest_target_with_actor": (
        "cem_td3",
        {**LEARNER_STEPS, "fitness_horizon": 200, "deploy": "mean_or_latest_learner", "critic_target_update": "with_actor"},
    ),
    # learner_steps_h200_latest with 50,000 env steps of the learner's own exploration per generation: 96% of the
    # data is the learner's, the control that tells the population's share of the data from the learner's code
    "learner_steps50k_h200_latest": (
        "cem_td3",
        {**LEARNER_STEPS, "learner_steps": 50_000, "fitness_horizon": 200, "deploy": "mean_or_latest_learner"},
    ),
    # the same with TD3's minibatch (256) and SB3's critic-target schedule: the learner's updates are TD3's (but for
    # the actor's minibatch, drawn apart from the critic's) on 96% of the data: the control for the learner's code
    "learner_steps50k_td3_updates": (
        "cem_td3",
        {
            **LEARNER_STEPS,
            "learner_steps": 50_000,
            "fitness_horizon": 200,
            "deploy": "mean_or_latest_learner",
            "batch_size": 256,
            "critic_target_update": "with_actor",
        },
    ),
    # the improved preset (learner_steps_h200_latest) with learner_steps50k_td3_updates' learner updates: TD3's
    # minibatch and critic-target schedule, on the improved preset's share of the data (82% the learner's)
    "learner_steps_h200_td3_updates": ("cem_td3", H200_TD3_UPDATES),
    # learner_steps50k_td3_updates' learner with 10,000 env steps of its own per generation, as the improved preset,
    # and the population scored on 50-step rollouts plus the critic's value: 10 x 50 + 50 env steps per generation
    # (95% of the data the learner's) where the improved preset spends 2,200, with 10x as many generations as at 50k
    "learner_steps_h50_td3_updates": (
        "cem_td3",
        {
            **LEARNER_STEPS,
            "fitness_horizon": 50,
            "deploy": "mean_or_latest_learner",
            "batch_size": 256,
            "critic_target_update": "with_actor",
        },
    ),
    # the improved preset with SB3's TD3 networks (ReLU actor and critic, 400-300, no layer norm): at 200k the
    # preset plateaus near 60k where TD3 passes 100k; this and td3_ln at 200k tell whether the networks do it
    "learner_steps_h200_td3_updates_relu": ("cem_td3", H200_TD3_UPDATES_RELU),
    # the improved preset (the line above) with every individual scored under Gaussian action noise of TD3's
    # exploration scale: the CEM then selects the parameters whose noisy rollouts do well, a candidate for the rough
    # terrain's falls (Tessler et al. 2019, "Action Robust RL": training under action perturbation)
    "learner_steps_h200_td3_updates_relu_noise01": ("cem_td3", {**H200_TD3_UPDATES_RELU, "rollout_noise": 0.1}),
    # the improved preset with CAPS's smoothness penalties on the learner's actor loss (Mysore et al. 2021), each
    # weighted 0.01 of the minibatch's mean |Q1|: a candidate for the rough terrain's falls (smoother maps from
    # states to actions, after the action average of two actors held better on rough ground than either)
    "learner_steps_h200_td3_updates_relu_caps001": (
        "cem_td3",
        {**H200_TD3_UPDATES_RELU, "temporal_smoothness_coef": 0.01, "spatial_smoothness_coef": 0.01},
    ),
    # the improved preset with ERL's migration made for a distribution: when the learner's H-step fitness beats the
    # CEM mean's (from the second gradient generation on, in the preset's runs), the mean moves onto the learner, so
    # that the population searches around it and its rollouts are data near the learner's policy (with the H-step
    # fitness the learner wins; with whole episodes it never did: learner_steps_pop5_migrate)
    "learner_steps_h200_td3_updates_relu_migrate": ("cem_td3", {**H200_TD3_UPDATES_RELU, "learner_migration": True}),
    # SB3's TD3 with the learner's networks (tanh actor, layer-normalised leaky-ReLU critic): the control that
    # tells a network effect from the hybrid's
    "td3_ln": ("td3", {"policy": "SplitActivationMlpPolicy", "policy_kwargs": LAYER_NORM_NETS}),
    # time in the observation (QuadrupedFlat-v0's observe_time): for TD3 too, the comparison stays fair
    "td3_time": ("td3", {}),
    "online_ln_time": ("cem_td3", {"policy_kwargs": LAYER_NORM_NETS, **ONLINE_LEARNER}),
}
#: The configurations trained and tested with the quadruped's ``observe_time=True`` (HalfCheetah: no change).
OBSERVE_TIME = ("td3_time", "online_ln_time")
SMOKE_HYPERPARAMS: dict[str, Any] = {"learning_starts": 100, "batch_size": 32}
SMOKE_NET_ARCH = ("[400, 300]", "[32, 32]")
SMOKE_CEM_HYPERPARAMS: dict[str, Any] = {"pop_size": 3, "n_grad": 1}


def generation_diagnostics(run_dir: Path, up_to: int | None = None) -> dict[str, float]:
    """
    :param run_dir: a CEM-TD3 run's folder (its TensorBoard events under ``tensorboard/``)
    :param up_to: read only the generations logged at or before this env step (a result at an earlier budget of
        a run trained on); None: all
    :return: the number of gradient generations, the share of them in which at least one gradient-trained actor
        (an improved sample or the learner) was among the elites, and the critic's value of the mean actor's
        first state against the discounted return it realised (``cem/q_estimate``, ``cem/q_mc_return``): at the
        last generation, and the largest estimate
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    elites: dict[int, float] = {}
    series: dict[str, list[tuple[int, float]]] = {"cem/q_estimate": [], "cem/q_mc_return": []}
    for folder in sorted({path.parent for path in (run_dir / "tensorboard").rglob("events.out.tfevents.*")}):
        events = EventAccumulator(str(folder), size_guidance={"scalars": 0})
        events.Reload()
        tags = events.Tags()["scalars"]
        for tag in ("cem/gradient_elites", "cem/learner_elite"):
            if tag in tags:
                for event in events.Scalars(tag):
                    if up_to is None or event.step <= up_to:
                        elites[event.step] = elites.get(event.step, 0.0) + event.value
        for tag, points in series.items():
            if tag in tags:
                points += [(e.step, e.value) for e in events.Scalars(tag) if up_to is None or e.step <= up_to]
    generations = len(elites)
    estimates, returns = (sorted(series[tag]) for tag in ("cem/q_estimate", "cem/q_mc_return"))
    return {
        "gradient_generations": generations,
        "share_with_gradient_elites": sum(value > 0 for value in elites.values()) / generations
        if generations
        else float("nan"),
        "q_estimate_last": estimates[-1][1] if estimates else float("nan"),
        "q_mc_return_last": returns[-1][1] if returns else float("nan"),
        "q_estimate_max": max(value for _, value in estimates) if estimates else float("nan"),
    }


def run_and_evaluate(spec: RunSpec, run_dir: Path, eval_episodes: int, threads: int, slot: int) -> None:
    """
    Train (or resume) one run, then test its final policy and write its result.json.

    :param spec: the run
    :param run_dir: the run's folder
    :param eval_episodes: deterministic test rollouts (per terrain on the quadruped)
    :param threads: torch threads of this process
    :param slot: progress-bar line
    """
    final = train_run(spec, run_dir, torch_threads=threads, bar_position=slot)
    state = read_state(run_dir)
    model = load_model(spec.algo, final)
    test_envs = (FLAT, ROUGH) if spec.env_id == FLAT else (spec.env_id,)
    evaluation = {
        env_id: summarize(evaluate_env(model, env_id, eval_episodes, 0, env_kwargs=spec.env_kwargs)) for env_id in test_envs
    }
    learner = best = mean = None
    if spec.hyperparams.get("deploy", "mean") != "mean":
        # the CEM mean on its own, when the model deploys something else
        mean = summarize(evaluate_env(model.mean_policy(), spec.env_id, eval_episodes, 0, env_kwargs=spec.env_kwargs))
    if spec.hyperparams.get("rl_learner"):
        # the persistent learner on its own (what TD3 inside the hybrid has learnt), on the training terrain
        learner = summarize(evaluate_env(model.learner_policy(), spec.env_id, eval_episodes, 0, env_kwargs=spec.env_kwargs))
    if spec.algo.startswith("cem_"):
        # the best individual seen (ERL's "champion"), on the training terrain
        best = summarize(evaluate_env(model.best_policy(), spec.env_id, eval_episodes, 0, env_kwargs=spec.env_kwargs))
    result = {
        "config": spec.label,
        "algo": spec.algo,
        "env_id": spec.env_id,
        "seed": spec.seed,
        "timesteps": spec.timesteps,
        "trained_timesteps": state["num_timesteps"],
        "hyperparams_overrides": spec.hyperparams,
        "env_kwargs": spec.env_kwargs,
        "evaluation": evaluation,
        "learner_evaluation": learner,
        "best_individual_evaluation": best,
        "mean_evaluation": mean,
        "elites": generation_diagnostics(run_dir) if spec.algo.startswith("cem_") else None,
        "curve": state["curve"],
        "wall_seconds": state["train_seconds"],
    }
    write_json_atomically(run_dir / "result.json", result)


def fmt(value: float | None, digits: int = 0) -> str:
    return f"{value:,.{digits}f}" if value is not None and np.isfinite(value) else "n/a"


def tables_markdown(results: dict[str, list[dict[str, Any]]], command: str, reps: int) -> tuple[str, dict[str, Any]]:
    """
    :param results: finished runs per ``<env>/<config>`` key
    :param command: the command line
    :param reps: bootstrap replications of the intervals
    :return: the Markdown tables and the summary behind them
    """
    summary: dict[str, Any] = {"command": command, "bootstrap_reps": reps, "rows": {}}
    lines = [f"Command: `{command}`", ""]
    by_env: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for runs in results.values():
        by_env.setdefault(runs[0]["env_id"], {})[runs[0]["config"]] = runs
    for env_id, configs in by_env.items():
        test_envs = list(configs[next(iter(configs))][0]["evaluation"])
        iqm = {}
        for test in test_envs:
            scores = {config: [r["evaluation"][test]["reward"]["mean"] for r in runs] for config, runs in configs.items()}
            iqm[test] = iqm_with_interval(scores, reps)
        header = " | ".join(f"{t} IQM [95% CI]" for t in test_envs)
        metrics = " | ".join(f"{t} distance (m) / fall rate" for t in test_envs) if env_id == FLAT else ""
        lines += [f"### Trained on {env_id}", "", f"| config | algorithm | path | runs | env steps | {header} |"]
        lines[-1] += f" {metrics} |" if metrics else ""
        lines[-1] += (
            " gradient generations with a gradient actor in the elite | Q of the mean actor's s0: max / last / realised"
            " | CEM mean alone, mean reward | learner alone, mean reward"
            " | best individual, mean reward | hours/run |"
        )
        lines.append("|" + "---|" * (lines[-1].count("|") - 1))
        for config, runs in configs.items():
            algo = runs[0]["algo"]
            steps = sorted({r["trained_timesteps"] for r in runs})
            row = [config, algo, gradient_path(algo, runs[0]["hyperparams_overrides"]), str(len(runs)), f"{steps[0]:,}"]
            for test in test_envs:
                i = iqm[test][config]
                row.append(f"{fmt(i['iqm'])} [{fmt(i['ci_low'])}, {fmt(i['ci_high'])}]")
            if metrics:
                for test in test_envs:
                    distance = np.mean([r["evaluation"][test]["metrics"]["distance_mean"] for r in runs])
                    falls = np.mean([r["evaluation"][test]["metrics"]["fall_rate"] for r in runs])
                    row.append(f"{fmt(distance, 2)} / {fmt(falls, 2)}")
            shares = [r["elites"]["share_with_gradient_elites"] for r in runs if r["elites"]]
            row.append(fmt(float(np.mean(shares)), 2) if shares else "")
            critic = [
                (r["elites"]["q_estimate_max"], r["elites"]["q_estimate_last"], r["elites"]["q_mc_return_last"])
                for r in runs
                if r["elites"]
            ]
            row.append(" / ".join(fmt(float(np.mean(column))) for column in zip(*critic, strict=True)) if critic else "")
            mean = [r["mean_evaluation"]["reward"]["mean"] for r in runs if r.get("mean_evaluation")]
            row.append(fmt(float(np.mean(mean))) if mean else "")
            learner = [r["learner_evaluation"]["reward"]["mean"] for r in runs if r.get("learner_evaluation")]
            row.append(fmt(float(np.mean(learner))) if learner else "")
            best = [r["best_individual_evaluation"]["reward"]["mean"] for r in runs if r.get("best_individual_evaluation")]
            row.append(fmt(float(np.mean(best))) if best else "")
            row.append(fmt(float(np.mean([r["wall_seconds"] for r in runs])) / 3600, 2))
            lines.append("| " + " | ".join(row) + " |")
            summary["rows"][f"{env_id}/{config}"] = {
                "algo": algo,
                "runs": len(runs),
                "iqm": {test: iqm[test][config] for test in test_envs},
                "per_run_mean_reward": {test: [r["evaluation"][test]["reward"]["mean"] for r in runs] for test in test_envs},
                "elite_share": shares,
                "mean_alone_mean_reward": mean,
                "learner_alone_mean_reward": learner,
                "best_individual_mean_reward": best,
            }
        lines.append("")
    return "\n".join(lines), summary


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """
    :param argv: the command line (default: ``sys.argv[1:]``)
    :return: the options, checked
    """
    parser = run_arguments(__doc__.split("\n\n")[0], Path(__file__).parent / "results" / "cem_ablation")
    parser.add_argument("--envs", nargs="+", default=[FLAT, CHEETAH], help=f"training envs, of {FLAT} {CHEETAH}")
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), help=f"subset of {' '.join(CONFIGS)}")
    parser.add_argument(
        "--tables", default="tables", help="tables to <out>/NAME.md, data to NAME.json (default: tables.md, summary.json)"
    )
    args = parser.parse_args(argv)
    if args.smoke:
        args.seeds, args.timesteps, args.checkpoint_every, args.curve_episodes, args.eval_episodes = 2, 300, 150, 1, 2
        args.threads, args.bootstrap_reps = 1, SMOKE_BOOTSTRAP_REPS
    check_run_arguments(parser, args)
    for name, chosen, allowed in (("--envs", args.envs, (FLAT, CHEETAH)), ("--configs", args.configs, tuple(CONFIGS))):
        unknown = sorted(set(chosen) - set(allowed))
        if unknown:
            parser.error(f"{name}: unknown {unknown}, choose from {list(allowed)}")
    return args


def make_specs(args: argparse.Namespace) -> list[RunSpec]:
    """
    :param args: the command line
    :return: one spec per (env, config, seed)
    """
    specs = []
    for env_id in args.envs:
        for config in args.configs:
            algo, overrides = CONFIGS[config]
            hyperparams: dict[str, Any] = {"buffer_size": args.timesteps + 20_000, **overrides}
            # the quadruped's observe_time is a change of the env (for training and testing), not of the algorithm
            env_kwargs: dict[str, Any] = {"observe_time": True} if config in OBSERVE_TIME and env_id == FLAT else {}
            if args.smoke:
                policy_kwargs = hyperparams.get("policy_kwargs", "dict(net_arch=[400, 300])")
                hyperparams.update(SMOKE_HYPERPARAMS, policy_kwargs=policy_kwargs.replace(*SMOKE_NET_ARCH))
                if algo.startswith("cem_"):
                    hyperparams.update(SMOKE_CEM_HYPERPARAMS)
                    if hyperparams.get("rl_learner"):
                        # the configuration's n_grad, at most 1 (SMOKE_CEM_HYPERPARAMS' 1 would break n_grad=0)
                        hyperparams["n_grad"] = min(overrides.get("n_grad", 1), 1)
                    if hyperparams.get("learner_steps"):
                        hyperparams["learner_steps"] = 50  # one smoke episode
                env_kwargs.update({"episode_length": 50} if env_id == FLAT else {"max_episode_steps": 50})
            for seed in run_seeds(args):
                specs.append(RunSpec.from_args(args, algo, env_id, seed, hyperparams, env_kwargs, f"{env_id}/{config}"))
    return specs


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    command = " ".join(["python", "benchmarks/cem_ablation.py", *(argv if argv is not None else sys.argv[1:])])
    specs = make_specs(args)
    if args.tabulate_only:
        specs = finished_specs(specs, args.out)
    results = run_all(specs, args.out, run_and_evaluate, (args.eval_episodes,), args.jobs, args.threads, ray=args.ray)
    # the generation diagnostics are read again from every run's TensorBoard logs, so that runs finished by an
    # older version of this script are tabulated with the same columns
    for spec in specs:
        if spec.algo.startswith("cem_"):
            run = next(r for r in results[spec.key] if r["seed"] == spec.seed)
            run["elites"] = generation_diagnostics(args.out / "runs" / spec.name, run["trained_timesteps"])
    for key, runs in results.items():
        for run in runs:
            run["config"] = key.split("/", 1)[1]
    text, summary = tables_markdown(results, command, args.bootstrap_reps)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.tables}.md").write_text(text + "\n")
    write_json_atomically(tables_file(args.out, args.tables, ".json"), summary)
    for env_id in args.envs:
        curves = {key.split("/", 1)[1]: [r["curve"] for r in runs] for key, runs in results.items() if key.startswith(env_id)}
        title = f"{env_id} (mean and 95% interval across seeds)"
        plot_learning_curves(curves, title, args.out / f"learning_curves_{env_id}.png")
    print(text)
    return summary


if __name__ == "__main__":
    main()
