"""Object shapes beyond boxes: cylinders, capsules, ellipsoids, convex meshes and two-part L / T
objects, made from a box size so the scene generators can draw them where they draw boxes.

Every shape is built in its body frame with z up at rest and its oriented bounding box (OBB)
centred on the body origin: ``ObjectSpec.half_size`` stays the OBB's half extents, so whatever
reads boxes (placement, the full state, point speeds) reads the shape's bounding box. The
parts (``ObjectSpec.parts``) are what MuJoCo collides, renders and ray casts; an object without
parts is the plain box of ``half_size``.

Families (``SHAPES``): ``box``; ``cylinder`` (standing, radius the box's half-width; or lying
along x, radius its half-height, at most half its length); ``capsule`` (lying along x, at least
2.5 times as long as thick); ``ellipsoid`` (semi-axes the box's half extents, the shortest
vertical and at most 0.7 of the middle one, so it rests rather than rolls; a 62-vertex convex
mesh, since MuJoCo's ellipsoid primitive never comes to rest on a box); ``convex`` (the convex hull of a base
polygon on the table and a smaller top, an irregular household solid that rests on its base);
``L`` and ``T`` (two boxes of one height, a bracket and a tee). Two-part families are never the
target (``SINGLE_PART``): the target is one geom, which its colour mask and ray casts rely on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SHAPES = ("box", "cylinder", "capsule", "ellipsoid", "convex", "L", "T")
SINGLE_PART = ("box", "cylinder", "capsule", "ellipsoid", "convex")
# Shapes that can roll get rolling friction (condim 6, MuJoCo's default 0.1 mm: a rolling
# resistance of 0.5-2 % at these radii, hard plastic on wood), so a pushed cylinder rolls and
# stops as a real one does and a rocking ellipsoid comes to rest. Their priority equals the
# randomised table's (hardware.sim.randomize.apply_contact), so their table contact takes the
# larger friction of the two and their rolling friction.
ROLLING = ("cylinder", "capsule", "ellipsoid")  # a faceted ellipsoid still rocks
MIN_HALF = 0.004  # m: no part thinner than this (the finger is 5 mm in radius)
_LIE = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)  # body z onto body x


def _sphere_points(rings: int = 6, per_ring: int = 12) -> np.ndarray:
    """Points on the unit sphere: the poles and ``rings - 1`` rings of ``per_ring``."""
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, per_ring + 1)[:-1]
    ring = [[np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)] for t in th for p in ph]
    return np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], *ring])


# An ellipsoid is the convex hull of these points scaled by its semi-axes: MuJoCo's own
# ellipsoid touches a box at one wandering point and never comes to rest on the table.
_SPHERE = _sphere_points()


@dataclass(frozen=True)
class Shape:
    """A drawn shape: its family, OBB half extents (body frame) and parts, each a dict with
    ``type`` (a MuJoCo geom type), ``pos`` and ``quat`` (body frame) and ``size`` (MuJoCo's
    size of that type) or, for ``mesh``, ``vertices`` (N x 3, body frame)."""

    family: str
    half_size: tuple[float, float, float]
    parts: tuple[dict, ...]


def _box_part(half, pos=(0.0, 0.0, 0.0)) -> dict:
    return {"type": "box", "size": [float(v) for v in half], "pos": [float(v) for v in pos], "quat": [1.0, 0, 0, 0]}


def make_shape(family: str, half, rng: np.random.Generator) -> Shape:
    """The shape of ``family`` that fits the box of half extents ``half`` (a >= b, c the
    half-height), with its own random details from ``rng``."""
    a, b, c = (max(float(v), MIN_HALF) for v in half)
    if family == "box":
        return Shape("box", (a, b, c), ())
    if family == "cylinder":
        if rng.random() < 0.5:  # standing, a can or a cup
            return Shape("cylinder", (b, b, c), ({"type": "cylinder", "size": [b, c], "pos": [0.0, 0, 0],
                                                   "quat": [1.0, 0, 0, 0]},))
        r = max(min(c, a / 2), MIN_HALF)  # lying, a pen or a rolling pin: longer than wide
        return Shape("cylinder", (a, r, r), ({"type": "cylinder", "size": [r, a], "pos": [0.0, 0, 0],
                                               "quat": list(_LIE)},))
    if family == "capsule":  # lying, at least 2.5 times as long as thick
        r = max(min(c, a / 2.5), MIN_HALF)
        a = max(a, 2.5 * r)
        return Shape("capsule", (a, r, r), ({"type": "capsule", "size": [r, a - r], "pos": [0.0, 0, 0],
                                              "quat": list(_LIE)},))
    if family == "ellipsoid":  # the shortest axis upright, clearly shorter: it rests, not rolls
        x, y, z = sorted((a, b, c), reverse=True)
        z = max(min(z, 0.7 * y), MIN_HALF)
        v = np.round(_SPHERE * (x, y, z), 6)
        return Shape("ellipsoid", (x, y, z), ({"type": "mesh", "vertices": v.tolist(), "pos": [0.0, 0, 0],
                                                "quat": [1.0, 0, 0, 0]},))
    if family == "convex":
        return _convex(a, b, c, rng)
    if family in ("L", "T"):
        t = float(np.clip(rng.uniform(0.35, 0.6) * b, MIN_HALF, b / 2))
        if family == "L":  # an arm along x on the -y edge, one along y on the -x edge
            parts = (_box_part((a, t, c), (0.0, -b + t, 0.0)), _box_part((t, b - t, c), (-a + t, t, 0.0)))
        else:  # a bar along x on the +y edge, the stem down to the -y edge
            parts = (_box_part((a, t, c), (0.0, b - t, 0.0)), _box_part((t, b - t, c), (0.0, -t, 0.0)))
        return Shape(family, (a, b, c), parts)
    raise ValueError(f"unknown shape family {family!r}; choose one of {', '.join(SHAPES)}")


def _convex(a: float, b: float, c: float, rng: np.random.Generator) -> Shape:
    """A base polygon on z = -c within the ellipse (a, b), a smaller top polygon up to z = c;
    the vertices are shifted so the bounding box is centred on the origin."""
    nb, nt = int(rng.integers(5, 9)), int(rng.integers(3, 7))
    ang_b = np.sort(rng.uniform(0, 2 * np.pi, nb))
    rb = rng.uniform(0.8, 1.0, nb)
    base = np.stack([a * rb * np.cos(ang_b), b * rb * np.sin(ang_b), np.full(nb, -c)], axis=1)
    ang_t = rng.uniform(0, 2 * np.pi, nt)
    rt = rng.uniform(0.3, 0.85, nt)
    zt = rng.uniform(0.2 * c, c, nt)
    zt[0] = c
    top = np.stack([a * rt * np.cos(ang_t), b * rt * np.sin(ang_t), zt], axis=1)
    v = np.concatenate([base, top])
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = v - 0.5 * (lo + hi)
    half = tuple(float(x) for x in 0.5 * (hi - lo))
    return Shape("convex", half, ({"type": "mesh", "vertices": np.round(v, 6).tolist(), "pos": [0.0, 0, 0],
                                   "quat": [1.0, 0, 0, 0]},))


def part_volume(part: dict) -> float:
    """Volume of a box / cylinder / capsule / ellipsoid part (m^3); meshes are MuJoCo's."""
    s = part["size"]
    kind = part["type"]
    if kind == "box":
        return 8.0 * s[0] * s[1] * s[2]
    if kind == "cylinder":
        return math.pi * s[0] ** 2 * 2 * s[1]
    if kind == "capsule":
        return math.pi * s[0] ** 2 * 2 * s[1] + 4.0 / 3.0 * math.pi * s[0] ** 3
    if kind == "ellipsoid":
        return 4.0 / 3.0 * math.pi * s[0] * s[1] * s[2]
    raise ValueError(f"no volume formula for a {kind} part")


def contact_attrs(family: str) -> str:
    """The contact attributes of an object's geoms (a box's: condim 4, as ever)."""
    return 'condim="6" priority="1"' if family in ROLLING else 'condim="4"'


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def mesh_assets_xml(name: str, parts) -> str:
    """The <mesh> assets of an object's mesh parts (MuJoCo takes their convex hull)."""
    return "".join(f'<mesh name="mesh_{name}_{i}" vertex="{_fmt(np.ravel(p["vertices"]))}"/>'
                   for i, p in enumerate(parts) if p["type"] == "mesh")


def parts_xml(name: str, parts, mass: float, attrs: str) -> str:
    """The object's geoms: the first named ``name`` (the object's geom), the others
    ``name__k``; the mass split over the parts by volume (a lone part takes all of it).
    ``attrs``: the attributes every part shares (colour, group, condim, friction)."""
    if len(parts) > 1:
        vols = [part_volume(p) for p in parts]
        masses = [mass * v / sum(vols) for v in vols]
    else:
        masses = [mass]
    out = []
    for i, (p, m) in enumerate(zip(parts, masses)):
        geom = name if i == 0 else f"{name}__{i}"
        shape = f'mesh="mesh_{name}_{i}"' if p["type"] == "mesh" else f'size="{_fmt(p["size"])}"'
        out.append(f'<geom name="{geom}" type="{p["type"]}" {shape} pos="{_fmt(p["pos"])}" quat="{_fmt(p["quat"])}" '
                   f'mass="{m:.6g}" {attrs}/>')
    return "".join(out)
