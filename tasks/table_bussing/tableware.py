"""Procedural tableware (plates, bowls, cups) for table bussing: revolved profiles with a vertical lip that
the Panda can pinch, and collision made of convex pieces baked once into ``assets/meshes/tableware/``.

Every dish has the same profile family (r = radius, z = height above the dish's foot)::

          R-t  R
    h      +---+          lip: vertical, ``lip_height`` tall, ``wall_thickness`` thick
           |   |
    h-L    |   +          flare: straight from the foot edge (base_radius, 0) to (R, h-L), offset
           |  /                  inwards by ``wall_thickness`` for the inner surface
    ft  +--+ /            floor: ``floor_thickness`` thick, up to the inner flare
    0   +---+
        0   base_radius

Collision (convex pieces, because non-convex meshes fall through the table on dynamic actors) is one floor
disc plus, per angular wedge, the convex hull of the flare's and of the lip's cross-section swept over the
wedge: ``1 + 2 * n_wedges`` convex pieces, each written as its own ``.obj``. A rim grasp should pinch the
centre of a wedge (`wedge_centre_angles`), never a seam.

Actor frames have their origin at the bounding-box centre (the axis, half the height up), so a dish resting
upright on the table has z = height / 2, and ``size`` in a scene file is ``(2R, 2R, h)``.

The column model (`column_bottom`, `column_top`) describes each upright dish as one material interval per
vertical line at radius r; it gives exact-enough rest heights for stacking and an intersection test for
nested objects whose bounding boxes overlap.

Re-bake the meshes after changing a spec: ``python -m spot_maniskill.tasks.table_bussing.tableware``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import sapien
import trimesh
from mani_skill.utils.structs.actor import Actor

import spot_maniskill.assets
from spot_maniskill.tasks.texture import add_speckle

MESH_SUBDIR = ("meshes", "tableware")
SPEC_FILE = "spec.json"
VISUAL_FILE = "visual.obj"
VISUAL_SECTIONS = 64
"""Angular resolution of the (smooth) visual mesh."""


@dataclass(frozen=True)
class TablewareSpec:
    """Dimensions (metres) and physical properties of one tableware class."""

    name: str
    outer_radius: float
    """R: outer radius of the vertical lip (the widest point)."""
    base_radius: float
    """Radius of the flat foot the dish stands on."""
    height: float
    wall_thickness: float
    lip_height: float
    floor_thickness: float
    color: tuple[float, float, float, float]
    n_wedges: int = 16
    density: float = 600.0
    """kg/m^3: light (melamine-like) tableware, plate 165 g, bowl 107 g, cup 47 g. The stock Panda's PD
    gripper squeezes a 4 mm lip with only ~12 N, which cannot hold a ceramic-weight (density 2000, 550 g)
    plate pinched at one rim point 11 cm from its centre: it swings down 38 deg and drags across the
    table; at 600-700 it tilts <= 9 deg and lands within 3 mm."""
    static_friction: float = 0.8
    dynamic_friction: float = 0.6
    max_depenetration_velocity: float = 1.0
    """m/s, PhysX's cap on how fast contacts push the dish out of a penetration (unlimited by default). A rim
    pinch on a seam between two wedge hulls throws a bowl 2.6-2.8 m off the table on closing; with 1 m/s
    every pinch of a sweep over the wedge (seam, 5 %, 10 %, 25 %, centre, 95 %) holds and places the bowl
    within 3 mm. 0.3 m/s is too low: the lip slips out of the fingers even at a wedge centre."""

    @property
    def size(self) -> tuple[float, float, float]:
        """Full bounding-box extent in the object frame."""
        return (2 * self.outer_radius, 2 * self.outer_radius, self.height)

    @property
    def inner_lip_radius(self) -> float:
        return self.outer_radius - self.wall_thickness

    @property
    def rim_grasp_radius(self) -> float:
        """Middle of the lip wall: where the fingers should centre."""
        return self.outer_radius - self.wall_thickness / 2

    @property
    def flare_top(self) -> float:
        """Height of the flare/lip junction on the outer surface."""
        return self.height - self.lip_height

    def inner_flare(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """End points (r, z) of the inner flare surface: on the floor top and on the inner lip wall."""
        d = np.array([self.outer_radius - self.base_radius, self.flare_top])
        d /= np.linalg.norm(d)
        n = np.array([-d[1], d[0]])  # into the dish (smaller r, larger z)
        p0 = np.array([self.base_radius, 0.0]) + self.wall_thickness * n
        s_floor = (self.floor_thickness - p0[1]) / d[1]
        s_lip = (self.inner_lip_radius - p0[0]) / d[0]
        floor_pt, lip_pt = p0 + s_floor * d, p0 + s_lip * d
        return (float(floor_pt[0]), float(floor_pt[1])), (float(lip_pt[0]), float(lip_pt[1]))

    def validate(self) -> None:
        (r_if, _), (_, z_il) = self.inner_flare()
        checks = {
            "base_radius < outer_radius - wall_thickness": self.base_radius < self.inner_lip_radius,
            "lip_height < height - floor_thickness": self.lip_height < self.height - self.floor_thickness,
            "inner flare meets the lip below the rim": z_il < self.height,
            "inner floor radius > 0": r_if > 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"tableware {self.name!r}: inconsistent dimensions ({'; '.join(bad)})")


PLATE = TablewareSpec(
    "plate",
    outer_radius=0.11,
    base_radius=0.09,
    height=0.03,
    wall_thickness=0.005,
    lip_height=0.02,
    floor_thickness=0.006,
    color=(0.93, 0.92, 0.87, 1.0),
)
BOWL = TablewareSpec(
    "bowl",
    outer_radius=0.075,
    base_radius=0.045,
    height=0.065,
    wall_thickness=0.005,
    lip_height=0.025,
    floor_thickness=0.006,
    color=(0.30, 0.50, 0.75, 1.0),
)
CUP = TablewareSpec(
    "cup",
    outer_radius=0.038,
    base_radius=0.026,
    height=0.085,
    wall_thickness=0.004,
    lip_height=0.025,
    floor_thickness=0.006,
    color=(0.85, 0.35, 0.25, 1.0),
)
TABLEWARE: dict[str, TablewareSpec] = {s.name: s for s in (PLATE, BOWL, CUP)}


# --- profile geometry -------------------------------------------------------------------------------
def cross_sections(spec: TablewareSpec) -> dict[str, np.ndarray]:
    """Convex (r, z) polygons, z from the foot: ``floor``, ``flare`` and ``lip``; their union is the profile."""
    spec.validate()
    (r_if, ft), (r_il, z_il) = spec.inner_flare()
    R, b, h = spec.outer_radius, spec.base_radius, spec.height
    floor = np.array([(0.0, 0.0), (b, 0.0), (max(b, r_if), ft), (0.0, ft)])
    flare = np.array([(b, 0.0), (R, spec.flare_top), (r_il, z_il), (r_if, ft)])
    lip = np.array([(r_il, spec.flare_top), (R, spec.flare_top), (R, h), (r_il, h)])
    return {"floor": floor, "flare": flare, "lip": lip}


def outer_profile(spec: TablewareSpec) -> np.ndarray:
    """Closed (r, z) outline from the axis at the foot to the axis at the floor top (for `revolve`)."""
    (r_if, ft), (r_il, z_il) = spec.inner_flare()
    R, b, h = spec.outer_radius, spec.base_radius, spec.height
    return np.array(
        [(0.0, 0.0), (b, 0.0), (R, spec.flare_top), (R, h), (r_il, h), (r_il, z_il), (r_if, ft), (0.0, ft)]
    )


def wedge_centre_angles(spec: TablewareSpec) -> np.ndarray:
    """Object-frame yaw angles of the wedge centres (where a rim grasp should go)."""
    return (np.arange(spec.n_wedges) + 0.5) * 2 * np.pi / spec.n_wedges


def _sweep(section: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """3-D points of an (r, z) polygon placed at each angle."""
    r, z = section[:, 0], section[:, 1]
    return np.concatenate([np.stack([r * np.cos(a), r * np.sin(a), z], axis=1) for a in angles])


def collision_pieces(spec: TablewareSpec) -> list[trimesh.Trimesh]:
    """Convex hulls in the object frame (origin at the bounding-box centre): floor disc, then per wedge
    the flare piece and the lip piece. Each wedge hull uses the wedge's two edge angles and its centre
    angle, so the outer surface follows the circle closely."""
    sec = cross_sections(spec)
    offset = np.array([0.0, 0.0, -spec.height / 2])
    disc_angles = np.arange(2 * spec.n_wedges) * np.pi / spec.n_wedges
    pieces = [trimesh.convex.convex_hull(_sweep(sec["floor"], disc_angles) + offset)]
    step = 2 * np.pi / spec.n_wedges
    for k in range(spec.n_wedges):
        angles = np.array([k * step, (k + 0.5) * step, (k + 1) * step])
        for name in ("flare", "lip"):
            pieces.append(trimesh.convex.convex_hull(_sweep(sec[name], angles) + offset))
    return pieces


def visual_mesh(spec: TablewareSpec) -> trimesh.Trimesh:
    """Smooth revolved solid in the object frame."""
    mesh = trimesh.creation.revolve(outer_profile(spec), sections=VISUAL_SECTIONS)
    if mesh.volume < 0:
        mesh.invert()
    mesh.apply_translation([0.0, 0.0, -spec.height / 2])
    return mesh


def surface_points(spec: TablewareSpec, foot, n: int = 2000, seed: int = 0) -> np.ndarray:
    """Points sampled on the whole surface (inside, outside and foot) of the smooth visual mesh of an upright
    dish whose foot centre is at ``foot``, (N, 3)."""
    pts, _ = trimesh.sample.sample_surface(visual_mesh(spec), n, seed=seed)
    return np.asarray(pts) + np.asarray(foot, dtype=np.float64) + [0.0, 0.0, spec.height / 2]


def mass(spec: TablewareSpec) -> float:
    """Mass (kg) of the revolved solid at the spec's density."""
    return float(visual_mesh(spec).volume * spec.density)


# --- column model --------------------------------------------------------------------------------------
def column_bottom(spec: TablewareSpec, r: np.ndarray) -> np.ndarray:
    """Lowest material height (above the foot) on the vertical line at radius r; +inf outside the dish."""
    r = np.asarray(r, dtype=np.float64)
    flare = spec.flare_top * (r - spec.base_radius) / (spec.outer_radius - spec.base_radius)
    z = np.where(r <= spec.base_radius, 0.0, flare)
    return np.where(r <= spec.outer_radius, z, np.inf)


def column_top(spec: TablewareSpec, r: np.ndarray, conservative: bool = True) -> np.ndarray:
    """Highest material height (above the foot) at radius r; -inf outside the dish.

    With ``conservative`` the inner surfaces are moved inwards by the wedge chords (cos(pi / n)), which is
    how far the collision hulls reach into the dish at a wedge's centre."""
    r = np.asarray(r, dtype=np.float64)
    (r_if, ft), (r_il, z_il) = spec.inner_flare()
    rr = r / np.cos(np.pi / spec.n_wedges) if conservative else r
    flare = ft + (z_il - ft) * (rr - r_if) / (r_il - r_if)
    z = np.where(rr <= r_if, ft, np.where(rr < r_il, flare, spec.height))
    return np.where(r <= spec.outer_radius, z, -np.inf)


def _disc_samples(radius: float, n_r: int = 48, n_a: int = 48) -> np.ndarray:
    """(N, 2) xy offsets covering a disc (polar grid including the centre and the edge)."""
    rs = np.linspace(0.0, radius, n_r)[1:]
    a = np.arange(n_a) * 2 * np.pi / n_a
    pts = (rs[:, None, None] * np.stack([np.cos(a), np.sin(a)], -1)[None]).reshape(-1, 2)
    return np.concatenate([np.zeros((1, 2)), pts])


def rest_offset(upper: TablewareSpec, lower: TablewareSpec, dxy: np.ndarray | None = None) -> float:
    """Height of ``upper``'s foot above ``lower``'s foot when it rests on/in ``lower`` (both upright,
    upper's axis displaced by ``dxy`` from lower's); -inf when their footprints do not touch."""
    if dxy is None or np.allclose(dxy, 0.0):
        (r_if, _), (r_il, _) = lower.inner_flare()
        c = np.cos(np.pi / lower.n_wedges)
        breaks = [r_if * c, r_il * c, upper.base_radius, lower.inner_lip_radius, lower.base_radius]
        r = np.unique(np.concatenate([np.linspace(0.0, upper.outer_radius, 400), breaks]))
        r = r[r <= min(upper.outer_radius, lower.outer_radius)]
        return float(np.max(column_top(lower, r) - column_bottom(upper, r)))
    p = _disc_samples(upper.outer_radius)
    r_up = np.linalg.norm(p, axis=1)
    r_lo = np.linalg.norm(p + np.asarray(dxy, dtype=np.float64)[None], axis=1)
    gap = column_top(lower, r_lo) - column_bottom(upper, r_up)
    return float(np.max(gap))


def columns_intersect(
    a: TablewareSpec, a_xyz: np.ndarray, b: TablewareSpec, b_xyz: np.ndarray, slack: float = 0.002
) -> bool:
    """Whether two upright dishes (foot-centre positions given) interpenetrate by more than ``slack``."""
    a_xyz, b_xyz = np.asarray(a_xyz, dtype=np.float64), np.asarray(b_xyz, dtype=np.float64)
    d = np.linalg.norm(a_xyz[:2] - b_xyz[:2])
    if d >= a.outer_radius + b.outer_radius:
        return False
    p = _disc_samples(a.outer_radius)
    r_a = np.linalg.norm(p, axis=1)
    r_b = np.linalg.norm(p + (a_xyz[:2] - b_xyz[:2])[None], axis=1)
    lo = np.maximum(a_xyz[2] + column_bottom(a, r_a), b_xyz[2] + column_bottom(b, r_b))
    hi = np.minimum(a_xyz[2] + column_top(a, r_a, False), b_xyz[2] + column_top(b, r_b, False))
    return bool(np.any(hi - lo > slack))


# --- assets ---------------------------------------------------------------------------------------------
def mesh_root() -> Path:
    return Path(spot_maniskill.assets.__file__).parent.joinpath(*MESH_SUBDIR)


def _spec_record(spec: TablewareSpec) -> dict:
    return {
        k: v
        for k, v in asdict(spec).items()
        if k not in ("color", "density", "static_friction", "dynamic_friction", "max_depenetration_velocity")
    }


def bake(spec: TablewareSpec, root: Path | None = None) -> Path:
    """Write ``<root>/<name>/{visual.obj, collision_NN.obj, spec.json}``; returns the class folder."""
    out = (root or mesh_root()) / spec.name
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("collision_*.obj"):
        old.unlink()
    visual_mesh(spec).export(out / VISUAL_FILE)
    for i, piece in enumerate(collision_pieces(spec)):
        piece.export(out / f"collision_{i:02d}.obj")
    (out / SPEC_FILE).write_text(json.dumps(_spec_record(spec), indent=1) + "\n")
    return out


def mesh_files(spec: TablewareSpec, root: Path | None = None) -> tuple[Path, list[Path]]:
    """The baked visual and collision files; raises if they are missing or baked from other dimensions."""
    folder = (root or mesh_root()) / spec.name
    spec_file = folder / SPEC_FILE
    hint = "re-bake with `python -m spot_maniskill.tasks.tableware`"
    if not spec_file.is_file():
        raise FileNotFoundError(f"no baked meshes for {spec.name!r} in {folder}; {hint}")
    if json.loads(spec_file.read_text()) != json.loads(json.dumps(_spec_record(spec))):
        raise RuntimeError(f"baked meshes in {folder} do not match the {spec.name!r} spec; {hint}")
    pieces = sorted(folder.glob("collision_*.obj"))
    if len(pieces) != 1 + 2 * spec.n_wedges:
        raise RuntimeError(
            f"{folder}: expected {1 + 2 * spec.n_wedges} collision pieces, found {len(pieces)}; {hint}"
        )
    return folder / VISUAL_FILE, pieces


def build_tableware(
    scene, spec: TablewareSpec, name: str, initial_pose: sapien.Pose, textured: bool = False
) -> Actor:
    """A dynamic ManiSkill actor from the baked meshes (one convex shape per piece); ``textured``: with a
    printed speckle (`tasks.texture`)."""
    visual, pieces = mesh_files(spec)
    builder = scene.create_actor_builder()
    material = sapien.physx.PhysxMaterial(spec.static_friction, spec.dynamic_friction, 0.0)
    for piece in pieces:
        builder.add_convex_collision_from_file(str(piece), material=material, density=spec.density)
    builder.add_visual_from_file(
        str(visual), material=sapien.render.RenderMaterial(base_color=list(spec.color), roughness=0.4)
    )
    if textured:
        add_speckle(builder, trimesh.load(str(visual), force="mesh"), spec.name)
    builder.initial_pose = initial_pose
    actor = builder.build(name=name)
    for obj in actor._objs:
        obj.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).set_max_depenetration_velocity(
            spec.max_depenetration_velocity
        )
    return actor


def main() -> None:
    for spec in TABLEWARE.values():
        folder = bake(spec)
        size = sum(f.stat().st_size for f in folder.iterdir())
        print(f"{spec.name}: {folder} ({size / 1024:.0f} KB, mass {mass(spec) * 1000:.0f} g)")


if __name__ == "__main__":
    main()
