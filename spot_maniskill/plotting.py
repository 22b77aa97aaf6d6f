"""Headless pictures of segmented point clouds (matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from spot_maniskill.cloud import SegmentedCloud  # noqa: E402
from spot_maniskill.tasks.block_stacking.config import BLOCK_COLORS as BLOCK_PALETTE  # noqa: E402

SUPPORT_COLORS = {"table": (0.75, 0.72, 0.70), "shelf": (0.55, 0.45, 0.35)}
BLOCK_COLORS = {name: rgba[:3] for name, rgba in BLOCK_PALETTE.items()}
_CYCLE = plt.get_cmap("tab10")


def object_color(cloud: SegmentedCloud, object_id: int) -> tuple[float, float, float]:
    """Supports and the coloured blocks keep their colour; other objects cycle through tab10 by id."""
    name = cloud.classes.get(object_id, "")
    if object_id < 0:
        return SUPPORT_COLORS.get(name, (0.6, 0.6, 0.6))
    return BLOCK_COLORS.get(name, tuple(_CYCLE(object_id % 10)[:3]))


def plot_cloud(
    ax, cloud: SegmentedCloud, elev: float = 35.0, azim: float = -150.0, title: str = "", margin: float = 0.1
) -> None:
    """Scatter a cloud on a 3D axis, one colour per object, equal axis scales around the movable objects."""
    focus = cloud.points[cloud.object_ids >= 0] if cloud.movable_ids else cloud.points
    shown = np.ones(len(cloud), dtype=bool)
    if len(focus):
        lo, hi = focus.min(0) - margin, focus.max(0) + margin
        c, r = (lo + hi) / 2, float((hi - lo).max()) / 2
        z0 = min(float(lo[2]), 0.0)
        lo, hi = np.array([c[0] - r, c[1] - r, z0]), np.array([c[0] + r, c[1] + r, z0 + 2 * r])
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        shown = np.all((cloud.points >= lo) & (cloud.points <= hi), axis=1)
    for oid in sorted(np.unique(cloud.object_ids)):
        pts = cloud.points[(cloud.object_ids == oid) & shown]
        size = 0.5 if oid < 0 else 2.0
        label = f"{cloud.classes[int(oid)]}#{oid}" if oid >= 0 else cloud.classes[int(oid)]
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=size, color=object_color(cloud, int(oid)), label=label)
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    if title:
        ax.set_title(title, fontsize=9)


def save_cloud_picture(cloud: SegmentedCloud, path: str | Path, title: str = "") -> Path:
    """Two views (oblique and top-down) of a segmented cloud, saved as PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(10, 5))
    ax1 = fig.add_subplot(1, 2, 1, projection="3d")
    plot_cloud(ax1, cloud, title=title or cloud.summary())
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    plot_cloud(ax2, cloud, elev=89.0, azim=-90.0, title="top view")
    ax1.legend(loc="upper left", fontsize=7, markerscale=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
