"""Demonstrations from RGB-D video: rigid fits, movement periods, extraction from a synthetic clip and from
a recorded episode (against the simulator's ground truth, which the extraction never reads), and the
errors a bad recording gives."""

import json
import shutil

import numpy as np
import pytest
from video_synthetic import SIZE, write_episode

from spot_maniskill import se3
from spot_maniskill.video.extract import extract_moves, load_episode, transitions
from spot_maniskill.video.periods import Movement, PeriodConfig, movements
from spot_maniskill.video.rig import RigError, load_robot_log
from spot_maniskill.video.rigid import kabsch, ransac_rigid, transform_error

P0 = se3.make_transform(translation=[-0.03, -0.02, SIZE / 2])
T_SYNTH = se3.yaw_about(P0[:3, 3], np.deg2rad(30.0), [0.06, 0.04, 0.0])


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    return write_episode(tmp_path_factory.mktemp("video") / "synthetic", T_SYNTH, moving=20)


def test_kabsch_and_ransac_recover_a_transform_among_outliers():
    rng = np.random.default_rng(0)
    a = rng.uniform(-0.05, 0.05, (40, 3))
    T = se3.yaw_about([0.01, 0.0, 0.0], 0.7, [0.1, -0.05, 0.02])
    b = se3.apply(T, a)
    np.testing.assert_allclose(kabsch(a, b), T, atol=1e-9)
    b_noisy = b + rng.normal(0, 0.0005, b.shape)
    b_noisy[:10] += rng.uniform(0.02, 0.05, (10, 3))  # a quarter are wrong matches
    r = ransac_rigid(a, b_noisy, 0.003, rng)
    assert r is not None and r.inliers[10:].all() and not r.inliers[:10].any()
    assert np.abs(r.transform - T).max() < 5e-3 and r.rmse < 0.001
    assert ransac_rigid(a[:2], b[:2], 0.003, rng) is None


def test_yaw_only_icp_recovers_a_turn_about_the_vertical_and_keeps_the_object_upright():
    from spot_maniskill.video.rigid import icp_yaw

    rng = np.random.default_rng(1)
    a = rng.uniform(-0.03, 0.03, (400, 3))
    T = se3.yaw_about([0.0, 0.0, 0.0], 0.3, [0.01, -0.005, 0.002])
    r = icp_yaw(a, se3.apply(T, a), np.eye(4))
    assert np.abs(r.transform - T).max() < 1e-6 and r.fitness == 1.0
    tilted_target = se3.apply(se3.make_transform(se3.rot_y(0.2)), a)
    r = icp_yaw(a, tilted_target, np.eye(4))
    assert r.transform[2, 2] == pytest.approx(1.0)  # it never tilts, whatever the target


def test_transform_error_folds_the_symmetry_of_the_class():
    pose = se3.make_transform(translation=[0.0, 0.0, 0.02])
    quarter = se3.yaw_about(pose[:3, 3], np.pi / 2)
    assert transform_error(quarter, np.eye(4), pose, "red_block") == pytest.approx((0.0, 0.0), abs=1e-6)
    assert transform_error(quarter, np.eye(4), pose, "teapot")[1] == pytest.approx(90.0)
    assert transform_error(quarter, np.eye(4), pose, "bowl")[1] == pytest.approx(0.0, abs=1e-6)
    tilt = se3.make_transform(se3.quat_to_matrix(np.array([np.cos(0.05), np.sin(0.05), 0, 0])))
    assert transform_error(tilt, np.eye(4), pose, "bowl")[1] == pytest.approx(np.rad2deg(0.1), rel=1e-6)


def test_movement_periods_need_sustained_speed_and_a_confirmed_rest():
    cfg = PeriodConfig(start_speed=0.03, stop_speed=0.01, start_s=0.2, stop_s=0.3)  # 2 and 3 frames
    speed = np.zeros(30)
    speed[5] = 0.2  # a one-frame spike: no move
    speed[10:18] = 0.3
    speed[13] = np.nan  # no tracks for a frame: neither starts nor ends anything
    speed[14] = 0.005  # slow for one frame mid-move: not yet a rest
    speed[25:29] = 0.3  # still moving at the end: no rest after it, not returned
    assert movements(speed, 10.0, cfg) == [Movement(before=9, after=20)]
    assert movements(speed[::2], 5.0, cfg) == [Movement(before=4, after=10)]  # the same clip at 5 fps
    # creeping between the thresholds before it: already moving, so the movement starts before the creep
    speed[7:10] = 0.02
    assert movements(speed, 10.0, cfg) == [Movement(before=6, after=20)]


def test_extraction_recovers_a_known_transform_from_a_synthetic_clip(synthetic):
    ep = load_episode(synthetic)
    moves = extract_moves(ep)
    assert len(moves) == 1
    m = moves[0]
    assert m.object_id == 0 and m.dropped is None
    assert m.movement.before < 14 <= 34 <= m.movement.after  # rest, 20 moving frames, rest
    assert m.quality["init"] == "tracks" and m.quality["inliers"] >= 6
    dt, dr = transform_error(m.transform, T_SYNTH, P0, "red_block")
    assert dt < 0.003 and dr < 2.0
    (t,) = transitions(ep, moves)
    assert t.moved_id == 0 and len(t.before.object_points(0)) > 100 and len(t.after.object_points(0)) > 100
    assert np.allclose(t.transform, m.transform)


def test_a_resting_object_partly_hidden_is_not_a_move(synthetic, monkeypatch):
    import spot_maniskill.video.extract as extract
    from spot_maniskill.video.extract import ExtractConfig, unchanged_depth_fraction

    ep = load_episode(synthetic)
    still, n = unchanged_depth_fraction(ep, 0, 0, ep.n_frames - 1, 2.0)
    assert n > 50 and still < 0.5  # the real move changes the depth of the pixels seen at both ends
    # an occluder (robot pixels, nearer the camera) over half the resting cube in frame 5
    seg, depth = ep.segmentation["cam"].copy(), ep.depth["cam"].copy()
    rows = np.flatnonzero(ep.mask("cam", 5, 0).any(axis=1))
    cover = np.zeros_like(seg[5], bool)
    cover[rows[: len(rows) // 2]] = True
    cover &= ep.mask("cam", 5, 0)
    seg[5][cover], depth[5][cover] = 99, depth[5][cover] - 30
    ep.segmentation["cam"], ep.depth["cam"] = seg, depth
    still, n = unchanged_depth_fraction(ep, 0, 0, 5, 2.0)
    assert still == 1.0 and 0 < n < ep.mask("cam", 0, 0).sum()
    # a movement found over those frames is dropped before any transform is fitted
    monkeypatch.setattr(extract, "movements", lambda speed, fps, cfg: [Movement(before=0, after=5)])
    monkeypatch.setattr(extract, "estimate_transform", lambda *a: pytest.fail("fitted a resting object"))
    assert extract.extract_moves(ep) == []
    # with the depth check off, the same movement reaches the transform fit
    with pytest.raises(pytest.fail.Exception):
        extract.extract_moves(ep, ExtractConfig(static_depth_fraction=1.01))


def test_a_pause_with_the_object_in_the_air_does_not_end_its_movement(synthetic):
    from spot_maniskill.video.extract import ExtractConfig, support_gap, supported_movements

    ep = load_episode(synthetic)
    mid = 14 + 10  # half-way through the 20 moving frames: the cube is lifted 4 cm
    assert support_gap(ep, 0, 0) < 0.005 and support_gap(ep, 0, ep.n_frames - 1) < 0.005
    assert support_gap(ep, 0, mid) > 0.03
    split = [Movement(before=5, after=mid), Movement(before=mid, after=ep.n_frames - 1)]
    assert supported_movements(ep, 0, split, ExtractConfig()) == [Movement(before=5, after=ep.n_frames - 1)]
    assert supported_movements(ep, 0, split[:1], ExtractConfig()) == []  # still held when the video ends
    assert supported_movements(ep, 0, split, ExtractConfig(max_support_gap=0.05)) == split


def _paint_gripper(ep, frame: int, depth_offset_mm: int) -> None:
    """Finger pixels in a 3-pixel band beside the cube's mask at ``frame``, at the cube's depth plus
    ``depth_offset_mm``, labelled as a Panda finger."""
    import cv2

    finger = 77
    ep.robot_links[finger] = "panda_leftfinger"
    seg, depth = ep.segmentation["cam"].copy(), ep.depth["cam"].copy()
    mask = ep.mask("cam", frame, 0)
    band = cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool) & ~mask
    cols = np.flatnonzero(mask.any(axis=0))
    band[:, : cols[len(cols) // 2]] = False  # one side of the cube only, as a finger would
    seg[frame][band] = finger
    depth[frame][band] = int(np.median(depth[frame][mask])) + depth_offset_mm
    ep.segmentation["cam"], ep.depth["cam"] = seg, depth


def test_a_pause_with_the_object_lifted_a_little_in_the_gripper_does_not_end_its_movement(synthetic):
    """A cup lifted out of a bowl hangs 2-3 cm above the bowl's rim: too low to count as hanging in the air,
    so it is the gripper against it that says it is still held."""
    from spot_maniskill.video.extract import (
        ExtractConfig,
        gripper_touches,
        held,
        support_gap,
        supported_movements,
    )

    cfg = ExtractConfig()
    ep = load_episode(synthetic)
    low = 14 + 3  # the fourth moving frame: lifted about 2 cm
    assert 0.01 < support_gap(ep, 0, low) < cfg.max_support_gap
    split = [Movement(before=5, after=low), Movement(before=low, after=ep.n_frames - 1)]
    assert not gripper_touches(ep, 0, low, cfg) and not held(ep, 0, (low, low), cfg)
    assert supported_movements(ep, 0, split, cfg) == split

    _paint_gripper(ep, low, depth_offset_mm=-150)  # the arm passing 15 cm in front of it touches nothing
    assert not gripper_touches(ep, 0, low, cfg)

    ep = load_episode(synthetic)
    _paint_gripper(ep, low, depth_offset_mm=5)
    assert gripper_touches(ep, 0, low, cfg) and held(ep, 0, (low, low), cfg)
    assert supported_movements(ep, 0, split, cfg) == [Movement(before=5, after=ep.n_frames - 1)]
    # a gripper that lets go and leaves during the rest (a place) does not hold it through the rest
    later = [Movement(before=5, after=low), Movement(before=low + 3, after=ep.n_frames - 1)]
    assert not held(ep, 0, (low, low + 3), cfg) and supported_movements(ep, 0, later, cfg) == later
    # on the table, a grasp closed on it and waiting before the lift holds it through the rest
    on_table = [Movement(before=0, after=2), Movement(before=4, after=ep.n_frames - 1)]
    assert supported_movements(ep, 0, on_table, cfg) == on_table
    for f in range(2, 5):
        _paint_gripper(ep, f, depth_offset_mm=5)
    assert support_gap(ep, 0, 2) < 0.005 and held(ep, 0, (2, 4), cfg)
    assert supported_movements(ep, 0, on_table, cfg) == [Movement(before=0, after=ep.n_frames - 1)]


def test_deviation_samples_compare_the_commanded_move_with_what_the_cameras_saw(synthetic):
    from spot_maniskill.video.extract import deviation_samples
    from spot_maniskill.video.rig import CommandedMove, load_robot_log

    ep = load_episode(synthetic)
    (move,) = load_robot_log(synthetic)
    (followed,) = deviation_samples(ep, [move])
    assert followed.moved_id == 0 and np.allclose(followed.transform, T_SYNTH)
    assert len(followed.start.object_points(0)) > 100 and len(followed.executed.object_points(0)) > 100
    # the same video against a command to leave the cube where it was: the cube moved anyway
    stay = CommandedMove(0, 0, np.eye(4), move.first, move.last, True, "ok")
    (ignored,) = deviation_samples(ep, [stay])
    assert followed.deviation < 0.2 and ignored.deviation > 10.0


def test_an_episode_counts_as_recorded_once_its_ground_truth_is_written(synthetic, tmp_path):
    from spot_maniskill.learning.video_demos import recorded

    folder = _copy(synthetic, tmp_path / "episode")
    assert not recorded(folder, moves=1, frame_every=2)  # the synthetic clip's labels name no settings
    labels = json.loads((folder / "labels.json").read_text())
    labels["meta"].update(moves=1, frame_every=2)
    (folder / "labels.json").write_text(json.dumps(labels))
    assert recorded(folder, moves=1, frame_every=2)
    assert not recorded(folder, moves=2, frame_every=2) and not recorded(folder, moves=1, frame_every=4)
    (folder / "ground_truth.npz").unlink()
    assert not recorded(folder, moves=1, frame_every=2)


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_bad_recordings_give_an_error_naming_the_file(synthetic, tmp_path):
    missing_depth = _copy(synthetic, tmp_path / "no_depth")
    (missing_depth / "cam_depth.npz").unlink()
    with pytest.raises(RigError, match="cam_depth.npz: missing"):
        load_episode(missing_depth)
    no_calibration = _copy(synthetic, tmp_path / "no_calibration")
    (no_calibration / "calibration.json").unlink()
    with pytest.raises(RigError, match="calibration.json: no calibration file"):
        load_episode(no_calibration)
    short = _copy(synthetic, tmp_path / "short")
    seg = np.load(short / "cam_segmentation.npz")["segmentation"]
    np.savez_compressed(short / "cam_segmentation.npz", segmentation=seg[:-3])
    with pytest.raises(
        RigError, match=r"cam_segmentation.npz: \d+ frames, but the episode's other streams have"
    ):
        load_episode(short)
    unseen = _copy(synthetic, tmp_path / "unseen")
    labels = json.loads((unseen / "labels.json").read_text())
    labels["segments"]["99"] = {"object": 1, "class": "blue_block"}
    (unseen / "labels.json").write_text(json.dumps(labels))
    with pytest.raises(RigError, match=r"labels.json: object 1 \(blue_block\) is never visible"):
        load_episode(unseen)
    no_log = _copy(synthetic, tmp_path / "no_log")
    (no_log / "robot_log.json").unlink()
    with pytest.raises(RigError, match="robot_log.json: missing"):
        load_robot_log(no_log)


def test_extract_command_reports_a_bad_folder_without_a_traceback(synthetic, tmp_path, capsys):
    from spot_maniskill.learning.video_demos import main

    broken = _copy(synthetic, tmp_path / "broken")
    (broken / "cam_depth.npz").unlink()
    for video in (tmp_path / "nothing_here", broken):
        with pytest.raises(SystemExit) as e:
            main(["extract", "--video", str(video), "--out", str(tmp_path / "out")])
        assert e.value.code == 2
    err = capsys.readouterr().err
    assert (
        "nothing_here: no such folder" in err and "cam_depth.npz: missing" in err and "Traceback" not in err
    )


def test_extraction_never_reads_the_ground_truth(synthetic, tmp_path):
    from spot_maniskill.learning.data import load_episode as load_demo
    from spot_maniskill.learning.data import load_mde_samples
    from spot_maniskill.learning.video_demos import main

    blind = _copy(synthetic, tmp_path / "blind")
    (blind / "ground_truth.npz").unlink()
    for name, video in (("with", synthetic), ("without", blind)):
        main(["extract", "--video", str(video), "--out", str(tmp_path / name)])
    (seen,) = load_demo(next((tmp_path / "with").glob("*__seed*.npz")))
    (blind_move,) = load_demo(next((tmp_path / "without").glob("*__seed*.npz")))
    # the same up to float summation order (open3d's ICP runs multi-threaded)
    np.testing.assert_allclose(seen.transform, blind_move.transform, atol=1e-9)
    np.testing.assert_allclose(
        [s.deviation for s in load_mde_samples(tmp_path / "with")],
        [s.deviation for s in load_mde_samples(tmp_path / "without")],
        rtol=1e-9,
    )


def test_extract_command_writes_the_dataset_and_its_report(synthetic, tmp_path):
    from spot_maniskill.learning.data import load_episode as load_demo
    from spot_maniskill.learning.data import load_mde_samples
    from spot_maniskill.learning.video_demos import main

    main(["extract", "--video", str(synthetic), "--out", str(tmp_path / "ds")])
    report = json.loads((tmp_path / "ds" / "extraction.json").read_text())
    assert report["summary"] == {
        "episodes": 1,
        "moves": 1,
        "kept": 1,
        "dropped": {},
        "deviation_samples": 1,
    }
    (transition,) = load_demo(report["episodes"][0]["file"])
    assert transition.moved_id == 0
    (sample,) = load_mde_samples(tmp_path / "ds")
    assert sample.moved_id == 0 and np.allclose(sample.transform, T_SYNTH)


@pytest.mark.parametrize("rest_s, lift, n_true", [(1.0, 0.0, 1), (5.0, 0.0, 2), (5.0, 0.08, 1)])
def test_a_long_rest_inside_a_commanded_move_splits_it_into_two_true_moves(
    synthetic, tmp_path, rest_s, lift, n_true
):
    """A grasp that nudges the object 2 cm, a rest, then the retried grasp that carries it: two movements in
    the video when the rest is long (the executor's retry), one when it is short or the object rests
    lifted 8 cm (held in the air)."""
    from spot_maniskill.video.evaluate import true_moves
    from spot_maniskill.video.rig import CommandedMove, save_robot_log

    folder = tmp_path / "ep"
    shutil.copytree(synthetic, folder)
    fps = 10.0
    track = [0.0] * 10 + list(np.linspace(0.0, 0.02, 5)) + [0.02] * int(rest_s * fps)
    track += list(np.linspace(0.02, 0.30, 10)) + [0.30] * 10
    poses = np.zeros((len(track), 1, 7))
    poses[:, 0, 0], poses[:, 0, 3] = track, 1.0
    poses[15 : 15 + int(rest_s * fps), 0, 2] = lift
    np.savez_compressed(folder / "ground_truth.npz", poses=poses, times=np.arange(len(track)) / fps)
    save_robot_log(folder, [CommandedMove(0, 0, np.eye(4), 0, len(track) - 1, True, "ok")])
    moves = true_moves(folder, {0: "red_block"})
    assert len(moves) == n_true
    assert sum(m["shift"] for m in moves) == pytest.approx(0.30 if n_true == 1 else 0.02 + 0.28)
    assert moves[0]["frames"][0] == 0 and moves[-1]["frames"][1] == len(track) - 1


def test_the_extraction_benchmark_judges_a_dataset_as_it_judges_its_recordings(synthetic, tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    from spot_maniskill.learning.video_demos import main as video_demos

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "video_extraction.py"
    spec = importlib.util.spec_from_file_location("video_extraction", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    recordings = tmp_path / "recordings"
    for name in ("a", "b"):
        _copy(synthetic, recordings / name)
    video_demos(["extract", "--video", str(recordings), "--out", str(tmp_path / "ds"), "--workers", "2"])
    bench.main(["--video", str(recordings), "--out", str(tmp_path / "from_video")])
    bench.main(["--dataset", str(tmp_path / "ds"), "--out", str(tmp_path / "from_dataset")])
    by_video, by_dataset = (
        json.loads((tmp_path / d / "results.json").read_text()) for d in ("from_video", "from_dataset")
    )
    assert by_video["true_moves"] == by_dataset["true_moves"] == 2 and by_dataset["recall"] == 1.0
    assert by_dataset["errors_kept"] == pytest.approx(by_video["errors_kept"], abs=1e-6)
    assert by_dataset["info"]["video"] == [str(recordings)]  # what ship checks against the dataset
    with pytest.raises(SystemExit) as e:
        bench.main(["--dataset", str(tmp_path / "from_video"), "--out", str(tmp_path / "x")])
    assert e.value.code == 2 and "no extraction.json" in capsys.readouterr().err


@pytest.mark.sim
def test_a_recorded_two_move_episode_yields_both_moves_within_the_error_targets(tmp_path):
    from spot_maniskill.envs import make_env
    from spot_maniskill.video.evaluate import evaluate_episode
    from spot_maniskill.video.recorder import VIDEO_OBS_MODE, record_episode

    env = make_env("SpotBlockStacking", control_mode="pd_joint_pos", obs_mode=VIDEO_OBS_MODE)
    try:
        folder = record_episode(env, tmp_path / "episode", seed=3, moves=2)
    finally:
        env.close()
    assert [(m.index, m.first < m.last) for m in load_robot_log(folder)] == [(0, True), (1, True)]
    rows = evaluate_episode(folder)
    truth = [r for r in rows if r.get("missed") or r.get("matched")]
    assert len(truth) >= 2 and not any(r.get("missed") for r in rows)
    assert not [r for r in rows if not r.get("missed") and not r["matched"]]  # no false moves
    for r in rows:
        assert r["translation_error"] < 0.01 and r["rotation_error_deg"] < 5.0


@pytest.mark.sim
@pytest.mark.parametrize("env_name", ["SpotBlockStacking", "SpotTableBussing"])
def test_the_textured_option_changes_only_how_the_objects_look(env_name):
    from spot_maniskill.envs import make_env
    from spot_maniskill.execution.observe import step_obs_mode
    from spot_maniskill.video.recorder import VIDEO_OBS_MODE

    seen = {}
    for textured in (False, True):
        env = make_env(env_name, obs_mode=VIDEO_OBS_MODE, textured=textured)
        try:
            env.reset(seed=0)
            base = env.unwrapped
            with step_obs_mode(env, VIDEO_OBS_MODE):
                data = base.get_obs()["sensor_data"]["cam_left"]
            seen[textured] = {
                "mass": [float(a.mass[0]) for a in base.objects],
                "rgb": data["rgb"][0].numpy().astype(int),
                "segmentation": data["segmentation"][0, ..., 0].numpy(),
                "objects": sorted(sid for sid, oid in base.segmentation_map().items() if oid >= 0),
            }
        finally:
            env.close()
    plain, textured = seen[False], seen[True]
    assert textured["mass"] == pytest.approx(plain["mass"]) and textured["objects"] == plain["objects"]
    on_objects = np.isin(plain["segmentation"], plain["objects"])
    same_segment = plain["segmentation"] == textured["segmentation"]
    assert same_segment.mean() > 0.995  # the dots stand ~1 mm proud: a few outline pixels change
    changed = np.abs(textured["rgb"] - plain["rgb"]).sum(-1) > 60
    assert changed[on_objects].mean() > 0.05  # the speckle shows on the objects


def test_shipping_video_models_names_their_dataset_and_its_extraction_error(tmp_path, monkeypatch):
    from test_learning_models import small_dense, small_pn2

    from spot_maniskill.learning.checkpoints import load_checkpoint, save_checkpoint
    from spot_maniskill.learning.mde import MDE, MDEConfig
    from spot_maniskill.learning.object_suggester import ObjectSuggester, ObjectSuggesterConfig
    from spot_maniskill.learning.video_demos import main

    env = "SpotBlockStacking-v1"
    trained = tmp_path / "trained"
    models = {
        "object_suggester": ObjectSuggester(
            ObjectSuggesterConfig(n_points=256, encoder=small_pn2(1), hidden=(32,))
        ),
        "dense_head": small_dense(),
        "mde": MDE(MDEConfig(n_points=256, encoder=small_pn2(3), hidden=(32,))),
    }
    for kind, model in models.items():
        save_checkpoint(trained / f"{kind}.pt", model, {"env": env, "steps": 1})
    recordings = tmp_path / "video"
    (recordings / "ep0").mkdir(parents=True)
    (recordings / "ep0" / "calibration.json").write_text("{}")
    dataset = tmp_path / "dataset"
    dataset.mkdir()
    summary = {"episodes": 1, "moves": 4, "kept": 4, "dropped": {}, "deviation_samples": 4}
    report = {"extractor": "x", "episodes": [{"folder": str(recordings / "ep0")}], "summary": summary}
    (dataset / "extraction.json").write_text(json.dumps(report))
    errors = {"n": 4, "translation_mm_median": 0.7, "translation_mm_p95": 1.5}
    measured = {"info": {"video": [str(recordings)]}, "recall": 1.0, "false_moves": 0, "errors_kept": errors}
    (tmp_path / "results.json").write_text(json.dumps(measured))
    monkeypatch.setenv("SPOT_CHECKPOINT_DIR", str(tmp_path / "assets"))
    argv = ["ship", "--env", "SpotBlockStacking", "--checkpoints", str(trained), "--dataset", str(dataset)]
    main([*argv, "--extraction-error", str(tmp_path / "results.json")])
    for kind in models:
        model, manifest = load_checkpoint(tmp_path / "assets" / "video" / env / f"{kind}.pt", kind, env)
        assert manifest["video"]["extraction"] == summary
        assert manifest["video"]["extraction_error"]["translation_mm_p95"] == 1.5
        assert (
            json.loads((tmp_path / "assets" / "video" / env / f"{kind}.manifest.json").read_text())
            == manifest
        )
    # an error file of other recordings is refused, naming both
    measured["info"]["video"] = [str(tmp_path / "other")]
    (tmp_path / "results.json").write_text(json.dumps(measured))
    with pytest.raises(SystemExit) as e:
        main([*argv, "--extraction-error", str(tmp_path / "results.json")])
    assert e.value.code == 2


@pytest.mark.sim
def test_the_shipped_video_models_plan_block_stacking(tmp_path):
    from spot_maniskill import plan
    from spot_maniskill.learning.loading import model_set_dir
    from spot_maniskill.suites import SCENES_DIR

    env = "SpotBlockStacking-v1"
    video = json.loads((model_set_dir("video") / env / "dense_head.manifest.json").read_text())
    sim = json.loads((model_set_dir("sim") / env / "dense_head.manifest.json").read_text())
    assert video["sha256"] != sim["sha256"] and video["data"]["source"].startswith("data/video_demos/")
    scene = SCENES_DIR / "block_stacking" / "len3" / "000.json"
    out = tmp_path / "plan"
    code = plan.main(
        ["--env", "SpotBlockStacking", "--scene", str(scene), "--models", "video", "--out", str(out)]
    )
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0 and summary["plan_found"] and summary["models"] == "video"
    assert len(summary["plan"]) >= 3
