"""The benchmark's bookkeeping without the simulator: rows stream to rows.jsonl, a re-run resumes, settings
and setup are checked before any job, error rows are reported and make the command exit 1.

The worker `run_one` is replaced by a fake in a throwaway module (importable by the spawned pool workers
through ``sys.path``, and light: it does not import spot_maniskill); the setup checks are the real ones
(scene files, planners built from the shipped checkpoints)."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from spot_maniskill import benchmark

FAKE = '''
import os, time

def run_one(job):
    """A fast stand-in for the benchmark worker: seed 99 raises, $FAKE_SLOW seeds >= 1 hang."""
    row = {"scene": job["scene_key"], **{k: job[k] for k in ("planner", "seed", "placement")}}
    if os.environ.get("FAKE_SLOW") and job["seed"] >= 1:
        time.sleep(60)
    if job["seed"] == 99:
        return {**row, "error": "RuntimeError: boom", "found": False}
    return {**row, "plan_length_optimal": 2, "found": True, "path_length": 2, "planning_s": 0.01,
            "generated": 3, "expanded": 2, "timing": {}}
'''
SCENE = "block_stacking/len2/000.json"
BASE = ["--env", "SpotBlockStacking", "--suite", SCENE, "--workers", "1"]


@pytest.fixture
def fake(tmp_path, monkeypatch):
    mod = tmp_path / "fakemod"
    mod.mkdir()
    (mod / "fake_bench_worker.py").write_text(FAKE)
    monkeypatch.syspath_prepend(str(mod))
    import fake_bench_worker

    monkeypatch.setattr(benchmark, "run_one", fake_bench_worker.run_one)
    return mod


def _rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]


def _keys(out: Path) -> list[tuple]:
    return [benchmark.row_key(r) for r in _rows(out)]


def _exit_code(argv) -> tuple[int, str]:
    with pytest.raises(SystemExit) as e:
        benchmark.main(argv)
    return e.value.code


def test_rows_stream_to_jsonl_and_a_rerun_resumes(fake, tmp_path, capsys):
    out = tmp_path / "out"
    assert benchmark.main([*BASE, "--seeds", "0", "1", "--out", str(out)]) == 0
    rows = _rows(out)
    assert sorted(r["seed"] for r in rows) == [0, 1] and not (out / "rows.json").exists()
    assert rows[0]["settings"]["placement"] == "learned" and rows[0]["scene"] == SCENE
    info = json.loads((out / "results.json").read_text())["info"]
    assert (info["n_rows"], info["n_jobs"], info["completed"]) == (2, 2, True)
    # planning only: the reachability check never runs
    assert info["reachability"] is False and rows[0]["settings"]["reachability"] is False
    assert "2 of 2 jobs have rows" in (out / "results.md").read_text()
    assert "reachability check off" in (out / "results.md").read_text()
    assert (out / "success_by_length.png").exists()
    capsys.readouterr()

    assert benchmark.main([*BASE, "--seeds", "0", "1", "2", "--out", str(out)]) == 0
    assert "skipping 2 of 3 jobs" in capsys.readouterr().out
    assert sorted(_keys(out)) == [(SCENE, "spot", s) for s in (0, 1, 2)]  # nothing repeated
    res = json.loads((out / "results.json").read_text())
    assert (res["info"]["n_rows"], res["info"]["n_rows_resumed"], res["info"]["completed"]) == (3, 2, True)
    assert res["by_planner"]["spot"]["found"]["n_runs"] == 3


def test_a_folder_of_other_settings_is_refused(fake, tmp_path, capsys):
    out = tmp_path / "out"
    assert benchmark.main([*BASE, "--seeds", "0", "--out", str(out)]) == 0
    capsys.readouterr()
    assert _exit_code([*BASE, "--seeds", "0", "--placement", "oracle", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "other settings" in err and "placement 'learned' there, 'oracle' now" in err
    assert len(_rows(out)) == 1


def test_rows_from_before_the_model_sets_resume_as_the_default_set(fake, tmp_path, capsys):
    out = tmp_path / "out"
    assert benchmark.main([*BASE, "--seeds", "0", "--out", str(out)]) == 0
    rows = _rows(out)
    assert rows[0]["settings"]["models"] == "sim"
    del rows[0]["settings"]["models"]
    (out / "rows.jsonl").write_text(json.dumps(rows[0]) + "\n")
    capsys.readouterr()
    assert benchmark.main([*BASE, "--seeds", "0", "--out", str(out)]) == 0
    assert "skipping 1 of 1 jobs" in capsys.readouterr().out
    assert _exit_code([*BASE, "--seeds", "0", "--models", "video", "--out", str(out)]) == 2
    assert "models 'sim' there, 'video' now" in capsys.readouterr().err


@pytest.mark.parametrize("where", ["/proc/self/x", "file"])
def test_an_unusable_out_is_refused_before_any_work(fake, tmp_path, monkeypatch, capsys, where):
    def no_work(*a, **k):
        raise AssertionError("the setup ran before --out was checked")

    monkeypatch.setattr(benchmark, "check_setup", no_work)
    if where == "file":
        where = tmp_path / "a_file"
        where.write_text("")
    assert _exit_code([*BASE, "--out", str(where)]) == 2
    assert "--out" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--planners", "spot", "nonsense"], "unknown planner 'nonsense'"),
        (["--placement", "nonsense"], "unknown placement suggester 'nonsense'"),
        (["--suite", "constrained_packing/000.json"], "scene is for 'SpotConstrainedPacking-v1'"),
        (["--suite", "BROKEN"], "not valid JSON"),
        (["CHECKPOINTS"], "no checkpoint"),
    ],
)
def test_setup_errors_exit_2_before_any_job(fake, tmp_path, monkeypatch, capsys, extra, message):
    def no_job(job):
        raise AssertionError("a job ran")

    monkeypatch.setattr(benchmark, "run_one", no_job)
    if extra == ["CHECKPOINTS"]:
        monkeypatch.setenv("SPOT_CHECKPOINT_DIR", str(tmp_path / "no_checkpoints"))
        extra = []
    if "BROKEN" in extra:
        (tmp_path / "broken.json").write_text("{not json")
        extra = ["--suite", str(tmp_path / "broken.json")]
    assert _exit_code([*BASE, *extra, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "rows.jsonl").exists() and not (tmp_path / "out" / "results.md").exists()


def test_error_rows_are_reported_not_counted_and_exit_1(fake, tmp_path, capsys):
    out = tmp_path / "out"
    assert benchmark.main([*BASE, "--seeds", "0", "99", "--out", str(out)]) == 1
    res = json.loads((out / "results.json").read_text())
    assert res["errors"]["n"] == 1 and res["errors"]["first"] == "RuntimeError: boom"
    assert res["by_planner"]["spot"]["found"] == {"mean": 1.0, "ci95": 0.0, "n_runs": 1}  # not a failure
    md = (out / "results.md").read_text()
    assert "**1 error rows** (spot 1)" in md and "RuntimeError: boom" in md and "(n=1)" in md
    capsys.readouterr()
    assert benchmark.main([*BASE, "--seeds", "0", "99", "--out", str(out)]) == 1  # retried, fails again
    assert "skipping 1 of 2 jobs" in capsys.readouterr().out and len(_rows(out)) == 3


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_killed_run_resumes_without_repeating_its_rows(fake, tmp_path, capsys, sig):
    out = tmp_path / "out"
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(fake)!r})
        import fake_bench_worker
        from spot_maniskill import benchmark
        benchmark.run_one = fake_bench_worker.run_one
        sys.exit(benchmark.main({[*BASE, "--seeds", "0", "1", "2", "--out", str(out)]!r}))
    """)
    env = {**os.environ, "FAKE_SLOW": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    try:
        deadline = time.monotonic() + 90
        while not ((out / "rows.jsonl").exists() and (out / "rows.jsonl").read_text().count("\n") >= 1):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read().decode()
            time.sleep(0.2)
        proc.send_signal(sig)
        assert proc.wait(60) == 130, proc.stdout.read().decode()
    finally:
        proc.kill()
    info = json.loads((out / "results.json").read_text())["info"]
    assert (info["n_rows"], info["n_jobs"], info["completed"]) == (1, 3, False)
    assert "**run incomplete**" in (out / "results.md").read_text()
    assert _keys(out) == [(SCENE, "spot", 0)]

    assert benchmark.main([*BASE, "--seeds", "0", "1", "2", "--out", str(out)]) == 0
    assert "skipping 1 of 3 jobs" in capsys.readouterr().out
    assert sorted(_keys(out)) == [(SCENE, "spot", s) for s in (0, 1, 2)]
    assert json.loads((out / "results.json").read_text())["info"]["completed"] is True


def test_a_torn_last_line_is_dropped_and_appends_stay_aligned(tmp_path):
    path = tmp_path / "rows.jsonl"
    path.write_text(json.dumps({"a": 1}) + "\n" + '{"a": 2, "b"')
    assert benchmark.read_rows(path, repair=True) == [{"a": 1}]
    assert path.read_text() == json.dumps({"a": 1}) + "\n"
    path.write_text("{}\nnot json\n{}\n")
    with pytest.raises(ValueError, match="line 2"):
        benchmark.read_rows(path)


def test_a_folder_of_suites_runs_each_of_its_scene_folders_capped(fake, tmp_path, capsys):
    """``--suite block_stacking`` expands to its scene folders, --max-scenes applies to each of them."""
    from spot_maniskill.suites import SCENES_DIR

    out = tmp_path / "out"
    argv = ["--env", "SpotBlockStacking", "--suite", "block_stacking", "--max-scenes", "1", "--seeds", "0"]
    argv += ["--workers", "1"]
    assert benchmark.main([*argv, "--out", str(out)]) == 0
    folders = {p.parent for p in (SCENES_DIR / "block_stacking").rglob("*.json")}
    assert len(folders) > 1
    assert {r["scene"] for r in _rows(out)} == {
        str(min(f.glob("*.json")).relative_to(SCENES_DIR)) for f in folders
    }


@pytest.mark.parametrize("make", ["missing", "empty"])
def test_a_suite_without_scenes_is_a_usage_error_naming_it(fake, tmp_path, capsys, make):
    suite = tmp_path / "suite"
    if make == "empty":
        (suite / "len2").mkdir(parents=True)
    argv = ["--env", "SpotBlockStacking", "--suite", str(suite), "--out", str(tmp_path / "out")]
    assert _exit_code(argv) == 2
    assert f"--suite: suite {str(suite)!r}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_env_kwargs_are_a_setting_and_a_bad_one_is_refused_before_any_job(fake, tmp_path, capsys):
    out = str(tmp_path / "out")
    sim = 'sim_config={"scene_config": {"contact_offset": 0.01}}'
    assert benchmark.main([*BASE, "--seeds", "0", "--kwarg", sim, "--out", out]) == 0
    assert _rows(Path(out))[0]["settings"]["env_kwargs"] == {
        "sim_config": {"scene_config": {"contact_offset": 0.01}}
    }
    assert json.loads((Path(out) / "results.json").read_text())["info"]["env_kwargs"]["sim_config"]
    capsys.readouterr()
    assert _exit_code([*BASE, "--seeds", "0", "--out", out]) == 2  # the same folder without them
    assert "env_kwargs" in capsys.readouterr().err
    bad = str(tmp_path / "bad")
    assert _exit_code([*BASE, "--seeds", "0", "--kwarg", "no_such_kwarg=1", "--out", bad]) == 2
    err = capsys.readouterr().err
    assert "--kwarg" in err and "no_such_kwarg" in err and "Traceback" not in err
    assert not Path(bad).exists()


def test_a_serial_grid_resumes_after_its_last_whole_row(tmp_path):
    """`benchmark.run_serially`: rows append as jobs finish; a second call runs only the jobs without a row,
    and a torn last line (a run killed while writing it) is cut off and its job run again."""
    rows_path = tmp_path / "rows.jsonl"
    ran = []

    def run(a, b):
        ran.append((a, b))
        return {"a": a, "b": b, "sum": a + b}

    jobs = [(a, b) for a in range(2) for b in range(3)]
    key = lambda r: (r["a"], r["b"])  # noqa: E731
    rows = benchmark.run_serially(rows_path, jobs[:4], key, run, "test")
    assert ran == jobs[:4] and [key(r) for r in rows] == jobs[:4]
    with rows_path.open("a") as f:
        f.write('{"a": 1, "b": 1, "su')  # torn
    ran.clear()
    rows = benchmark.run_serially(rows_path, jobs, key, run, "test")
    assert ran == jobs[4:]
    assert sorted(key(r) for r in rows) == jobs
    assert [json.loads(line)["sum"] for line in rows_path.read_text().splitlines()] == [
        a + b for a, b in jobs
    ]
