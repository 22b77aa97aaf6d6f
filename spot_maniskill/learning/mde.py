"""Model deviation estimator (MDE): PointNet++ regressor (cloud, action) -> deviation, and its labels.

Input encoding (SPOT `spot/mde.py`): the movable-object points of the parent cloud (fixed count,
mean-centred on their centroid); per-point feature = displacement (child - parent), non-zero only on
the moved object. Many actions on one cloud are one batch: B copies of the cloud, B feature maps.

Label (SPOT `MDEChamferDistanceDataset`): for every movable object i,
    (CD(pred_next_i, actual_next_i) + eps) / (CD(pred_next_i, start_i) + eps),
summed over objects, with CD the Chamfer distance (the sum of the two directed mean squared
nearest-neighbour distances); then clipped to [clip_min, clip_max] and min-max scaled to [0, 1] (`LabelScaler`). ε / clip per task: `MDELabels`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch
from torch import nn

from spot_maniskill.cloud import SegmentedCloud
from spot_maniskill.geometry import chamfer_distance
from spot_maniskill.learning.data import DeviationSample, fixed_size_indices
from spot_maniskill.learning.pointnet2 import PointNet2, PointNet2Config


@dataclass(frozen=True)
class MDELabels:
    """ε of the raw label and its clipping before min-max scaling (a task's `TaskDefinition.mde_labels`).
    The paper uses ε 1 and clip 3.2 for blocks, ε 0.01 and clip 5000 for bussing."""

    eps: float = 1e-4
    clip_min: float | None = None
    clip_max: float | None = 50.0
    objects: int | None = None
    """The object count the clip bounds are set for (`per_object` divides them by it)."""
    reduction: str = "sum"
    """``sum`` over objects (the paper's label), or ``mean``: the sum divided by the sample's movable
    objects, so that the label of a move does not grow with the object count (mixed-count data). On a
    fixed count the two differ by a constant factor, which min-max scaling removes."""

    def per_object(self) -> MDELabels:
        """These labels averaged over objects, the clip bounds divided by `objects`."""
        if self.objects is None:
            raise ValueError(
                "per-object labels need MDELabels.objects (the count the clip bounds are set for)"
            )
        per = lambda c: None if c is None else c / self.objects  # noqa: E731
        return replace(self, clip_min=per(self.clip_min), clip_max=per(self.clip_max), reduction="mean")

    def reduce(self, sample: DeviationSample) -> DeviationSample:
        """``sample`` with its raw summed label reduced as `reduction` says."""
        if self.reduction == "sum":
            return sample
        n = len(set(sample.start.movable_ids) | set(sample.executed.movable_ids))
        return replace(sample, deviation=sample.deviation / max(n, 1))


SYNTHETIC_LABELS = MDELabels()
"""For the synthetic toy data and any env without a task definition: CDs are squared metres, so ε 1 would
hide everything."""


def mde_labels_for(env_id: str) -> MDELabels:
    """The task definition's label parameters, or `SYNTHETIC_LABELS` for an env that has none."""
    from spot_maniskill.task import UnknownEnvError, get_task

    try:
        labels = get_task(env_id).mde_labels
    except UnknownEnvError:
        return SYNTHETIC_LABELS
    return labels or SYNTHETIC_LABELS


def deviation_label(
    predicted: SegmentedCloud, actual: SegmentedCloud, start: SegmentedCloud, eps: float
) -> float:
    """Raw (unscaled) deviation: sum over movable objects of (CD(pred, actual) + eps) / (CD(pred, start) + eps),
    CD the sum of the two directed mean squared nearest-neighbour distances (`chamfer_distance`, float64);
    the CD of an object with no points in one of the two clouds is 0."""

    def cd(x: np.ndarray, y: np.ndarray) -> float:
        if len(x) == 0 or len(y) == 0:
            return 0.0
        return chamfer_distance(x, y, squared=True, reduction="sum", dtype=np.float64)

    total = 0.0
    for oid in sorted(set(predicted.movable_ids) | set(actual.movable_ids)):
        p, a, s = predicted.object_points(oid), actual.object_points(oid), start.object_points(oid)
        total += (cd(p, a) + eps) / (cd(p, s) + eps)
    return total


def labelled_sample(
    start: SegmentedCloud,
    executed: SegmentedCloud,
    moved_id: int,
    transform: np.ndarray,
    eps: float,
    env_id: str,
    seed: int,
) -> DeviationSample:
    """The model-deviation sample of moving ``moved_id`` by ``transform`` from ``start``, with the
    `deviation_label` of the prediction (``start`` with the move applied) against ``executed``."""
    T = np.asarray(transform, dtype=np.float64)
    label = deviation_label(start.transform_object(moved_id, T), executed, start, eps)
    return DeviationSample(start, executed, int(moved_id), T, label, env_id, seed)


@dataclass
class LabelScaler:
    """Clip to [clip_min, clip_max] then min-max scale to [0, 1]; fitted on training labels."""

    clip_min: float | None = None
    clip_max: float | None = None
    lo: float = 0.0
    hi: float = 1.0

    def clip(self, y: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(y, dtype=np.float64), self.clip_min, self.clip_max)

    def fit(self, y) -> LabelScaler:
        c = self.clip(y)
        self.lo, self.hi = float(c.min()), float(max(c.max(), c.min() + 1e-12))
        return self

    def transform(self, y) -> np.ndarray:
        return (self.clip(y) - self.lo) / (self.hi - self.lo)

    def inverse(self, s) -> np.ndarray:
        return np.asarray(s) * (self.hi - self.lo) + self.lo


@dataclass
class MDEConfig:
    n_points: int = 512
    """Movable-object points per input (the paper: 1024; 512 halves the cost of a call)."""
    encoder: PointNet2Config = field(default_factory=lambda: PointNet2Config(in_dim=3))
    hidden: tuple[int, ...] = (256, 128)
    displacement_scale: float = 10.0  # metres -> decimetres so features are O(1)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MDEConfig:
        d = dict(d)
        d["encoder"] = PointNet2Config(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in d["encoder"].items()}
        )
        d["hidden"] = tuple(d["hidden"])
        return cls(**d)


class MDE(nn.Module):
    def __init__(self, cfg: MDEConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or MDEConfig()
        self.encoder = PointNet2(cfg.encoder)
        dims = [cfg.encoder.out_dim, *cfg.hidden]
        layers = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.head = nn.Sequential(*layers, nn.Linear(dims[-1], 1))

    def forward(self, xyz: torch.Tensor, disp: torch.Tensor) -> torch.Tensor:
        """xyz (B, N, 3) centred object points, disp (B, N, 3) displacements -> (B,) deviation."""
        return self.head(self.encoder(xyz, disp * self.cfg.displacement_scale)).squeeze(-1)

    def encode_inputs(
        self, cloud: SegmentedCloud, actions: list[tuple[int, np.ndarray]], rng: np.random.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One cloud, B actions (object_id, 4x4) -> (xyz (B, N, 3), disp (B, N, 3)); one subsample shared."""
        objects = cloud.without_supports()
        idx = fixed_size_indices(len(objects), self.cfg.n_points, rng)
        pts = objects.points[idx].astype(np.float64)
        ids = objects.object_ids[idx]
        centred = (pts - pts.mean(0)).astype(np.float32)
        disp = np.zeros((len(actions), len(pts), 3), dtype=np.float32)
        for b, (oid, T) in enumerate(actions):
            m = ids == oid
            disp[b, m] = pts[m] @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3] - pts[m]
        xyz = torch.from_numpy(centred).unsqueeze(0).expand(len(actions), -1, -1)
        return xyz, torch.from_numpy(disp)

    @torch.no_grad()
    def predict(
        self, cloud: SegmentedCloud, actions: list[tuple[int, np.ndarray]], seed: int = 0
    ) -> np.ndarray:
        """(B,) predicted (scaled) deviations, all actions in one forward pass."""
        self.eval()
        if not actions:
            return np.zeros(0)
        xyz, disp = self.encode_inputs(cloud, actions, np.random.default_rng(seed))
        return self(xyz, disp).numpy().astype(np.float64)
