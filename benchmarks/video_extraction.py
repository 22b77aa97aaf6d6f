"""Moves extracted from recorded RGB-D video against the simulator's ground truth.

    .venv/bin/python benchmarks/video_extraction.py --video data/video/SpotTableBussing-v1 \
        --out benchmarks/results/video_extraction_bussing

Every episode folder under ``--video`` (one folder or several) is extracted from its files alone (`spot_maniskill.video.extract`);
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
from spot_maniskill.video.evaluate import evaluate_episode, summarize
from spot_maniskill.video.extract import ExtractConfig


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--video", type=Path, nargs="+", required=True)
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
    try:
        folders = recorded_episodes(args.video)
    except FileNotFoundError as e:
        p.error(str(e))
    args.out.mkdir(parents=True, exist_ok=True)
    config = ExtractConfig()
    t0 = time.perf_counter()
    rows = []
    with open(args.out / "rows.jsonl", "w") as fh:
        for i, folder in enumerate(folders):
            for r in evaluate_episode(folder, config, args.frame_step):
                rows.append(r)
                fh.write(json.dumps(r, default=float) + "\n")
            print(f"[{i + 1}/{len(folders)}] {folder.name}", flush=True)
    info = {
        "video": [str(v) for v in args.video],
        "frame_step": args.frame_step,
        "episodes": len(folders),
        "wall_s": time.perf_counter() - t0,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores",
    }
    agg, md = summarize(rows, info)
    (args.out / "results.json").write_text(json.dumps(agg, indent=1, default=float))
    (args.out / "results.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
