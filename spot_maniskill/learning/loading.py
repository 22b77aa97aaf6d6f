"""The learned suggesters from checkpoints: ``<checkpoint_dir>/<env_id>/<stem>.pt``.

``checkpoint_dir`` defaults to ``$SPOT_CHECKPOINT_DIR`` or the shipped ``assets/checkpoints``; the shipped
model sets (`MODEL_SETS`) are folders of it (`model_set_dir`). A missing
checkpoint raises `MissingCheckpointError` naming the commands that make the data and train the model; a
corrupt one raises `CheckpointError` naming the training command.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from spot_maniskill.learning.checkpoints import (
    CHECKPOINT_ROOT,
    MissingCheckpointError,
    load_checkpoint,
    read_checkpoint,
)
from spot_maniskill.learning.mde import LabelScaler
from spot_maniskill.learning.modes import ModeSampling
from spot_maniskill.learning.refinement import PlacementRefiner
from spot_maniskill.learning.suggesters import (
    LearnedDeviationEstimator,
    LearnedObjectSuggester,
    LearnedPlacementSuggester,
)

PLACEMENT_MODELS = ("dense_head", "taxposed")
"""Checkpoint stems of the placement models, the default first."""
_TRAIN = {
    "object_suggester": "object-suggester",
    "dense_head": "placement",
    "taxposed": "placement --model taxposed",
}


MODEL_SETS = {
    "sim": "trained on demonstrations labelled from simulator poses (the default)",
    "video": "trained on demonstrations extracted from recorded RGB-D video (`video_demos`)",
}
"""The shipped model sets: ``sim`` in ``assets/checkpoints/<env>/``, ``video`` in
``assets/checkpoints/video/<env>/``."""


class UnknownModelSetError(ValueError):
    pass


def default_checkpoint_dir() -> Path:
    env = os.environ.get("SPOT_CHECKPOINT_DIR")
    return Path(env) if env else CHECKPOINT_ROOT


def model_set_dir(models: str = "sim") -> Path:
    """The checkpoint folder of the model set ``models``: a shipped set (`MODEL_SETS`) or a folder that
    holds ``<env_id>/<model>.pt``."""
    if models not in MODEL_SETS:
        if Path(models).is_dir():
            return Path(models)
        raise UnknownModelSetError(
            f"unknown model set {models!r}; choose from {', '.join(MODEL_SETS)} or a folder of checkpoints"
        )
    root = default_checkpoint_dir()
    return root if models == "sim" else root / models


def checkpoint_path(env_id: str, stem: str, checkpoint_dir: str | Path | None = None) -> Path:
    root = Path(checkpoint_dir) if checkpoint_dir is not None else default_checkpoint_dir()
    return root / env_id / f"{stem}.pt"


def _existing(env_id: str, stem: str, checkpoint_dir: str | Path | None) -> Path:
    path = checkpoint_path(env_id, stem, checkpoint_dir)
    if path.exists():
        return path
    deviation = stem.startswith("mde")
    train = "mde" if deviation else _TRAIN.get(stem, "placement")
    if path.parent.parent == model_set_dir("video"):
        data = f"data/video_demos/{env_id}"
        make = (
            f"record and extract video with `python -m spot_maniskill.learning.video_demos record --env "
            f"{env_id} --out data/video/{env_id}` and `... extract --video data/video/{env_id} --out {data}`"
        )
    else:
        demos = "spot_maniskill.learning.mde_demos" if deviation else "spot_maniskill.learning.demos"
        data = f"data/{'mde' if deviation else 'demos'}/{env_id}"
        make = f"record data with `python -m {demos} --env {env_id} --out {data}`"
    raise MissingCheckpointError(
        f"no checkpoint {path}: {make} and train "
        f"it with `python -m spot_maniskill.train {train} --env {env_id} --data {data} --out {path}`, or "
        "pass a suggester explicitly (e.g. planners.oracles.GeometricPlacementOracle, the geometric "
        "upper-bound baseline, for placement)"
    )


def load_object_suggester(env_id: str, checkpoint_dir: str | Path | None = None) -> LearnedObjectSuggester:
    model, _ = load_checkpoint(
        _existing(env_id, "object_suggester", checkpoint_dir), "object_suggester", env_id
    )
    return LearnedObjectSuggester(model)


def load_placement_suggester(
    env_id: str,
    stem: str = "dense_head",
    checkpoint_dir: str | Path | None = None,
    yaw_snap: bool = True,
    support_snap: bool = True,
    refiners: Sequence[PlacementRefiner] = (),
    modes: ModeSampling | None = None,
) -> LearnedPlacementSuggester:
    """The placement model in ``<stem>.pt`` (dense head or TAXPose-D-lite, read from the file) wrapped
    with the given snaps, refiners and (dense head only) mode sampling."""
    path = _existing(env_id, stem, checkpoint_dir)
    kind = read_checkpoint(path, stem if stem in PLACEMENT_MODELS else None, env_id)["kind"]
    if kind not in PLACEMENT_MODELS:
        raise MissingCheckpointError(f"{path} holds a {kind!r} model, not a placement model")
    model, _ = load_checkpoint(path, kind, env_id)
    return LearnedPlacementSuggester(
        model,
        yaw_snap=yaw_snap,
        support_snap=support_snap,
        refiners=refiners,
        modes=modes if kind == "dense_head" else None,
    )


def load_deviation_estimator(
    env_id: str, stem: str = "mde", checkpoint_dir: str | Path | None = None
) -> LearnedDeviationEstimator:
    model, manifest = load_checkpoint(_existing(env_id, stem, checkpoint_dir), "mde", env_id)
    scaler = LabelScaler(**manifest["scaler"]) if manifest.get("scaler") else None
    return LearnedDeviationEstimator(model, scaler)
