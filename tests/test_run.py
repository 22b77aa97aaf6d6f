"""The main command end to end: shipped learned models plan a short block-stacking scene, the Panda
executes it in closed loop, the video and plan files are written; bad input exits with status 2."""

import json

import pytest

from spot_maniskill import run
from spot_maniskill.suites import SCENES_DIR

SCENE = SCENES_DIR / "block_stacking" / "len1" / "000.json"


@pytest.mark.sim
def test_run_plans_and_executes_with_shipped_models(tmp_path):
    out = tmp_path / "run"
    code = run.main(["--env", "SpotBlockStacking", "--scene", str(SCENE), "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plan_found"] and summary["success"], summary
    assert code == 0
    assert summary["placement"] == "learned"
    for name in (
        "plan.json",
        "plan.npz",
        "stats.json",
        "execution.json",
        "plan_strip.png",
        "search_graph.png",
    ):
        assert (out / name).is_file(), name
    video = out / "video" / "episode.mp4"
    assert video.is_file() and video.stat().st_size > 10_000
    trajectory = json.loads((out / "video" / "trajectory.json").read_text())  # ManiSkill's format
    assert trajectory["env_info"]["env_id"] == "spot_maniskill:SpotBlockStacking-v1"  # gym.make imports it
    assert (
        len(trajectory["episodes"]) == 1
        and trajectory["episodes"][0]["elapsed_steps"] == summary["env_steps"]
    )
    assert (out / "video" / "trajectory.h5").stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "SpotNoSuchTask"], "unknown environment 'SpotNoSuchTask'"),
        (["--env", "SpotBlockStacking", "--planner", "dijkstra"], "unknown planner 'dijkstra'"),
        (
            ["--env", "SpotTableBussing", "--scene", str(SCENE)],
            "scene is for 'SpotBlockStacking-v1', not 'SpotTableBussing-v1'",
        ),
        (  # no video-trained model set for packing: the message says how to make one
            ["--env", "SpotConstrainedPacking", "--models", "video"],
            "video/SpotConstrainedPacking-v1/dense_head.pt: record and extract video with "
            "`python -m spot_maniskill.learning.video_demos record",
        ),
    ],
)
def test_run_rejects_bad_input(argv, message, tmp_path, capsys):
    assert run.main([*argv, "--no-video", "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--placement", "psychic"], "invalid choice: 'psychic'"),
        (
            ["--models", "no/such/folder"],
            "argument --models: 'no/such/folder' is neither a shipped model set",
        ),
    ],
)
def test_run_rejects_bad_flag(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        run.main(["--env", "SpotBlockStacking", *argv])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
