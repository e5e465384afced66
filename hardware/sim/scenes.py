"""Seeded scene generators Env-1, Env-2 and Env-3 (REFERENCE.md "Cell and simulation").

Seed k always gives the same scene: every random draw comes from one generator seeded with
k, including the draws of rejected attempts. Generation runs real physics (settling, the
optional "hug" toward the centroid) in a finger-only world and returns the settled poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from hardware.sim.cell import CellSpec, matrix_quat
from hardware.sim.ground_truth import footprint, ground_truth, polygon_distance
from hardware.sim.raycast import RayGrid, raycast_heightmap
from hardware.sim.scene import TARGET_RGBA, ObjectSpec, SceneSpec, yaw_quat
from hardware.sim.world import TwinWorld, WorldOptions

ENVS = ("env1", "env2", "env3")
# Scene generators that need a walled cell (Env-3: Env-1's clutter with walls on the edges).
WALLED_ENVS = frozenset({"env3"})
OBSTACLE_COLOURS = [
    (0.20, 0.40, 0.85, 1), (0.15, 0.65, 0.30, 1), (0.85, 0.75, 0.15, 1), (0.55, 0.35, 0.70, 1),
    (0.20, 0.70, 0.75, 1), (0.60, 0.60, 0.60, 1), (0.25, 0.25, 0.30, 1), (0.50, 0.80, 0.30, 1),
]


class SceneGenerationError(RuntimeError):
    pass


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


def _place(rng, target_xy, target_len, sizes, half_x, half_y):
    """Place obstacles around the target at radius Exp(0.01) + target length + own size."""
    placed = []  # (xy, yaw, half)
    polys = []
    for half in sizes:
        r0 = rng.exponential(0.01) + target_len + half[0]
        r, a = r0, rng.uniform(-np.pi, np.pi)
        yaw = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        tries = 0
        # Keep the drawn direction and move outward until clear of the others, so the
        # obstacle count of the env is kept and clutter stays dense near the target; a
        # direction that runs off the table is replaced by a new one.
        while tries < 20:
            xy = target_xy + r * np.array([np.cos(a), np.sin(a)])
            if abs(xy[0]) > half_x - half[0] or abs(xy[1]) > half_y - half[0]:
                r, a = r0, rng.uniform(-np.pi, np.pi)
                tries += 1
                continue
            T = np.eye(4)
            T[:2, :2] = [[c, -s], [s, c]]
            T[:2, 3] = xy
            poly = footprint(T, half)
            if all(polygon_distance(poly, p) > 0.0005 for p in polys):
                placed.append((xy, yaw, half))
                polys.append(poly)
                break
            r += 0.002
    return placed, polys


def _attempt(env: str, rng: np.random.Generator, cell: CellSpec, settings: GeneratorSettings, seed: int) -> SceneSpec | str:
    th = _draw_target(rng)
    target_xy = rng.uniform(-settings.target_offset, settings.target_offset, size=2)
    target_yaw = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(target_yaw), np.sin(target_yaw)
    Tt = np.eye(4)
    Tt[:2, :2] = [[c, -s], [s, c]]
    Tt[:2, 3] = target_xy
    sizes = _draw_obstacles(env, rng, th[2], settings.finger_radius)
    placed, _ = _place(rng, target_xy, th[0], sizes, cell.half_x, cell.half_y)
    # The target first, so its footprint is reserved before obstacles are drawn around it.
    objects = [ObjectSpec("target", th, (*target_xy, th[2] + 0.0005), yaw_quat(target_yaw), True, TARGET_RGBA)]
    for i, (xy, yaw, half) in enumerate(placed):
        colour = OBSTACLE_COLOURS[int(rng.integers(len(OBSTACLE_COLOURS)))]
        objects.append(ObjectSpec(f"obstacle_{i}", half, (*xy, half[2] + 0.0005), yaw_quat(yaw), False, colour))
    # Obstacles whose footprint overlaps the target's were never placed (footprint test above
    # only checks obstacles against each other; check against the target here).
    ft = footprint(Tt, th)
    objects = [objects[0]] + [
        o for o in objects[1:] if polygon_distance(ft, footprint(_T(o), o.half_size)) > 0.0005
    ]
    scene = SceneSpec(env, seed, objects)
    world = TwinWorld(scene, cell, WorldOptions(mode="fingertip", timestep=settings.timestep, overhead_camera=False))
    world.settle(0.3)
    hugged = bool(rng.random() < settings.hug_probability)
    if hugged:
        _hug(world, settings)
    world.settle(settings.settle_time)
    poses = world.poses()
    # Drop obstacles that fell off, and obstacles resting on the target.
    tpose = poses["target"]
    if tpose[2, 2] < 0.9:
        return "target flipped"
    if abs(tpose[0, 3]) > cell.half_x or abs(tpose[1, 3]) > cell.half_y or tpose[2, 3] < 0:
        return "target off the table"
    on_target = _resting_on(world, "target")
    kept = []
    for o in scene.objects:
        T = poses[o.name]
        if not o.is_target:
            if o.name in on_target or T[2, 3] < 0 or abs(T[0, 3]) > cell.half_x or abs(T[1, 3]) > cell.half_y:
                continue
        kept.append(ObjectSpec(o.name, o.half_size, tuple(float(v) for v in T[:3, 3]),
                               matrix_quat(T[:3, :3]), o.is_target, o.rgba, o.mass))
    final = SceneSpec(env, seed, kept, info={"hugged": hugged, "removed": len(scene.objects) - len(kept)})
    # Enough of the target must be visible from above (1.2 mm pixels), as the paper requires.
    check = TwinWorld(final, cell, WorldOptions(mode="fingertip", timestep=settings.timestep, overhead_camera=False))
    grid = RayGrid.square(center=tuple(tpose[:2, 3]), half_extent=0.06, pixel=0.0012)
    _, gid = raycast_heightmap(check, grid)
    visible = int((gid == check.target_geom).sum())
    final.info["target_pixels"] = visible
    if visible < settings.min_target_pixels:
        return f"target shows {visible} pixels"
    # A scene whose target is already singulated asks nothing of a policy.
    halves = {o.name: o.half_size for o in final.objects}
    gt = ground_truth(check.poses(), halves, "target", cell.half_x, cell.half_y, settings.d_sing)
    if gt.singulated:
        return "target already singulated"
    return final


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
    geom_to_name = {g: n for n, g in world.object_geom.items()}
    out = set()
    for i in range(d.ncon):
        c = d.contact[i]
        if g0 not in (c.geom1, c.geom2):
            continue
        other = c.geom2 if c.geom1 == g0 else c.geom1
        if other in geom_to_name and d.xpos[m.geom_bodyid[other]][2] > top:
            out.add(geom_to_name[other])
    return out


def generate_scene(env: str, seed: int, cell: CellSpec, settings: GeneratorSettings | None = None) -> SceneSpec:
    """The scene of `env` for `seed`; raises SceneGenerationError if none is accepted."""
    if env not in ENVS:
        raise ValueError(f"unknown env {env!r}; choose one of {', '.join(ENVS)}")
    if env in WALLED_ENVS and not cell.walls:
        raise ValueError(f"{env} scenes need a cell with walls (CellSpec.walls)")
    settings = settings or GeneratorSettings()
    rng = np.random.default_rng([seed, ENVS.index(env)])
    reasons = []
    for attempt in range(settings.max_attempts):
        out = _attempt(env, rng, cell, settings, seed)
        if isinstance(out, SceneSpec):
            out.info["attempts"] = attempt + 1
            return out
        reasons.append(out)
    raise SceneGenerationError(f"{env} seed {seed}: no acceptable scene in {settings.max_attempts} attempts ({reasons[-1]})")
