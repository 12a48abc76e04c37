"""benchmarks/mutation.py: a run's verdicts outlive its scratch copy (saved while mutmut runs, restored by --continue);
endless mutants stop at a per-test timeout."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import mutation  # noqa: E402


def write_verdicts(work: Path, verdicts: dict[str, int | None]) -> None:
    """A scratch copy of the cem_td3 target holding mutmut's .meta files and a recheck record."""
    for path in mutation.TARGETS["cem_td3"]["mutate"]:
        meta = work / "mutants" / f"{path}.meta"
        meta.parent.mkdir(parents=True, exist_ok=True)
        meta.write_text(json.dumps({"exit_code_by_key": verdicts, "hash_by_function_name": {"f": "abc"}}))
    (work / mutation.RECHECKED).write_text(json.dumps({"m__mutmut_2": "killed (recheck)"}))


def test_saved_verdicts_restore_into_a_fresh_scratch_copy(tmp_path):
    work, progress, fresh = tmp_path / "work", tmp_path / "progress", tmp_path / "fresh"
    write_verdicts(work, {"m__mutmut_1": 1, "m__mutmut_2": 0, "m__mutmut_3": None})
    mutation.save_progress("cem_td3", work, progress)
    fresh.mkdir()
    assert mutation.restore_progress("cem_td3", fresh, progress)
    names = mutation.progress_files("cem_td3")
    assert len(names) == 3  # two .meta files (cem_td3.py, population.py) and the rechecks
    for name in names:
        assert (fresh / name).read_text() == (work / name).read_text()
    assert not list(progress.rglob("*.partial"))


def test_a_verdict_file_caught_mid_write_keeps_the_last_saved_copy(tmp_path):
    work, progress = tmp_path / "work", tmp_path / "progress"
    write_verdicts(work, {"m__mutmut_1": 1})
    mutation.save_progress("cem_td3", work, progress)
    meta = f"mutants/{mutation.TARGETS['cem_td3']['mutate'][0]}.meta"
    saved = (progress / meta).read_text()
    (work / meta).write_text('{"exit_code_by_key": {"m__mutm')  # torn: mutmut rewriting it
    mutation.save_progress("cem_td3", work, progress)
    assert (progress / meta).read_text() == saved
    (work / meta).write_text(json.dumps({"exit_code_by_key": {"m__mutmut_1": 1, "m__mutmut_4": 0}}))
    mutation.save_progress("cem_td3", work, progress)
    assert json.loads((progress / meta).read_text())["exit_code_by_key"] == {"m__mutmut_1": 1, "m__mutmut_4": 0}


def test_nothing_saved_restores_nothing(tmp_path):
    assert not mutation.restore_progress("cem_td3", tmp_path / "fresh", tmp_path / "progress")
    assert not (tmp_path / "fresh").exists()


def test_restored_verdicts_are_what_the_report_reads(tmp_path, monkeypatch):
    # collect() reads mutmut's own status names; a stand-in for mutmut.stats (mutmut is not a dependency of the tests)
    stats = type(sys)("mutmut.stats")
    stats.status_by_exit_code = {None: "not checked", 0: "survived", 1: "killed"}
    monkeypatch.setitem(sys.modules, "mutmut", type(sys)("mutmut"))
    monkeypatch.setitem(sys.modules, "mutmut.stats", stats)
    work, progress, fresh = tmp_path / "work", tmp_path / "progress", tmp_path / "fresh"
    name = "sb3_cem.population.x_f__mutmut_{}"
    write_verdicts(work, {name.format(1): 1, name.format(2): 0, name.format(3): None})
    mutation.save_progress("cem_td3", work, progress)
    mutation.restore_progress("cem_td3", fresh, progress)
    assert mutation.collect(fresh, ["sb3_cem.population.*"]) == {
        name.format(1): "killed",
        name.format(2): "survived",  # rechecked.json names another mutant: it does not apply here
        name.format(3): "not checked",
    }


def test_the_generation_loops_mutants_run_under_a_per_test_timeout(tmp_path):
    mutation.write_config("cem_td3", tmp_path)
    section = (tmp_path / "pyproject.toml").read_text().split("[tool.mutmut]")[1]
    assert '"--timeout", "180"' in section
    assert "timeout_multiplier = 15.0" in section  # mutmut's own limit only as a backstop
    mutation.write_config("sep_cem", tmp_path)
    assert "--timeout" not in (tmp_path / "pyproject.toml").read_text().split("[tool.mutmut]")[1]


def test_the_generation_loops_mutants_are_forked_from_mutmuts_fork_server_as_mutmut_reads_it(tmp_path, monkeypatch):
    # a worker forked from the process that ran the Ray test hangs in ray.init; the fork server ran no test
    configuration = pytest.importorskip("mutmut.configuration")
    expected = {"cem_td3": configuration.ProcessIsolation.FORKSERVER, "sep_cem": configuration.ProcessIsolation.FORK}
    for target, isolation in expected.items():
        work = tmp_path / target
        work.mkdir()
        mutation.write_config(target, work)
        monkeypatch.chdir(work)
        assert configuration._load_config().process_isolation == isolation


def test_the_saved_verdicts_are_not_git_ignored_where_the_scratch_copies_are():
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    saved = f"benchmarks/results/mutation/progress/cem_td3/{mutation.progress_files('cem_td3')[0]}"
    ignored = subprocess.run(["git", "check-ignore", "-q", saved], cwd=REPO).returncode
    assert ignored == 1, f"{saved} is git-ignored: the verdicts would not be committed"
    assert subprocess.run(["git", "check-ignore", "-q", "mutants/cem_td3/pyproject.toml"], cwd=REPO).returncode == 0


def test_a_scratch_copy_rebuilt_from_saved_verdicts_gets_its_mutants_back_with_the_verdicts_kept(tmp_path):
    # every mutant already checked: no `mutmut run` follows the rebuild, and `mutmut show` and --recheck need the
    # mutated sources (they were missing, and the report lost every diff)
    pytest.importorskip("mutmut")
    work, progress, fresh = tmp_path / "work", tmp_path / "progress", tmp_path / "fresh"
    env = dict(os.environ, PYTHONHASHSEED="0")
    mutation.prepare("sep_cem", work)
    mutation.generate_mutants(work, env)
    meta = work / "mutants" / "sb3_cem" / "sep_cem.py.meta"
    data = json.loads(meta.read_text())
    names = sorted(data["exit_code_by_key"])
    assert len(names) > 10 and all(code is None for code in data["exit_code_by_key"].values())
    data["exit_code_by_key"] = {name: (0 if name == names[0] else 1) for name in names}  # one survivor
    meta.write_text(json.dumps(data))
    mutation.save_progress("sep_cem", work, progress)

    mutation.prepare("sep_cem", fresh)
    assert mutation.restore_progress("sep_cem", fresh, progress)
    assert not (fresh / "mutants" / "sb3_cem" / "sep_cem.py").exists()
    mutation.generate_mutants(fresh, env)
    assert "__mutmut_" in (fresh / "mutants" / "sb3_cem" / "sep_cem.py").read_text()
    restored = json.loads((fresh / "mutants" / "sb3_cem" / "sep_cem.py.meta").read_text())["exit_code_by_key"]
    assert restored == data["exit_code_by_key"]
    mutmut = str(Path(sys.executable).parent / "mutmut")
    shown = subprocess.run([mutmut, "show", names[0]], cwd=fresh, env=env, capture_output=True, text=True)
    assert shown.returncode == 0, shown.stderr
    assert "--- sb3_cem/sep_cem.py" in shown.stdout and "\n+" in shown.stdout


def test_a_recheck_reruns_survivors_and_former_timeouts_and_records_what_the_test_files_say(tmp_path):
    # a stand-in for the scratch copy: one test file that fails under the mutants named in it
    work = tmp_path / "work"
    (work / "mutants" / "probe").mkdir(parents=True)
    (work / "mutants" / "probe" / "test_probe.py").write_text(
        "import os\n\n\ndef test_probe():\n"
        "    assert os.environ['MUTANT_UNDER_TEST'] not in ('m__mutmut_1', 'm__mutmut_2', 'm__mutmut_5')\n"
    )
    statuses = {
        "m__mutmut_1": "survived (recheck)",  # a former segfault that passed the target's own list
        "m__mutmut_2": "timeout",
        "m__mutmut_3": "segfault",
        "m__mutmut_4": "survived",
        "m__mutmut_5": "killed",
    }
    rerun = ("survived", "timeout", "segfault")
    rechecked = mutation.recheck(work, statuses, ["probe/test_probe.py"], dict(os.environ), rerun)
    assert rechecked == {
        "m__mutmut_1": "killed (recheck)",
        "m__mutmut_2": "killed (recheck)",
        "m__mutmut_3": "survived (recheck)",  # the tests pass: mutmut's segfault was a child stopped on a busy machine
        "m__mutmut_4": "survived",
        "m__mutmut_5": "killed",  # not rerun
    }
    saved = json.loads((work / mutation.RECHECKED).read_text())
    assert saved == {name: rechecked[name] for name in ("m__mutmut_1", "m__mutmut_2", "m__mutmut_3")}
