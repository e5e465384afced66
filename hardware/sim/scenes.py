"""Seeded scene generators Env-1, Env-2 and Env-3 (REFERENCE.md "Cell and simulation").

Seed k always gives the same scene: every random draw comes from one generator seeded with
k, including the draws of rejected attempts. Generation runs real physics (settling, the
optional "hug" toward the centroid) in a finger-only world and returns the settled poses.

A randomised twin (hardware.sim.randomize) passes ``SceneDraws``: each drawn box then becomes
the object its own stream draws (a shape of hardware.sim.shapes made from the box, its mass,
friction and colour), placed by its bounding box, and the scene settles with the episode's
table friction. The scene generator's own draws stay as they are. Obstacles still moving
when the scene has settled (rolling) are dropped, and an attempt whose target moves is
drawn again; the already-singulated check measures the true geometry.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from hardware.sim.cell import CellSpec, matrix_quat
from hardware.sim.ground_truth import footprint, on_table, polygon_distance, world_ground_truth
from hardware.sim.raycast import RayGrid, cast_rays, grid_rays
from hardware.sim.randomize import SceneDraws
from hardware.sim.scene import TARGET_RGBA, ObjectSpec, SceneSpec, yaw_quat
from hardware.sim.shapes import make_shape
from hardware.sim.world import TwinWorld, WorldOptions

ENVS = ("env1", "env2", "env3")
# Scene generators that need a walled cell (Env-3: Env-1's clutter with walls on the edges).
WALLED_ENVS = frozenset({"env3"})
OBSTACLE_COLOURS = [
    (0.20, 0.40, 0.85, 1), (0.15, 0.65, 0.30, 1), (0.85, 0.75, 0.15, 1), (0.55, 0.35, 0.70, 1),
    (0.20, 0.70, 0.75, 1), (0.60, 0.60, 0.60, 1), (0.25, 0.25, 0.30, 1), (0.50, 0.80, 0.30, 1),
]


# The generator setting (GeneratorSettings field) that refuses a drawn scene, by the start of
# the reason _attempt gives; the other reasons (a target that flipped, fell or still moves) are
# the physics of one draw.
_REFUSED_BY = {"target shows": "min_target_pixels", "target already singulated": "d_sing"}


class SceneGenerationError(RuntimeError):
    """No drawn scene was accepted. ``reasons``: why each attempt was refused; ``setting``: the
    GeneratorSettings field that refused most of them (None when the physics of the draws did),
    so that a caller can name the setting a person gave."""

    def __init__(self, env: str, seed: int, reasons: list[str] | tuple[str, ...]) -> None:
        self.env, self.seed, self.reasons = env, int(seed), tuple(reasons)
        counts: dict[str | None, int] = {}
        for r in self.reasons:
            key = next((f for start, f in _REFUSED_BY.items() if r.startswith(start)), None)
            counts[key] = counts.get(key, 0) + 1
        self.setting = max(counts, key=counts.get) if counts else None
        self.refused = counts.get(self.setting, 0)
        last = self.reasons[-1] if self.reasons else "no attempts"
        super().__init__(f"{env} seed {seed}: no acceptable scene in {len(self.reasons)} attempts ({last})")

    def __reduce__(self):  # pickles across a worker pool with its attributes
        return (type(self), (self.env, self.seed, self.reasons))


@dataclass(frozen=True)
class GeneratorSettings:
    timestep: float = 0.002
    hug_probability: float = 0.5
    hug_time: float = 0.3  # s of pulling toward the centroid
    hug_gain: float = 40.0  # N/m: each object is pulled by a spring to the objects' centroid
    finger_radius: float = 0.005
    d_sing: float = 0.03  # scenes whose target is already singulated are drawn again
    settle_time: float = 1.0
    target_offset: float = 0.05  # target centre drawn uniformly within +-this of the table centre
    min_target_pixels: int = 200  # at 1.2 mm per pixel, seen from above
    max_attempts: int = 50


def _draw_target(rng: np.random.Generator) -> tuple[float, float, float]:
    h = rng.uniform(0.005, 0.02)
    length = rng.uniform(max(0.75 * h, 0.01), 0.03)
    width = rng.uniform(max(0.75 * h, 0.01), min(length, 0.03))
    return (length, width, h)


def _draw_obstacles(env: str, rng: np.random.Generator, target_h: float, finger_radius: float) -> list[tuple[float, float, float]]:
    if env == "env2":
        return [(0.03, 0.02, rng.uniform(0.005, 0.02)) for _ in range(6)]
    # As in the authors' generator: with probability 0.2 all obstacles take the target's
    # height (and there are 13 of them); otherwise every obstacle stands at least a finger
    # radius taller than the target (half-heights), up to 0.02.
    same_height = rng.random() < 0.2
    n = 13 if same_height else int(rng.integers(8, 14))  # 8..13
    sizes = []
    for _ in range(n):
        length = rng.uniform(0.01, 0.03)
        width = rng.uniform(0.01, min(length, 0.03))
        if same_height:
            h = target_h
        else:
            low = max(0.005, target_h + finger_radius)
            h = 0.02 if low >= 0.02 else rng.uniform(low, 0.02)
        sizes.append((length, width, h))
    return sizes


# Placement tests footprints (upright boxes: rectangles) for a clearance of CLEARANCE. The
# decision is made on the rectangles' corners, vectorised over all placed boxes; a pair whose
# distance lies within _DECISION_MARGIN of CLEARANCE is decided by ground_truth's
# footprint/polygon_distance (which round corners to 1e-9 m), so every decision, and with it
# every scene, is the one polygon_distance(footprint(..), footprint(..)) > CLEARANCE gives.
CLEARANCE = 0.0005
_DECISION_MARGIN = 1e-7


def _rect(xy, c: float, s: float, half) -> np.ndarray:
    """4 x 2 corners (counter-clockwise) of an upright box's footprint."""
    hx, hy = half[0], half[1]
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(xy, dtype=float)


def _rect_distances(a: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Footprint distance (0 when overlapping) of rectangle a (4 x 2) to each of rects (N x 4 x 2):
    _rect_distances_kernel, compiled. It agrees with _rect_distances_numpy to rounding (far
    inside _DECISION_MARGIN, so every placement decision is the same; tested)."""
    return _compiled_rect_distances()(np.ascontiguousarray(a, dtype=np.float64),
                                      np.ascontiguousarray(rects, dtype=np.float64))


def _rect_distances_kernel(a, rects):
    """Per rectangle b of rects: 0 if a separating axis (an edge normal of a or b) does not
    separate a and b, else the least distance of a corner of one to an edge of the other."""
    n = rects.shape[0]
    out = np.empty(n)
    normals = np.empty((8, 2))
    for i in range(n):
        b = rects[i]
        for k in range(4):
            k1 = (k + 1) % 4
            normals[k, 0] = -(a[k1, 1] - a[k, 1])
            normals[k, 1] = a[k1, 0] - a[k, 0]
            normals[4 + k, 0] = -(b[k1, 1] - b[k, 1])
            normals[4 + k, 1] = b[k1, 0] - b[k, 0]
        separated = False
        for ax in range(8):
            a_lo = b_lo = np.inf
            a_hi = b_hi = -np.inf
            for k in range(4):
                pa = a[k, 0] * normals[ax, 0] + a[k, 1] * normals[ax, 1]
                pb = b[k, 0] * normals[ax, 0] + b[k, 1] * normals[ax, 1]
                a_lo, a_hi = min(a_lo, pa), max(a_hi, pa)
                b_lo, b_hi = min(b_lo, pb), max(b_hi, pb)
            if a_hi < b_lo or b_hi < a_lo:
                separated = True
                break
        if not separated:
            out[i] = 0.0
            continue
        best = np.inf
        for side in range(2):
            p, q = (a, b) if side == 0 else (b, a)  # corners of p against edges of q
            for e in range(4):
                e1 = (e + 1) % 4
                dx, dy = q[e1, 0] - q[e, 0], q[e1, 1] - q[e, 1]
                L2 = max(dx * dx + dy * dy, 1e-18)
                for k in range(4):
                    rx, ry = p[k, 0] - q[e, 0], p[k, 1] - q[e, 1]
                    t = min(max((rx * dx + ry * dy) / L2, 0.0), 1.0)
                    ex, ey = rx - t * dx, ry - t * dy
                    best = min(best, np.sqrt(ex * ex + ey * ey))
        out[i] = best
    return out


@lru_cache(maxsize=1)
def _compiled_rect_distances():
    """_rect_distances_kernel compiled by numba (once per process; cached on disk beside this file)."""
    import numba

    return numba.njit(cache=True, nogil=True)(_rect_distances_kernel)


def _rect_distances_numpy(a: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """_rect_distances in numpy (its reference in the tests): the footprint distance (0 when
    overlapping) of rectangle a (4 x 2) to each of rects (N x 4 x 2)."""
    ea = np.roll(a, -1, axis=0) - a  # 4 x 2 edges
    eb = np.roll(rects, -1, axis=1) - rects  # N x 4 x 2
    # Separating axes: the edge normals of both (N x 8 x 2).
    normals = np.concatenate([np.broadcast_to(np.stack([-ea[:, 1], ea[:, 0]], 1), eb.shape),
                              np.stack([-eb[..., 1], eb[..., 0]], -1)], axis=1)
    pa = np.einsum("kd,nad->nak", a, normals)  # N x 8 axes x 4 corners
    pb = np.einsum("nkd,nad->nak", rects, normals)
    separated = np.any((pa.max(2) < pb.min(2)) | (pb.max(2) < pa.min(2)), axis=1)

    def corner_to_edges(p, s0, d):  # p: N x 4 x 2 corners, s0/d: N x 4 x 2 edges -> N
        L2 = np.maximum((d * d).sum(-1), 1e-18)  # N x 4
        rel = p[:, :, None, :] - s0[:, None, :, :]  # N x 4 corners x 4 edges x 2
        t = np.clip((rel * d[:, None]).sum(-1) / L2[:, None], 0.0, 1.0)
        return np.linalg.norm(rel - t[..., None] * d[:, None], axis=-1).min(axis=(1, 2))

    A = np.broadcast_to(a, rects.shape)
    dist = np.minimum(corner_to_edges(A, rects, eb), corner_to_edges(rects, A, np.broadcast_to(ea, eb.shape)))
    return np.where(separated, dist, 0.0)


def _clear_of(rect: np.ndarray, rects: np.ndarray, footprint_of_rect, footprint_of) -> bool:
    """Whether rect is farther than CLEARANCE from every rectangle in rects. Pairs too close to
    the threshold to decide on the corners go to the exact test on footprint_of_rect() and
    footprint_of(i) (polygon_distance is symmetric)."""
    if not len(rects):
        return True
    d = _rect_distances(rect, rects)
    if np.any(d < CLEARANCE - _DECISION_MARGIN):
        return False
    unsure = np.nonzero(d <= CLEARANCE + _DECISION_MARGIN)[0]
    if not len(unsure):
        return True
    poly = footprint_of_rect()
    return all(polygon_distance(poly, footprint_of(int(i))) > CLEARANCE for i in unsure)


class _Placed:
    """Footprints placed so far. Bounds from each footprint's centre decide most candidates
    without the corner test: the footprint distance is at most the gap between one footprint
    and the disc inside the other, and at least that gap to the disc around the other."""

    def __init__(self):
        self.rects = np.zeros((0, 4, 2))
        self.pose = np.zeros((0, 4))  # x, y, cos, sin
        self.half = np.zeros((0, 2))
        self.transforms: list[np.ndarray] = []
        self.halves: list = []

    def add(self, xy, c, s, half, T) -> None:
        self.rects = np.concatenate([self.rects, _rect(xy, c, s, half)[None]])
        self.pose = np.concatenate([self.pose, [[xy[0], xy[1], c, s]]])
        self.half = np.concatenate([self.half, [half[:2]]])
        self.transforms.append(T)
        self.halves.append(half)

    def bounds(self, xy: np.ndarray, c: float, s: float, half) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds of the footprint distance of a candidate at each of xy (K x 2)
        to each placed footprint: K x N each."""
        d = xy[:, None, :] - self.pose[None, :, :2]
        pc, ps = self.pose[:, 2], self.pose[:, 3]
        # The candidate's centre in each placed box's frame, and each placed centre in the candidate's.
        to_placed = np.hypot(np.maximum(np.abs(pc * d[..., 0] + ps * d[..., 1]) - self.half[:, 0], 0.0),
                             np.maximum(np.abs(-ps * d[..., 0] + pc * d[..., 1]) - self.half[:, 1], 0.0))
        to_cand = np.hypot(np.maximum(np.abs(c * d[..., 0] + s * d[..., 1]) - half[0], 0.0),
                           np.maximum(np.abs(-s * d[..., 0] + c * d[..., 1]) - half[1], 0.0))
        r_in, r_out = min(half[0], half[1]), np.hypot(half[0], half[1])
        p_in, p_out = self.half.min(axis=1), np.hypot(self.half[:, 0], self.half[:, 1])
        upper = np.minimum(to_placed - r_in, to_cand - p_in)
        lower = np.maximum(to_placed - r_out, to_cand - p_out)
        return lower, upper

    def clear(self, xy, c, s, half, T, lower: np.ndarray) -> bool:
        """The exact decision for a candidate not surely blocked (lower: its bounds row)."""
        near = np.nonzero(lower <= CLEARANCE + _DECISION_MARGIN)[0]
        if not len(near):
            return True
        return _clear_of(_rect(xy, c, s, half), self.rects[near], lambda: footprint(T, half),
                         lambda i: footprint(self.transforms[near[i]], self.halves[near[i]]))


_PLACE_STEP = 0.002  # m outward per blocked candidate
_BATCH = 32  # candidates along a direction tested at once


def _place(rng, target_xy, target_len, sizes, half_x, half_y):
    """Place obstacles around the target at radius Exp(0.01) + target length + own size.

    Keep the drawn direction and move outward in _PLACE_STEP steps until clear of the others,
    so the obstacle count of the env is kept and clutter stays dense near the target; a
    direction that runs off the table is replaced by a new one (at most 20 times). The steps
    along a direction are tested in batches; the radii are the running sums r0 + step + ...
    of stepping one at a time, and every decision is the one-at-a-time decision."""
    placed = []  # (xy, yaw, half), in the order of sizes (half: the very item of sizes)
    done = _Placed()
    steps = np.full(_BATCH, _PLACE_STEP)
    for half in sizes:
        r0 = rng.exponential(0.01) + target_len + half[0]
        r, a = r0, rng.uniform(-np.pi, np.pi)
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        tries = 0
        while tries < 20:
            steps[0] = r
            rs = np.add.accumulate(steps)  # r, r + step, (r + step) + step, ...
            xy = target_xy + rs[:, None] * np.array([np.cos(a), np.sin(a)])
            off = (np.abs(xy[:, 0]) > half_x - half[0]) | (np.abs(xy[:, 1]) > half_y - half[0])
            if len(placed):
                lower, upper = done.bounds(xy, c, s, half)
                blocked = np.any(upper < CLEARANCE - _DECISION_MARGIN, axis=1)
            else:
                lower, blocked = np.full((_BATCH, 0), np.inf), np.zeros(_BATCH, bool)
            for j in np.nonzero(off | ~blocked)[0]:
                if off[j]:
                    r, a = r0, rng.uniform(-np.pi, np.pi)
                    tries += 1
                    break
                T = np.eye(4)
                T[:2, :2] = [[c, -s], [s, c]]
                T[:2, 3] = xy[j]
                if done.clear(xy[j], c, s, half, T, lower[j]):
                    placed.append((xy[j], yaw, half))
                    done.add(xy[j], c, s, half, T)
                    tries = -1  # placed
                    break
            else:
                r = rs[-1] + _PLACE_STEP
                continue
            if tries < 0:
                break
    return placed


def _attempt(env: str, rng: np.random.Generator, cell: CellSpec, settings: GeneratorSettings, seed: int,
             draws: SceneDraws | None = None) -> SceneSpec | str:
    th = _draw_target(rng)
    target_xy = rng.uniform(-settings.target_offset, settings.target_offset, size=2)
    target_yaw = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(target_yaw), np.sin(target_yaw)
    Tt = np.eye(4)
    Tt[:2, :2] = [[c, -s], [s, c]]
    Tt[:2, 3] = target_xy
    sizes = _draw_obstacles(env, rng, th[2], settings.finger_radius)
    # A randomised scene's objects, in the order drawn (target first): plain boxes otherwise.
    extra = [{}] * (1 + len(sizes))
    if draws is not None:
        extra = [_randomised(draws, half, k == 0) for k, half in enumerate([th, *sizes])]
        th, sizes = extra[0].pop("half_size"), [e.pop("half_size") for e in extra[1:]]
    placed = _place(rng, target_xy, th[0], sizes, cell.half_x, cell.half_y)
    # The target first, so its footprint is reserved before obstacles are drawn around it.
    objects = [ObjectSpec("target", th, (*target_xy, th[2] + 0.0005), yaw_quat(target_yaw), True,
                          **({"rgba": TARGET_RGBA} | extra[0]))]
    for i, (xy, yaw, half, k) in enumerate(_indexed(placed, sizes)):
        colour = OBSTACLE_COLOURS[int(rng.integers(len(OBSTACLE_COLOURS)))]  # drawn in any case
        objects.append(ObjectSpec(f"obstacle_{i}", half, (*xy, half[2] + 0.0005), yaw_quat(yaw), False,
                                  **({"rgba": colour} | extra[1 + k])))
    # Obstacles whose footprint overlaps the target's were never placed (footprint test above
    # only checks obstacles against each other; check against the target here).
    target_rect = _rect(target_xy, c, s, th)[None]
    objects = [objects[0]] + [
        o for o, (xy, yaw, half) in zip(objects[1:], placed)
        if _clear_of(_rect(xy, np.cos(yaw), np.sin(yaw), half), target_rect,
                     lambda o=o: footprint(_T(o), o.half_size), lambda i: footprint(Tt, th))
    ]
    scene = SceneSpec(env, seed, objects)
    contact = None if draws is None else draws.contact
    world = TwinWorld(scene, cell, WorldOptions(mode="fingertip", timestep=settings.timestep, overhead_camera=False,
                                                contact=contact))
    world.settle(0.3)
    hugged = bool(rng.random() < settings.hug_probability)
    if hugged:
        _hug(world, settings)
    world.settle(settings.settle_time)
    if draws is not None:
        world.settle_still(settings.settle_time)  # rocking shapes come to rest, rolling ones do not
    poses = world.poses()
    # Drop obstacles that fell off, and obstacles resting on the target.
    tpose = poses["target"]
    if tpose[2, 2] < 0.9:
        return "target flipped"
    if abs(tpose[0, 3]) > cell.half_x or abs(tpose[1, 3]) > cell.half_y or tpose[2, 3] < 0:
        return "target off the table"
    moving = set()
    if draws is not None:  # shapes that roll on are not part of a scene
        moving = {n for n, v in world.object_point_speeds().items() if v > UNSETTLED_SPEED}
        if "target" in moving:
            return "target still moving"
    on_target = _resting_on(world, "target")
    kept = []
    for o in scene.objects:
        T = poses[o.name]
        if not o.is_target:
            if (o.name in on_target or o.name in moving or T[2, 3] < 0 or abs(T[0, 3]) > cell.half_x
                    or abs(T[1, 3]) > cell.half_y):
                continue
        kept.append(dataclasses.replace(o, pos=tuple(float(v) for v in T[:3, 3]), quat=matrix_quat(T[:3, :3])))
    final = SceneSpec(env, seed, kept, info={"hugged": hugged, "removed": len(scene.objects) - len(kept)})
    # The checks look at the accepted scene in the settled world itself: the dropped objects
    # go 10 m under the floor, where no ray from above reaches them and ground truth (objects
    # on the table only) does not count them.
    kept_names = {o.name for o in kept}
    for name in world.object_names:
        if name not in kept_names:
            world.data.qpos[world.object_qadr[name] + 2] = _DROPPED_Z
    mujoco.mj_kinematics(world.model, world.data)
    # Enough of the target must be visible from above (1.2 mm pixels), as the paper requires.
    grid = RayGrid.square(center=tuple(tpose[:2, 3]), half_extent=0.06, pixel=0.0012)
    visible = _target_pixels(world, grid)
    final.info["target_pixels"] = visible
    if visible < settings.min_target_pixels:
        return f"target shows {visible} pixels"
    # A scene whose target is already singulated asks nothing of a policy.
    if final.has_shapes:
        singulated = world_ground_truth(world, "target", cell.half_x, cell.half_y, settings.d_sing).singulated
    else:
        halves = {o.name: o.half_size for o in final.objects}
        poses = {n: T for n, T in world.poses().items() if n in kept_names}
        singulated = _singulated(poses, halves, "target", cell.half_x, cell.half_y, settings.d_sing)
    if singulated:
        return "target already singulated"
    return final


def _indexed(placed, sizes):
    """(xy, yaw, half, index of half in sizes) of each placed obstacle: _place keeps the order
    of sizes and hands back their very items."""
    k = 0
    for xy, yaw, half in placed:
        while sizes[k] is not half:
            k += 1
        yield xy, yaw, half, k
        k += 1


# Where _attempt's checks put the objects a scene drops (m, world z: far under the floor).
_DROPPED_Z = -10.0
# A randomised scene's obstacle still faster than this (m/s, any point) once settled rolls on.
UNSETTLED_SPEED = 0.005


def _randomised(draws: SceneDraws, half, is_target: bool) -> dict:
    """ObjectSpec fields of one drawn object (half_size: its bounding box)."""
    d = draws.objects.draw(half, is_target)
    shape = make_shape(d.family, d.half, draws.objects.rng)
    return {"half_size": shape.half_size, "rgba": d.rgba, "mass": d.mass, "shape": shape.family,
            "parts": shape.parts, "friction": d.friction}


# Rays land within this of where they hit an object (3 m rays, objects a few cm tall, a 6 cm
# grid), so rays landing farther than this from the target's footprint cannot hit it.
_RAY_MARGIN = 0.01


def _target_pixels(world: TwinWorld, grid: RayGrid) -> int:
    """How many of the grid's rays (raycast_heightmap's) hit the target first, casting only
    the rays that land near the target's footprint (the others cannot hit it)."""
    src, vec, vec_t = grid_rays(world, grid)
    T = world.object_pose(world.target_name)
    ext = np.abs(T[:2, :3]) @ np.asarray(world.scene.target.half_size) + _RAY_MARGIN
    X, Y = grid.xy()
    near = ((np.abs(X - T[0, 3]) <= ext[0]) & (np.abs(Y - T[1, 3]) <= ext[1])).ravel()
    gid, _ = cast_rays(world, src, vec[near])
    return int((gid == world.target_geom).sum())


def _singulated(poses: dict, halves: dict, target: str, half_x: float, half_y: float, d_sing: float) -> bool:
    """ground_truth(...).singulated, measuring the footprint distance only to obstacles whose
    centre is close enough to the target's that it might be d_sing or less."""
    Tt = poses[target]
    if not on_table(Tt, half_x, half_y):
        return False
    ft = None
    reach = float(np.linalg.norm(halves[target]))
    for name, T in poses.items():
        if name == target or not on_table(T, half_x, half_y):
            continue
        # Footprints lie within their box's half-diagonal of its centre.
        gap = float(np.linalg.norm(T[:2, 3] - Tt[:2, 3])) - reach - float(np.linalg.norm(halves[name]))
        if gap > d_sing + _DECISION_MARGIN:
            continue
        ft = footprint(Tt, halves[target]) if ft is None else ft
        if not polygon_distance(ft, footprint(T, halves[name])) > d_sing:
            return False
    return True


def _T(o: ObjectSpec) -> np.ndarray:
    from hardware.sim.cell import pose_matrix

    return pose_matrix(o.pos, o.quat)


def _hug(world: TwinWorld, settings: GeneratorSettings) -> None:
    """Pull every object toward the objects' centroid by a spring for a short time (dense clutter)."""
    m, d = world.model, world.data
    steps = int(round(settings.hug_time / m.opt.timestep))
    bodies = list(world.object_body.values())
    centroid = d.xpos[bodies, :2].mean(axis=0)
    for _ in range(steps):
        d.xfrc_applied[bodies, :2] = -settings.hug_gain * (d.xpos[bodies, :2] - centroid)
        mujoco.mj_step(m, d)
    d.xfrc_applied[:] = 0.0


def _resting_on(world: TwinWorld, name: str) -> set[str]:
    """Objects touching `name` from above (their centre higher than its top)."""
    m, d = world.model, world.data
    g0 = world.object_geom[name]
    top = world.data.xpos[world.object_body[name]][2]
    geom_to_name = {g: n for n, gs in world.object_geoms.items() for g in gs}
    out = set()
    for i in range(d.ncon):
        c = d.contact[i]
        if g0 not in (c.geom1, c.geom2):
            continue
        other = c.geom2 if c.geom1 == g0 else c.geom1
        if other in geom_to_name and d.xpos[m.geom_bodyid[other]][2] > top:
            out.add(geom_to_name[other])
    return out


def generate_scene(env: str, seed: int, cell: CellSpec, settings: GeneratorSettings | None = None,
                   draws: SceneDraws | None = None) -> SceneSpec:
    """The scene of `env` for `seed`; raises SceneGenerationError if none is accepted.
    ``draws``: a randomised twin's objects and contacts (None: the plain scene)."""
    if env not in ENVS:
        raise ValueError(f"unknown env {env!r}; choose one of {', '.join(ENVS)}")
    if env in WALLED_ENVS and not cell.walls:
        raise ValueError(f"{env} scenes need a cell with walls (CellSpec.walls)")
    settings = settings or GeneratorSettings()
    rng = np.random.default_rng([seed, ENVS.index(env)])
    reasons = []
    for attempt in range(settings.max_attempts):
        out = _attempt(env, rng, cell, settings, seed, draws)
        if isinstance(out, SceneSpec):
            out.info["attempts"] = attempt + 1
            return out
        reasons.append(out)
    raise SceneGenerationError(env, seed, reasons)
