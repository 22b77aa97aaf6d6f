"""Demonstration format round trip, split by seed, synthetic demos, training CLI with resume."""

import json

import numpy as np
import pytest

from spot_maniskill import se3
from spot_maniskill.learning.data import (
    DataError,
    fixed_size_indices,
    load_demos,
    load_mde_samples,
    split_by_seed,
)
from spot_maniskill.learning.synthetic import make_transition, write_synthetic_demos, write_synthetic_mde


def test_demo_files_round_trip(tmp_path):
    write_synthetic_demos(tmp_path, "SynthStacking", range(5))
    ts = load_demos(tmp_path, "SynthStacking")
    assert [t.seed for t in ts] == list(range(5))
    ref = make_transition("SynthStacking", 3)
    t = ts[3]
    np.testing.assert_array_equal(t.before.points, ref.before.points)
    np.testing.assert_array_equal(t.after.object_ids, ref.after.object_ids)
    np.testing.assert_allclose(t.transform, ref.transform)
    assert t.moved_id == ref.moved_id and t.before.classes == ref.before.classes
    assert t.goal_candidates.shape[1] == 3
    with pytest.raises(DataError, match="no demonstration files"):
        load_demos(tmp_path, "OtherEnv-v1")


def test_synthetic_transform_moves_object_to_its_after_cloud_and_a_valid_goal():
    for seed in range(6):
        t = make_transition("SynthStacking", seed)
        moved = se3.apply(t.transform, t.before.object_points(t.moved_id).astype(np.float64))
        after = t.after.object_points(t.moved_id)
        assert np.linalg.norm(moved.mean(0) - after.mean(0)) < 0.01
        assert np.min(np.linalg.norm(t.goal_candidates - moved.mean(0), axis=1)) < 0.01


def test_split_by_seed_is_disjoint_and_deterministic():
    ts = [make_transition("SynthStacking", s) for s in range(10)]
    tr, va = split_by_seed(ts, 0.2, 0)
    tr2, va2 = split_by_seed(ts, 0.2, 0)
    assert {t.seed for t in tr}.isdisjoint({t.seed for t in va})
    assert len(va) == 2 and [t.seed for t in va] == [t.seed for t in va2]


def test_fixed_size_indices():
    rng = np.random.default_rng(0)
    a = fixed_size_indices(10, 4, rng)
    assert len(set(a.tolist())) == 4
    b = fixed_size_indices(3, 7, rng)
    assert len(b) == 7 and set(b.tolist()) == {0, 1, 2}


def test_mde_files_round_trip(tmp_path):
    write_synthetic_mde(tmp_path, "SynthStacking", range(3))
    s = load_mde_samples(tmp_path, "SynthStacking")
    assert len(s) == 3 and all(np.isfinite(x.deviation) for x in s)


def test_train_cli_writes_manifest_and_resumes(tmp_path, capsys):
    from spot_maniskill.learning.checkpoints import load_checkpoint
    from spot_maniskill.learning.train import main

    out = tmp_path / "dense_head.pt"
    common = [
        "placement",
        "--model",
        "dense",
        "--env",
        "SynthStacking",
        "--data",
        "synthetic:6",
        "--out",
        str(out),
    ]
    common += ["--n-val", "2", "--eval-every", "2", "--save-every", "1", "--no-progress"]
    assert main([*common, "--steps", "2"]) == 0
    assert main([*common, "--steps", "3", "--resume"]) == 0
    model, manifest = load_checkpoint(out, "dense_head")
    assert manifest["steps"] == 3 and "wta_translation_m" in manifest["metrics"]
    assert json.loads((tmp_path / "dense_head.manifest.json").read_text())["kind"] == "dense_head"


def test_free_object_labels_round_trip_and_are_all_or_nothing(tmp_path):
    from dataclasses import replace

    from spot_maniskill.learning.data import episode_path, load_episode, write_episode

    ts = [replace(make_transition("SynthStacking", 7), index=i) for i in range(2)]
    labelled = [replace(ts[0], free_ids=(0, 2)), replace(ts[1], free_ids=(1,))]
    path = write_episode(episode_path(tmp_path, "SynthStacking", 7), labelled)
    back = load_episode(path)
    assert [t.free_ids for t in back] == [(0, 2), (1,)]
    unlabelled = load_episode(write_episode(tmp_path / "plain.npz", ts))
    assert all(t.free_ids is None for t in unlabelled)
    with pytest.raises(DataError, match="free_ids"):
        write_episode(tmp_path / "mixed.npz", [labelled[0], ts[1]])


def test_training_skips_moves_of_unseen_objects(tmp_path, capsys):
    """A demo whose moved object has no points (moved while hidden from the cameras) is skipped, not a crash."""
    from dataclasses import replace

    from spot_maniskill.learning.data import episode_path, write_episode
    from spot_maniskill.learning.train import TrainArgs, _demos

    for s in range(6):
        t = make_transition("SynthStacking", s)
        if s == 2:
            keep = t.before.object_ids != t.moved_id
            t = replace(t, before=t.before.select(keep))
        write_episode(episode_path(tmp_path, "SynthStacking", s), [t], {"generator": "test"})
    args = TrainArgs(model="placement", env="SynthStacking", data=str(tmp_path), out=str(tmp_path / "m.pt"))
    train, val, desc = _demos(args, 2, np.random.default_rng(0))
    assert desc["n_train"] + desc["n_val"] == 5
    assert all(len(t.before.object_points(t.moved_id)) > 0 for t in [*train, *val])
    assert "skipped 1 of 6" in capsys.readouterr().out
