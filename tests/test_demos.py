"""Demonstration and model-deviation data generators in the simulator (short episodes)."""

import numpy as np
import pytest

from spot_maniskill.envs import make_env
from spot_maniskill.task import get_task

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def blocks_env():
    env = make_env("SpotBlockStacking-v1")
    yield env
    env.close()


def test_free_object_labels_follow_the_stack(blocks_env):
    from spot_maniskill.scene import Scene
    from spot_maniskill.suites import SCENES_DIR

    scene = Scene.load(SCENES_DIR / "block_stacking/len4/000.json")  # a three-block tower
    blocks_env.reset(seed=0, options={"scene": scene})
    base = blocks_env.unwrapped
    z = base.object_poses()[0, :, 2].cpu().numpy()
    assert base.free_object_ids() == [int(np.argmax(z))]  # only the top block is free


def test_demo_episode_moves_only_free_objects_and_records_labels(blocks_env):
    from spot_maniskill.learning.demos import generate_episode

    ts = generate_episode(blocks_env, seed=11, moves=3, rng=np.random.default_rng(11))
    assert len(ts) == 3
    for t in ts:
        assert t.free_ids is not None and t.moved_id in t.free_ids
        assert set(t.free_ids) <= set(t.before.movable_ids)


def test_mde_samples_from_the_placement_suggesters_proposals(blocks_env):
    from spot_maniskill.learning.mde_demos import generate_proposal_episode
    from spot_maniskill.pipeline import placement_suggester

    proposer = placement_suggester("SpotBlockStacking-v1")
    eps = get_task("SpotBlockStacking-v1").mde_labels.eps
    samples = generate_proposal_episode(blocks_env, 5, 1, np.random.default_rng(5), proposer, eps)
    assert len(samples) == len(samples[0].start.movable_ids) == 3  # k = 1 proposal per object
    for s in samples:
        assert np.isfinite(s.deviation) and s.deviation > 0
        np.testing.assert_allclose(
            s.predicted.object_points(s.moved_id),
            s.start.object_points(s.moved_id) @ s.transform[:3, :3].T + s.transform[:3, 3],
            atol=1e-5,
        )


def test_bussing_deviation_labels_carry_the_load_of_a_moved_plate():
    """A plate carrying a bowl and a cup, moved 30 cm: left behind, the load only drops by the plate's
    thickness (a small label); carried along, as a rim grasp does, it deviates from the prediction (which
    moves the plate only) by the whole move."""
    from spot_maniskill import se3
    from spot_maniskill.learning.mde_demos import _execute_and_label
    from spot_maniskill.observation import observe
    from spot_maniskill.scene import Scene
    from spot_maniskill.suites import SCENES_DIR

    scene = Scene.load(SCENES_DIR / "table_bussing/two_plates/len4/001.json")  # towers (0,), (1, 2, 3)
    env = make_env("SpotTableBussing-v1")
    base = env.unwrapped
    T = se3.make_transform(translation=[-0.3, 0.0, 0.002])
    labels = {}
    try:
        for carry in (False, True):
            env.reset(seed=0, options={"scene": scene})
            assert base.load_on(1) == [2, 3] and base.load_on(0) == [] and base.free_object_ids() == [0, 3]
            start = observe(env)
            target = se3.matrix_to_pose(T @ se3.pose_to_matrix(base.object_poses()[0, 1].cpu().numpy()))
            labels[carry] = _execute_and_label(env, start, 1, T, target, 0.01, 0, carry).deviation
            moved = base.object_poses()[0, 3, 0].item() - scene.objects[3].pose[0]
            assert abs(moved - (-0.3 if carry else 0.0)) < 0.03  # the cup rode along, or stayed
    finally:
        env.close()
    assert labels[False] < 3.5 < 10 < labels[True]


def test_mixed_object_counts_take_their_values_in_turn(tmp_path):
    from spot_maniskill.learning.data import load_demos
    from spot_maniskill.learning.demos import episode_kwargs, generate

    mix = {"num_blocks": [3, 4]}
    assert [episode_kwargs({"sampler": "piles"}, mix, e) for e in range(3)] == [
        {"sampler": "piles", "num_blocks": 3},
        {"sampler": "piles", "num_blocks": 4},
        {"sampler": "piles", "num_blocks": 3},
    ]
    generate("SpotBlockStacking", tmp_path, episodes=2, moves=1, seed=5, progress=False, mix=mix)
    counts = sorted(len(t.before.movable_ids) for t in load_demos(tmp_path, "SpotBlockStacking-v1"))
    assert counts == [3, 4]


@pytest.mark.parametrize("flag", ["num_blocks", "num_blocks=", "=3,4", "num_blocks=3,,4"])
def test_a_malformed_mix_exits_2_naming_the_flag(flag, tmp_path, capsys):
    from spot_maniskill.learning.demos import main

    with pytest.raises(SystemExit) as e:
        main(["--env", "SpotBlockStacking", "--out", str(tmp_path), "--mix", flag])
    assert e.value.code == 2
    assert "--mix" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
