"""The ``sb3-cem`` command, run as a subprocess at tiny budgets."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

QUAD_EPISODE = ["--env-kwargs", "max_episode_steps:40"]  # 40-step quadruped episodes keep the tests fast


def sb3_cem(*args: str, cwd: Path, timeout: float = 120, unset: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    for name in unset:
        env.pop(name, None)
    return subprocess.run(
        [sys.executable, "-m", "sb3_cem", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def check_ok(result: subprocess.CompletedProcess) -> None:
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]


@pytest.fixture(scope="module")
def work_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def td3_pendulum_run(work_dir) -> Path:
    """A 300-step TD3 run on Pendulum-v1 with rl-zoo's defaults for everything else."""
    result = sb3_cem("train", "--algo", "td3", "--env", "Pendulum-v1", "-n", "300", "--num-threads", "1",
                     "--eval-freq", "200", "--eval-episodes", "1", "-params", "learning_starts:100", "--seed", "3",
                     cwd=work_dir)  # fmt: skip
    check_ok(result)
    return work_dir / "logs" / "td3" / "Pendulum-v1_1"


@pytest.fixture(scope="module")
def quadruped_model(work_dir) -> Path:
    """An untrained TD3 agent for the quadruped (evaluate and record-video only need its shapes)."""
    import torch as th
    from stable_baselines3 import TD3

    import quadruped_env  # noqa: F401

    th.set_num_threads(1)
    path = work_dir / "quadruped_td3.zip"
    TD3("MlpPolicy", "QuadrupedFlat-v0", buffer_size=1, policy_kwargs={"net_arch": [16]}, seed=0).save(path)
    return path


def test_train_writes_a_model_a_config_and_tensorboard_events(td3_pendulum_run, work_dir):
    assert (td3_pendulum_run / "Pendulum-v1.zip").is_file()
    assert (td3_pendulum_run / "best_model.zip").is_file()
    assert (td3_pendulum_run / "Pendulum-v1" / "config.yml").is_file()
    events = list((work_dir / "logs" / "tensorboard" / "Pendulum-v1").glob("TD3_1/events.out.tfevents.*"))
    assert len(events) == 1 and events[0].stat().st_size > 0


@pytest.mark.parametrize("algo, class_name", [("cem_td3", "CEMTD3"), ("cem_ddpg", "CEMDDPG")])
def test_train_runs_the_cem_algorithms_from_their_config_files(tmp_path, algo, class_name):
    result = sb3_cem("train", "--algo", algo, "--env", "Pendulum-v1", "-n", "800", "--num-threads", "1",
                     "--eval-freq", "-1", "-params", "pop_size:2", "n_grad:1", "learning_starts:200",
                     "policy_kwargs:dict(net_arch=[16])", cwd=tmp_path)  # fmt: skip
    check_ok(result)
    assert f"hyperparams/{algo}.yml" in result.stdout  # the default config is ours, not rl-zoo's
    assert (tmp_path / "logs" / algo / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()
    assert list((tmp_path / "logs" / "tensorboard" / "Pendulum-v1").glob(f"{class_name}_1/events.out.tfevents.*"))


def test_train_help_lists_the_four_algorithms_and_the_search_options(tmp_path):
    result = sb3_cem("train", "--help", cwd=tmp_path)
    check_ok(result)
    for algo in ("ddpg", "td3", "cem_ddpg", "cem_td3"):
        assert algo in result.stdout
    assert "--heartbeat-interval" in result.stdout and "-optimize" in result.stdout


def test_evaluate_prints_the_paper_table_and_the_metrics_and_writes_json(quadruped_model, tmp_path):
    out = tmp_path / "eval.json"
    result = sb3_cem("evaluate", "--algo", "td3", "--model", str(quadruped_model), "-n", "2", "--json", str(out),
                     "--num-threads", "1", *QUAD_EPISODE, cwd=tmp_path)  # fmt: skip
    check_ok(result)
    header = next(line for line in result.stdout.splitlines() if line.startswith("| algorithm"))
    for terrain in ("QuadrupedFlat-v0", "QuadrupedRough-v0"):
        for stat in ("mean", "std", "median", "best"):
            assert f"{terrain} {stat}" in header
    assert "| TD3 |" in result.stdout
    assert "| terrain | episodes | distance (m) | forward speed (m/s) | fall rate | cost of transport" in result.stdout
    assert "Retention (QuadrupedRough-v0 / QuadrupedFlat-v0)" in result.stdout

    results = json.loads(out.read_text())
    assert list(results["terrains"]) == ["QuadrupedFlat-v0", "QuadrupedRough-v0"]
    flat = results["terrains"]["QuadrupedFlat-v0"]
    assert flat["episodes"] == 2 and len(flat["episode_records"]) == 2
    assert flat["episode_records"][0]["length"] == 40
    assert set(flat["reward"]) == {"mean", "std", "median", "best"}
    assert flat["metrics"]["distance_mean"] is not None and flat["metrics"]["fall_rate"] is not None
    assert results["retention"]["of"] == "QuadrupedRough-v0"


def test_evaluate_difficulty_sweep_draws_a_robustness_curve(quadruped_model, tmp_path):
    png, out = tmp_path / "sweep.png", tmp_path / "sweep.json"
    result = sb3_cem("evaluate", "--algo", "td3", "--model", str(quadruped_model), "-n", "1", "--difficulty-sweep",
                     "--sweep-points", "3", "--sweep-max", "0.08", "--sweep-png", str(png), "--json", str(out),
                     "--num-threads", "1", *QUAD_EPISODE, cwd=tmp_path)  # fmt: skip
    check_ok(result)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    sweep = json.loads(out.read_text())["difficulty_sweep"]
    assert sweep["env"] == "QuadrupedRough-v0"
    assert [p["terrain_amplitude"] for p in sweep["points"]] == pytest.approx([0.0, 0.04, 0.08])


def test_evaluate_accepts_a_run_folder_and_other_env_ids(td3_pendulum_run, tmp_path):
    result = sb3_cem("evaluate", "--algo", "td3", "--model", str(td3_pendulum_run), "--envs", "Pendulum-v1", "-n", "1",
                     cwd=tmp_path)  # fmt: skip
    check_ok(result)
    assert "| TD3 |" in result.stdout and "| Pendulum-v1 | 1 | n/a |" in result.stdout


def test_evaluate_without_model_finds_the_latest_run_of_the_training_env(td3_pendulum_run, work_dir):
    result = sb3_cem("evaluate", "--algo", "td3", "--env", "Pendulum-v1", "--envs", "Pendulum-v1", "-n", "1", "--json",
                     "found.json", cwd=work_dir)  # fmt: skip
    check_ok(result)
    assert json.loads((work_dir / "found.json").read_text())["model"].endswith("Pendulum-v1_1/Pendulum-v1.zip")
    missing = sb3_cem("evaluate", "--algo", "td3", "--env", "Pendulum-v1", "-f", "nowhere", cwd=work_dir)
    assert missing.returncode == 2 and "no trained td3 model for Pendulum-v1 under nowhere" in missing.stderr


def test_enjoy_finds_the_latest_run_in_the_log_folder(td3_pendulum_run, work_dir):
    result = sb3_cem("enjoy", "--algo", "td3", "--env", "Pendulum-v1", "--no-render", "-n", "1", cwd=work_dir)
    check_ok(result)
    assert "Pendulum-v1_1/Pendulum-v1.zip" in result.stdout
    assert "Episode 0: reward" in result.stdout


def test_record_video_writes_a_playable_mp4(quadruped_model, tmp_path):
    import imageio.v2 as imageio

    video = tmp_path / "walk.mp4"
    result = sb3_cem("record-video", "--algo", "td3", "--env", "QuadrupedFlat-v0", "--model", str(quadruped_model),
                     "-n", "12", "-o", str(video), cwd=tmp_path)  # fmt: skip
    check_ok(result)
    with imageio.get_reader(video) as reader:  # imageio-ffmpeg decodes it back
        # not list(reader): it asks len(reader), which is inf for this reader
        frames = [frame for frame in reader]
    assert len(frames) == 13
    assert frames[0].ndim == 3 and frames[0].shape[2] == 3 and frames[0].std() > 0  # not a blank picture


def test_the_console_script_and_python_m_show_the_commands(tmp_path):
    script = Path(sys.executable).parent / "sb3-cem"
    if not script.exists():
        pytest.skip("sb3-cem console script not installed (pip install -e .)")
    result = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    check_ok(result)
    assert "record-video" in result.stdout
    check_ok(sb3_cem("--help", cwd=tmp_path))


@pytest.fixture(scope="module")
def broken_models(work_dir) -> dict[str, Path]:
    not_zip = work_dir / "not_a_zip.zip"
    not_zip.write_text("garbage")
    junk_zip = work_dir / "junk.zip"
    with zipfile.ZipFile(junk_zip, "w") as archive:
        archive.writestr("data", "{not json")
    crc_zip = work_dir / "crc.zip"
    with zipfile.ZipFile(crc_zip, "w") as archive:
        archive.writestr("data", "{}" * 500)  # stored uncompressed: flipping a byte breaks only the CRC
    content = bytearray(crc_zip.read_bytes())
    content[content.index(b"{}{}") + 10] ^= 0xFF
    crc_zip.write_bytes(bytes(content))
    return {"not_zip": not_zip, "junk_zip": junk_zip, "crc_zip": crc_zip}


BAD_INPUT = {
    "unknown algorithm": (["train", "--algo", "ppo2", "--env", "Pendulum-v1"], "unknown algorithm 'ppo2'"),
    "unknown env": (["train", "--algo", "td3", "--env", "QuadrupedFlatt-v0"], "unknown environment 'QuadrupedFlatt-v0'"),
    "unknown evaluate algorithm": (["evaluate", "--algo", "nope", "--model", "{run}"], "unknown algorithm 'nope'"),
    "missing model": (["evaluate", "--algo", "td3", "--model", "missing.zip"], "missing.zip not found"),
    "model that is not a zip": (["evaluate", "--algo", "td3", "--model", "{not_zip}"], "not a saved model"),
    "corrupt model": (["evaluate", "--algo", "td3", "--model", "{junk_zip}"], "cannot load"),
    "model failing its CRC check": (["evaluate", "--algo", "td3", "--model", "{crc_zip}"], "fails its CRC check"),
    "train from a model failing its CRC check": (
        ["train", "--algo", "td3", "--env", "Pendulum-v1", "-i", "{crc_zip}"],
        "member 'data' fails its CRC check",
    ),
    "observation space mismatch": (["evaluate", "--algo", "td3", "--model", "{run}", "-n", "1"], "does not match"),
    "evaluate without --algo": (["evaluate", "--model", "{run}"], "the following arguments are required: --algo"),
    "non-integer search option": (
        ["train", "--algo", "td3", "--env", "Pendulum-v1", "--heartbeat-interval", "abc"],
        "argument --heartbeat-interval: invalid int value: 'abc'",
    ),
    "malformed storage URL": (
        ["train", "--algo", "td3", "--env", "Pendulum-v1", "-optimize", "--storage", "nosuchdb://x/y"],
        "cannot open optuna storage 'nosuchdb://x/y'",
    ),
    "negative budget": (["train", "--algo", "td3", "--env", "Pendulum-v1", "-n", "-5"], "-n/--n-timesteps must be >= 1"),
    "zero budget": (["train", "--algo", "td3", "--env", "Pendulum-v1", "--n-timesteps", "0"], "got 0 (leave it out"),
    "unreachable storage": (
        ["train", "--algo", "td3", "--env", "Pendulum-v1", "-optimize", "--storage", "postgresql://u@127.0.0.1:1/db"],
        "Connection refused",
    ),
}


# Bad input refused before a model is loaded or a study opened: main() in the test's process, as the console script
# calls it (each interpreter start costs seconds of imports). The other cases run the console script, so that
# whatever a library prints or warns on the way (SB3 loading a model, optuna opening a storage) is in their stderr.
IN_PROCESS = {
    "unknown env",
    "unknown evaluate algorithm",
    "missing model",
    "model that is not a zip",
    "corrupt model",
    "evaluate without --algo",
    "non-integer search option",
    "negative budget",
    "zero budget",
}


@pytest.mark.parametrize("case", list(BAD_INPUT))
def test_bad_input_is_a_one_line_error_with_status_2(case, td3_pendulum_run, broken_models, work_dir, capsys, monkeypatch):
    args, message = BAD_INPUT[case]
    paths = {"run": str(td3_pendulum_run), **{k: str(v) for k, v in broken_models.items()}}
    argv = [arg.format(**paths) for arg in args]
    if case in IN_PROCESS:
        from sb3_cem.cli import main

        monkeypatch.chdir(work_dir)
        monkeypatch.setattr(sys, "argv", list(sys.argv))  # train() sets it for rl-zoo
        capsys.readouterr()
        try:
            status = main(argv)
        except SystemExit as exit_:  # argparse's own errors
            status = exit_.code
        stderr = capsys.readouterr().err
    else:
        result = sb3_cem(*argv, cwd=work_dir)
        status, stderr = result.returncode, result.stderr
    assert status == 2, stderr
    assert "Traceback" not in stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("sb3-cem ") and message in lines[0], stderr


@pytest.mark.parametrize(
    "value, message",
    [
        ("pop_size:1", "bad hyperparameters for cem_td3 on Pendulum-v1: pop_size must be an integer >= 2, got 1"),
        ("tau:5", "tau must be in [0, 1], got 5"),
        ("foo:1", "unexpected keyword argument 'foo'"),
        ("pop_size:abc", "-params 'pop_size:abc': 'abc' is not a Python value"),
        ("pop_size", "-params 'pop_size': expected key:value"),
    ],
)
def test_a_bad_params_value_is_one_line_and_leaves_no_run_folder(value, message, tmp_path, capsys, monkeypatch):
    import sys

    from sb3_cem.cli import main

    # in-process (the subprocess cases above already show the exit status and the one stderr line of main())
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # train() sets it for rl-zoo
    logs = tmp_path / "logs"
    args = ["train", "--algo", "cem_td3", "--env", "Pendulum-v1", "-n", "100", "-f", str(logs), "-params", value]
    assert main(args) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("sb3-cem train: error: ") and message in lines[0], lines
    # an empty run folder would be taken for the latest run by evaluate/enjoy
    assert list(logs.rglob("Pendulum-v1_*")) == []


def test_enjoy_without_a_display_says_so_instead_of_aborting(td3_pendulum_run, work_dir):
    args = ["enjoy", "--algo", "td3", "--env", "Pendulum-v1", "--model", str(td3_pendulum_run), "-n", "1"]
    result = sb3_cem(*args, cwd=work_dir, unset=("DISPLAY", "WAYLAND_DISPLAY"))
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [
        "sb3-cem enjoy: error: enjoy shows the agent in a window and there is no display (DISPLAY is not set): "
        "add --no-render to print the episode rewards only, or use record-video for an MP4"
    ]


def test_a_model_of_another_algorithm_names_the_one_that_saved_it(work_dir, capsys):
    from sb3_cem import CEMTD3
    from sb3_cem.cli import main

    path = work_dir / "pendulum_cem_td3.zip"
    CEMTD3("MlpPolicy", "Pendulum-v1", buffer_size=10, pop_size=2, n_grad=1, policy_kwargs={"net_arch": [8]}).save(path)
    assert main(["evaluate", "--algo", "td3", "--model", str(path), "--envs", "Pendulum-v1", "-n", "1"]) == 2
    assert "it looks like a cem_td3 model: try --algo cem_td3" in capsys.readouterr().err


def test_a_killed_run_folder_points_to_what_it_has(td3_pendulum_run, tmp_path, capsys):
    from sb3_cem.cli import main

    killed = tmp_path / "Pendulum-v1_1"
    killed.mkdir()
    (killed / "best_model.zip").write_bytes((td3_pendulum_run / "best_model.zip").read_bytes())
    for steps in (200, 1000):  # rl-zoo's --save-freq checkpoints: the latest is not the last in name order
        (killed / f"rl_model_{steps}_steps.zip").write_bytes((td3_pendulum_run / "Pendulum-v1.zip").read_bytes())
    assert main(["evaluate", "--algo", "td3", "--model", str(killed), "--envs", "Pendulum-v1"]) == 2
    message = capsys.readouterr().err.strip()
    assert "the run did not finish; use its best evaluated model with --load-best" in message
    assert f"its latest checkpoint with --model {killed / 'rl_model_1000_steps.zip'}" in message
    (killed / "best_model.zip").unlink()
    assert main(["evaluate", "--algo", "td3", "--model", str(killed), "--load-best"]) == 2
    assert f"no best_model.zip in run folder {killed}" in capsys.readouterr().err


def test_version_prints_the_installed_version(capsys):
    from importlib.metadata import version

    from sb3_cem.cli import main

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"sb3-cem {version('sb3-cem')}"
