"""Bad input and interruptions: one run's --out folder, exit codes, verified checkpoints, scenes that
cannot rest as given, objects no camera sees, and the planning and episode time budgets."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from planner_synthetic import FixedSpotsSuggester, scene_of_length

from spot_maniskill import cli, run
from spot_maniskill.learning.checkpoints import CHECKPOINT_ROOT, NO_VERIFY_ENV, CheckpointError
from spot_maniskill.learning.loading import load_object_suggester, load_placement_suggester
from spot_maniskill.pipeline import build_planner
from spot_maniskill.planners.interfaces import UniformObjectSuggester, ZeroDeviation
from spot_maniskill.scene import Scene, SceneError
from spot_maniskill.suites import SCENES_DIR

BLOCKS = "SpotBlockStacking-v1"
SCENE = SCENES_DIR / "block_stacking" / "len1" / "000.json"


# --- one run, one folder ----------------------------------------------------------------------------
@pytest.fixture
def fake_episode(monkeypatch):
    """`run` with the planner and the episode replaced: what it does with --out, summary.json and errors."""
    calls = []

    def episode(args, env_id, scene, planner):
        calls.append(args.out)
        if len(calls) == 1:
            (args.out / "video").mkdir()
            (args.out / "video" / "episode.mp4").write_bytes(b"first run's video")
        if getattr(args, "boom", False):
            raise RuntimeError("the simulator fell over")
        return {"success": True, "execution_reason": "done", "replans": 0, "env_steps": 3, "times_s": {}}

    monkeypatch.setattr(run, "planner_from_args", lambda *a, **k: object())
    monkeypatch.setattr(run, "_episode", episode)
    return calls


def test_running_twice_into_one_folder_rewrites_it_whole(fake_episode, tmp_path):
    out = tmp_path / "run"
    argv = ["--env", "SpotBlockStacking", "--no-video", "--out", str(out)]
    assert run.main(argv) == 0
    assert (out / "video" / "episode.mp4").is_file()
    assert run.main([*argv, "--seed", "4"]) == 0
    assert not (out / "video").exists()  # nothing of the first run survives the second
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "done" and summary["seed"] == 4


def test_a_folder_no_run_wrote_is_refused_unless_overwrite(fake_episode, tmp_path, capsys):
    (tmp_path / "thesis.tex").write_text("keep me")
    argv = ["--env", "SpotBlockStacking", "--no-video", "--out", str(tmp_path)]
    assert run.main(argv) == 2
    err = capsys.readouterr().err
    assert f"--out {tmp_path} is not empty" in err and "--overwrite" in err
    assert (tmp_path / "thesis.tex").read_text() == "keep me" and not fake_episode
    assert run.main([*argv, "--overwrite"]) == 0
    assert not (tmp_path / "thesis.tex").exists()


def test_an_out_that_is_a_file_exits_2(fake_episode, tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert run.main(["--env", "SpotBlockStacking", "--out", str(target)]) == 2
    assert "is a file" in capsys.readouterr().err


def test_an_internal_error_exits_3_with_the_traceback_in_error_log_and_a_summary(
    fake_episode, tmp_path, monkeypatch, capsys
):
    out = tmp_path / "run"
    args = run.parse_args(["--env", "SpotBlockStacking", "--no-video", "--out", str(out)])
    args.boom = True
    monkeypatch.setattr(run, "parse_args", lambda argv=None: args)
    assert run.main([]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1
        and "RuntimeError: the simulator fell over" in err[0]
        and str(out / "error.log") in err[0]
    )
    assert "Traceback" in (out / "error.log").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "error" and "fell over" in summary["error"] and summary["success"] is False


@pytest.mark.parametrize("flag", ["--seed", "--plan-seed", "--max-replans"])
def test_negative_counts_are_usage_errors(flag, capsys):
    with pytest.raises(SystemExit) as e:
        run.parse_args(["--env", "SpotBlockStacking", flag, "-1"])
    assert e.value.code == 2 and "must be >= 0" in capsys.readouterr().err


def test_help_documents_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        run.parse_args(["--help"])
    assert "2 bad input or configuration" in " ".join(capsys.readouterr().out.split())


def test_prepare_out_refuses_an_unwritable_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(cli.tempfile, "NamedTemporaryFile", _raise_permission)
    with pytest.raises(cli.UsageError, match="not writable"):
        cli.prepare_out(tmp_path / "new")


def _raise_permission(*a, **k):
    raise PermissionError(13, "Permission denied")


# --- checkpoints ------------------------------------------------------------------------------------
def _copy(tmp_path, env_from: str, stem: str, env_to: str, as_stem: str | None = None):
    dst = tmp_path / env_to / f"{as_stem or stem}.pt"
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(CHECKPOINT_ROOT / env_from / f"{stem}.pt", dst)
    return dst


def test_changed_weights_fail_their_sha256(tmp_path):
    path = _copy(tmp_path, BLOCKS, "object_suggester", BLOCKS)
    blob = torch.load(path, weights_only=True)
    name = next(k for k, v in blob["state_dict"].items() if v.is_floating_point())
    blob["state_dict"][name].view(-1)[0] += 1e-3
    torch.save(blob, path)
    with pytest.raises(CheckpointError, match=r"do not match the sha256.*python -m spot_maniskill\.train"):
        load_object_suggester(BLOCKS, tmp_path)


def test_flipped_bytes_in_a_copy_never_load_silently(tmp_path):
    path = _copy(tmp_path, BLOCKS, "object_suggester", BLOCKS)
    data = bytearray(path.read_bytes())
    for i in range(len(data) // 2, len(data) // 2 + 64):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=str(path)):
        load_object_suggester(BLOCKS, tmp_path)


def test_a_model_of_another_env_or_kind_is_refused_and_no_verify_skips_the_env_check(tmp_path, monkeypatch):
    _copy(tmp_path, BLOCKS, "dense_head", "SpotTableBussing-v1")
    with pytest.raises(
        CheckpointError, match="trained for 'SpotBlockStacking-v1', not 'SpotTableBussing-v1'"
    ):
        load_placement_suggester("SpotTableBussing-v1", checkpoint_dir=tmp_path)
    _copy(tmp_path, BLOCKS, "mde", BLOCKS, as_stem="object_suggester")
    with pytest.raises(CheckpointError, match="holds a 'mde' model, not 'object_suggester'"):
        load_object_suggester(BLOCKS, tmp_path)
    monkeypatch.setenv(NO_VERIFY_ENV, "1")
    assert load_placement_suggester("SpotTableBussing-v1", checkpoint_dir=tmp_path).model is not None


def test_every_shipped_checkpoint_verifies():
    from spot_maniskill.learning.checkpoints import read_checkpoint

    paths = sorted(CHECKPOINT_ROOT.glob("*/*.pt"))
    assert len(paths) >= 9
    for path in paths:
        read_checkpoint(path, env=path.parent.name, verify=True)


# --- scenes that cannot rest as given -----------------------------------------------------------------
@pytest.fixture(scope="module")
def blocks_env():
    from spot_maniskill.envs import make_env

    env = make_env("SpotBlockStacking")
    yield env
    env.close()


def _edited(pose_edit=None, goal=None) -> Scene:
    d = Scene.load(SCENE).to_dict()
    if pose_edit is not None:
        pose_edit(d["objects"][0]["pose"])
    if goal is not None:
        d["goal"] = goal
    return Scene.from_dict(d)


def _lift(p, dz):
    p[2] += dz


def _tilt(p):
    p[3:] = [float(np.cos(np.pi / 8)), float(np.sin(np.pi / 8)), 0.0, 0.0]  # 45 degrees about x


@pytest.mark.sim
@pytest.mark.parametrize(
    "scene, message",
    [
        (lambda: _edited(lambda p: _lift(p, 0.10)), r"object 0 \(\w+\) floats 10.0 cm above"),
        (lambda: _edited(lambda p: _lift(p, -0.005)), r"object 0 \(\w+\) is sunk 5.0 mm into the table"),
        (lambda: _edited(_tilt), r"object 0 \(\w+\) is tilted 45 degrees"),
        (
            lambda: _edited(goal={"type": "pyramid", "order": ["red", "green", "blue"]}),
            "goal.type must be 'stack'",
        ),
    ],
)
def test_block_scenes_that_cannot_rest_as_given_are_refused(blocks_env, scene, message):
    with pytest.raises(SceneError, match=message):
        blocks_env.unwrapped.validate_scene(scene())


@pytest.mark.sim
def test_an_object_no_camera_sees_is_named_with_the_cameras(blocks_env):
    from spot_maniskill.cloud import CloudError
    from spot_maniskill.observation import observe, require_visible

    d = Scene.load(SCENE).to_dict()
    d["objects"][0]["pose"][:2] = [0.4, 1.1]  # on the table, outside every camera's view
    obs, _ = blocks_env.reset(seed=0, options={"scene": Scene.from_dict(d)})
    cloud = observe(blocks_env, obs)
    cameras = list(blocks_env.unwrapped.scene.sensors)
    assert cameras
    with pytest.raises(CloudError, match=rf"#0 not seen by any camera \({', '.join(cameras)}\)"):
        require_visible(blocks_env, cloud)


# --- time budgets -------------------------------------------------------------------------------------
def test_the_planner_stops_at_its_wall_time_budget():
    kw = dict(
        planner="spot",
        placement=FixedSpotsSuggester(),
        object_suggester=UniformObjectSuggester(),
        deviation=ZeroDeviation(),
    )
    cloud = scene_of_length(3)
    assert build_planner(BLOCKS, **kw).plan(cloud).found
    plan = build_planner(BLOCKS, **kw, max_seconds=0.0).plan(cloud)
    assert not plan.found and plan.stats.reason == "time_budget"


def test_no_replan_starts_after_the_episode_budget():
    from spot_maniskill.execution.closed_loop import plan_actions
    from spot_maniskill.execution.executor import StepResult
    from spot_maniskill.planners.plan import Plan, PlanStep, SearchStats

    cloud = scene_of_length(1)

    class FailingExecutor:
        env = None
        failed_grasps: set = set()

        def observe(self):
            return cloud

        def step_actions(self, cloud, object_id, transform, index):
            yield from ()
            return StepResult(False, "unreachable", index, object_id, "red_block")

    step = PlanStep(0, "red_block", np.eye(4), {})
    plan = Plan(BLOCKS, "spot", [step], SearchStats(found=True), cloud, [cloud.points, cloud.points])
    replans = []
    gen = plan_actions(FailingExecutor(), plan, cloud, lambda c: replans.append(c), max_seconds=0.0)
    with pytest.raises(StopIteration) as stop:
        next(gen)
    assert stop.value.value.reason == "episode_budget" and not replans


@pytest.mark.sim
def test_plan_with_an_object_out_of_view_exits_2_naming_it(tmp_path, capsys):
    from spot_maniskill import plan as plan_cli

    d = Scene.load(SCENE).to_dict()
    d["objects"][0]["pose"][:2] = [0.4, 1.1]
    scene = tmp_path / "hidden.json"
    scene.write_text(json.dumps(d))
    assert (
        plan_cli.main(["--env", "SpotBlockStacking", "--scene", str(scene), "--out", str(tmp_path / "o")])
        == 2
    )
    err = capsys.readouterr().err
    assert "red_block#0 not seen by any camera" in err and "Traceback" not in err
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["status"] == "error"
