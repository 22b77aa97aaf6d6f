"""How `spot_maniskill.run` records an episode: ManiSkill's `RecordEpisode` with a caption on every video
frame (`CaptionedRecordEpisode`: the plan step being executed), and the trajectory's metadata written so
that ManiSkill's own tools read it right (`label_trajectory`): the env id in gymnasium's ``module:EnvId`` form (``spot_maniskill:SpotBlockStacking-v1``),
which makes ``gym.make`` import this package and register the envs, so the stock
``python -m mani_skill.trajectory.replay_trajectory`` replays it; and the obs mode of the observations
actually stored (the run steps with `cheap_steps`, ``state_dict``), not the env's point-cloud mode."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from mani_skill.utils.visualization.misc import put_text_on_image
from mani_skill.utils.wrappers.record import RecordEpisode

MODULE = "spot_maniskill"


def module_env_id(env_id: str) -> str:
    """``SpotBlockStacking-v1`` -> ``spot_maniskill:SpotBlockStacking-v1`` (unchanged if it has a module)."""
    return env_id if ":" in env_id else f"{MODULE}:{env_id}"


def label_trajectory(json_path: Path, stored_obs_mode: str) -> None:
    """Rewrite ``env_info`` of a RecordEpisode trajectory's JSON in place (atomically)."""
    data = json.loads(json_path.read_text())
    info = data["env_info"]
    info["env_id"] = module_env_id(info["env_id"])
    info["env_kwargs"]["obs_mode"] = stored_obs_mode
    tmp = json_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, json_path)


class CaptionedRecordEpisode(RecordEpisode):
    """`RecordEpisode` that writes ``caption`` (lines of text, top left) on every video frame."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.caption: list[str] = []

    def capture_image(self, infos=None) -> np.ndarray:
        image = super().capture_image(infos)
        return put_text_on_image(image, self.caption) if self.caption else image


def step_caption(plan, k: int, index: int, n_replans: int = 0) -> list[str]:
    """The caption of a video while step ``k`` of ``plan`` runs (the episode's ``index``-th step)."""
    step = plan.steps[k]
    lines = [
        f"step {index + 1}: move {step.object_class} #{step.object_id} (plan step {k + 1}/{len(plan.steps)})"
    ]
    if n_replans:
        lines.append(f"replanned {n_replans}x")
    return lines
