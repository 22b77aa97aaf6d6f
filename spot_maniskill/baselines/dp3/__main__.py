"""``python -m spot_maniskill.baselines.dp3 {collect,train,evaluate}``: the 3D Diffusion Policy baseline on
block stacking.

    python -m spot_maniskill.baselines.dp3 collect --out data/dp3/demos
    python -m spot_maniskill.baselines.dp3 train --data data/dp3/demos --out out/dp3/dp3.pt
    python -m spot_maniskill.baselines.dp3 evaluate \\
        --suite block_stacking/len2 block_stacking/len3 block_stacking/len4 --seeds 0 --out DIR

``evaluate`` runs the shipped checkpoint unless ``--checkpoint`` names another.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from spot_maniskill.cli import EXIT_CODES, UsageError, run_cli
from spot_maniskill.parallel import add_parallel_arguments, config_from_args


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from spot_maniskill.baselines.dp3.collect import CollectConfig
    from spot_maniskill.baselines.dp3.evaluate import EvalConfig
    from spot_maniskill.baselines.dp3.train import SHIPPED_CHECKPOINT, TrainConfig

    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.baselines.dp3", description=__doc__.splitlines()[0], epilog=EXIT_CODES
    )
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="record expert demonstrations (block-stacking piles, oracle plans)")
    c.add_argument("--out", type=Path, required=True)
    c.add_argument(
        "--demos", type=int, default=CollectConfig.n_demos, help="pile configurations (default %(default)s)"
    )
    c.add_argument(
        "--seed", type=int, default=CollectConfig.seed, help="first scene seed (default %(default)s)"
    )
    c.add_argument("--num-points", type=int, default=CollectConfig.num_points)
    t = sub.add_parser("train", help="train DP3 on collected demonstrations")
    t.add_argument("--data", type=Path, required=True, help="a `collect` output folder")
    t.add_argument("--out", type=Path, required=True, help="checkpoint path (.pt)")
    t.add_argument("--steps", type=int, default=TrainConfig.steps)
    t.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    t.add_argument("--lr", type=float, default=TrainConfig.lr)
    t.add_argument("--seed", type=int, default=TrainConfig.seed)
    t.add_argument("--max-minutes", type=float, default=0.0)
    t.add_argument("--save-every", type=int, default=TrainConfig.save_every)
    t.add_argument("--threads", type=int, default=0)
    t.add_argument(
        "--down-dims", type=int, nargs="+", default=None, help="U-Net widths (default 128 256 512)"
    )
    t.add_argument("--xyz-only", action="store_true", help="points without the block-class channel")
    t.add_argument("--resume", action="store_true")
    e = sub.add_parser("evaluate", help="run DP3 in the env on scene suites; benchmark rows and tables")
    e.add_argument(
        "--checkpoint",
        type=Path,
        default=SHIPPED_CHECKPOINT,
        help="a trained policy (default: the shipped one)",
    )
    e.add_argument(
        "--suite",
        nargs="+",
        required=True,
        help="scene files or folders (searched recursively), as paths or relative to the shipped scenes (assets/scenes)",
    )
    e.add_argument("--seeds", type=int, nargs="+", default=[0])
    e.add_argument(
        "--max-steps-per-move",
        type=int,
        default=EvalConfig.max_steps_per_move,
        help="control steps per episode at most, per move of the optimal plan (default %(default)s)",
    )
    add_parallel_arguments(e, workers=1)
    e.add_argument("--video", type=Path, default=None, help="write one mp4 per episode into this folder")
    e.add_argument("--out", type=Path, required=True)
    for q in (c, t, e):
        q.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    args._parser = e
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    def body() -> int:
        if args.command == "collect":
            from spot_maniskill.baselines.dp3.collect import CollectConfig, collect

            if args.demos < 1 or args.num_points < 1:
                raise UsageError("--demos and --num-points must be at least 1")
            report = collect(
                args.out, CollectConfig(args.demos, args.seed, args.num_points), not args.no_progress
            )
            print(json.dumps({k: report[k] for k in ("n_used", "n_frames_used", "dataset")}))
            return 0
        if args.command == "train":
            from dataclasses import replace

            from spot_maniskill.baselines.dp3.model import DP3Config
            from spot_maniskill.baselines.dp3.train import TrainConfig, train

            model = DP3Config(point_channels=3 if args.xyz_only else 6)
            if args.down_dims:
                model = replace(model, down_dims=tuple(args.down_dims))
            cfg = TrainConfig(
                steps=args.steps,
                batch_size=args.batch_size,
                lr=args.lr,
                seed=args.seed,
                max_minutes=args.max_minutes,
                save_every=args.save_every,
                threads=args.threads,
            )
            m = train(args.data, args.out, model, cfg, resume=args.resume, progress=not args.no_progress)
            print(json.dumps({"out": str(args.out), "steps": m["steps"], "n_parameters": m["n_parameters"]}))
            return 0
        from spot_maniskill.baselines.dp3.evaluate import EvalConfig, evaluate

        if args.max_steps_per_move < 1:
            raise UsageError("--max-steps-per-move must be at least 1")
        cfg = EvalConfig(max_steps_per_move=args.max_steps_per_move, video_dir=args.video)
        parallel = config_from_args(args._parser, args)
        evaluate(args.checkpoint, args.suite, args.seeds, args.out, cfg, parallel, not args.no_progress)
        return 0

    return run_cli(body, out=getattr(args, "out", None))


if __name__ == "__main__":
    raise SystemExit(main())
