"""Bayes floor of the WTA@10 translation metric on the held-out block-stacking demonstrations.

`spot_maniskill.evaluate_models.adapter_metrics` scores a placement model by the winner-take-all error of
k = 10 proposed transforms: min_i |T_i c - T_demo c|, with c the centroid of the moved block's points in
``t.before``. The demonstrations' goals are random (`SpotBlockStackingEnv.sample_demo_move` in ``tasks/block_stacking/env.py``):
with probability 0.5, when another clear block exists, on a uniformly chosen clear block (its xy plus
N(0, 4 mm)), else a table spot uniform in pile_centre +- pile_half_range, more than 1.6 block sizes from
every other block. So no model can beat, per transition, the expected min-distance of the best 10-point
set under that goal distribution (a weighted k-medians problem). This script rebuilds the distribution
from ``t.before`` alone and solves the k-medians problem by Monte Carlo.

Reconstruction per held-out transition (simulator-free):
- block centres: yaw-aligned box of each block's points (`shapes.oriented_box`); "clear" blocks have no
  other block within 2.5 cm in xy and higher;
- the point the metric tracks is T_demo c = p_goal + R_goal R_0^T (c - p_0): the centroid's offset from
  the block centre (about 9 mm, partial clouds) turns with the demonstration's random yaw, so the goal
  of the metric is the goal centre convolved with a ring of that radius (uniform angle). Both
  "metric" (with the ring) and "centre" (the goal block centre alone, as if the metric tracked the block centre) floors are given;
- the goal z is determined (table or block top; the centroid's z offset does not change under a yaw), so
  floors are in xy; the script reports the z the demonstrations produce against that prediction.

Per transition the floor is computed for the full mixture and, as ``table_only``, for the table
component alone with all 10 samples on the table. Groups: all transitions, those whose demonstrated
goal rests on another block ("stack", goal centre z > 1 block size) and table spots. For each group the
mean of the per-scene floor is given (``floor_*``: expectation over the goal distribution, independent
of which goal was drawn) and, comparable with a model's per-group WTA, the expected error of the same
optimal set conditional on the drawn goal type (``conditional_*``).

    .venv/bin/python benchmarks/wta_floor.py --data data/demos_v2/SpotBlockStacking-v1 \
        --env SpotBlockStacking-v1 --n 100 --seed 0 --out benchmarks/results/model_metrics/wta_floor.json
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spot_maniskill import se3
from spot_maniskill.learning.data import Transition, load_demos, split_by_seed
from spot_maniskill.shapes import oriented_box
from spot_maniskill.tasks.block_stacking import BlockStackingConfig

CFG = BlockStackingConfig()
S = CFG.block_size
P_STACK = CFG.demo_p_stack  # sample_demo_move: probability of a block goal when a clear target exists
STACK_NOISE = CFG.demo_xy_noise  # m, std of the xy noise on a block goal
TABLE_CLEARANCE = CFG.demo_clearance * S  # m, table goals are farther than this from every other block
COVER_XY = 0.025  # m, a higher block within this in xy covers a block
K = 10


@dataclass(frozen=True)
class GoalModel:
    """The goal distribution of one held-out transition, in xy."""

    targets: np.ndarray  # (T, 2) clear target blocks' centres
    others: np.ndarray  # (O, 2) every other block's centre (table-goal exclusion)
    ring: float  # m, |xy offset of the moved block's centroid from its centre|


def block_centres(t: Transition) -> dict[int, np.ndarray]:
    """Box centre (3,) of every block's points in ``t.before``."""
    return {i: oriented_box(t.before.object_points(i)).centre for i in t.before.movable_ids}


def clear_blocks(centres: dict[int, np.ndarray]) -> list[int]:
    """Blocks with no other block within `COVER_XY` in xy and higher up."""
    out = []
    for i, p in centres.items():
        above = [q for j, q in centres.items() if j != i and q[2] > p[2] + S / 2]
        if all(np.linalg.norm(q[:2] - p[:2]) >= COVER_XY for q in above):
            out.append(i)
    return out


def goal_model(t: Transition, centres: dict[int, np.ndarray]) -> GoalModel:
    """Rebuild the demonstration's goal distribution for ``t`` from its before cloud."""
    m = t.moved_id
    targets = [centres[j][:2] for j in clear_blocks(centres) if j != m]
    others = [p[:2] for j, p in centres.items() if j != m]
    c = t.before.object_points(m).astype(np.float64).mean(0)
    return GoalModel(
        np.reshape(targets, (-1, 2)), np.reshape(others, (-1, 2)), float(np.linalg.norm((c - centres[m])[:2]))
    )


def sample_table(rng: np.random.Generator, others: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """n table goals (rejection sampling as the demos do) and the acceptance rate."""
    lo = np.array(CFG.pile_centre) - CFG.pile_half_range
    out, tried = [], 0
    while sum(len(o) for o in out) < n:
        xy = lo + 2 * CFG.pile_half_range * rng.random((2 * n, 2))
        tried += len(xy)
        if len(others):
            xy = xy[(np.linalg.norm(xy[:, None] - others[None], axis=-1) > TABLE_CLEARANCE).all(1)]
        out.append(xy)
    kept = sum(len(o) for o in out)
    return np.concatenate(out)[:n], kept / tried


def sample_stack(rng: np.random.Generator, targets: np.ndarray, n: int) -> np.ndarray:
    """n block goals: a uniformly chosen target's xy plus the demos' xy noise."""
    return targets[rng.integers(len(targets), size=n)] + rng.normal(0.0, STACK_NOISE, size=(n, 2))


def add_ring(rng: np.random.Generator, xy: np.ndarray, r: float) -> np.ndarray:
    """The centroid a random yaw puts at radius r around each goal centre."""
    a = rng.uniform(0, 2 * np.pi, size=len(xy))
    return xy + r * np.column_stack([np.cos(a), np.sin(a)])


def goal_samples(
    rng: np.random.Generator, g: GoalModel, n: int, ring: bool
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Goal samples (N, 2), their weights (sum 1) and the component of each (1: block goal)."""
    p = P_STACK if len(g.targets) else 0.0
    n_s = int(round(n * p))
    table, acc = sample_table(rng, g.others, n - n_s)
    parts = [table] + ([sample_stack(rng, g.targets, n_s)] if n_s else [])
    x = np.concatenate(parts)
    if ring:
        x = add_ring(rng, x, g.ring)
    comp = np.r_[np.zeros(len(table)), np.ones(n_s)]
    w = np.where(comp == 1, p / max(n_s, 1), (1 - p) / len(table))
    return x, w, {"p_stack": p, "acceptance": acc, "comp": comp}


def nearest(x: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (N,) from each sample to its nearest centre and that centre's index (elementwise, no BLAS)."""
    d2 = (x[:, 0, None] - c[None, :, 0]) ** 2 + (x[:, 1, None] - c[None, :, 1]) ** 2
    lab = d2.argmin(1)
    return np.sqrt(d2[np.arange(len(x)), lab]), lab


def expected_min(x: np.ndarray, w: np.ndarray, centres: np.ndarray) -> float:
    """Weighted mean over x of the distance to the nearest centre."""
    return float(np.sum(w * nearest(x, centres)[0]) / w.sum())


def weiszfeld(x: np.ndarray, w: np.ndarray, lab: np.ndarray, c: np.ndarray, iters: int = 2) -> np.ndarray:
    """A few Weiszfeld steps, for every cluster at once, towards its weighted geometric median."""
    k = len(c)
    c = c.copy()
    for _ in range(iters):
        d = np.maximum(np.sqrt(np.sum((x - c[lab]) ** 2, axis=1)), 1e-9)
        q = w / d
        den = np.bincount(lab, q, minlength=k)
        num = np.stack([np.bincount(lab, q * x[:, i], minlength=k) for i in range(2)], axis=1)
        has = den > 0
        c[has] = num[has] / den[has, None]
    return c


def lloyd(x: np.ndarray, w: np.ndarray, c: np.ndarray, iters: int = 100, tol: float = 1e-6) -> np.ndarray:
    """Lloyd-style k-medians: assign to the nearest centre, move each to its cluster's geometric median."""
    prev = np.inf
    for _ in range(iters):
        d, lab = nearest(x, c)
        cost = float(np.sum(w * d))
        if prev - cost < tol * np.sum(w):
            break
        prev = cost
        c = weiszfeld(x, w, lab, c)
    return c


def kmeanspp(rng: np.random.Generator, x: np.ndarray, w: np.ndarray, k: int) -> np.ndarray:
    """k-means++-style seeding (D-weighted, the k-medians analogue) on weighted samples."""
    c = [x[rng.choice(len(x), p=w / w.sum())]]
    d = np.linalg.norm(x - c[0], axis=1)
    for _ in range(k - 1):
        p = w * d
        c.append(x[rng.choice(len(x), p=p / p.sum())])
        d = np.minimum(d, np.linalg.norm(x - c[-1], axis=1))
    return np.array(c)


def ring_seeds(g: GoalModel, m: int) -> np.ndarray:
    """(m * T, 2) seeds: m points evenly spaced on each target's ring (m = 1: the target centre)."""
    if m == 1:
        return g.targets.copy()
    a = 2 * np.pi * np.arange(m) / m
    ring = g.ring * np.column_stack([np.cos(a), np.sin(a)])
    return (g.targets[:, None] + ring[None]).reshape(-1, 2)


def structured_inits(
    rng: np.random.Generator, x: np.ndarray, w: np.ndarray, comp: np.ndarray, g: GoalModel, k: int
) -> list[np.ndarray]:
    """Seeds with m = 0..3 samples on each target's ring and the rest k-means++ on the table samples, so
    Lloyd need not move samples between the block and the table modes."""
    tab = comp == 0
    out = []
    for m in range(4 if len(g.targets) else 1):
        on = ring_seeds(g, m)
        if len(on) < k:
            out.append(np.concatenate([on, kmeanspp(rng, x[tab], w[tab], k - len(on))]))
    return out


def solve(
    rng: np.random.Generator,
    x: np.ndarray,
    w: np.ndarray,
    inits: list[np.ndarray],
    coarse: int = 4000,
    keep: int = 3,
) -> np.ndarray:
    """The best Lloyd k-medians solution over the seeds: each run on a ``coarse`` random subsample, the
    ``keep`` best refined on all of x (cost on x)."""
    sub = rng.permutation(len(x))[:coarse]
    runs = sorted((lloyd(x[sub], w[sub], c) for c in inits), key=lambda c: expected_min(x, w, c))
    sols = [lloyd(x, w, c) for c in runs[:keep]]
    return min(sols, key=lambda c: expected_min(x, w, c))


def n_near_targets(g: GoalModel, c: np.ndarray, radius: float = 0.03) -> int:
    """How many of the points c lie within ``radius`` of a target block."""
    if not len(g.targets):
        return 0
    return int((np.linalg.norm(c[:, None] - g.targets[None], axis=-1).min(1) < radius).sum())


def scene_floor(
    rng: np.random.Generator, g: GoalModel, n_fit: int, n_eval: int, restarts: int, ring: bool
) -> dict:
    """Optimal 10-point sets for the mixture and for the table alone, scored on fresh samples."""
    x, w, info = goal_samples(rng, g, n_fit, ring)
    inits = [kmeanspp(rng, x, w, K) for _ in range(restarts)]
    inits += structured_inits(rng, x, w, info["comp"], g, K)
    c = solve(rng, x, w, inits)
    xe, we, ie = goal_samples(rng, g, n_eval, ring)
    d = nearest(xe, c)[0]
    out = {
        "floor": float(we @ d),
        "cond_table": float(d[ie["comp"] == 0].mean()),
        "cond_stack": float(d[ie["comp"] == 1].mean()) if (ie["comp"] == 1).any() else None,
        "n_on_targets": n_near_targets(g, c),
        "acceptance": info["acceptance"],
    }
    tab = GoalModel(np.zeros((0, 2)), g.others, g.ring)
    xt, wt, _ = goal_samples(rng, tab, n_fit, ring)
    ct = solve(rng, xt, wt, [kmeanspp(rng, xt, wt, K) for _ in range(restarts)])
    xte, wte, _ = goal_samples(rng, tab, n_eval, ring)
    out["table_only"] = expected_min(xte, wte, ct)
    return out


def unit_square_check(rng: np.random.Generator, n: int, restarts: int) -> float:
    """Expected distance to the nearest of 10 optimised points for a uniform unit square (~0.12)."""
    x, w = rng.random((n, 2)), np.full(n, 1.0 / n)
    c = solve(rng, x, w, [kmeanspp(rng, x, w, K) for _ in range(restarts)])
    return expected_min(rng.random((n, 2)), np.full(n, 1.0 / n), c)


def demo_goal(t: Transition, centres: dict[int, np.ndarray]) -> dict:
    """Where the demonstration put the moved block: its goal centre, the metric's goal point, the kind
    (stack: centre higher than one block size) and the z error of the predicted (table / block top) z."""
    m = t.moved_id
    c = t.before.object_points(m).astype(np.float64).mean(0)
    p1 = se3.apply(t.transform, centres[m][None])[0]
    g = se3.apply(t.transform, c[None])[0]
    stack = bool(p1[2] > S)
    support = None
    if stack:
        others = {j: p for j, p in centres.items() if j != m}
        under = [j for j in others if np.linalg.norm(others[j][:2] - p1[:2]) < COVER_XY]
        nearest_xy = min(others, key=lambda j: np.linalg.norm(others[j][:2] - p1[:2]))
        support = max(under, key=lambda j: others[j][2]) if under else nearest_xy
        z = centres[support][2] + S
    else:
        z = S / 2
    return {
        "stack": stack,
        "support": support,
        "p1": p1,
        "goal": g,
        "z_err": float(g[2] - (z + c[2] - centres[m][2])),
    }


def group_stats(rows: list[dict], key: str) -> dict:
    """Means over all / stack-goal / table-spot transitions of the floor and the matched conditional."""
    out = {}
    for name, sel in (
        ("all", lambda r: True),
        ("stack", lambda r: r["stack"]),
        ("table", lambda r: not r["stack"]),
    ):
        rs = [r for r in rows if sel(r)]
        cond = [r[key]["cond_stack"] if r["stack"] else r[key]["cond_table"] for r in rs]
        out[name] = {
            "n": len(rs),
            "floor_m": float(np.mean([r[key]["floor"] for r in rs])),
            "conditional_m": float(np.mean(cond)),
            "table_only_m": float(np.mean([r[key]["table_only"] for r in rs])),
        }
    return out


def run(args: argparse.Namespace) -> dict:
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    _, held = split_by_seed(load_demos(args.data, args.env))
    held = held[: args.n]
    rows = []
    for t in held:
        centres = block_centres(t)
        g = goal_model(t, centres)
        dg = demo_goal(t, centres)
        row = {"stack": dg["stack"], "z_err": dg["z_err"], "ring": g.ring, "n_targets": len(g.targets)}
        row["clear_matches_labels"] = t.free_ids is None or sorted(clear_blocks(centres)) == sorted(
            t.free_ids
        )
        if dg["stack"]:
            row["stack_offset"] = (dg["p1"][:2] - centres[dg["support"]][:2]).tolist()
            row["stack_goal_dist"] = float(np.linalg.norm(dg["goal"][:2] - centres[dg["support"]][:2]))
        for key, ring in (("metric", True), ("centre", False)):
            row[key] = scene_floor(rng, g, args.n_fit, args.n_eval, args.restarts, ring)
        rows.append(row)
    off = np.array([r["stack_offset"] for r in rows if r["stack"]]).reshape(-1, 2)
    res = {
        "env": args.env,
        "data": str(args.data),
        "n_heldout": len(rows),
        "k": K,
        "seed": args.seed,
        "mc_samples": {"fit": args.n_fit, "eval": args.n_eval, "kmeanspp_restarts": args.restarts},
        "metric_floor": group_stats(rows, "metric"),
        "centre_floor": group_stats(rows, "centre"),
        "diagnostics": {
            "ring_radius_m": {
                "mean": float(np.mean([r["ring"] for r in rows])),
                "max": float(np.max([r["ring"] for r in rows])),
            },
            "goal_z_error_m": {
                "mean_abs": float(np.mean(np.abs([r["z_err"] for r in rows]))),
                "max_abs": float(np.max(np.abs([r["z_err"] for r in rows]))),
            },
            "stack_goal_xy_offset_std_m": off.std(0).tolist() if len(off) else None,
            "stack_goal_metric_dist_to_support_mean_m": float(
                np.mean([r["stack_goal_dist"] for r in rows if r["stack"]])
            )
            if len(off)
            else None,
            "clear_blocks_match_labels": float(np.mean([r["clear_matches_labels"] for r in rows])),
            "no_target_transitions": int(sum(r["n_targets"] == 0 for r in rows)),
            "mean_samples_on_targets": float(
                np.mean([r["metric"]["n_on_targets"] for r in rows if r["n_targets"]])
            ),
            "min_table_acceptance": float(min(r["metric"]["acceptance"] for r in rows)),
        },
        "unit_square_k10": unit_square_check(rng, args.n_fit, args.restarts),
        "unit_square_hex_asymptote": 0.377 * np.sqrt(1 / K),
    }
    res["runtime_s"] = time.perf_counter() - t0
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/wta_floor.py", description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=Path("data/demos_v2/SpotBlockStacking-v1"))
    p.add_argument("--env", default="SpotBlockStacking-v1")
    p.add_argument("--n", type=int, default=100, help="held-out transitions (the evaluation's first n)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-fit", type=int, default=20_000, help="Monte-Carlo goal samples to fit the 10 points")
    p.add_argument("--n-eval", type=int, default=20_000, help="fresh samples to score them")
    p.add_argument("--restarts", type=int, default=8, help="k-means++ seeds per scene (plus structured ones)")
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/model_metrics/wta_floor.json"))
    args = p.parse_args(argv)
    res = run(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(
        json.dumps(
            {k: res[k] for k in ("metric_floor", "centre_floor", "unit_square_k10", "runtime_s")}, indent=2
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
