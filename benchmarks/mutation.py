"""
Mutation testing with mutmut 3 (``pip install -e ".[mutation]"``): a thin wrapper that runs it on one target
with the test files that cover that target, and writes the counts and the surviving mutants (with their diffs) to
``benchmarks/results/mutation/<target>.txt``.

    python benchmarks/mutation.py sep_cem            # sb3_cem/sep_cem.py
    python benchmarks/mutation.py quadruped_env      # reward, observation, terminations (quadruped.py), terrain
    python benchmarks/mutation.py cem_td3            # CEMTD3's generation loop and sb3_cem/population.py

mutmut reads its settings from the working directory's pyproject.toml, and its settings differ per target, so
each target runs in its own scratch copy ``mutants/<target>/`` (git-ignored, rebuilt on every run): the packages,
the tests and a pyproject.toml with a ``[tool.mutmut]`` section; mutmut mutates a further copy under it. The real
tree is never mutated. One mutmut child (``--max-children 1``), one thread per library. Not part of the test
suite; benchmarks/results/mutation/summary.md classifies the survivors.

A long run outlives its scratch copy: while mutmut runs, its verdicts (mutmut's ``.meta`` files, with the hash of
every mutated function) and the rechecks are copied every minute to ``benchmarks/results/mutation/progress/
<target>/``, which is committed. ``--continue`` without a scratch copy rebuilds one from them; mutmut keeps the
verdicts of the functions whose source is unchanged and tests the rest again.
"""

import argparse
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
from collections import Counter
from fnmatch import fnmatch
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "mutation"

# target: the files mutmut mutates, the test files it runs, and the mutant-name patterns run and reported
# (mutmut 3 names a mutant module.function__mutmut_N, methods as module.xǁClassǁmethod__mutmut_N).
TARGETS = {
    "sep_cem": {
        "mutate": ["sb3_cem/sep_cem.py"],
        "tests": ["tests/test_sep_cem.py", "tests/test_properties.py", "tests/test_sep_cem_inputs.py"],
        "names": ["sb3_cem.sep_cem.*"],
    },
    "quadruped_env": {
        "mutate": [
            "quadruped_env/reward.py",
            "quadruped_env/observation.py",
            "quadruped_env/terrain.py",
            "quadruped_env/quadruped.py",
        ],
        "tests": [
            "tests/test_env_meaning.py",
            "tests/test_quadruped_env.py",
            "tests/test_properties.py",
            "tests/test_terrain_meaning.py",
            "tests/test_env_blow_up_info.py",
            "tests/test_env_reset_and_metrics.py",
        ],
        # MuJoCo's offscreen renderer hangs in mutmut's forked children (it is not the env's physics anyway)
        "pytest_args": ["--deselect", "tests/test_quadruped_env.py::test_rgb_array_rendering_follows_the_robot"],
        # quadruped.py: the step (reward, terminations), the observation, the reset and the ground under the robot;
        # not the constructor, the argument checks, the model compilation, the observation box or the renderer.
        "names": [
            "quadruped_env.reward.*",
            "quadruped_env.observation.*",
            "quadruped_env.terrain.*",
            *(
                f"quadruped_env.quadruped.xǁQuadrupedEnvǁ{method}__mutmut_*"
                for method in (
                    "step",
                    "_observation",
                    "_physics_diverged",
                    "_diverged_step",
                    "reset_model",
                    "ground_height",
                    "_get_reset_info",
                    "_standing_pose",
                )
            ),
            "quadruped_env.quadruped.x__checked_action__mutmut_*",
        ],
    },
    "cem_td3": {
        "mutate": ["sb3_cem/cem_td3.py", "sb3_cem/population.py"],
        # the tests of what a generation does (a survivor reruns every test that covers it: the whole suite of
        # CEM tests would take an hour and more on one core)
        "tests": [
            "tests/test_cem_meaning.py",
            *(
                f"tests/test_cem_algorithms.py::test_{name}"
                for name in (
                    "before_learning_starts_individuals_are_evaluated_and_told_without_gradients",
                    "only_the_first_n_grad_individuals_get_gradient_steps",
                    "fitness_is_the_episode_return_of_each_individual",
                    "parallel_envs_evaluate_one_individual_per_env",
                    "parallel_envs_with_unequal_episodes_keep_scoring_whole_episodes",
                    "non_finite_fitness_raises_naming_the_generation",
                    "non_finite_cem_mean_raises_naming_the_generation",
                    "cem_mean_made_non_finite_by_tell_raises_naming_the_generation",
                    "callback_sees_every_env_step_with_sb3_locals",
                    "callback_returning_false_stops_training_at_once",
                    "gradient_budget_per_generation",
                    "gradient_steps_on_a_non_finite_critic_raise_naming_the_generation",
                )
            ),
            *(
                f"tests/test_improvements.py::test_{name}"
                for name in (
                    "random_warmup_fills_the_buffer_with_uniform_actions_then_trains_from_the_next_generation",
                    "learner_is_trained_across_generations_and_evaluated_as_the_last_individual",
                    "learner_exploration_episodes_are_stored_and_counted_but_not_fitness",
                    "learner_explores_until_it_has_taken_learner_steps",
                    "the_learner_stops_exploring_once_its_steps_reach_learner_steps",
                    "learner_exploration_stops_at_the_budget",
                    "rollout_noise_perturbs_every_individuals_actions_only_when_asked",
                    "online_learner_is_trained_once_per_rollout_env_step_and_never_in_a_block",
                    "learner_exploration_acts_with_its_latest_weights_only_when_it_learns_online",
                    "learner_pull_moves_the_learner_towards_the_best_individual_when_it_is_not_the_best",
                )
            ),
            "tests/test_sb3_contract.py::test_an_env_whose_episodes_never_end_is_a_clear_error_not_an_endless_loop",
            "tests/test_fast_path.py::test_parallel_rollouts_act_with_one_stacked_forward_equal_to_each_individuals_actor",
            # written for the survivors of the first runs
            "tests/test_generation_loop_meaning.py",
            "tests/test_population_rollouts_meaning.py",
            # the files that killed the survivors of the 2026-12-23 run (summary.md)
            "tests/test_diagnostics.py",
            "tests/test_deployment.py",
            "tests/test_horizon_fitness.py",
            # the remote branch of _evaluate_population (Ray workers start in seconds: the two tests that run them)
            "tests/test_remote_rollouts.py::test_rollouts_on_ray_train_the_same_model_as_in_process_and_stop_where_it_stops",
            "tests/test_remote_rollouts.py::test_rollout_noise_perturbs_the_actions_on_the_workers",
        ],
        # A mutant that loops forever fails the test it hangs in after this many seconds (pytest-timeout), a kill;
        # mutmut's own CPU-time limit (15x the covering tests' time) stays a backstop. (A 2x limit, tried first,
        # stopped survivors on a slow or busy machine too: they were reported "timeout" or "segfault", as kills.)
        "test_timeout_s": 180,
        # Ray's gRPC is not fork-safe: a worker forked from mutmut's main process, which ran the Ray test while
        # collecting its stats, hangs in ray.init without using CPU, where neither mutmut's CPU-time limit nor
        # pytest-timeout's alarm stops it. mutmut's fork server forks the workers from a process that ran no test.
        "process_isolation": "forkserver",
        # the generation loop and its neighbours in cem_td3.py, and the population's evaluation
        "names": [
            *(
                f"sb3_cem.cem_td3.xǁCEMTD3ǁ{method}__mutmut_*"
                for method in (
                    "_run_generation",
                    "_rollout_entries",
                    "_explore_with_learner",
                    "_is_gradient_generation",
                    "_check_finite",
                    "_update_best_individual",
                    "_set_actor_parameters",
                    "_get_actor_parameters",
                )
            ),
            "sb3_cem.population.*",
        ],
    },
}
RECHECKED = "rechecked.json"  # in mutants/TARGET: the statuses that --recheck runs changed
PROGRESS = RESULTS / "progress"  # the verdicts so far, per target: mutmut's .meta files and rechecked.json
SAVE_EVERY_S = 60.0
COPIED = ["sb3_cem", "quadruped_env", "tests", "hyperparams", "setup.cfg"]
IGNORED = ("__pycache__", "*.pyc")


def toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(item) for item in items) + "]"


def prepare(target: str, work: Path) -> None:
    """A fresh scratch copy of the project with the target's mutmut settings."""
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    ignore = shutil.ignore_patterns(*IGNORED)
    for name in COPIED:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, work / name, ignore=ignore)
        else:
            shutil.copy2(source, work / name)
    # the benchmark scripts that tests import (tests/test_remote_rollouts.py), without their results
    shutil.copytree(REPO / "benchmarks", work / "benchmarks", ignore=shutil.ignore_patterns("results", *IGNORED))
    write_config(target, work)


def pytest_options(spec: dict[str, Any]) -> list[str]:
    """:return: the target's own pytest arguments, with pytest-timeout's ``--timeout`` where it sets one"""
    options = list(spec.get("pytest_args", []))
    if "test_timeout_s" in spec:
        options += ["--timeout", str(spec["test_timeout_s"])]
    return options


def check_pytest_timeout(spec: dict[str, Any]) -> None:
    """Exit with a clear message when the target needs pytest-timeout and it is not installed."""
    if "test_timeout_s" in spec and importlib.util.find_spec("pytest_timeout") is None:
        sys.exit('this target stops endless mutants with pytest-timeout: pip install -e ".[mutation]"')


def write_config(target: str, work: Path) -> None:
    """The scratch copy's pyproject.toml: the project's, with the target's ``[tool.mutmut]`` section."""
    spec = TARGETS[target]
    pyproject = (REPO / "pyproject.toml").read_text()
    (work / "pyproject.toml").write_text(
        pyproject
        + "\n[tool.mutmut]\n"
        + f"timeout_multiplier = {spec.get('timeout_multiplier', 15.0)}\n"
        + f'process_isolation = "{spec.get("process_isolation", "fork")}"\n'
        + f"source_paths = {toml_list(sorted({path.split('/')[0] for path in spec['mutate']}))}\n"
        + f"only_mutate = {toml_list(spec['mutate'])}\n"
        + f"pytest_add_cli_args_test_selection = {toml_list(spec['tests'])}\n"
        + f"pytest_add_cli_args = {toml_list(['-p', 'no:cacheprovider', '-q', *pytest_options(spec)])}\n"
        + 'also_copy = ["hyperparams", "benchmarks"]\n'
    )


def progress_files(target: str) -> list[str]:
    """:return: the files that hold a target's verdicts, relative to its scratch copy"""
    return [f"mutants/{path}.meta" for path in TARGETS[target]["mutate"]] + [RECHECKED]


def save_progress(target: str, work: Path, progress: Path) -> None:
    """
    Copy the target's verdicts from its scratch copy to ``progress`` (each file atomically, and only a
    complete one: mutmut rewrites its .meta files after every mutant).

    :param target: the target
    :param work: its scratch copy
    :param progress: the folder that keeps them (``PROGRESS / target``)
    """
    for name in progress_files(target):
        source = work / name
        try:
            text = source.read_text()
            json.loads(text)
        except (OSError, ValueError):  # not written yet, or caught mid-write: the last saved copy stays
            continue
        saved = progress / name
        saved.parent.mkdir(parents=True, exist_ok=True)
        partial = saved.with_name(saved.name + ".partial")
        partial.write_text(text)
        os.replace(partial, saved)


def restore_progress(target: str, work: Path, progress: Path) -> bool:
    """
    Put saved verdicts into a fresh scratch copy, where mutmut's next run finds them.

    :param target: the target
    :param work: its scratch copy, just prepared
    :param progress: the folder that keeps them
    :return: whether there was anything to restore
    """
    restored = False
    for name in progress_files(target):
        if (progress / name).exists():
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(progress / name, work / name)
            restored = True
    return restored


# The generation step of ``mutmut run`` (mutmut 3.10.0's _run) without its test run. A scratch copy rebuilt from
# saved verdicts has only the .meta files; where every mutant is checked already, no ``mutmut run`` follows, and
# ``mutmut show`` and ``--recheck`` need the mutated sources. mutmut keeps the verdicts of unchanged functions.
GENERATE_MUTANTS = """
import os
from mutmut.__main__ import copy_also_copy_files, copy_src_dir, create_mutants, setup_source_paths
from mutmut.__main__ import store_lines_covered_by_tests
from mutmut.configuration import config, get_mutants_dir
from mutmut.mutation.trampoline import set_mutant_under_test
set_mutant_under_test("mutant_generation")
config()
os.makedirs(get_mutants_dir(), exist_ok=True)
copy_src_dir()
copy_also_copy_files()
setup_source_paths()
store_lines_covered_by_tests()
create_mutants(1)
"""


def generate_mutants(work: Path, env: dict[str, str]) -> None:
    """
    Write the target's mutated sources into its scratch copy, testing none (verdicts already there are kept for the
    functions whose source is unchanged).

    :param work: the target's scratch copy, with its pyproject.toml
    :param env: the environment to run mutmut's generation in
    """
    result = subprocess.run([sys.executable, "-c", GENERATE_MUTANTS], cwd=work, env=env, capture_output=True, text=True)
    if result.returncode != 0:
        sys.exit(f"mutmut's mutant generation failed in {work}:\n{result.stderr}")


def run_mutmut(run: list[str], work: Path, env: dict[str, str], target: str, progress: Path) -> None:
    """
    Run mutmut, saving the verdicts to ``progress`` every ``SAVE_EVERY_S`` seconds and at its end.

    :param run: mutmut's command line
    :param work: the target's scratch copy, mutmut's working directory
    :param env: its environment
    :param target: the target
    :param progress: the folder that keeps the verdicts
    """
    process = subprocess.Popen(run, cwd=work, env=env, start_new_session=True)  # its own group: its children too
    # a run stopped with SIGTERM (kill, the end of a sitting) saves what mutmut has found so far
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        while True:
            try:
                returncode = process.wait(timeout=SAVE_EVERY_S)
                break
            except subprocess.TimeoutExpired:
                save_progress(target, work, progress)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
        save_progress(target, work, progress)
    if returncode != 0:
        sys.exit(f"mutmut exited with status {returncode}")


def collect(work: Path, patterns: list[str]) -> dict[str, str]:
    """:return: status of every mutant whose name matches one of ``patterns``, read from mutmut's .meta files"""
    sys.path.insert(0, str(work))
    from mutmut.stats import status_by_exit_code

    statuses = {}
    for meta in sorted((work / "mutants").rglob("*.py.meta")):
        for name, exit_code in json.loads(meta.read_text())["exit_code_by_key"].items():
            if any(fnmatch(name, pattern) for pattern in patterns):
                statuses[name] = status_by_exit_code[exit_code]
    rechecked = work / RECHECKED
    if rechecked.exists():  # what earlier --recheck runs killed
        statuses.update({name: status for name, status in json.loads(rechecked.read_text()).items() if name in statuses})
    return statuses


def recheck(
    work: Path,
    statuses: dict[str, str],
    test_files: list[str],
    env: dict[str, str],
    rerun: tuple[str, ...] = ("survived",),
    timeout: float = 1800.0,
    pytest_args: tuple[str, ...] = (),
) -> dict[str, str]:
    """
    Run each mutant of an earlier ``mutmut run`` whose status is in ``rerun`` against ``test_files`` alone (fresh
    copies of tests/), each in a fresh process through mutmut's trampolines (``MUTANT_UNDER_TEST``), after checking
    that the files pass on the unmutated code. A mutant that survived every earlier test can be killed only by a new
    one; a mutmut "timeout" or "segfault" of a forked child on a busy machine is rerun to tell a real kill (the tests
    fail), a real endless loop (no end within ``timeout``) and a spurious one (they pass: a survivor).

    :param work: the target's scratch copy
    :param statuses: the mutants to consider and their statuses
    :param test_files: pytest's arguments: test files or test ids
    :param env: the environment of the test processes
    :param rerun: the statuses rerun ("survived" also reruns the "survived (recheck)" ones)
    :param timeout: seconds a rerun may take before its mutant keeps its status
    :param pytest_args: further pytest arguments (the target's)
    :return: ``statuses`` with each rerun mutant that the files kill marked "killed (recheck)", and each former
        timeout or segfault that they pass marked "survived (recheck)"
    """
    shutil.copytree(REPO / "tests", work / "mutants" / "tests", dirs_exist_ok=True)
    pytest = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *pytest_args, *test_files]
    clean = subprocess.run(pytest, cwd=work / "mutants", env=dict(env, MUTANT_UNDER_TEST=""), capture_output=True, text=True)
    if clean.returncode != 0:
        sys.exit(f"{' '.join(test_files)} fail on the unmutated code:\n{clean.stdout[-3000:]}")
    rechecked = dict(statuses)
    for name, status in statuses.items():
        if status.removesuffix(" (recheck)") not in rerun:  # a former timeout or segfault that survived a recheck too
            continue
        try:
            run = subprocess.run(
                pytest, cwd=work / "mutants", env=dict(env, MUTANT_UNDER_TEST=name), capture_output=True, timeout=timeout
            )
        except subprocess.TimeoutExpired:
            continue
        if run.returncode != 0:
            rechecked[name] = "killed (recheck)"
        elif status in ("timeout", "segfault"):
            rechecked[name] = "survived (recheck)"
    changed = {name: status for name, status in rechecked.items() if status != statuses[name]}
    path = work / RECHECKED
    earlier = json.loads(path.read_text()) if path.exists() else {}
    path.write_text(json.dumps({**earlier, **changed}, indent=1, ensure_ascii=False))
    return rechecked


def source_line(work: Path, name: str, diff: list[str]) -> str:
    """:return: ``file:line`` of the first line that the mutant changes, in the scratch copy's unmutated source"""
    module, _, function = name.partition("__mutmut_")[0].rpartition(".")
    path = module.replace(".", "/") + ".py"
    removed = next((line[1:].strip() for line in diff if line.startswith("-") and not line.startswith("---")), None)
    source = (work / path).read_text().splitlines()
    start = next((i for i, line in enumerate(source) if f"def {function.split('ǁ')[-1].removeprefix('x_')}(" in line), 0)
    found = next((i for i in range(start, len(source)) if removed and source[i].strip() == removed), None)
    return f"{path}:{found + 1}" if found is not None else path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("target", choices=sorted(TARGETS))
    parser.add_argument("--max-children", type=int, default=1)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--continue", dest="resume", action="store_true",
        help="go on with an interrupted run in mutants/TARGET (or, without it, from the verdicts saved in OUT/progress/"
        "TARGET): mutmut runs the mutants not checked yet",
    )  # fmt: skip
    parser.add_argument(
        "--report", action="store_true", help="no run: write the report of mutants/TARGET as it stands (and save its verdicts)"
    )
    parser.add_argument(
        "--only", nargs="+", metavar="PATTERN",
        help="run (or with --recheck, recheck) only the target's mutants whose names match these patterns",
    )  # fmt: skip
    parser.add_argument(
        "--recheck", nargs="+", metavar="TEST_FILE",
        help="no new mutmut run: rerun the survivors of the last one (in mutants/TARGET) against these test files",
    )  # fmt: skip
    parser.add_argument(
        "--statuses", nargs="+", default=["survived"], choices=["survived", "timeout", "segfault"],
        help="with --recheck: the mutmut statuses rerun (timeout and segfault: in a fresh process, to tell real ones; "
        "survived: also those that a recheck found survivors)",
    )  # fmt: skip
    args = parser.parse_args()

    spec = TARGETS[args.target]
    check_pytest_timeout(spec)
    work = REPO / "mutants" / args.target
    progress = args.out / "progress" / args.target
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONHASHSEED="0")
    mutmut = str(Path(sys.executable).parent / "mutmut")
    command = f"python benchmarks/mutation.py {args.target}"
    if args.report:
        statuses = collect(work, spec["names"])
        save_progress(args.target, work, progress)
    elif args.recheck:
        statuses = collect(work, spec["names"])
        only = args.only or ["*"]
        chosen = {name: status for name, status in statuses.items() if any(fnmatch(name, pattern) for pattern in only)}
        statuses.update(
            recheck(work, chosen, args.recheck, env, tuple(args.statuses), pytest_args=tuple(pytest_options(spec)))
        )
        command += f" && python benchmarks/mutation.py {args.target} --recheck {' '.join(args.recheck)}"
        if args.statuses != ["survived"]:
            command += f" --statuses {' '.join(args.statuses)}"
        if args.only:
            command += f" --only {' '.join(repr(pattern) for pattern in args.only)}"
        save_progress(args.target, work, progress)
    else:
        names = spec["names"]
        if args.resume:  # only the unchecked ones: mutmut reruns every mutant named on its command line
            command += f" && python benchmarks/mutation.py {args.target} --continue"
            if not (work / "mutants").is_dir():
                prepare(args.target, work)
                if not restore_progress(args.target, work, progress):
                    sys.exit(f"nothing to continue: neither {work} nor {progress} holds a run of {args.target}")
            write_config(args.target, work)
            generate_mutants(work, env)
            names = [name for name, status in collect(work, spec["names"]).items() if status == "not checked"]
        else:
            prepare(args.target, work)
        only = args.only or ["*"]
        if args.only:  # the rest of the target is reported "not checked"
            command += f" --only {' '.join(repr(pattern) for pattern in args.only)}"
        names = [name for name in names if any(fnmatch(name, pattern) for pattern in only)]
        tried: set[str] = set()
        while names:  # a second pass for the verdicts mutmut reset itself (functions changed since they were saved)
            run_mutmut([mutmut, "run", "--max-children", str(args.max_children), *names], work, env, args.target, progress)
            tried.update(names)
            names = [
                name
                for name, status in collect(work, spec["names"]).items()
                if status == "not checked" and name not in tried and any(fnmatch(name, pattern) for pattern in only)
            ]
        statuses = collect(work, spec["names"])

    counts = Counter(statuses.values())
    lines = [
        f"# mutmut on {args.target}: {', '.join(spec['mutate'])}",
        f"# mutants: {' '.join(spec['names'])}",
        f"# tests: {' '.join(spec['tests'])}",
        f"# command: {command}",
        f"# {len(statuses)} mutants: " + ", ".join(f"{status} {n}" for status, n in sorted(counts.items())),
        "",
    ]
    for name, status in sorted(statuses.items()):
        if not status.startswith("killed"):
            shown = subprocess.run([mutmut, "show", name], cwd=work, env=env, capture_output=True, text=True).stdout
            diff = shown.strip().splitlines()[1:]  # without show's own title
            lines += [f"## {name}: {status} ({source_line(work, name, diff)})", *diff, ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.target}.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:5]))


if __name__ == "__main__":
    main()
