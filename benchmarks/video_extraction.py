"""Moves extracted from recorded RGB-D video against the simulator's ground truth.

    .venv/bin/python benchmarks/video_extraction.py --video data/video/SpotTableBussing-v1 \
        --out benchmarks/results/video_extraction_bussing
    .venv/bin/python benchmarks/video_extraction.py --dataset data/video_demos/SpotTableBussing-v1 \
        --out benchmarks/results/video_extraction_bussing_training_set

With ``--video``, every episode folder under it (one folder or several) is extracted here; with
``--dataset``, the moves that `video_demos extract` wrote into that dataset's ``extraction.json`` are judged
as they are (the same extraction, not run twice).

Every episode is extracted from its files alone (`spot_maniskill.video.extract`);
only then is its ``ground_truth.npz`` read. A true move is an object whose pose changed over one of the
demonstrator's moves (frames from its start to the end of the rest after it) by at least 1 cm or 10 deg of
visible rotation (tilt only for dishes): the commanded object, or one it knocked along. An extracted move
matches a true move of the same object whose frames overlap it; recall = matched true moves / true moves,
false moves = extracted moves matching none. The error of a matched move is its transform against the
true one between the same two frames (`rigid.transform_error`: the distance of the object's centre and
the rotation angle, modulo the class's symmetry). Writes ``rows.jsonl`` (one row per extracted or missed
move), ``results.json`` and ``results.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from spot_maniskill.learning.video_demos import recorded_episodes
from spot_maniskill.video.evaluate import evaluate_episode, judge_moves, summarize
from spot_maniskill.video.extract import ExtractConfig


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--video", type=Path, nargs="+", help="recorded episode folders, or folders of them")
    source.add_argument("--dataset", type=Path, help="a dataset written by video_demos extract")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument(
        "--frame-step",
        type=int,
        default=1,
        help="keep every N-th frame: the recording at 1/N of its frame rate",
    )
    args = p.parse_args(argv)
    if args.frame_step < 1:
        p.error("--frame-step must be at least 1")
    if args.dataset is not None:
        report_path = args.dataset / "extraction.json"
        if not report_path.is_file():
            p.error(f"--dataset {args.dataset}: no extraction.json (not written by video_demos extract)")
        if args.frame_step != 1:
            p.error("--frame-step applies to --video (a dataset was extracted at its recorded frame rate)")
        episodes = json.loads(report_path.read_text())["episodes"]
        jobs = [(Path(e["folder"]), e["moves"]) for e in episodes]
        videos = sorted({str(Path(e["folder"]).parent) for e in episodes})
    else:
        try:
            jobs = [(f, None) for f in recorded_episodes(args.video)]
        except FileNotFoundError as e:
            p.error(str(e))
        videos = [str(v) for v in args.video]
    args.out.mkdir(parents=True, exist_ok=True)
    config = ExtractConfig()
    t0 = time.perf_counter()
    rows = []
    with open(args.out / "rows.jsonl", "w") as fh:
        for i, (folder, moves) in enumerate(jobs):
            if moves is None:
                judged = evaluate_episode(folder, config, args.frame_step)
            else:
                judged = judge_moves(folder, moves)
            for r in judged:
                rows.append(r)
                fh.write(json.dumps(r, default=float) + "\n")
            print(f"[{i + 1}/{len(jobs)}] {folder.name}", flush=True)
    info = {
        "video": videos,
        "dataset": str(args.dataset) if args.dataset is not None else None,
        "frame_step": args.frame_step,
        "episodes": len(jobs),
        "wall_s": time.perf_counter() - t0,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores",
    }
    agg, md = summarize(rows, info)
    (args.out / "results.json").write_text(json.dumps(agg, indent=1, default=float))
    (args.out / "results.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
