"""`benchmarks/merge_runs.py`: runs on the same scenes and seeds in one table; mismatched runs refused."""

import importlib.util
import json
from pathlib import Path

spec = importlib.util.spec_from_file_location(
    "merge_runs", Path(__file__).resolve().parents[1] / "benchmarks" / "merge_runs.py"
)
merge_runs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(merge_runs)


def write_run(folder: Path, planner: str, outcomes: dict[tuple[str, int], tuple[bool, float]]) -> Path:
    folder.mkdir(parents=True)
    rows = [
        {
            "scene": sc,
            "planner": planner,
            "seed": seed,
            "plan_length_optimal": 2,
            "exec_closed": ok,
            "exec_closed_completion": c,
        }
        for (sc, seed), (ok, c) in outcomes.items()
    ]
    (folder / "rows.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return folder


def test_merged_runs_share_one_table_and_mismatches_exit_2(tmp_path, capsys):
    a = write_run(tmp_path / "a", "dp3", {("s0", 0): (False, 0.5), ("s1", 0): (False, 0.0)})
    b = write_run(tmp_path / "b", "spot", {("s0", 0): (True, 1.0), ("s1", 0): (True, 1.0)})
    assert merge_runs.main([str(a), str(b), "--out", str(tmp_path / "m")]) == 0
    md = (tmp_path / "m" / "results.md").read_text()
    assert "| dp3 | 2 | 2 | 0 % | 25 % |" in md and "| spot | 2 | 2 | 100 % | 100 % |" in md
    assert (tmp_path / "m" / "success_by_length.png").is_file()
    c = write_run(tmp_path / "c", "beam", {("s0", 0): (True, 1.0)})
    assert merge_runs.main([str(a), str(c), "--out", str(tmp_path / "m2")]) == 2
    assert "covers other (scene, seed) pairs" in capsys.readouterr().err
    assert merge_runs.main([str(a), str(a), "--out", str(tmp_path / "m3")]) == 2
    assert merge_runs.main([str(tmp_path / "missing"), "--out", str(tmp_path / "m4")]) == 2
    assert "missing/rows.jsonl does not exist" in capsys.readouterr().err
