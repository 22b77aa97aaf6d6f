"""Evaluation metrics of the learned models (used by training validation and `evaluate_models`)."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import torch

from spot_maniskill import se3
from spot_maniskill.cloud import TABLE_ID
from spot_maniskill.learning.data import Transition
from spot_maniskill.learning.object_suggester import normalise
from spot_maniskill.learning.placement import build_batch, transitions_to_items
from spot_maniskill.symmetry import symmetric_yaw_error


@torch.no_grad()
def placement_metrics(
    model,
    transitions: Sequence[Transition],
    k: int = 10,
    seed: int = 0,
    cover_radius: float = 0.02,
    batch: int = 8,
    sample_options: dict | None = None,
) -> dict:
    """Winner-take-all of k samples: translation error of the goal centroid (to the demo goal), yaw error
    of that winner modulo the object's symmetry, mode coverage (share of valid goals with a sample within
    ``cover_radius``; and share of scenes with every goal covered), and latency per k-sample call.
    ``sample_options``: keyword arguments of ``model.sample`` (the dense head's mode sampling)."""
    model.eval()
    rng, gen = np.random.default_rng(seed), torch.Generator().manual_seed(seed)
    terr, rerr, cov, allcov, lat, top1 = [], [], [], [], [], []
    items = transitions_to_items(transitions)
    elevated = [_elevated_goal(t) for t in transitions]
    for i in range(0, len(items), batch):
        b = build_batch(items[i : i + batch], model.cfg.n_action, model.cfg.n_anchor, rng, gen, augment=False)
        t0 = time.perf_counter()
        out = model.sample(b, k, **(sample_options or {}))
        lat.append((time.perf_counter() - t0) / len(b.order))
        T = out["T"]  # (B, k, 4, 4) canonical
        c = b.action.mean(1)  # (B, 3)
        pred = torch.einsum("bkij,bj->bki", T[..., :3, :3], c) + T[..., :3, 3]
        goal = b.goal.mean(1)
        d = (pred - goal[:, None]).norm(dim=-1)  # (B, k)
        win = d.argmin(1)
        for j in range(len(win)):
            order = int(b.order[j])
            Tw = T[j, win[j]]
            dyaw = float(torch.atan2(Tw[1, 0], Tw[0, 0]) - torch.atan2(b.T_gt[j, 1, 0], b.T_gt[j, 0, 0]))
            terr.append(float(d[j, win[j]]))
            top1.append(float(d[j, out["prob"][j].argmax()]))
            if order != 0:
                rerr.append(np.degrees(symmetric_yaw_error(dyaw, order)))
            g = b.goal_candidates[j]
            if g is not None and len(g):
                dd = torch.cdist(torch.as_tensor(g, dtype=torch.float32), pred[j]).min(1).values
                covered = (dd < cover_radius).float()
                cov.append(float(covered.mean()))
                allcov.append(float(covered.min()))
    up = np.array(elevated[: len(terr)], dtype=bool)
    res = {
        "n": len(terr),
        "k": k,
        "wta_translation_m": float(np.mean(terr)),
        # a random free table spot cannot be predicted; a goal on another object (or the shelf) can
        "n_elevated": int(up.sum()),
        "wta_translation_elevated_m": float(np.mean(np.array(terr)[up])) if up.any() else None,
        "wta_translation_table_m": float(np.mean(np.array(terr)[~up])) if (~up).any() else None,
        "wta_translation_median_m": float(np.median(terr)),
        "top1_translation_m": float(np.mean(top1)),
        "wta_yaw_deg": float(np.mean(rerr)) if rerr else None,
        "latency_s_per_call": float(np.median(lat)),
    }
    if cov:
        res["mode_coverage"] = float(np.mean(cov))
        res["all_modes_covered"] = float(np.mean(allcov))
    return res


def _elevated_goal(t: Transition, margin: float = 0.01, nest_radius: float = 0.03) -> bool:
    """True when the moved object's goal is on or in another object, or on the shelf: its lowest point
    above the table top by ``margin``, or its centroid within ``nest_radius`` (horizontally) of another
    object's centroid and above that object's base (a cup in a bowl sits only mm above the table)."""
    goal = se3.apply(np.asarray(t.transform, dtype=np.float64), t.before.object_points(t.moved_id))
    table = t.before.points[t.before.object_ids == TABLE_ID]
    top = float(np.median(table[:, 2])) if len(table) else 0.0
    if goal[:, 2].min() > top + margin:
        return True
    c = goal.mean(0)
    for oid in np.unique(t.before.object_ids):
        if oid < 0 or oid == t.moved_id:
            continue
        host = t.before.object_points(int(oid))
        if np.linalg.norm(host.mean(0)[:2] - c[:2]) < nest_radius and c[2] > host[:, 2].min():
            return True
    return False


def object_suggester_metrics(model, transitions: Sequence[Transition], seed: int = 0) -> dict:
    """Precision / recall / F1 where an object counts as suggested when p >= 1/M (uniform).

    Top level: the paper's convention, positive = the object moved in the demo. With task-agnostic
    demos several objects are usually free and any of them may be the one moved, so even a perfect
    model is capped: ``moved_precision_ceiling`` is the precision of suggesting exactly the free objects.
    ``free``: positive = every object free to move (the demos' ``free_mask``), when labelled; predicted
    free = sigmoid score > 0.5 (with p >= 1/M, objects that are all free split 1/M by noise)."""
    tp = fp = fn = 0
    free = {"tp": 0, "fp": 0, "fn": 0, "n_free": 0}
    lat = []
    labelled = all(t.free_ids is not None for t in transitions) and bool(transitions)
    for t in transitions:
        t0 = time.perf_counter()
        scores = model.scores(t.before, seed=seed)
        lat.append(time.perf_counter() - t0)
        p = normalise(scores)
        u = 1.0 / len(p)
        for oid, v in p.items():
            hit = v >= u - 1e-9
            if oid == t.moved_id:
                tp += hit
                fn += not hit
            else:
                fp += hit
            if labelled:
                is_free, says_free = oid in t.free_ids, scores[oid] > 0.5
                free["tp"] += says_free and is_free
                free["fp"] += says_free and not is_free
                free["fn"] += is_free and not says_free
        if labelled:
            free["n_free"] += len([i for i in t.free_ids if i in p])
    out = {
        "n": len(transitions),
        **_prf(tp, fp, fn),
        "latency_s_per_call": float(np.median(lat)) if lat else None,
    }
    if labelled:
        out["moved_precision_ceiling"] = len(transitions) / max(free["n_free"], 1)
        out["free"] = _prf(free["tp"], free["fp"], free["fn"])
    return out


def _prf(tp: int, fp: int, fn: int) -> dict:
    prec = tp / max(tp + fp, 1)
    rec = tp / max(tp + fn, 1)
    return {"precision": prec, "recall": rec, "f1": 2 * prec * rec / max(prec + rec, 1e-12)}


def spearman(a, b) -> float:
    from scipy.stats import spearmanr

    if len(a) < 3:
        return float("nan")
    return float(spearmanr(a, b).statistic)
