"""The picture of an extracted episode: tracks drawn on a camera frame, and each object's speed over time
with the moves the extraction detected."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spot_maniskill.video.extract import Analysis, Episode

COLOURS = ("tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink")


def episode_figure(ep: Episode, analysis: Analysis, path: Path, camera: str | None = None) -> Path:
    """Left: the frame before the first move in ``camera`` (default: the rig's first), with every object's
    tracks over the episode (each track's path). Right: speed per object (m/s) against time, the detected
    moves shaded (hatched where dropped)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt

    uid = camera or ep.rig.cameras[0].uid
    frame = analysis.moves[0].movement.before if analysis.moves else 0
    fig, (ax_img, ax_speed) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1, 1.6]})
    ax_img.imshow(ep.gray[uid][frame], cmap="gray")
    for oid in sorted(ep.objects):
        colour = COLOURS[oid % len(COLOURS)]
        uv = analysis.tracks[oid][uid].uv
        for row in uv[:: max(1, len(uv) // 40)]:  # at most ~40 tracks per object
            ok = ~np.isnan(row[:, 0])
            if ok.sum() >= 2:
                ax_img.plot(row[ok, 0], row[ok, 1], "-", color=colour, lw=0.7, alpha=0.8)
    ax_img.set_title(f"{uid}, frame {frame}: tracks")
    ax_img.axis("off")
    t = np.arange(ep.n_frames) / ep.rig.fps
    for oid, speed in analysis.speed.items():
        colour = COLOURS[oid % len(COLOURS)]
        ax_speed.plot(t, speed, color=colour, lw=1, label=f"{ep.objects[oid]} #{oid}")
    for m in analysis.moves:
        colour = mcolors.to_rgba(COLOURS[m.object_id % len(COLOURS)], 0.18)
        ax_speed.axvspan(
            m.movement.before / ep.rig.fps,
            m.movement.after / ep.rig.fps,
            color=colour,
            hatch="//" if m.dropped else None,
        )
    ax_speed.set_xlabel("time (s)")
    ax_speed.set_ylabel("speed (m/s)")
    ax_speed.set_title("object speed from the tracks; detected moves shaded")
    ax_speed.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
