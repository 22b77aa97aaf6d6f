"""Evaluate the learned models and write a metrics JSON.

    python -m spot_maniskill.evaluate_models --env SpotBlockStacking-v1 --data DIR --out metrics.json
    python -m spot_maniskill.evaluate_models --env SynthStacking --data synthetic \
        --ckpt dense_head=out/dense.pt --ckpt taxposed=out/tax.pt --out out/metrics.json

Checkpoints default to ``assets/checkpoints/<env>/<kind>.pt`` for every kind that exists there
(``--ckpt kind=path`` overrides / adds). Metrics:
- object suggester: precision / recall / F1 on the held-out seeds (hit: the moved object gets >= 1/M),
  and against the free-object labels when the demos carry them;
- placement (taxposed, dense_head): winner-take-all of k=10 samples translation (m) and yaw (deg, mod
  symmetry) error, mode coverage (valid goals within 2 cm of a sample; share of scenes with all
  covered), model latency per scene; and the same through the planner adapter (`adapter_world_frame`:
  world frame, with the per-class yaw snap, latency per k-sample `suggest()` call; for cubes landing on
  another block, ``stack_yaw_alignment_deg``: the winning sample's yaw against that block's, mod 90°,
  next to the demonstration's own, whose yaw is random);
- MDE: train / val MSE on scaled labels and the Spearman rank correlation on val.
``--data synthetic`` uses fresh synthetic scenes never seen in training.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from spot_maniskill.learning import synthetic
from spot_maniskill.learning.checkpoints import (
    CHECKPOINT_ROOT,
    CheckpointError,
    default_path,
    load_checkpoint,
)
from spot_maniskill.learning.data import load_demos, load_mde_samples, split_by_seed

KINDS = ("object_suggester", "taxposed", "dense_head", "mde")
EVAL_SEED_BASE = 950_000_000


def adapter_metrics(
    model, transitions, k: int, snap: bool = True, cover_radius: float = 0.02, modes=None
) -> dict:
    """The same WTA metrics through the planner adapter (world frame, after the per-class yaw
    handling: geometric snap for 4-fold symmetric blocks; the dense head picking its modes by ``modes``,
    a `ModeSampling`), plus latency per `suggest()` call."""
    from spot_maniskill import se3
    from spot_maniskill.learning.suggesters import LearnedPlacementSuggester
    from spot_maniskill.shapes import footprint_yaw
    from spot_maniskill.symmetry import symmetric_yaw_error, symmetry_order

    sugg = LearnedPlacementSuggester(model, yaw_snap=snap, support_snap=snap, modes=modes)
    rng = np.random.default_rng(0)
    terr, yerr, cov, allcov, times = [], [], [], [], []
    align, align_demo = [], []  # stacked blocks: yaw against the block below (mod symmetry)
    for t in transitions:
        t0 = time.perf_counter()
        ((Ts, _),) = sugg.suggest(t.before, [t.moved_id], k, rng)
        times.append(time.perf_counter() - t0)
        c = t.before.object_points(t.moved_id).astype(np.float64).mean(0)
        goal = se3.apply(t.transform, c[None])[0]
        pred = np.einsum("kij,j->ki", Ts[:, :3, :3], c) + Ts[:, :3, 3]
        d = np.linalg.norm(pred - goal, axis=1)
        w = int(np.argmin(d))
        terr.append(float(d[w]))
        order = symmetry_order(t.before.classes.get(t.moved_id, ""))
        if order != 0:
            dyaw = float(se3.yaw_of(Ts[w]) - se3.yaw_of(t.transform))
            yerr.append(float(np.degrees(symmetric_yaw_error(dyaw, order))))
            support = _support_below(t.before, t.moved_id, t.transform)
            if order == 4 and support is not None:
                sup_yaw = footprint_yaw(t.before.object_points(support))
                pts = t.before.object_points(t.moved_id).astype(np.float64)
                for T, out in ((Ts[w], align), (t.transform, align_demo)):
                    dy = footprint_yaw(se3.apply(np.asarray(T), pts)) - sup_yaw
                    out.append(float(np.degrees(symmetric_yaw_error(dy, order))))
        if t.goal_candidates is not None and len(t.goal_candidates):
            dd = np.linalg.norm(t.goal_candidates[:, None] - pred[None], axis=-1).min(1) < cover_radius
            cov.append(float(dd.mean()))
            allcov.append(float(dd.min()))
    res = {
        "snap": snap,
        "wta_translation_m": float(np.mean(terr)),
        "wta_yaw_deg": float(np.mean(yerr)) if yerr else None,
        "latency_s_per_call": float(np.median(times)),
    }
    if align:
        res["n_stacked"] = len(align)
        res["stack_yaw_alignment_deg"] = float(np.mean(align))
        res["stack_yaw_alignment_demo_deg"] = float(np.mean(align_demo))
    if cov:
        res["mode_coverage"], res["all_modes_covered"] = float(np.mean(cov)), float(np.mean(allcov))
    return res


def _support_below(cloud, moved_id: int, T: np.ndarray) -> int | None:
    """The object the moved one rests on at its demonstrated goal (the planner's `rests_on`), or None."""
    from spot_maniskill.planners.collision import rests_on
    from spot_maniskill.shapes import object_boxes

    goal = cloud.transform_object(moved_id, T)
    ids = [q for q in goal.movable_ids if len(goal.object_points(q))]
    host = int(rests_on(object_boxes(goal, ids)[None], ids.index(moved_id))[0])
    return ids[host] if host >= 0 else None


def _shown(path: Path) -> str:
    """The checkpoint path as written to the metrics file: relative to the repository when inside it."""
    path = Path(path).resolve()
    root = CHECKPOINT_ROOT.parents[1]
    return str(path.relative_to(root)) if path.is_relative_to(root) else str(path)


def evaluate(env: str, data: str, ckpts: dict[str, Path], n: int = 100, k: int = 10) -> dict:
    from spot_maniskill.learning.metrics import object_suggester_metrics, placement_metrics
    from spot_maniskill.learning.train import mde_eval
    from spot_maniskill.task import UnknownEnvError, get_task

    if data == "synthetic":
        held = [synthetic.make_transition(env, EVAL_SEED_BASE + i) for i in range(n)]
    else:
        _, held = split_by_seed(load_demos(data, env))
        held = held[:n]
    out: dict = {"env": env, "data": data, "n_heldout": len(held), "k": k, "models": {}}
    for kind, path in ckpts.items():
        try:
            model, manifest = load_checkpoint(path, kind, env)
        except CheckpointError as e:
            out["models"][kind] = {"error": str(e)}
            continue
        rec: dict = {
            "checkpoint": _shown(path),
            "train_steps": manifest.get("steps"),
            "train_command": manifest.get("command"),
        }
        with torch.no_grad():
            if kind == "object_suggester":
                rec.update(object_suggester_metrics(model, held))
            elif kind in ("taxposed", "dense_head"):
                try:  # as the planner samples: the dense head with the task's mode sampling
                    modes = get_task(env).mode_sampling if kind == "dense_head" else None
                except UnknownEnvError:  # synthetic data
                    modes = None
                rec["mode_sampling"] = options = modes.options() if modes is not None else {}
                rec.update(placement_metrics(model, held, k=k, sample_options=options))
                rec["adapter_world_frame"] = adapter_metrics(model, held, k, snap=True, modes=modes)
            else:
                from spot_maniskill.learning.mde import LabelScaler

                if data == "synthetic":
                    samples = [synthetic.make_deviation_sample(env, EVAL_SEED_BASE + i) for i in range(n)]
                    train_s, val_s = samples[: n // 2], samples[n // 2 :]
                else:
                    train_s, val_s = split_by_seed(load_mde_samples(data, env))
                scaler = LabelScaler(**manifest["scaler"])
                rec["train"] = mde_eval(model, train_s, scaler)
                rec["val"] = mde_eval(model, val_s, scaler)
        out["models"][kind] = rec
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m spot_maniskill.evaluate_models", description=__doc__.splitlines()[0]
    )
    p.add_argument("--env", required=True)
    p.add_argument("--data", required=True, help="demo directory (held-out seeds are used) or 'synthetic'")
    p.add_argument("--ckpt", action="append", default=[], help="kind=path (kinds: " + ", ".join(KINDS) + ")")
    p.add_argument("--kinds", nargs="+", choices=KINDS, help="evaluate only these kinds")
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--k", type=int, default=10)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.set_flush_denormal(True)  # subnormal softmax masses are very slow on CPU
    ckpts = {kind: default_path(a.env, kind) for kind in KINDS if default_path(a.env, kind).is_file()}
    for spec in a.ckpt:
        kind, _, path = spec.partition("=")
        if kind not in KINDS or not path:
            p.error(f"--ckpt wants kind=path with kind in {KINDS}, got {spec!r}")
        ckpts[kind] = Path(path)
    if a.kinds:
        ckpts = {k: v for k, v in ckpts.items() if k in a.kinds}
    if not ckpts:
        p.error(f"no checkpoints under {default_path(a.env, 'x').parent} and none given with --ckpt")
    res = evaluate(a.env, a.data, ckpts, a.n, a.k)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
