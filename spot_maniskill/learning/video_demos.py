"""Demonstrations from RGB-D video: record task-agnostic moves carried out by the Panda, and extract the
moves from the video files alone into the transition dataset the trainers read.

    python -m spot_maniskill.learning.video_demos record --env SpotTableBussing --episodes 10 --moves 4 \\
        --seed 0 --workers 2 --out data/video/SpotTableBussing-v1
    python -m spot_maniskill.learning.video_demos extract --video data/video/SpotTableBussing-v1 \\
        --out data/video_demos/SpotTableBussing-v1

``record`` writes one folder per episode (``<env_id>__seed<seed>/``: per camera an mp4, 16-bit depth in
millimetres and segmentation ids; calibration, segment labels, the robot's log of its commanded moves,
and the simulator's ground truth for evaluation; `spot_maniskill.video.rig`); episodes whose folder is
complete are kept, not recorded again. The segmentation stream stands in for an open-vocabulary
segmenter (Grounded-SAM in SPOT's pipeline). ``extract`` writes per episode a demonstration file and a
model-deviation file (`spot_maniskill.learning.data` schemas: the moves found in the video, and each
commanded move against what the cameras saw after it), a picture (its tracks on a frame, each object's
speed with the detected moves), and ``extraction.json``: every detected move with its quality, and what
was dropped and why (`spot_maniskill.video.extract`).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from functools import partial
from pathlib import Path

from spot_maniskill.envs import resolve_env_id, worker_env
from spot_maniskill.parallel import (
    GenerationError,
    ParallelConfig,
    add_parallel_arguments,
    config_from_args,
    run_episodes,
)
from spot_maniskill.suites import parse_kwarg

EXTRACTOR = "spot-maniskill video extraction v2 (LK tracks, RANSAC + SVD, point-to-plane ICP, rests judged by depth and support)"


def episode_folder(out: Path, env_id: str, seed: int) -> Path:
    return Path(out) / f"{env_id}__seed{seed}"


def recorded(folder: Path, moves: int, frame_every: int) -> bool:
    """Whether ``folder`` holds a complete recording of ``moves`` moves at ``frame_every`` (the recorder
    writes the ground truth last)."""
    labels = folder / "labels.json"
    if not (folder / "ground_truth.npz").is_file() or not labels.is_file():
        return False
    meta = json.loads(labels.read_text()).get("meta", {})
    return meta.get("moves") == moves and meta.get("frame_every") == frame_every


def _record_one(env_id: str, env_kwargs: dict, out: Path, moves: int, seed: int, frame_every: int, e: int):
    from spot_maniskill.learning.demos import episode_seed
    from spot_maniskill.video.recorder import VIDEO_OBS_MODE, RecordConfig, record_episode

    ep_seed = episode_seed(seed, e)
    folder = episode_folder(out, env_id, ep_seed)
    if recorded(folder, moves, frame_every):
        return folder
    env = worker_env(env_id, control_mode="pd_joint_pos", obs_mode=VIDEO_OBS_MODE, **env_kwargs)
    return record_episode(env, folder, ep_seed, moves, RecordConfig(frame_every=frame_every))


def record(
    env_name: str,
    out: Path,
    episodes: int,
    moves: int,
    seed: int,
    frame_every: int = 2,
    parallel: ParallelConfig | None = None,
    progress: bool = True,
    **env_kwargs,
) -> list[Path]:
    """Record ``episodes`` episodes of ``moves`` demonstrator moves; the folders depend on ``seed`` only."""
    env_id = resolve_env_id(env_name)
    fn = partial(_record_one, env_id, env_kwargs, Path(out).resolve(), moves, seed, frame_every)
    return run_episodes(fn, episodes, parallel or ParallelConfig(workers=1), f"record {env_id}", progress)


def episode_folders(video: Path) -> list[Path]:
    """The recorded episode folders under ``video`` (itself, if it is one)."""
    video = Path(video)
    if (video / "calibration.json").is_file():
        return [video]
    return sorted(p for p in video.iterdir() if p.is_dir() and (p / "calibration.json").is_file())


def recorded_episodes(videos: list[Path]) -> list[Path]:
    """The episode folders of several ``--video`` arguments; `FileNotFoundError` naming one that is
    missing or holds none."""
    folders = []
    for v in map(Path, videos):
        if not v.exists():
            raise FileNotFoundError(f"--video {v}: no such folder")
        found = episode_folders(v)
        if not found:
            raise FileNotFoundError(f"{v}: no recorded episodes (folders with a calibration.json)")
        folders += found
    return folders


def _extract_one(out: Path, folders: list[Path], e: int) -> dict:
    """Extract episode folder ``folders[e]`` into ``out``: its entry of the extraction report (with an
    ``error`` instead for a recording that cannot be read)."""
    from spot_maniskill.learning.data import episode_path, write_episode, write_mde_episode
    from spot_maniskill.video.extract import (
        ExtractConfig,
        analyse_episode,
        deviation_samples,
        load_episode,
        transitions,
    )
    from spot_maniskill.video.figure import episode_figure
    from spot_maniskill.video.rig import RigError, load_robot_log

    folder, config = folders[e], ExtractConfig()
    try:
        ep = load_episode(folder)
        log = load_robot_log(folder)
    except RigError as err:
        return {"folder": str(folder), "error": str(err)}
    analysis = analyse_episode(ep, config)
    moves = analysis.moves
    kept = transitions(ep, moves, config)
    samples = deviation_samples(ep, log, config)
    entry = {
        "folder": str(folder),
        "moves": [m.to_json() for m in moves],
        "file": None,
        "deviation_file": None,
        "deviation_samples": len(samples),
        "figure": str(episode_figure(ep, analysis, out / f"{folder.name}.png")),
    }
    meta = {"generator": EXTRACTOR, "video": str(folder)}
    if kept:
        path = episode_path(out, kept[0].env_id, kept[0].seed)
        entry["file"] = str(write_episode(path, kept, meta))
    if samples:
        path = episode_path(out, samples[0].env_id, samples[0].seed, kind="mde")
        entry["deviation_file"] = str(write_mde_episode(path, samples, meta))
    return entry


def extract(
    video: Path | list[Path], out: Path, parallel: ParallelConfig | None = None, progress: bool = True
) -> dict:
    """Extract every episode under ``video`` (a folder, or several) into ``out``; the extraction report (also
    ``out/extraction.json``). A recording that cannot be read raises `RigError` naming its file once the
    others are extracted; then no report is written, since the dataset is incomplete."""
    from spot_maniskill.video.extract import ExtractConfig
    from spot_maniskill.video.rig import RigError

    videos = [Path(v) for v in (video if isinstance(video, (list, tuple)) else [video])]
    folders = recorded_episodes(videos)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fn = partial(_extract_one, out, folders)
    entries = run_episodes(
        fn, len(folders), parallel or ParallelConfig(workers=1), f"extract {videos[0].name}", progress
    )
    bad = [e for e in entries if "error" in e]
    if bad:
        raise RigError(
            f"{len(bad)} of {len(folders)} recordings could not be read (the others are extracted into "
            f"{out}, without a report): " + "; ".join(e["error"] for e in bad)
        )
    report = {"extractor": EXTRACTOR, "config": asdict(ExtractConfig()), "episodes": entries}
    moves = [m for e in entries for m in e["moves"]]
    dropped: dict[str, int] = {}
    for m in moves:
        if m["dropped"]:
            dropped[m["dropped"]] = dropped.get(m["dropped"], 0) + 1
    report["summary"] = {
        "episodes": len(folders),
        "moves": len(moves),
        "kept": len(moves) - sum(dropped.values()),
        "dropped": dropped,
        "deviation_samples": sum(e["deviation_samples"] for e in entries),
    }
    (out / "extraction.json").write_text(json.dumps(report, indent=1))
    return report


SHIPPED_KINDS = ("object_suggester", "dense_head", "mde")
"""The models of the video-trained set: object suggester, placement (dense head), deviation estimator."""


def ship(env_name: str, checkpoints: Path, dataset: Path, extraction_error: Path) -> list[Path]:
    """Copy the video-trained checkpoints of ``env_name`` from ``checkpoints`` into the shipped ``video``
    model set, each manifest naming the dataset, what its extraction kept and dropped, and its error
    against the simulator's ground truth (``extraction_error``: a `benchmarks/video_extraction.py`
    results.json over the same recordings)."""
    from spot_maniskill.learning.checkpoints import copy_checkpoint
    from spot_maniskill.learning.loading import model_set_dir

    env_id = resolve_env_id(env_name)
    report_path = Path(dataset) / "extraction.json"
    if not report_path.is_file():
        raise FileNotFoundError(f"{report_path}: missing (the dataset's extraction report)")
    if not Path(extraction_error).is_file():
        raise FileNotFoundError(f"{extraction_error}: missing (benchmarks/video_extraction.py results.json)")
    report = json.loads(report_path.read_text())
    error = json.loads(Path(extraction_error).read_text())
    recordings = sorted({str(Path(e["folder"]).parent) for e in report["episodes"]})
    measured = error["info"]["video"]
    measured_episodes = {f.resolve() for v in measured if Path(v).is_dir() for f in episode_folders(Path(v))}
    if measured_episodes != {Path(e["folder"]).resolve() for e in report["episodes"]}:
        raise ValueError(
            f"{extraction_error} measured the episodes under {measured}, but {report_path} extracted "
            f"those under {recordings}"
        )
    provenance = {
        "dataset": str(dataset),
        "recordings": recordings,
        "extractor": report["extractor"],
        "extraction": report["summary"],
        "extraction_error": {
            "results": str(extraction_error),
            "recall": error["recall"],
            "false_moves": error["false_moves"],
            **error["errors_kept"],
        },
    }
    out = []
    for kind in SHIPPED_KINDS:
        src = Path(checkpoints) / f"{kind}.pt"
        out.append(copy_checkpoint(src, model_set_dir("video") / env_id / f"{kind}.pt", video=provenance))
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.learning.video_demos", description=__doc__.splitlines()[0]
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("record", help="record demonstrator moves as RGB-D video")
    r.add_argument("--env", required=True, help="environment id or short name (SpotTableBussing, ...)")
    r.add_argument("--episodes", type=int, default=10, help="episodes to record (default 10)")
    r.add_argument("--moves", type=int, default=4, help="demonstrator moves per episode (default 4)")
    r.add_argument(
        "--seed",
        type=int,
        default=0,
        help="base seed: runs of different base seeds share no episode seed; each folder is named by its own (default 0)",
    )
    r.add_argument(
        "--frame-every",
        type=int,
        default=2,
        help="control steps per frame (20 Hz control; default 2: 10 fps)",
    )
    r.add_argument("--out", type=Path, required=True, help="folder for the episode folders")
    r.add_argument("--kwarg", action="append", default=[], help="env kwarg KEY=VALUE (JSON value)")
    add_parallel_arguments(r, workers=1)
    x = sub.add_parser("extract", help="extract the moves of recorded episodes into a demonstration dataset")
    x.add_argument(
        "--video", type=Path, nargs="+", required=True, help="recorded episode folders, or folders of them"
    )
    x.add_argument("--out", type=Path, required=True, help="folder for the dataset and extraction.json")
    add_parallel_arguments(x, workers=1)
    s = sub.add_parser("ship", help="copy video-trained checkpoints into the shipped video model set")
    s.add_argument("--env", required=True)
    s.add_argument("--checkpoints", type=Path, required=True, help="folder with the trained <kind>.pt files")
    s.add_argument("--dataset", type=Path, required=True, help="the extracted dataset they were trained on")
    s.add_argument(
        "--extraction-error",
        type=Path,
        required=True,
        help="results.json of benchmarks/video_extraction.py over the dataset's recordings",
    )
    args = p.parse_args(argv)
    if args.command == "ship":
        from spot_maniskill.learning.checkpoints import CheckpointError

        try:
            paths = ship(args.env, args.checkpoints, args.dataset, args.extraction_error)
        except (CheckpointError, FileNotFoundError, ValueError) as e:
            print(f"{p.prog}: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        print(json.dumps({"shipped": [str(x) for x in paths]}))
        return
    if args.command == "record":
        if args.episodes < 1 or args.moves < 1 or args.frame_every < 1:
            p.error("--episodes, --moves and --frame-every must be positive")
        env_kwargs = dict(map(parse_kwarg, args.kwarg))
        parallel = config_from_args(p, args)
        try:
            paths = record(
                args.env,
                args.out,
                args.episodes,
                args.moves,
                args.seed,
                args.frame_every,
                parallel,
                **env_kwargs,
            )
        except GenerationError as e:
            raise SystemExit(f"{p.prog}: {e}") from None
        print(json.dumps({"episodes": len(paths), "out": str(args.out)}))
        return
    from spot_maniskill.video.rig import RigError

    parallel = config_from_args(p, args)
    try:
        report = extract(args.video, args.out, parallel)
    except (RigError, FileNotFoundError) as e:
        print(f"{p.prog}: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    print(json.dumps(report["summary"]))


if __name__ == "__main__":
    main()
