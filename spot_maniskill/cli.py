"""What the command-line tools share: exit codes, the planner options, the ``--out`` folder of one run,
and how errors are reported.

Exit status of every tool: 0 success; 1 the task failed or no plan was found; 2 bad input or
configuration (a message naming the flag or file, no traceback); 3 an internal error (one line on
stderr naming ``<out>/error.log``, which holds the traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 3
EXIT_CODES = (
    "exit status: 0 success, 1 the task failed or no plan was found, 2 bad input or configuration, "
    "3 an internal error (traceback in OUT/error.log)"
)
SUMMARY = "summary.json"
"""The file that marks a folder as one run's output (written first, rewritten last)."""


class UsageError(ValueError):
    """Bad input named by the tool itself: a flag, a file, an output folder."""


def user_errors() -> tuple[type[BaseException], ...]:
    """The exceptions that are the user's input, reported with exit 2 and no traceback."""
    from spot_maniskill.cloud import CloudError
    from spot_maniskill.learning.checkpoints import CheckpointError
    from spot_maniskill.learning.loading import UnknownModelSetError
    from spot_maniskill.pipeline import UnknownPlannerError
    from spot_maniskill.priors import UnknownPriorError
    from spot_maniskill.scene import SceneError
    from spot_maniskill.task import UnknownEnvError

    return (
        UsageError,
        UnknownEnvError,
        UnknownPlannerError,
        UnknownPriorError,
        SceneError,
        CheckpointError,
        CloudError,
        UnknownModelSetError,
    )


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0 (seeds, counts)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def add_planner_arguments(p: argparse.ArgumentParser) -> None:
    """--planner, --models, --placement, --object-suggester, --deviation and the prior flags."""
    from spot_maniskill.pipeline import DEVIATIONS, OBJECT_SUGGESTERS, PLACEMENTS
    from spot_maniskill.planners.configs import CONFIGS
    from spot_maniskill.priors import add_prior_arguments

    p.add_argument("--planner", default="spot", help=f"one of {', '.join(sorted(CONFIGS))}")
    add_models_argument(p)
    p.add_argument("--placement", default="learned", choices=PLACEMENTS)
    p.add_argument("--object-suggester", default="learned", choices=OBJECT_SUGGESTERS)
    p.add_argument("--deviation", default="learned", choices=DEVIATIONS)
    add_prior_arguments(p)
    add_verify_argument(p)


def add_reachability_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-reachability",
        action="store_true",
        help="plans that are executed skip the robot's reachability check of each step (IK of its grasp "
        "and place poses against the predicted cloud; block stacking applies it)",
    )


def model_set_argument(text: str) -> str:
    """A ``--models`` value: a shipped set's name, or a folder of ``<env_id>/<model>.pt`` checkpoints (named
    as result files name files: `benchmark.portable_path`)."""
    from spot_maniskill.benchmark import portable_path
    from spot_maniskill.learning.loading import MODEL_SETS

    if text in MODEL_SETS:
        return text
    if Path(text).is_dir():
        return portable_path(text)
    raise argparse.ArgumentTypeError(
        f"{text!r} is neither a shipped model set ({', '.join(MODEL_SETS)}) nor a folder of checkpoints"
    )


def add_models_argument(p: argparse.ArgumentParser) -> None:
    from spot_maniskill.learning.loading import MODEL_SETS

    p.add_argument(
        "--models",
        default="sim",
        type=model_set_argument,
        metavar="{" + ",".join(MODEL_SETS) + "} or DIR",
        help="the learned model set; --placement and --deviation choose within it: "
        + "; ".join(f"{k}: {v}" for k, v in MODEL_SETS.items())
        + "; DIR: a folder of DIR/<env_id>/<model>.pt checkpoints (models you trained)",
    )


def add_verify_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-verify",
        action="store_true",
        help="load checkpoints without checking their env and the sha256 of their weights (experiments)",
    )


def apply_verify_argument(args: argparse.Namespace) -> None:
    """``--no-verify`` for this process and the workers it starts (`learning.checkpoints.NO_VERIFY_ENV`)."""
    from spot_maniskill.learning.checkpoints import NO_VERIFY_ENV

    if args.no_verify:
        os.environ[NO_VERIFY_ENV] = "1"


def planner_from_args(env_id: str, goal: dict | None, args: argparse.Namespace, **overrides: Any):
    """The planner the `add_planner_arguments` flags name, for ``env_id`` and a scene's ``goal`` (None: the
    task's default goal). Raises the user errors of `user_errors`."""
    from spot_maniskill.pipeline import build_planner, check_choices
    from spot_maniskill.priors import disabled_priors

    check_choices(args.planner, args.placement, args.object_suggester, args.deviation)
    apply_verify_argument(args)
    return build_planner(
        env_id,
        goal,
        args.planner,
        args.placement,
        args.object_suggester,
        args.deviation,
        disabled_priors=disabled_priors(args.no_prior, args.learned_only),
        models=args.models,
        **overrides,
    )


def scene_for(env: str, path: Path | None):
    """(env id of ``--env``, the ``--scene`` file or None), the scene checked to be one of that env."""
    from spot_maniskill.envs import resolve_env_id
    from spot_maniskill.scene import Scene, SceneError

    env_id = resolve_env_id(env)
    scene = Scene.load(path) if path else None
    if scene is not None and scene.env_id != env_id:
        raise SceneError(f"{path}: scene is for {scene.env_id!r}, not {env_id!r}")
    return env_id, scene


@contextlib.contextmanager
def recorded_run(out: Path, summary: dict[str, Any], **on_error: Any) -> Iterator[dict[str, Any]]:
    """`SUMMARY` of one run: written now with ``"status": "running"``, rewritten atomically when the block
    ends, with ``"status": "done"``, or ``"error"`` plus the error and ``on_error`` (the error re-raised)."""
    summary["status"] = "running"
    write_json_atomic(out / SUMMARY, summary)
    try:
        yield summary
        summary["status"] = "done"
    except BaseException as e:
        summary.update(status="error", error=f"{type(e).__name__}: {e}", **on_error)
        raise
    finally:
        write_json_atomic(out / SUMMARY, summary)


def prepare_out(out: Path, overwrite: bool = False) -> None:
    """Make ``out`` the folder of one run: created if missing; cleared if it holds an earlier run's
    `SUMMARY` (or with ``overwrite``); refused (`UsageError`) if it is a file, is not writable, or holds
    anything else."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not (overwrite or (out / SUMMARY).is_file()):
            raise UsageError(
                f"--out {out} is not empty and holds no {SUMMARY} of an earlier run; choose another folder "
                "or pass --overwrite to clear it"
            )
        for child in out.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out):
            pass
    except OSError as e:
        raise UsageError(f"--out {out} is not writable ({e.strerror or e})") from None


def write_json_atomic(path: Path, obj: Any) -> Path:
    """Write ``obj`` as JSON through a temporary file and a rename: readers never see half a file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)
    return path


def run_cli(body: Callable[[], int], out: Path | None) -> int:
    """Run a tool's ``body`` and turn its errors into exit codes (module docstring)."""
    try:
        return body()
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - the last resort: keep the traceback, say where it is
        log = _error_log(out)
        log.write_text(traceback.format_exc())
        print(f"internal error: {type(e).__name__}: {e} (traceback in {log})", file=sys.stderr)
        return EXIT_INTERNAL


def _error_log(out: Path | None) -> Path:
    if out is not None:
        try:
            Path(out).mkdir(parents=True, exist_ok=True)
            path = Path(out) / "error.log"
            path.touch()
            return path
        except OSError:
            pass
    fd, name = tempfile.mkstemp(prefix="spot_maniskill_error_", suffix=".log")
    os.close(fd)
    return Path(name)
