"""The README's two quickstart commands: the test command is what .ci/run runs; the main job's sb3-cem steps work."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SB3_CEM = str(Path(sys.executable).parent / "sb3-cem")


def readme_block(marker: str) -> str:
    """:return: the shell block after ``<!-- marker -->`` in the README"""
    text = (REPO / "README.md").read_text()
    match = re.search(rf"<!-- {marker} -->\n```bash\n(.*?)\n```", text, re.S)
    assert match, f"no {marker} block in README.md"
    return match.group(1)


def test_ci_runs_exactly_the_readme_test_command():
    ci = (REPO / ".ci" / "run").read_text()
    assert "<!-- test-command -->" in ci
    command = readme_block("test-command")
    assert "pip install torch==2.13.0" in command and "ruff check ." in command and command.endswith("pytest -n 2")


def test_main_command_trains_cem_td3_then_evaluates_on_both_terrains(tmp_path):
    steps = [shlex.split(part) for part in readme_block("main-command").split("&&")]
    sb3_cem_steps = [step for step in steps if step[0] == "sb3-cem"]
    assert [step[1] for step in sb3_cem_steps] == ["train", "evaluate"]
    train, evaluate = sb3_cem_steps
    assert train[train.index("--algo") + 1] == "cem_td3" and evaluate[evaluate.index("--algo") + 1] == "cem_td3"
    # The same two steps at a tiny budget: a later -params replaces the first (rl-zoo's StoreDict).
    tiny_train = [SB3_CEM, *train[1:], "-n", "200", "--num-threads", "1", "--env-kwargs", "episode_length:50",
                  "-params", "pop_size:2", "n_grad:1", "learning_starts:50", "policy_kwargs:dict(net_arch=[16])"]  # fmt: skip
    result = subprocess.run(tiny_train, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    tiny_evaluate = [SB3_CEM, *evaluate[1:], "-n", "1", "--env-kwargs", "episode_length:20"]
    result = subprocess.run(tiny_evaluate, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| CEM-TD3 |" in result.stdout
    assert "QuadrupedFlat-v0" in result.stdout and "QuadrupedRough-v0" in result.stdout
    assert "Retention (QuadrupedRough-v0 / QuadrupedFlat-v0)" in result.stdout
