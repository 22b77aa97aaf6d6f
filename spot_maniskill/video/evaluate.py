"""Extracted moves against the simulator's ground truth (``ground_truth.npz``, read only here, after the
extraction).

A true move is an object whose pose changed over one of the demonstrator's moves (its frames, from its
start to the end of the rest after it) by at least ``MIN_TRUE_SHIFT`` or ``MIN_TRUE_TURN_DEG`` of visible
rotation (tilt only for dishes): the commanded object, or one it knocked along. A demonstrator's move in
which the object came to rest for ``MIN_TRUE_REST_S`` or longer at about the height it started from
(``REST_HEIGHT``) is split there into two (a grasp that nudged the object, a rest, the retried grasp that
carried it): they are two movements in the video. A rest higher up is the object held in the air. An extracted move matches
an unmatched true move of the same object whose frames overlap its own; false moves match none. The error
of a matched move is its transform against the true one between the same two frames
(`rigid.transform_error`: distance of the object's centre, rotation angle modulo the class's symmetry).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from spot_maniskill import se3
from spot_maniskill.video.extract import (
    ExtractConfig,
    extract_moves,
    load_episode,
    read_labels,
    visible_rotation_deg,
)
from spot_maniskill.video.rig import load_robot_log
from spot_maniskill.video.rigid import transform_error

MIN_TRUE_SHIFT = 0.01
MIN_TRUE_TURN_DEG = 10.0
MIN_TRUE_REST_S = 3.0
"""Longer than the arm's pauses with the object in the gripper (under 1 s), shorter than the rest between a
failed grasp and the executor's retry (8-10 s: the arm goes back to its observation pose first)."""
REST_SPEED = 0.005
"""m/s: the object's centre moves slower than this while it rests (a frame's step in the ground truth)."""
REST_HEIGHT = 0.03
"""m: a rest splits a move only with the object's centre within this of its height at the move's start;
held after the lift it is at least the executor's 8 cm lift higher (`ExecutorConfig.min_lift`)."""


def _rest_splits(poses: np.ndarray, times: np.ndarray, f0: int, f1: int) -> list[int]:
    """Frames (the middle of each rest of at least ``MIN_TRUE_REST_S`` strictly inside [f0, f1], within
    ``REST_HEIGHT`` of the start's height) at which an object's pose track (T, 7) over a demonstrator's move
    is split."""
    step = np.linalg.norm(np.diff(poses[f0 : f1 + 1, :3], axis=0), axis=1)
    dt = np.maximum(np.diff(times[f0 : f1 + 1]), 1e-9)
    still = np.concatenate([[True], step / dt < REST_SPEED])  # still[i]: frame f0 + i at rest
    splits, start = [], None
    for i, s in enumerate(np.append(still, False)):
        if s and start is None:
            start = i
        elif not s and start is not None:
            end = i - 1
            inside = start > 0 and i <= len(still) - 1
            low = abs(poses[f0 + start, 2] - poses[f0, 2]) < REST_HEIGHT
            if inside and low and times[f0 + end] - times[f0 + start] >= MIN_TRUE_REST_S:
                splits.append(f0 + (start + end) // 2)
            start = None
    return splits


def true_moves(folder: Path, classes: dict[int, str]) -> list[dict]:
    """Every object that moved over each of the demonstrator's moves, from the ground truth."""
    with np.load(Path(folder) / "ground_truth.npz") as gt:
        poses, times = gt["poses"], gt["times"]
    out = []
    for step in load_robot_log(folder):
        for oid, cls in classes.items():
            bounds = [step.first, *_rest_splits(poses[:, oid], times, step.first, step.last), step.last]
            for f0, f1 in zip(bounds[:-1], bounds[1:]):
                P0, P1 = se3.pose_to_matrix(poses[f0, oid]), se3.pose_to_matrix(poses[f1, oid])
                T = P1 @ se3.invert(P0)
                shift = float(np.linalg.norm(P1[:3, 3] - P0[:3, 3]))
                if shift >= MIN_TRUE_SHIFT or visible_rotation_deg(T, cls) >= MIN_TRUE_TURN_DEG:
                    out.append(
                        {
                            "object": oid,
                            "class": cls,
                            "frames": [f0, f1],
                            "commanded": oid == step.object_id,
                            "shift": shift,
                        }
                    )
    return out


def evaluate_episode(folder: Path, config: ExtractConfig | None = None, frame_step: int = 1) -> list[dict]:
    """Extract one episode (every ``frame_step``-th frame: a lower frame rate), then judge it (`judge_moves`)."""
    t0 = time.perf_counter()
    ep = load_episode(folder, frame_step)
    moves = [m.to_json() for m in extract_moves(ep, config or ExtractConfig())]
    return judge_moves(folder, moves, frame_step, time.perf_counter() - t0)


def judge_moves(
    folder: Path, moves: list[dict], frame_step: int = 1, seconds: float | None = None
) -> list[dict]:
    """Moves extracted from the episode in ``folder`` (`ExtractedMove.to_json`, frames counted in steps of
    ``frame_step``) against its ground truth: a row per extracted move (matched or not, with its error) and
    per true move it missed. Frames in the rows are the recording's."""
    poses = np.load(Path(folder) / "ground_truth.npz")["poses"]
    classes, _, _ = read_labels(folder)
    truth = true_moves(folder, classes)
    matched_truth: set[int] = set()
    rows = []
    for m in moves:
        a, b = m["before"] * frame_step, m["after"] * frame_step
        match = next(
            (
                i
                for i, t in enumerate(truth)
                if i not in matched_truth
                and t["object"] == m["object"]
                and a <= t["frames"][1]
                and t["frames"][0] <= b
            ),
            None,
        )
        row = {
            "episode": Path(folder).name,
            "object": m["object"],
            "class": m["class"],
            "before": a,
            "after": b,
            "dropped": m["dropped"],
            "quality": m["quality"],
            "matched": match is not None,
        }
        if match is not None:
            matched_truth.add(match)
            P0 = se3.pose_to_matrix(poses[a, m["object"]])
            T_true = se3.pose_to_matrix(poses[b, m["object"]]) @ se3.invert(P0)
            dt, dr = transform_error(np.asarray(m["transform"]), T_true, P0, classes[m["object"]])
            row.update(translation_error=dt, rotation_error_deg=dr, commanded=truth[match]["commanded"])
        rows.append(row)
    for i, t in enumerate(truth):
        if i not in matched_truth:
            rows.append(
                {
                    "episode": Path(folder).name,
                    "object": t["object"],
                    "class": t["class"],
                    "missed": True,
                    "frames": t["frames"],
                    "commanded": t["commanded"],
                    "shift": t["shift"],
                }
            )
    if seconds is not None:
        for r in rows:
            r["extract_s"] = seconds
    return rows


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def summarize(rows: list[dict], info: dict) -> tuple[dict, str]:
    """Recall, false moves, drops and error percentiles of `evaluate_episode` rows; (results, markdown)."""
    extracted = [r for r in rows if not r.get("missed")]
    matched = [r for r in extracted if r["matched"]]
    missed = [r for r in rows if r.get("missed")]
    n_true = len(matched) + len(missed)
    kept = [r for r in matched if r["dropped"] is None]
    dropped: dict[str, int] = {}
    for r in extracted:
        if r["dropped"]:
            dropped[r["dropped"]] = dropped.get(r["dropped"], 0) + 1

    def errors(rs):
        t = [1000 * r["translation_error"] for r in rs]
        a = [r["rotation_error_deg"] for r in rs]
        return {
            "n": len(rs),
            "translation_mm_median": _pct(t, 50),
            "translation_mm_p95": _pct(t, 95),
            "rotation_deg_median": _pct(a, 50),
            "rotation_deg_p95": _pct(a, 95),
        }

    agg = {
        "info": info,
        "true_moves": n_true,
        "extracted": len(extracted),
        "recall": len(matched) / n_true if n_true else float("nan"),
        "false_moves": len(extracted) - len(matched),
        "missed": [{k: r[k] for k in ("episode", "object", "class", "frames", "commanded")} for r in missed],
        "dropped": dropped,
        "errors_all_matched": errors(matched),
        "errors_kept": errors(kept),
        "init": {
            k: sum(1 for r in matched if r["quality"].get("init") == k)
            for k in ("tracks", "centroid", "none")
        },
    }
    e, k = agg["errors_all_matched"], agg["errors_kept"]
    md = [
        f"## Video extraction against ground truth: {', '.join(info['video'])}",
        "",
        (
            f"{info['episodes']} episodes, the moves of the extraction report of {info['dataset']}; {info['machine']}"
            if info.get("dataset")
            else f"{info['episodes']} episodes, frame step {info.get('frame_step', 1)}; {info['machine']}; wall {info['wall_s'] / 60:.1f} min"
        ),
        "",
        f"**recall {len(matched)} / {n_true}** ({100 * agg['recall']:.1f} %), false moves {agg['false_moves']}, "
        f"dropped {sum(dropped.values())} {dropped or ''}",
        "",
        "| moves | n | translation median / p95 (mm) | rotation median / p95 (deg) |",
        "|---|---|---|---|",
        f"| all matched | {e['n']} | {e['translation_mm_median']:.1f} / {e['translation_mm_p95']:.1f} | {e['rotation_deg_median']:.2f} / {e['rotation_deg_p95']:.2f} |",
        f"| kept in the dataset | {k['n']} | {k['translation_mm_median']:.1f} / {k['translation_mm_p95']:.1f} | {k['rotation_deg_median']:.2f} / {k['rotation_deg_p95']:.2f} |",
        "",
        f"transforms started from tracks: {agg['init']['tracks']}, from the centroid shift: {agg['init']['centroid']}",
        "",
    ]
    return agg, "\n".join(md)
