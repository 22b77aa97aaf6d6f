"""Parallel runs: the process pool and Ray give the same benchmark rows; on Ray a crashed worker is replaced
and its item retried, a hung item times out into an error (row), a lost node's items finish elsewhere; a
generator writes the same files on one worker and on two."""

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import ray  # the test setup installs the cluster extra: its absence is a failure, not a skip

from spot_maniskill import benchmark
from spot_maniskill.parallel import ParallelConfig, connect_ray, run_parallel

TIMING = ("planning_s", "timing", "wall_s")
"""Row fields that measure wall time: the only ones allowed to differ between runs."""


@pytest.fixture
def local_ray():
    ray.shutdown()
    connect_ray("local", num_cpus=2)
    yield
    ray.shutdown()


def _rows(out: Path) -> list[dict]:
    rows = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    return sorted(({k: v for k, v in r.items() if k not in TIMING} for r in rows), key=benchmark.row_key)


@pytest.mark.sim
def test_process_pool_and_ray_give_the_same_rows(tmp_path, local_ray):
    suite = ["--env", "SpotBlockStacking", "--suite", "block_stacking/len2", "--max-scenes", "2"]
    for backend in ("process", "ray"):
        argv = [
            *suite,
            "--seeds",
            "0",
            "--workers",
            "2",
            "--backend",
            backend,
            "--out",
            str(tmp_path / backend),
        ]
        assert benchmark.main(argv) == 0
    pool, on_ray = _rows(tmp_path / "process"), _rows(tmp_path / "ray")
    assert len(pool) == 2 and all(r["found"] for r in pool)
    assert pool == on_ray
    info = json.loads((tmp_path / "ray" / "results.json").read_text())["info"]
    assert info["backend"] == "ray" and info["completed"]


def test_a_worker_that_dies_mid_item_is_replaced_and_the_item_retried(tmp_path, local_ray):
    marker = tmp_path / "crashed"

    def crash_once(x):  # a closure: Ray ships it by value
        if x == 2 and not marker.exists():
            marker.write_text(str(os.getpid()))
            os._exit(1)  # the worker process dies in the middle of the item
        return x * 10

    results = {r.index: r for r in run_parallel(crash_once, [0, 1, 2, 3], ParallelConfig("ray", workers=2))}
    assert marker.exists()
    assert [results[i].value for i in range(4)] == [0, 10, 20, 30]
    assert results[2].attempts == 2 and results[2].error is None
    assert {results[i].attempts for i in (0, 1, 3)} == {1}


def test_a_hung_item_times_out_into_an_error_and_the_others_finish(tmp_path, local_ray):
    def maybe_hang(x):
        if x == "hang":
            time.sleep(900)
        return x

    t0 = time.monotonic()
    config = ParallelConfig("ray", workers=2, item_timeout=2.0)
    results = {r.index: r for r in run_parallel(maybe_hang, ["a", "hang", "b"], config)}
    # far below the hang: Ray's start alone took ~2 min with the cores busy
    assert time.monotonic() - t0 < 400
    assert results[0].value == "a" and results[2].value == "b"
    assert results[1].value is None and "timed out after 2 s on 2 attempts" in results[1].error
    assert results[1].attempts == 2  # retried once, then given up


def test_an_item_past_the_benchmark_timeout_becomes_an_error_row(tmp_path, local_ray):
    """Each item builds an env and loads the models (seconds): a 0.5 s limit stops it."""
    out = tmp_path / "b"
    argv = ["--env", "SpotBlockStacking", "--suite", "block_stacking/len2/000.json", "--seeds", "0"]
    argv += ["--workers", "1", "--backend", "ray", "--item-timeout", "0.5", "--out", str(out)]
    assert benchmark.main(argv) == 1  # error rows make the run exit 1
    (row,) = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    assert row["found"] is False and "timed out after 0.5 s on 2 attempts" in row["error"]
    assert row["settings"]["env_id"] == "SpotBlockStacking-v1"


def test_a_lost_node_s_item_is_retried_on_the_node_left(tmp_path):
    from ray.cluster_utils import Cluster

    ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    nodes = [cluster.add_node(num_cpus=1) for _ in range(2)]
    try:
        connect_ray(cluster.address)
        started, removed = tmp_path / "started", tmp_path / "removed"
        started.mkdir()

        def slow(x):
            # written beside, then renamed in: the killer must never read a file not yet written
            note = tmp_path / f"note{x}"
            note.write_text(ray.get_runtime_context().get_node_id())
            note.rename(started / str(x))
            deadline = time.monotonic() + 600  # an item started before the removal waits for it, on any load
            while not removed.exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            return x

        def remove_a_busy_node():
            try:
                deadline = time.monotonic() + 600  # the cluster's first items can take a minute on busy cores
                while not any(started.iterdir()) and time.monotonic() < deadline:
                    time.sleep(0.1)
                busy = {p.read_text() for p in started.iterdir()}
                victim = next(n for n in nodes if n.node_id in busy)
                cluster.remove_node(victim)  # its actor dies with the item it was running
            finally:
                removed.touch()

        killer = threading.Thread(target=remove_a_busy_node)
        killer.start()
        results = list(run_parallel(slow, range(6), ParallelConfig("ray", workers=2)))
        killer.join()
        assert sorted(r.value for r in results) == list(range(6))
        assert all(r.error is None for r in results)
        assert max(r.attempts for r in results) == 2  # the lost node's item ran again
    finally:
        ray.shutdown()
        cluster.shutdown()


@pytest.mark.sim
def test_demonstrations_are_the_same_files_on_one_worker_and_on_two(tmp_path):
    from spot_maniskill.learning.demos import generate

    paths = {}
    for workers in (1, 2):
        config = ParallelConfig(workers=workers)
        paths[workers] = generate("SpotBlockStacking", tmp_path / str(workers), 3, 2, 7, False, config)
    assert [p.name for p in paths[1]] == [p.name for p in paths[2]] and len(paths[1]) == 3
    for a, b in zip(paths[1], paths[2]):
        with np.load(a, allow_pickle=False) as x, np.load(b, allow_pickle=False) as y:
            assert sorted(x.files) == sorted(y.files)
            for k in x.files:
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{a.name}: {k}")


def test_the_default_path_does_not_import_ray():
    import subprocess
    import sys

    code = (
        "import sys; import spot_maniskill.benchmark, spot_maniskill.learning.demos, "
        "spot_maniskill.learning.mde_demos, spot_maniskill.parallel; print('ray' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
