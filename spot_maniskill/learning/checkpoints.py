"""Checkpoints with a manifest: save / load, and errors that name the command that trains them.

A checkpoint is one ``torch.save`` dict (format ``spot-maniskill-ckpt/1``)::

    {"format", "kind", "config": model config dict, "state_dict", "manifest": {...}}

and a human-readable copy of the manifest next to it (``<name>.manifest.json``). The manifest holds
the training command, env, model kind, the sha256 of the weights (`weights_sha256`), data source and split
seed, seed, steps, metrics, model config and (for the MDE) the label scaler. Loading checks the kind, the
env and the sha256 and fails naming the file and the command that retrains it; ``verify=False`` (the
tools' ``--no-verify``, or ``SPOT_CHECKPOINT_NO_VERIFY=1``) skips the env and sha256 checks for experiments. Shipped checkpoints live at ``assets/checkpoints/<env>/<kind>.pt``.
Resumable training state (optimizer, scheduler, RNGs) is kept apart in ``<name>.state.pt``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch

import spot_maniskill.assets

FORMAT = "spot-maniskill-ckpt/1"
CHECKPOINT_ROOT = Path(spot_maniskill.assets.__file__).resolve().parent / "checkpoints"
"""The shipped checkpoints (package data of `spot_maniskill.assets`, in a source checkout or a wheel)."""

# kind -> (CLI sub-command and options that train it)
TRAIN_COMMANDS = {
    "object_suggester": "object-suggester",
    "taxposed": "placement --model taxposed",
    "dense_head": "placement --model dense",
    "mde": "mde",
}


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable or of the wrong kind; the message says how to train it."""


class MissingCheckpointError(CheckpointError, FileNotFoundError):
    """No trained model where one was looked for."""


def _registry():
    from spot_maniskill.learning.dense_head import DenseHead, DenseHeadConfig
    from spot_maniskill.learning.mde import MDE, MDEConfig
    from spot_maniskill.learning.object_suggester import ObjectSuggester, ObjectSuggesterConfig
    from spot_maniskill.learning.taxposed import TAXPoseD, TAXPoseDConfig

    return {
        "object_suggester": (ObjectSuggester, ObjectSuggesterConfig),
        "taxposed": (TAXPoseD, TAXPoseDConfig),
        "dense_head": (DenseHead, DenseHeadConfig),
        "mde": (MDE, MDEConfig),
    }


def kind_of(model: torch.nn.Module) -> str:
    for kind, (cls, _) in _registry().items():
        if isinstance(model, cls):
            return kind
    raise TypeError(f"not a spot-maniskill model: {type(model).__name__}")


def default_path(env: str, kind: str) -> Path:
    return CHECKPOINT_ROOT / env / f"{kind}.pt"


def train_command(kind: str, env: str = "ENV", data: str = "DIR", out: str | Path | None = None) -> str:
    out = out if out is not None else default_path(env, kind)
    return f"python -m spot_maniskill.train {TRAIN_COMMANDS[kind]} --env {env} --data {data} --out {out}"


def manifest_path(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.stem + ".manifest.json")


def state_path(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.stem + ".state.pt")


NO_VERIFY_ENV = "SPOT_CHECKPOINT_NO_VERIFY"
"""Set to 1 to load checkpoints without the env and sha256 checks (what ``--no-verify`` sets)."""


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """sha256 over a state dict's names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save_checkpoint(path: str | Path, model: torch.nn.Module, manifest: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kind = kind_of(model)
    state = model.state_dict()
    # plain JSON types only, so the file loads with torch.load(weights_only=True)
    manifest = json.loads(
        json.dumps(
            {"kind": kind, "model_config": model.cfg.to_dict(), **manifest, "sha256": weights_sha256(state)},
            default=str,
        )
    )
    blob = {
        "format": FORMAT,
        "kind": kind,
        "config": model.cfg.to_dict(),
        "state_dict": state,
        "manifest": manifest,
    }
    return _write(path, blob)


def _write(path: Path, blob: dict) -> Path:
    """Write ``blob`` atomically, and its manifest beside it."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    manifest_path(path).write_text(json.dumps(blob["manifest"], indent=2, default=str) + "\n")
    return path


def copy_checkpoint(src: str | Path, dst: str | Path, **manifest_fields) -> Path:
    """Copy the checkpoint ``src`` to ``dst`` (its manifest beside it), adding ``manifest_fields`` to the
    manifest inside the file and to its copy; the weights and their sha256 are unchanged."""
    blob = read_checkpoint(src)
    blob["manifest"] = json.loads(json.dumps({**blob["manifest"], **manifest_fields}, default=str))
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    return _write(dst, blob)


def _fail(path: Path, kind: str | None, env: str | None, why: str) -> CheckpointError:
    if kind is None:
        how = "train it with `python -m spot_maniskill.train {object-suggester|placement|mde} ...`"
    else:
        how = f"train it with `{train_command(kind, env or 'ENV', out=path)}`"
    return CheckpointError(f"checkpoint {path} {why}; {how}")


def read_checkpoint(
    path: str | Path, kind: str | None = None, env: str | None = None, verify: bool | None = None
) -> dict:
    """The checkpoint's dict, checked: its format and ``kind``; with ``verify`` (default: unless
    `NO_VERIFY_ENV` is set) also the manifest's env against ``env`` and the weights against its sha256."""
    path = Path(path)
    if verify is None:
        verify = os.environ.get(NO_VERIFY_ENV, "") in ("", "0")
    if not path.is_file():
        raise MissingCheckpointError(str(_fail(path, kind, env, "does not exist")))
    try:
        from torch.torch_version import TorchVersion  # a str subclass some older manifests hold

        with torch.serialization.safe_globals([TorchVersion]):
            blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise _fail(
            path,
            kind,
            env,
            f"is corrupt or unreadable ({type(e).__name__}: {(str(e).splitlines() or [''])[0][:120]})",
        ) from e
    if not isinstance(blob, dict) or blob.get("format") != FORMAT or "state_dict" not in blob:
        raise _fail(path, kind, env, "is not a spot-maniskill checkpoint")
    if kind is not None and blob["kind"] != kind:
        raise _fail(path, kind, env, f"holds a {blob['kind']!r} model, not {kind!r}")
    manifest = blob.get("manifest") or {}
    if verify:
        if env is not None and manifest.get("env") != env:
            raise _fail(path, blob["kind"], env, f"was trained for {manifest.get('env')!r}, not {env!r}")
        if "sha256" not in manifest:
            raise _fail(path, blob["kind"], env, "has no sha256 of its weights in its manifest")
        if weights_sha256(blob["state_dict"]) != manifest["sha256"]:
            raise _fail(
                path,
                blob["kind"],
                env,
                "holds weights that do not match the sha256 in its manifest (corrupted)",
            )
    return blob


def load_checkpoint(
    path: str | Path, kind: str | None = None, env: str | None = None, verify: bool | None = None
):
    """-> (model in eval mode, manifest). Raises `CheckpointError` naming the training command."""
    blob = read_checkpoint(path, kind, env, verify)
    cls, cfg_cls = _registry()[blob["kind"]]
    try:
        model = cls(cfg_cls.from_dict(blob["config"]))
        model.load_state_dict(blob["state_dict"])
    except Exception as e:  # noqa: BLE001
        raise _fail(
            Path(path),
            blob["kind"],
            env,
            f"does not match its model ({type(e).__name__}: {(str(e).splitlines() or [''])[0][:120]})",
        ) from e
    model.eval()
    return model, blob["manifest"]
