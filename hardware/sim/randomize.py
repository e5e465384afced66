"""Domain randomisation of the twin: the ranges of a profile, one episode's draw, and how a
draw changes the twin's model.

A profile (``RandomizationRanges``; the app's ``[randomize_train]`` / ``[randomize_eval]``) gives
a [low, high] range per factor. Each episode draws from it, seeded by the scene seed and the
env alone (``draw_episode``), so an episode is re-run from its seed; the draw goes into the
episode's record (``EpisodeDraw.to_dict``, plus each object's drawn shape, mass, friction and
colour from the scene). Nothing here runs when a twin has no profile: the plain twin's scenes,
models and images are the ones it always had.

Factors, and what each does:

- physics: ``friction`` (sliding; each object's, the table's and, unless ``finger_friction``
  gives its own range, the finger's: the table and
  the finger take precedence in their contacts (MuJoCo geom priority), objects touching each
  other take the larger of theirs); ``mass`` (each object); the finger's contact
  ``finger_timeconst`` / ``finger_dampratio`` (solref) and ``finger_impedance`` (solimp's
  d0); ``push_speed_scale`` and ``push_offset`` (fingertip mode: the finger runs the commanded
  path at this times the push speed, shifted sideways by this much, a side drawn per episode);
- shapes: ``shapes`` (families of hardware.sim.shapes, one drawn per object) and ``size_scale``
  (times the generator's box size);
- sensing: ``depth_noise_scale`` (times the D415 model of hardware.sim.depth_noise),
  ``light_scale`` (the scene's lights), ``color_gain`` (per colour channel, a white-balance
  error), ``color_noise`` (grey levels of image noise), ``target_hue_offset`` (the red
  target's hue, OpenCV units), and the camera the app believes in against the true one:
  ``camera_offset`` (m, a random direction), ``camera_rotation`` (rad, a random axis),
  ``focal_error`` (relative, the reported fx and fy) and ``principal_point_error`` (px, a
  random direction).
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import asdict, dataclass, fields
from typing import NamedTuple

import numpy as np

from hardware.sim.shapes import SHAPES, SINGLE_PART

# The plain twin's values (hardware.sim.world builds its default geom from these): a profile
# whose ranges sit on them changes no contact.
PLAIN_FRICTION = (0.5, 0.005, 0.0001)
# The fingertip's sliding friction: a rubber tip's, above the boxes' and the table's. Slide drags
# the target by the finger's friction on its top against the table's under it, pressed by the
# same force, so it needs the finger's to be the larger (at 0.5, the objects', it never moved a
# box). MuJoCo takes the larger friction of two geoms, so every finger contact has this.
PLAIN_FINGER_FRICTION = 1.5
PLAIN_SOLREF = (0.004, 1.0)
PLAIN_SOLIMP = (0.95, 0.99, 0.001)
PLAIN_MASS = 0.05

# field -> (least, most) a range may reach: physical sense, not taste (the config's ranges are
# checked against these too).
LIMITS: dict[str, tuple[float, float]] = {
    "friction": (0.05, 2.0),
    "mass": (0.005, 1.0),
    "finger_timeconst": (0.002, 0.1),
    "finger_dampratio": (0.2, 2.0),
    "finger_impedance": (0.5, 0.99),
    "push_speed_scale": (0.5, 1.5),
    "push_offset": (0.0, 0.01),
    "size_scale": (0.5, 2.0),
    "depth_noise_scale": (0.0, 10.0),
    "light_scale": (0.1, 3.0),
    "color_gain": (0.5, 1.5),
    "color_noise": (0.0, 20.0),
    "target_hue_offset": (-10.0, 10.0),
    "camera_offset": (0.0, 0.02),
    "camera_rotation": (0.0, math.radians(3.0)),
    "focal_error": (0.0, 0.05),
    "principal_point_error": (0.0, 20.0),
}

# Obstacle colours under randomisation: any hue at least 40 deg from red (the target's), any
# saturation and brightness of household things, dark ones included.
OBSTACLE_HUE_DEG = (40.0, 320.0)
OBSTACLE_SAT = (0.1, 0.85)
OBSTACLE_VAL = (0.1, 0.9)
TARGET_HSV = colorsys.rgb_to_hsv(0.9, 0.1, 0.1)  # hardware.sim.scene.TARGET_RGBA
_SALT = 0x52414E44  # "RAND": the draws' own streams, apart from the scene generator's


@dataclass(frozen=True, kw_only=True)
class RandomizationRanges:
    """One profile: [low, high] per factor (SI units, radians), the shape families, a name."""

    name: str
    friction: tuple[float, float]
    mass: tuple[float, float]
    finger_timeconst: tuple[float, float]
    finger_dampratio: tuple[float, float]
    finger_impedance: tuple[float, float]
    push_speed_scale: tuple[float, float]
    push_offset: tuple[float, float]
    shapes: tuple[str, ...]
    size_scale: tuple[float, float]
    depth_noise_scale: tuple[float, float]
    light_scale: tuple[float, float]
    color_gain: tuple[float, float]
    color_noise: tuple[float, float]
    target_hue_offset: tuple[float, float]
    camera_offset: tuple[float, float]
    camera_rotation: tuple[float, float]
    focal_error: tuple[float, float]
    principal_point_error: tuple[float, float]
    # The finger's own sliding friction range; None: drawn from ``friction`` (the config's
    # profiles). The neutral profile keeps the plain finger's.
    finger_friction: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        checks = list(LIMITS.items())
        if self.finger_friction is not None:  # optional; the same physical bounds as friction's
            checks.append(("finger_friction", LIMITS["friction"]))
        for name, (least, most) in checks:
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 2 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"RandomizationRanges.{name} must be [low, high], two finite numbers; got {v}")
            if v[0] > v[1]:
                raise ValueError(f"RandomizationRanges.{name} = {list(v)}: low must be <= high")
            if v[0] < least or v[1] > most:
                raise ValueError(f"RandomizationRanges.{name} = {list(v)}: must lie within [{least:g}, {most:g}]")
            object.__setattr__(self, name, v)
        shapes = tuple(self.shapes)
        if not shapes or len(set(shapes)) != len(shapes) or any(s not in SHAPES for s in shapes):
            raise ValueError(f"RandomizationRanges.shapes = {list(shapes)}: one or more of {', '.join(SHAPES)}, "
                             "each once")
        object.__setattr__(self, "shapes", shapes)

    def to_dict(self) -> dict:
        """JSON-able, for records and bundle manifests (angles in radians, as held)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()
                if not (k == "finger_friction" and v is None)}  # as before the finger had a range

    def with_values(self, **values) -> "RandomizationRanges":
        """A copy with some factors fixed (a number: [v, v]) or set (a range, or the shapes)."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        for k, v in values.items():
            if k not in kw:
                raise ValueError(f"unknown randomisation factor {k!r}; factors: {', '.join(kw)}")
            kw[k] = (v, v) if isinstance(v, (int, float)) else v
        return RandomizationRanges(**kw)


def neutral(name: str = "neutral") -> RandomizationRanges:
    """The profile that changes nothing but draws: every factor at the plain twin's value, boxes,
    no noise, the camera where the app believes it. (Obstacle colours are still drawn.) The
    starting point of a one-factor sweep."""
    return RandomizationRanges(
        name=name, friction=(PLAIN_FRICTION[0],) * 2, mass=(PLAIN_MASS,) * 2,
        finger_timeconst=(PLAIN_SOLREF[0],) * 2, finger_dampratio=(PLAIN_SOLREF[1],) * 2,
        finger_impedance=(PLAIN_SOLIMP[0],) * 2, push_speed_scale=(1.0, 1.0), push_offset=(0.0, 0.0),
        shapes=("box",), size_scale=(1.0, 1.0), depth_noise_scale=(0.0, 0.0), light_scale=(1.0, 1.0),
        color_gain=(1.0, 1.0), color_noise=(0.0, 0.0), target_hue_offset=(0.0, 0.0), camera_offset=(0.0, 0.0),
        camera_rotation=(0.0, 0.0), focal_error=(0.0, 0.0), principal_point_error=(0.0, 0.0),
        finger_friction=(PLAIN_FINGER_FRICTION,) * 2)


@dataclass(frozen=True)
class ContactDraw:
    """The table's and the finger's contact parameters of one episode."""

    table_friction: float
    finger_friction: float
    finger_solref: tuple[float, float]
    finger_solimp: tuple[float, float, float]


@dataclass(frozen=True)
class EpisodeDraw:
    """What one episode drew (besides each object's, which its scene holds)."""

    profile: str
    env: str
    seed: int
    contact: ContactDraw
    push_speed_scale: float
    push_offset: float  # m, signed: + to the left of the push direction
    depth_noise_scale: float
    light_scale: float
    color_gain: tuple[float, float, float]
    color_noise: float
    camera_offset: tuple[float, ...]  # 4x4 T_believed_true of the camera (OpenCV axes), row-major
    focal_scale: float  # reported fx, fy = rendered ones times this
    principal_point_offset: tuple[float, float]  # reported cx, cy = rendered ones plus this (px)
    noise_seed: int  # the camera's noise stream of this episode

    @property
    def T_camera_offset(self) -> np.ndarray:
        return np.asarray(self.camera_offset, dtype=float).reshape(4, 4)

    def to_dict(self) -> dict:
        d = asdict(self)
        T = self.T_camera_offset
        d["camera_offset"] = {"xyz_m": T[:3, 3].round(6).tolist(),
                              "rotation_deg": round(math.degrees(_rotation_angle(T[:3, :3])), 5),
                              "matrix": T.round(9).tolist()}
        return d


def _rotation_angle(R: np.ndarray) -> float:
    return math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _unit(rng: np.random.Generator, n: int = 3) -> np.ndarray:
    v = rng.normal(size=n)
    return v / max(np.linalg.norm(v), 1e-12)


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def episode_rngs(env_index: int, seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(the episode's draws, the objects' draws): streams of their own, apart from the scene
    generator's default_rng([seed, env_index])."""
    return (np.random.default_rng([seed, env_index, _SALT, 0]), np.random.default_rng([seed, env_index, _SALT, 1]))


def draw_episode(ranges: RandomizationRanges, env: str, env_index: int, seed: int) -> EpisodeDraw:
    rng, _ = episode_rngs(env_index, seed)
    u = lambda r: float(rng.uniform(*r))  # noqa: E731
    contact = ContactDraw(u(ranges.friction), u(ranges.friction if ranges.finger_friction is None else ranges.finger_friction),
                          (u(ranges.finger_timeconst), u(ranges.finger_dampratio)),
                          (u(ranges.finger_impedance), PLAIN_SOLIMP[1], PLAIN_SOLIMP[2]))
    speed = u(ranges.push_speed_scale)
    offset = u(ranges.push_offset) * (1.0 if rng.random() < 0.5 else -1.0)
    noise, light = u(ranges.depth_noise_scale), u(ranges.light_scale)
    gain = tuple(u(ranges.color_gain) for _ in range(3))
    color_noise = u(ranges.color_noise)
    T = np.eye(4)
    T[:3, 3] = _unit(rng) * u(ranges.camera_offset)
    T[:3, :3] = _axis_angle(_unit(rng), u(ranges.camera_rotation))
    focal = 1.0 + u(ranges.focal_error) * (1.0 if rng.random() < 0.5 else -1.0)
    pp = _unit(rng, 2) * u(ranges.principal_point_error)
    return EpisodeDraw(ranges.name, env, int(seed), contact, speed, offset, noise, light, gain, color_noise,
                       tuple(float(v) for v in T.ravel()), focal, (float(pp[0]), float(pp[1])),
                       int(rng.integers(2**62)))


@dataclass(frozen=True)
class ObjectDraw:
    family: str
    half: tuple[float, float, float]  # the box the shape is made from, scaled
    mass: float
    friction: float
    rgba: tuple[float, float, float, float]


class ObjectRandomizer:
    """Each object's draws, in the order the generator asks (its own stream)."""

    def __init__(self, ranges: RandomizationRanges, rng: np.random.Generator):
        self.ranges = ranges
        self.rng = rng
        self.target_families = tuple(s for s in ranges.shapes if s in SINGLE_PART) or ("box",)

    def draw(self, half, is_target: bool) -> ObjectDraw:
        r, rng = self.ranges, self.rng
        fams = self.target_families if is_target else r.shapes
        family = fams[int(rng.integers(len(fams)))]
        s = float(rng.uniform(*r.size_scale))
        mass = float(rng.uniform(*r.mass))
        friction = float(rng.uniform(*r.friction))
        if is_target:
            h, sat, val = TARGET_HSV
            h = (h + rng.uniform(*r.target_hue_offset) * 2.0 / 360.0) % 1.0  # OpenCV H is degrees / 2
        else:
            h = rng.uniform(*OBSTACLE_HUE_DEG) / 360.0
            sat, val = rng.uniform(*OBSTACLE_SAT), rng.uniform(*OBSTACLE_VAL)
        rgba = (*(float(c) for c in colorsys.hsv_to_rgb(h, sat, val)), 1.0)
        return ObjectDraw(family, tuple(float(v) * s for v in half), mass, friction, rgba)


class SceneDraws(NamedTuple):
    """What a randomised episode's scene generator needs: the objects' draws, the contacts."""

    objects: ObjectRandomizer
    contact: ContactDraw


def apply_contact(model, table_geom: int, finger_geom: int, contact: ContactDraw) -> None:
    """The table's and the finger's parameters rule their contacts (geom priority), with the
    objects' condim (4) so that only the drawn values change."""
    if table_geom >= 0:
        model.geom_priority[table_geom] = 1
        model.geom_friction[table_geom, 0] = contact.table_friction
        model.geom_condim[table_geom] = 4
    if finger_geom >= 0:
        model.geom_priority[finger_geom] = 2
        model.geom_friction[finger_geom, 0] = contact.finger_friction
        model.geom_solref[finger_geom] = contact.finger_solref
        model.geom_solimp[finger_geom, :3] = contact.finger_solimp
        model.geom_condim[finger_geom] = 4


def apply_lighting(model, scale: float) -> None:
    """Every light of the scene, and the headlight, scaled in intensity."""
    model.light_diffuse[:] *= scale
    model.light_ambient[:] *= scale
    model.vis.headlight.ambient[:] = np.asarray(model.vis.headlight.ambient) * scale
    model.vis.headlight.diffuse[:] = np.asarray(model.vis.headlight.diffuse) * scale
