"""Targets that roll: a cylinder or capsule lying on its side, told from the heightmap, and how
far a push-target sends one after the finger lets go.

A box pushed at the paper's 0.1 m/s stops when the finger stops. A lying cylinder does not: in
the twin's arm mode it rolls on at about the finger's speed once the push ends (it rides up the
fingertip against the rod, or simply runs ahead of it), and MuJoCo's rolling friction (0.1 mm)
brings it to rest only about 20 radii further (22 cm for a 1.1 cm radius). That is what most of
the Real-proxy row's falls were: 45 of 52 targets pushed off the table were capsules or
cylinders. The fall guard (``policies.agents.learned.guard_push_target``) checks where the push
leaves the target's centre; for a roller it must check where the roll ends.

Seen from above, a lying cylinder of radius r is a strip 2r wide whose height rises from r at
its long sides to 2r along its ridge, and stays the same along its length. ``roll_axis`` looks
for exactly that in the target's mask: elongated, its height across the strip curved like a
circle (the heights 0.6-0.9 of the half-width out are 0.7-0.93 of the ridge's: a circle gives
0.82, a flat top 1.0, a dome or a tapered solid less), the ridge as tall as the strip is wide,
and the ridge flat along the length. A box (a flat top: 1.0) is never a roller, so on the plain
twin, whose objects are all boxes, the roll guard never acts.

A push along u sends a roller across its axis by its speed's component there: the roll ends
``per_radius * r * (u . n) |u . n|`` (``Roller.offset``) along the axis's normal n (rolling distance grows as the
square of the speed); along the axis it slides and stops with the finger.

``tso-env1`` turns it on (agent option ``roll_guard_per_radius`` = 25): the arm, as the real
cell has it, pushes with a fingertip on a rod, and rollers roll on from it. On the Real-proxy
row's seeds it cut the arm's falls and cost a little in fingertip mode, where the floating
finger lets a roller pass over it (docs/sim-to-real.md has the figures).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_ELONGATION = 1.6  # length / width of the mask's strip
PROFILE_RANGE = (0.70, 0.93)  # heights 0.6-0.9 of the half-width out / the ridge's
HEIGHT_PER_HALF_WIDTH = (1.6, 2.5)  # ridge height / half-width: 2 for a cylinder
MIN_FLATNESS = 0.93  # ridge height 0.5-0.8 of the half-length out / at the middle
MIN_CELLS = 10  # in each band the profile is read from
ON_TOP = 0.4  # mask cells lower than this fraction of the target's height are table, not top


@dataclass(frozen=True)
class Roller:
    """A target that rolls: ``normal`` (unit xy, table frame) is the direction it rolls in
    (across its axis), ``radius`` (m) half its ridge height, ``distance`` (m) how far a push
    straight across its axis at the push speed sends it on."""

    normal: np.ndarray
    radius: float
    distance: float

    def offset(self, u: np.ndarray) -> np.ndarray:
        """How far (xy, m) it rolls on after a push along unit ``u`` ends."""
        c = float(np.dot(u, self.normal))
        return self.distance * c * abs(c) * self.normal


def roll_axis(obs, per_radius: float) -> Roller | None:
    """The target as a roller that rolls ``per_radius`` radii across its axis after a push,
    or None when its heightmap is not a lying cylinder's."""
    M, H = obs.M, obs.H
    rows, cols = np.nonzero(M)
    if len(rows) < 4 * MIN_CELLS or not (obs.target_height > 0):
        return None
    h = H[rows, cols].astype(float)
    top = h > ON_TOP * obs.target_height
    if top.sum() < 4 * MIN_CELLS:
        return None
    xy = obs.grid.rc_to_xy(np.stack([rows[top], cols[top]], axis=-1))
    h = h[top]
    d = xy - xy.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov(d.T))
    across, along = d @ vecs[:, 0], d @ vecs[:, 1]
    half_w = float(np.percentile(np.abs(across), 98))
    half_l = float(np.percentile(np.abs(along), 98))
    if half_w <= 0 or half_l / half_w < MIN_ELONGATION:
        return None
    a, s = np.abs(along), np.abs(across)
    middle = a < 0.5 * half_l
    ridge = middle & (s < 0.3 * half_w)
    side = middle & (s > 0.6 * half_w) & (s < 0.9 * half_w)
    ridge_mid = (s < 0.3 * half_w) & (a < 0.3 * half_l)
    ridge_out = (s < 0.3 * half_w) & (a > 0.5 * half_l) & (a < 0.8 * half_l)
    if min(ridge.sum(), side.sum(), ridge_mid.sum(), ridge_out.sum()) < MIN_CELLS:
        return None
    h_ridge = float(np.median(h[ridge]))
    profile = float(np.median(h[side])) / h_ridge
    flatness = float(np.median(h[ridge_out])) / float(np.median(h[ridge_mid]))
    tall = h_ridge / half_w
    if not (PROFILE_RANGE[0] <= profile <= PROFILE_RANGE[1] and HEIGHT_PER_HALF_WIDTH[0] <= tall <= HEIGHT_PER_HALF_WIDTH[1]
            and flatness >= MIN_FLATNESS):
        return None
    radius = 0.5 * h_ridge
    return Roller(normal=np.asarray(vecs[:, 0], dtype=float), radius=radius, distance=per_radius * radius)
