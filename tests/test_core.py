"""SE(3) helpers, the point-cloud type and scene files, without a simulator."""

import json

import numpy as np
import pytest

from spot_maniskill import se3
from spot_maniskill.cloud import TABLE_ID, CloudError, SegmentedCloud
from spot_maniskill.scene import Scene, SceneError


def test_pose_matrix_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    poses = np.concatenate([rng.normal(size=(20, 3)), q], axis=1)
    back = se3.matrix_to_pose(se3.pose_to_matrix(poses))
    np.testing.assert_allclose(back, poses, atol=1e-9)
    R = se3.pose_to_matrix(poses)[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)


def test_yaw_about_keeps_centre_and_inverts():
    c = np.array([0.1, -0.2, 0.3])
    T = se3.yaw_about(c, 0.7, translation=[0.05, 0.0, 0.0])
    np.testing.assert_allclose(se3.apply(T, c[None])[0], c + [0.05, 0, 0], atol=1e-12)
    assert se3.yaw_of(T) == pytest.approx(0.7)
    np.testing.assert_allclose(se3.invert(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(se3.yaw_quat(0.7), se3.matrix_to_quat(se3.rot_z(0.7)), atol=1e-12)


@pytest.mark.parametrize("rot, axis", [(se3.rot_x, 0), (se3.rot_y, 1), (se3.rot_z, 2)])
def test_axis_rotations_turn_right_handed_about_their_axis(rot, axis):
    R = rot(np.pi / 2)
    e = np.eye(3)
    np.testing.assert_allclose(R @ e[axis], e[axis], atol=1e-12)
    np.testing.assert_allclose(R @ e[(axis + 1) % 3], e[(axis + 2) % 3], atol=1e-12)
    np.testing.assert_allclose(rot(np.array([0.3, -1.2])) @ rot(np.array([-0.3, 1.2])), [e, e], atol=1e-12)


def _cloud():
    pts = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0, 0.05], [0.01, 0, 0.05]], dtype=np.float32)
    return SegmentedCloud(pts, np.array([TABLE_ID, TABLE_ID, 0, 0]), {0: "red_block", 1: "blue_block"})


def test_cloud_queries_and_transform():
    c = _cloud()
    assert c.movable_ids == [0]
    assert c.missing_objects() == {1: "blue_block"}
    assert c.classes[TABLE_ID] == "table"
    moved = c.transform_object(0, se3.make_transform(translation=[0, 0, 0.1]))
    np.testing.assert_allclose(moved.object_points(0)[:, 2], [0.15, 0.15], atol=1e-6)
    np.testing.assert_allclose(moved.object_points(TABLE_ID), c.object_points(TABLE_ID))


def test_cloud_rejects_bad_input(tmp_path):
    with pytest.raises(CloudError, match="NaN"):
        SegmentedCloud(np.array([[np.nan, 0, 0]]), np.array([0]), {0: "red_block"})
    with pytest.raises(CloudError, match="no class name"):
        SegmentedCloud(np.zeros((1, 3)), np.array([5]), {0: "red_block"})
    with pytest.raises(CloudError, match="empty"):
        SegmentedCloud(np.zeros((0, 3)), np.zeros(0), {}).require_nonempty()
    c = _cloud()
    c.to_npz(tmp_path / "c.npz")
    back = SegmentedCloud.from_npz(tmp_path / "c.npz")
    assert back.classes == c.classes
    np.testing.assert_array_equal(back.points, c.points)


SCENE = {
    "env_id": "SpotBlockStacking-v1",
    "objects": [
        {"id": 0, "class": "red_block", "size": [0.05, 0.05, 0.05], "pose": [0, 0, 0.025, 1, 0, 0, 0]}
    ],
    "goal": {"order": ["red_block"]},
}


def test_scene_round_trip(tmp_path):
    s = Scene.from_dict(SCENE)
    path = s.save(tmp_path / "s.json")
    assert Scene.load(path) == s
    assert json.loads(path.read_text())["format"] == "spot-maniskill-scene/1"


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("objects"), "missing key 'objects'"),
        (lambda d: d["objects"][0].pop("pose"), r"objects\[0\] is missing 'pose'"),
        (lambda d: d["objects"][0].update(pose=[0, 0, 0]), r"objects\[0\].pose must be a list of 7"),
        (lambda d: d["objects"][0].update(size=[0.05, -1, 0.05]), "size must be positive"),
        (lambda d: d["objects"][0].update(pose=[0, 0, 0, 2, 0, 0, 0]), "unit norm"),
        (lambda d: d["objects"].append(dict(d["objects"][0])), "duplicate object ids"),
        (lambda d: d.update(format="other/9"), "unsupported format"),
    ],
)
def test_scene_rejects_malformed(edit, message):
    data = json.loads(json.dumps(SCENE))
    edit(data)
    with pytest.raises(SceneError, match=message):
        Scene.from_dict(data)


def test_scene_file_errors(tmp_path):
    with pytest.raises(SceneError, match="no such scene file"):
        Scene.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(SceneError, match="not valid JSON"):
        Scene.load(tmp_path / "bad.json")
