"""On-disk demonstration format, loader, train/held-out split by seed, fixed-size batching.

Demonstrations (schema ``spot-maniskill-demos/1``; see also ``DATA.md`` next to this file)
=========================================================================================
One ``.npz`` file per episode (one env seed), named ``<env_id>__seed<seed>.npz``. An episode holds
T >= 1 transitions; each transition is one single-object move: the segmented cloud before it, the
cloud after it (after settling), the moved object id and the 4x4 world-frame transform that was
applied to that object (p_after = T @ p_before for the object's points, rotation about the world
origin). Ragged clouds are concatenated with offsets::

    format          str  "spot-maniskill-demos/1"
    env_id          str  e.g. "SpotBlockStacking-v1"
    seed            int64 ()  the env seed of the episode (the split key)
    class_ids       int32 (C,)    ids named in the scene (>= 0 movable, -1 table, -2 shelf)
    class_names     str   (C,)    class name per id ("red_block", "plate", "table", ...)
    before_points   float32 (Pb, 3)  world-frame xyz, metres, all transitions concatenated
    before_ids      int32 (Pb,)      per-point object id (SegmentedCloud.object_ids)
    before_offsets  int64 (T+1,)     transition t owns rows before_offsets[t]:before_offsets[t+1]
    after_points    float32 (Pa, 3)  same layout, the cloud after the move has settled
    after_ids       int32 (Pa,)
    after_offsets   int64 (T+1,)
    moved_id        int32 (T,)       id of the moved object
    transform       float64 (T, 4, 4) world-frame transform applied to the moved object
    goal_candidates float32 (T, G, 3) optional: every valid goal centroid of the moved object (NaN
                                      padded); synthetic data only, used for mode coverage
    free_mask       bool (T, N)       optional: object i (ids 0..N-1) had nothing on or in it before
                                      the move (simulator label; the object suggester's target)
    meta            str  optional JSON (generator name/version, settings)

Model-deviation samples (schema ``spot-maniskill-mde/1``), ``<env_id>__mde_seed<seed>.npz``: S
(cloud, action) samples with the predicted and the executed next cloud::

    format, env_id, seed, class_ids, class_names   as above
    start_points/start_ids/start_offsets           cloud before the action (ragged, as above)
    executed_points/executed_ids/executed_offsets  cloud after executing it in the simulator
    moved_id int32 (S,), transform float64 (S, 4, 4)  the action (predicted next cloud = start cloud
                                                   with `transform` applied to `moved_id`'s points)
    deviation float64 (S,)                          raw label (`mde.deviation_label`), unscaled

The held-out split is by episode seed (`split_by_seed`), so no scene is in both sets.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spot_maniskill.cloud import SegmentedCloud

DEMO_FORMAT = "spot-maniskill-demos/1"
MDE_FORMAT = "spot-maniskill-mde/1"


class DataError(ValueError):
    """A demonstration file or directory that cannot be used."""


@dataclass(frozen=True)
class Transition:
    before: SegmentedCloud
    after: SegmentedCloud
    moved_id: int
    transform: np.ndarray  # (4, 4) world frame
    env_id: str
    seed: int
    index: int = 0  # position in its episode
    goal_candidates: np.ndarray | None = None  # (G, 3)
    free_ids: tuple[int, ...] | None = None  # objects free to move before the move (labels)


@dataclass(frozen=True)
class DeviationSample:
    start: SegmentedCloud
    executed: SegmentedCloud
    moved_id: int
    transform: np.ndarray
    deviation: float
    env_id: str
    seed: int

    @property
    def predicted(self) -> SegmentedCloud:
        return self.start.transform_object(self.moved_id, self.transform)


def _ragged(clouds: Sequence[SegmentedCloud]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pts = np.concatenate([c.points for c in clouds]).astype(np.float32)
    ids = np.concatenate([c.object_ids for c in clouds]).astype(np.int32)
    off = np.cumsum([0] + [len(c) for c in clouds]).astype(np.int64)
    return pts, ids, off


def _unragged(pts, ids, off, classes) -> list[SegmentedCloud]:
    return [SegmentedCloud(pts[a:b], ids[a:b], classes) for a, b in zip(off[:-1], off[1:])]


def _classes_arrays(classes: dict[int, str]) -> tuple[np.ndarray, np.ndarray]:
    ids = np.array(sorted(classes), dtype=np.int32)
    return ids, np.array([classes[int(i)] for i in ids])


def episode_path(directory: str | Path, env_id: str, seed: int, kind: str = "demo") -> Path:
    stem = f"{env_id}__seed{seed}" if kind == "demo" else f"{env_id}__mde_seed{seed}"
    return Path(directory) / f"{stem}.npz"


def write_episode(path: str | Path, transitions: Sequence[Transition], meta: dict | None = None) -> Path:
    """Write one episode (all transitions share env_id, seed and classes)."""
    if not transitions:
        raise DataError("an episode needs at least one transition")
    t0 = transitions[0]
    if any(t.seed != t0.seed or t.env_id != t0.env_id for t in transitions):
        raise DataError("all transitions of an episode must share env_id and seed")
    classes = dict(t0.before.classes)
    for t in transitions:
        classes.update(t.before.classes)
        classes.update(t.after.classes)
    bp, bi, bo = _ragged([t.before for t in transitions])
    ap, ai, ao = _ragged([t.after for t in transitions])
    cid, cname = _classes_arrays(classes)
    arrays = dict(
        format=np.array(DEMO_FORMAT),
        env_id=np.array(t0.env_id),
        seed=np.array(int(t0.seed), dtype=np.int64),
        class_ids=cid,
        class_names=cname,
        before_points=bp,
        before_ids=bi,
        before_offsets=bo,
        after_points=ap,
        after_ids=ai,
        after_offsets=ao,
        moved_id=np.array([t.moved_id for t in transitions], dtype=np.int32),
        transform=np.stack([np.asarray(t.transform, dtype=np.float64) for t in transitions]),
        meta=np.array(json.dumps(meta or {})),
    )
    if any(t.goal_candidates is not None for t in transitions):
        G = max(len(t.goal_candidates) for t in transitions if t.goal_candidates is not None)
        gc = np.full((len(transitions), G, 3), np.nan, dtype=np.float32)
        for i, t in enumerate(transitions):
            if t.goal_candidates is not None:
                gc[i, : len(t.goal_candidates)] = t.goal_candidates
        arrays["goal_candidates"] = gc
    if any(t.free_ids is not None for t in transitions):
        if any(t.free_ids is None for t in transitions):
            raise DataError("free_ids must be given for all transitions of an episode or for none")
        n = 1 + max(i for i in cid.tolist() if i >= 0)
        mask = np.zeros((len(transitions), n), dtype=bool)
        for i, t in enumerate(transitions):
            mask[i, list(t.free_ids)] = True
        arrays["free_mask"] = mask
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


def load_episode(path: str | Path) -> list[Transition]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            d = {k: f[k] for k in f.files}
    except Exception as e:  # noqa: BLE001
        raise DataError(f"cannot read demonstration file {path}: {e}") from e
    if str(d.get("format", "")) != DEMO_FORMAT:
        raise DataError(f"{path}: not a {DEMO_FORMAT} file (format={d.get('format')!r})")
    classes = {int(i): str(n) for i, n in zip(d["class_ids"], d["class_names"])}
    before = _unragged(d["before_points"], d["before_ids"], d["before_offsets"], classes)
    after = _unragged(d["after_points"], d["after_ids"], d["after_offsets"], classes)
    gc = d.get("goal_candidates")
    free = d.get("free_mask")
    out = []
    for i, (b, a) in enumerate(zip(before, after)):
        g = None
        if gc is not None:
            g = gc[i][~np.isnan(gc[i]).any(-1)]
        f = tuple(int(j) for j in np.flatnonzero(free[i])) if free is not None else None
        out.append(
            Transition(
                b, a, int(d["moved_id"][i]), d["transform"][i], str(d["env_id"]), int(d["seed"]), i, g, f
            )
        )
    return out


def load_demos(directory: str | Path, env_id: str | None = None) -> list[Transition]:
    """All transitions of all demo episodes in ``directory`` (optionally of one env), seed order."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DataError(f"demonstration directory {directory} does not exist")
    files = sorted(p for p in directory.glob("*__seed*.npz"))
    if env_id is not None:
        files = [p for p in files if p.name.startswith(f"{env_id}__")]
    if not files:
        raise DataError(f"no demonstration files (*__seed*.npz) for env {env_id!r} in {directory}")
    out = [t for p in files for t in load_episode(p)]
    return sorted(out, key=lambda t: (t.seed, t.index))


def write_mde_episode(path: str | Path, samples: Sequence[DeviationSample], meta: dict | None = None) -> Path:
    s0 = samples[0]
    classes = dict(s0.start.classes)
    sp, si, so = _ragged([s.start for s in samples])
    ep, ei, eo = _ragged([s.executed for s in samples])
    cid, cname = _classes_arrays(classes)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path,
        format=np.array(MDE_FORMAT),
        env_id=np.array(s0.env_id),
        seed=np.array(int(s0.seed), dtype=np.int64),
        class_ids=cid,
        class_names=cname,
        start_points=sp,
        start_ids=si,
        start_offsets=so,
        executed_points=ep,
        executed_ids=ei,
        executed_offsets=eo,
        moved_id=np.array([s.moved_id for s in samples], dtype=np.int32),
        transform=np.stack([s.transform for s in samples]).astype(np.float64),
        deviation=np.array([s.deviation for s in samples], dtype=np.float64),
        meta=np.array(json.dumps(meta or {})),
    )
    return path


def load_mde_samples(directory: str | Path, env_id: str | None = None) -> list[DeviationSample]:
    directory = Path(directory)
    files = sorted(directory.glob("*__mde_seed*.npz")) if directory.is_dir() else []
    if env_id is not None:
        files = [p for p in files if p.name.startswith(f"{env_id}__")]
    if not files:
        raise DataError(f"no model-deviation files (*__mde_seed*.npz) for env {env_id!r} in {directory}")
    out = []
    for p in files:
        with np.load(p, allow_pickle=False) as f:
            d = {k: f[k] for k in f.files}
        if str(d["format"]) != MDE_FORMAT:
            raise DataError(f"{p}: not a {MDE_FORMAT} file")
        classes = {int(i): str(n) for i, n in zip(d["class_ids"], d["class_names"])}
        st = _unragged(d["start_points"], d["start_ids"], d["start_offsets"], classes)
        ex = _unragged(d["executed_points"], d["executed_ids"], d["executed_offsets"], classes)
        for i in range(len(st)):
            out.append(
                DeviationSample(
                    st[i],
                    ex[i],
                    int(d["moved_id"][i]),
                    d["transform"][i],
                    float(d["deviation"][i]),
                    str(d["env_id"]),
                    int(d["seed"]),
                )
            )
    return out


def split_by_seed(items: Iterable, val_fraction: float = 0.2, split_seed: int = 0) -> tuple[list, list]:
    """Deterministic train / held-out split of transitions (or samples) by their episode ``seed``.

    Seeds are shuffled with ``split_seed`` and the first ceil(val_fraction * n_seeds) are held out (at
    least one when there are >= 2 seeds)."""
    items = list(items)
    seeds = sorted({it.seed for it in items})
    rng = np.random.default_rng(split_seed)
    perm = rng.permutation(len(seeds))
    n_val = int(np.ceil(val_fraction * len(seeds))) if len(seeds) >= 2 else 0
    held = {seeds[i] for i in perm[:n_val]}
    return [it for it in items if it.seed not in held], [it for it in items if it.seed in held]


def fixed_size_indices(n_have: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of exactly n rows of an n_have-row array: without replacement if possible, else all rows
    plus random repeats."""
    if n_have == 0:
        raise DataError("cannot subsample an empty point set")
    if n_have >= n:
        return np.sort(rng.choice(n_have, size=n, replace=False))
    return np.concatenate([np.arange(n_have), rng.choice(n_have, size=n - n_have, replace=True)])


def fixed_size(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return points[fixed_size_indices(len(points), n, rng)]


def batches(items: Sequence, batch_size: int, rng: np.random.Generator, forever: bool = True):
    """Shuffled batches of items; with ``forever`` a new permutation after each pass."""
    while True:
        perm = rng.permutation(len(items))
        for i in range(0, len(perm) - batch_size + 1 if len(perm) >= batch_size else 1, batch_size):
            yield [items[j] for j in perm[i : i + batch_size]]
        if not forever:
            return
