"""Visual texture for the objects (env option ``textured=True``): a printed speckle of small dots on the
object's surface, visual shapes only (collision, mass and segmentation are unchanged), so that image
trackers find corners that move with the object. Plain single-colour objects show only their outlines."""

from __future__ import annotations

import zlib

import numpy as np
import sapien
import trimesh

DOT_RADIUS = 0.003
DOTS_PER_CM2 = 0.3
"""Over the surface that faces sideways or up (the underside, never seen, gets none)."""
MAX_DOTS = 150
PALETTE = (
    (0.05, 0.05, 0.05, 1.0),
    (0.97, 0.97, 0.95, 1.0),
    (0.95, 0.80, 0.10, 1.0),
    (0.10, 0.20, 0.55, 1.0),
    (0.55, 0.10, 0.10, 1.0),
)


def add_speckle(builder, mesh: trimesh.Trimesh, key: str) -> int:
    """Add dots (visual spheres) on ``mesh``'s surface (in the actor frame), the same for the same ``key``
    (the object's class); returns how many."""
    rng = np.random.default_rng(zlib.crc32(key.encode()))
    seen = mesh.submesh([np.flatnonzero(mesh.face_normals[:, 2] > -0.5)], append=True)
    n = int(min(MAX_DOTS, DOTS_PER_CM2 * seen.area * 1e4))
    points, faces = trimesh.sample.sample_surface(seen, n, seed=int(rng.integers(2**31)))
    mesh = seen
    centres = points - 0.6 * DOT_RADIUS * mesh.face_normals[faces]  # sunk in: a flat-ish dot, not a bead
    colours = rng.integers(len(PALETTE), size=n)
    materials = [sapien.render.RenderMaterial(base_color=list(c), roughness=0.6) for c in PALETTE]
    for p, c in zip(centres, colours):
        builder.add_sphere_visual(pose=sapien.Pose(p=p.tolist()), radius=DOT_RADIUS, material=materials[c])
    return n
