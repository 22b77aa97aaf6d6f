"""2D point tracks per object with OpenCV's pyramidal Lucas-Kanade, checked forward-backward.

Each object's tracks start on Shi-Tomasi corners inside its mask; every frame they are tracked to the
next frame and back, and kept only if they come back within ``fb_max_px`` of where they started and land
inside the object's (slightly dilated) mask there. When fewer than ``reseed_below`` are left, new corners
are seeded inside the mask, away from the surviving tracks. A track is one id with a position per frame
(NaN where it does not exist), so tracks that survive a whole movement give point correspondences between
the frames before and after it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class TrackConfig:
    max_corners: int = 60
    quality: float = 0.01
    min_distance_px: int = 4
    window_px: int = 15
    pyramid_levels: int = 3
    fb_max_px: float = 1.0
    """Forward-backward error (pixels) beyond which a track is dropped."""
    reseed_below: int = 20
    mask_dilate_px: int = 2


@dataclass
class Tracks:
    """Tracks of one object in one camera: ``uv`` (N tracks, T frames, 2), NaN where a track is absent."""

    uv: np.ndarray

    @property
    def n_tracks(self) -> int:
        return self.uv.shape[0]

    def alive(self, frame: int) -> np.ndarray:
        return ~np.isnan(self.uv[:, frame, 0])

    def spanning(self, a: int, b: int) -> np.ndarray:
        """Indices of the tracks present in every frame from ``a`` to ``b``."""
        return np.flatnonzero(np.all(~np.isnan(self.uv[:, a : b + 1, 0]), axis=1))


_LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


def _seed(gray: np.ndarray, mask: np.ndarray, existing: np.ndarray, config: TrackConfig) -> np.ndarray:
    m = mask.astype(np.uint8) * 255
    for u, v in np.rint(existing).astype(int):
        cv2.circle(m, (int(u), int(v)), config.min_distance_px, 0, -1)
    pts = cv2.goodFeaturesToTrack(
        gray, config.max_corners, config.quality, config.min_distance_px, mask=m, blockSize=5
    )
    return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2).astype(np.float32)


def track_object(gray: list[np.ndarray], masks: np.ndarray, config: TrackConfig = TrackConfig()) -> Tracks:
    """Tracks of one object through ``gray`` (T images, uint8) with its ``masks`` (T, H, W bool)."""
    n_frames = len(gray)
    h, w = gray[0].shape
    kernel = np.ones((2 * config.mask_dilate_px + 1,) * 2, np.uint8)
    lk = dict(
        winSize=(config.window_px, config.window_px), maxLevel=config.pyramid_levels, criteria=_LK_CRITERIA
    )
    rows: list[np.ndarray] = []  # one (T, 2) row per track
    active_ids: list[int] = []
    active = np.zeros((0, 2), np.float32)

    def start(frame: int, pts: np.ndarray) -> None:
        for p in pts:
            row = np.full((n_frames, 2), np.nan, np.float32)
            row[frame] = p
            rows.append(row)
            active_ids.append(len(rows) - 1)

    start(0, _seed(gray[0], masks[0], active, config))
    active = np.array([rows[i][0] for i in active_ids], np.float32).reshape(-1, 2)
    for t in range(1, n_frames):
        if len(active):
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(gray[t - 1], gray[t], active.reshape(-1, 1, 2), None, **lk)
            back, st_b, _ = cv2.calcOpticalFlowPyrLK(gray[t], gray[t - 1], nxt, None, **lk)
            nxt, back = nxt.reshape(-1, 2), back.reshape(-1, 2)
            fb = np.linalg.norm(back - active, axis=1)
            ok = (st.ravel() == 1) & (st_b.ravel() == 1) & (fb < config.fb_max_px)
            inside = (nxt[:, 0] >= 0) & (nxt[:, 0] < w) & (nxt[:, 1] >= 0) & (nxt[:, 1] < h)
            ok &= inside
            dilated = cv2.dilate(masks[t].astype(np.uint8), kernel) > 0
            uv = np.clip(np.rint(nxt), 0, [w - 1, h - 1]).astype(int)
            ok &= dilated[uv[:, 1], uv[:, 0]]
            kept = [i for i, k in zip(active_ids, ok) if k]
            for i, p in zip(kept, nxt[ok]):
                rows[i][t] = p
            active_ids[:] = kept
            active = nxt[ok].astype(np.float32)
        else:
            active_ids[:] = []
        if len(active) < config.reseed_below and masks[t].any():
            start(t, _seed(gray[t], masks[t], active, config))
            active = np.array([rows[i][t] for i in active_ids], np.float32).reshape(-1, 2)
    uv = np.stack(rows) if rows else np.zeros((0, n_frames, 2), np.float32)
    return Tracks(uv)
