"""What `spot_maniskill.run` writes into a recorded trajectory's metadata, so that ManiSkill's own tools
read it right: the env id in gymnasium's ``module:EnvId`` form (``spot_maniskill:SpotBlockStacking-v1``),
which makes ``gym.make`` import this package and register the envs, so the stock
``python -m mani_skill.trajectory.replay_trajectory`` replays it; and the obs mode of the observations
actually stored (the run steps with `cheap_steps`, ``state_dict``), not the env's point-cloud mode."""

from __future__ import annotations

import json
import os
from pathlib import Path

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
