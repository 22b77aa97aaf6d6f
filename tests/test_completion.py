"""The task completion rate (`spot_maniskill.completion`) and its column in the benchmark's tables."""

from types import SimpleNamespace

import pytest

from spot_maniskill.benchmark import aggregate, markdown
from spot_maniskill.completion import TaskCompletion


def fake_env(moves: list[int | None]):
    it = iter(moves)
    return SimpleNamespace(unwrapped=SimpleNamespace(moves_to_goal=lambda: next(it)))


def test_completion_keeps_the_most_progress_and_skips_unreadable_states():
    c = TaskCompletion(fake_env([3, 2, None, 3, 1, 2]))
    assert c.required == 3 and c.rate == 0.0
    for _ in range(5):
        c.update()
    assert c.best == 2 and c.rate == pytest.approx(2 / 3)  # progress undone later still counts


def test_completion_needs_a_readable_start_and_an_env_that_measures():
    with pytest.raises(ValueError, match="symbolic state"):
        TaskCompletion(fake_env([None]))
    assert TaskCompletion.of(SimpleNamespace(unwrapped=SimpleNamespace())) is None
    assert TaskCompletion(fake_env([0])).rate == 1.0


def test_benchmark_tables_report_completion_by_length_where_rows_have_it():
    rows = [
        {
            "scene": "a",
            "planner": "p",
            "seed": 0,
            "plan_length_optimal": 2,
            "found": True,
            "exec_closed": True,
            "exec_closed_completion": 1.0,
            "planning_s": 1.0,
            "generated": 1,
            "expanded": 1,
            "path_length": 2,
        },
        {
            "scene": "b",
            "planner": "p",
            "seed": 0,
            "plan_length_optimal": 2,
            "found": True,
            "exec_closed": False,
            "exec_closed_completion": 0.5,
            "planning_s": 1.0,
            "generated": 1,
            "expanded": 1,
            "path_length": 2,
        },
    ]
    agg = aggregate(rows, ["found", "exec_closed"])
    assert agg["by_length"]["p"]["2"]["exec_closed_completion"] == 0.75
    assert "found_completion" not in agg["by_length"]["p"]["2"]
    md = markdown(agg, ["found", "exec_closed"], "h")
    assert "exec_closed_completion" in md and "| p | 2 | 2 | 100 % | 50 % | 75 % |" in md
    plain = markdown(
        aggregate(
            [{k: v for k, v in r.items() if "completion" not in k} for r in rows], ["found", "exec_closed"]
        ),
        ["found", "exec_closed"],
        "h",
    )
    assert "completion" not in plain


def test_a_benchmark_closed_loop_row_reports_block_stacking_completion(tmp_path):
    from spot_maniskill import benchmark
    from spot_maniskill.benchmark import read_rows

    argv = ["--env", "SpotBlockStacking", "--suite", "block_stacking/len2/000.json", "--planners", "spot"]
    argv += ["--seeds", "0", "--execute", "closed", "--workers", "1", "--out", str(tmp_path)]
    assert benchmark.main(argv) == 0
    (row,) = read_rows(tmp_path / "rows.jsonl")
    assert row["exec_closed"] is True and row["exec_closed_completion"] == 1.0, row
    assert "exec_closed_completion" in (tmp_path / "results.md").read_text()
