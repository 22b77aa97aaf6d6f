"""Where the learned models come from.

The SPOT config's default suggesters are the learned ones. The learning code registers a loader per kind
(``register_learned_loader("placement", fn)`` with ``fn(env_id, checkpoint_path) -> suggester``); until a
checkpoint exists these factories raise `MissingCheckpointError` naming the command that trains it.
Checkpoints are looked up as ``<checkpoint_dir>/<env_id>/<file>.pt`` with the file names of
`CHECKPOINT_FILES` (the names `spot_maniskill.learning.checkpoints` writes); ``checkpoint_dir`` defaults
to ``$SPOT_CHECKPOINT_DIR`` or ``assets/checkpoints`` in the repository.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

KINDS = {"placement": "placement", "object": "object-suggester", "deviation": "mde"}
"""Model kind -> sub-command of ``python -m spot_maniskill.train``."""

CHECKPOINT_FILES = {
    "placement": ("dense_head", "taxposed"),
    "object": ("object_suggester",),
    "deviation": ("mde",),
}
"""Model kind -> checkpoint file stems, in order of preference (the dense head is the default: see
`spot_maniskill.pipeline.PLACEMENTS` and `benchmarks/results/model_metrics`)."""

_LOADERS: dict[str, Callable[[str, Path], Any]] = {}


class MissingCheckpointError(FileNotFoundError):
    """No trained model is available for a learned suggester."""


def register_learned_loader(kind: str, loader: Callable[[str, Path], Any]) -> None:
    """Register ``loader(env_id, checkpoint_path) -> suggester`` for ``kind`` in `KINDS`."""
    if kind not in KINDS:
        raise ValueError(f"unknown model kind {kind!r}; expected one of {sorted(KINDS)}")
    _LOADERS[kind] = loader


def default_checkpoint_dir() -> Path:
    env = os.environ.get("SPOT_CHECKPOINT_DIR")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "assets" / "checkpoints"


def checkpoint_candidates(kind: str, env_id: str, checkpoint_dir: str | Path | None = None) -> list[Path]:
    root = Path(checkpoint_dir) if checkpoint_dir is not None else default_checkpoint_dir()
    return [root / env_id / f"{stem}.pt" for stem in CHECKPOINT_FILES[kind]]


def load_learned(
    kind: str, env_id: str, checkpoint: str | Path | None = None, checkpoint_dir: str | Path | None = None
) -> Any:
    """The learned model of ``kind`` for ``env_id``; raises `MissingCheckpointError` if none exists."""
    if kind not in KINDS:
        raise ValueError(f"unknown model kind {kind!r}; expected one of {sorted(KINDS)}")
    paths = (
        [Path(checkpoint)] if checkpoint is not None else checkpoint_candidates(kind, env_id, checkpoint_dir)
    )
    model_flag = " --model taxposed" if paths[0].stem == "taxposed" else ""
    data = "data/mde" if kind == "deviation" else "data/demos"
    demos = "spot_maniskill.learning.mde_demos" if kind == "deviation" else "spot_maniskill.learning.demos"
    hint = (
        f"train one with `python -m {demos} --env {env_id} --out {data}/{env_id}` and then "
        f"`python -m spot_maniskill.train {KINDS[kind]}{model_flag} --env {env_id} --data {data}/{env_id} "
        f"--out {paths[0]}`, "
        f"or pass a {kind} suggester explicitly (e.g. planners.oracles.GeometricPlacementOracle, the "
        "geometric upper-bound baseline, for placement)"
    )
    found = [p for p in paths if p.exists()]
    if not found:
        raise MissingCheckpointError(
            f"no {kind} checkpoint for {env_id} (looked for {', '.join(map(str, paths))}): {hint}"
        )
    if kind not in _LOADERS:
        import spot_maniskill.learning.suggesters  # noqa: F401  (registers the learned-model loaders)
    if kind not in _LOADERS:
        raise MissingCheckpointError(
            f"found {found[0]} but no loader is registered for {kind!r} models "
            "(planners.factories.register_learned_loader); " + hint
        )
    return _LOADERS[kind](env_id, found[0])
