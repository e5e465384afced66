"""Hand-eye calibration: the camera's mount from robot poses and board sightings.

Eye-in-hand (wrist camera): with A_i = T_base_flange and B_i = T_camera_board at pose i,
the board is still, so A_i X B_i = Y for X = T_flange_camera and Y = T_base_board.
Fixed camera (board held by the tool): inv(A_i) C B_i = Z for C = T_base_camera and
Z = T_flange_board. Both are "G_i X B_i = S" with G_i = A_i or inv(A_i), which is the form
``cv2.calibrateHandEye`` solves (a fixed camera is the eye-in-hand problem on inverted robot
poses), and S is what stays constant.

``solve_hand_eye``:
1. checks that the robot poses turn about at least two non-parallel axes (one axis leaves X
   undetermined along it);
2. rejects outlier poses one at a time, worst first: a pose is an outlier when the solution
   of the other poses predicts its corners worse than ``outlier_factor`` times the median of
   those leave-one-out errors, and fits worse than ``min_outlier_px`` in the solution of all
   of them; a bad robot pose or detection drags any solution that includes it, so it is
   judged without itself;
3. runs every closed-form method of ``cv2.calibrateHandEye`` (Tsai, Park, Horaud, Andreff,
   Daniilidis; which is best depends on the data, so each one is scored) on the poses kept,
   skipping those that fail or return NaN, and scores each by the RMS reprojection error of
   the board corners predicted from X and the mean S;
4. refines the best one by Levenberg-Marquardt on that same reprojection error over X and S
   together (12 parameters).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from calibration.detection import BoardObservation
from calibration.transforms import (
    from_params,
    homogeneous,
    invert,
    mean_pose,
    pose_difference,
    rotation_angle,
    to_params,
)

METHODS: dict[str, int] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
MIN_POSES = 3
# Relative robot rotations smaller than this say nothing about the axes.
_MIN_TURN = math.radians(3.0)
# Two rotation axes closer than this to parallel count as one.
_MIN_AXIS_ANGLE = math.radians(10.0)


class HandEyeError(ValueError):
    """The poses cannot determine the mount (too few, degenerate, or no method worked)."""


class HandEyeSolution(NamedTuple):
    """``X``: T_flange_camera (wrist) or T_base_camera (fixed). ``S``: what stays constant,
    T_base_board (wrist) or T_flange_board (fixed). Per-pose arrays cover every input pose
    (NaN for rejected ones where they could not be computed); ``used`` marks the poses kept."""

    mount: str
    X: np.ndarray
    S: np.ndarray
    method: str  # the closed-form method that started the refinement
    refined: bool
    method_px: dict  # RMS px of each closed-form method on the kept poses (NaN: failed)
    used: np.ndarray  # (N,) bool
    residual_px: np.ndarray  # (N,) RMS reprojection error per pose
    residual_mm: np.ndarray  # (N,) this pose's S estimate vs S, at the board centre
    residual_deg: np.ndarray  # (N,)
    rejected: list  # [(index, reason)]

    def rms(self, values: np.ndarray) -> float:
        v = values[self.used]
        return float(np.sqrt(np.mean(v ** 2))) if len(v) else float("nan")


def _G(mount: str, T_base_flange: np.ndarray) -> np.ndarray:
    return T_base_flange if mount == "wrist" else invert(T_base_flange)


def rotation_axes_problem(G: list[np.ndarray]) -> str:
    """Why these robot poses cannot determine a hand-eye rotation ("" if they can)."""
    axes = []
    for i in range(len(G)):
        for j in range(i + 1, len(G)):
            R = G[i][:3, :3].T @ G[j][:3, :3]
            if rotation_angle(R) < _MIN_TURN:
                continue
            rvec, _ = cv2.Rodrigues(R)
            axes.append(rvec.reshape(3) / np.linalg.norm(rvec))
    if not axes:
        return f"the poses hardly turn (all relative rotations < {math.degrees(_MIN_TURN):.0f} deg)"
    A = np.array(axes)
    for a in A:
        if np.any(np.linalg.norm(np.cross(A, a), axis=1) > math.sin(_MIN_AXIS_ANGLE)):
            return ""
    return "the poses turn about one axis only; add poses rotated about another axis"


def _closed_form(G: list[np.ndarray], B: list[np.ndarray], method: int) -> np.ndarray | None:
    try:
        R, t = cv2.calibrateHandEye([g[:3, :3] for g in G], [g[:3, 3] for g in G],
                                    [b[:3, :3] for b in B], [b[:3, 3] for b in B], method=method)
    except cv2.error:  # e.g. duplicate poses: "determinant(R) is null"
        return None
    X = homogeneous(np.asarray(R, float), np.asarray(t, float).reshape(3))
    if not np.all(np.isfinite(X)) or abs(np.linalg.det(X[:3, :3]) - 1.0) > 1e-3:
        return None
    return X


def _predicted_B(X: np.ndarray, S: np.ndarray, G: np.ndarray) -> np.ndarray:
    return invert(X) @ invert(G) @ S


def _project(T_camera_board: np.ndarray, obs: BoardObservation, K, dist) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(np.ascontiguousarray(T_camera_board[:3, :3]))
    p, _ = cv2.projectPoints(obs.object_points, rvec, T_camera_board[:3, 3], K, dist)
    return p.reshape(-1, 2)


def _pose_px(X, S, G, obs, K, dist) -> float:
    d = _project(_predicted_B(X, S, G), obs, K, dist) - obs.image_points
    return float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))


def _rms_px(X, S, G, obs, K, dist) -> float:
    sq = [np.sum((_project(_predicted_B(X, S, g), o, K, dist) - o.image_points) ** 2, axis=1)
          for g, o in zip(G, obs)]
    return float(np.sqrt(np.mean(np.concatenate(sq))))


def _refine(X, S, G, obs, K, dist, iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the corners' reprojection error over (X, S)."""

    def residuals(p: np.ndarray) -> np.ndarray:
        Xp, Sp = from_params(p[:6]), from_params(p[6:])
        return np.concatenate([(_project(_predicted_B(Xp, Sp, g), o, K, dist) - o.image_points).ravel()
                               for g, o in zip(G, obs)])

    p = np.concatenate([to_params(X), to_params(S)])
    r = residuals(p)
    cost = float(r @ r)
    lam = 1e-3
    eps = 1e-7  # rad and m: the projections are smooth far below a pixel's worth of motion
    for _ in range(iterations):
        J = np.empty((len(r), 12))
        for k in range(12):
            dp = np.zeros(12)
            dp[k] = eps
            J[:, k] = (residuals(p + dp) - r) / eps
        H, g = J.T @ J, J.T @ r
        improved = done = False
        for _ in range(8):
            step = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            r_new = residuals(p + step)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                p, r, improved = p + step, r_new, True
                done = cost - c_new < 1e-12 * max(cost, 1e-12)
                cost = c_new
                lam = max(lam / 10, 1e-9)
                break
            lam *= 10
        if not improved or done:
            break
    return from_params(p[:6]), from_params(p[6:])


def _solve_once(G, B, obs, K, dist, S_point, refine: bool):
    scores: dict[str, float] = {}
    best = None
    for name, flag in METHODS.items():
        X = _closed_form(G, B, flag)
        if X is None:
            scores[name] = float("nan")
            continue
        S = mean_pose([g @ X @ b for g, b in zip(G, B)])
        scores[name] = _rms_px(X, S, G, obs, K, dist)
        if best is None or scores[name] < best[0]:
            best = (scores[name], name, X, S)
    if best is None:
        raise HandEyeError("every hand-eye method failed on these poses (duplicates or degenerate motion)")
    _, name, X, S = best
    if refine:
        X, S = _refine(X, S, G, obs, K, dist)
    px = np.array([_pose_px(X, S, g, o, K, dist) for g, o in zip(G, obs)])
    mm, deg = [], []
    for g, b in zip(G, B):
        dp, dr = pose_difference(g @ X @ b @ S_point, S @ S_point)
        mm.append(dp * 1000.0)
        deg.append(math.degrees(dr))
    return name, X, S, scores, px, np.array(mm), np.array(deg)


def solve_hand_eye(mount: str, T_base_flange: list[np.ndarray], observations: list[BoardObservation],
                   K: np.ndarray, dist: np.ndarray | None = None, *, T_board_center: np.ndarray | None = None,
                   refine: bool = True, outlier_factor: float = 3.0, min_outlier_px: float = 0.5,
                   min_poses: int = MIN_POSES) -> HandEyeSolution:
    """Solve the mount (see the module docstring). ``T_board_center``: the point where the
    per-pose mm / deg residuals are measured (default: the board frame's origin)."""
    if mount not in ("wrist", "fixed"):
        raise ValueError(f"mount must be 'wrist' or 'fixed', got {mount!r}")
    n = len(T_base_flange)
    if n != len(observations):
        raise ValueError("solve_hand_eye: one board observation per robot pose")
    if n < min_poses:
        raise HandEyeError(f"{n} usable poses; need at least {min_poses}")
    K = np.asarray(K, float)
    dist = np.zeros(5) if dist is None else np.asarray(dist, float)
    S_point = np.eye(4) if T_board_center is None else T_board_center
    G_all = [_G(mount, T) for T in T_base_flange]
    B_all = [o.T_camera_board for o in observations]
    used = np.ones(n, bool)
    rejected: list[tuple[int, str]] = []
    # Outliers by leave-one-out: a bad pose drags a solution that includes it toward itself,
    # so each pose is judged by how well the solution of the *other* poses predicts it.
    while used.sum() > min_poses:
        idx = np.flatnonzero(used)
        G, B, obs = [G_all[i] for i in idx], [B_all[i] for i in idx], [observations[i] for i in idx]
        problem = rotation_axes_problem(G)
        if problem:
            raise HandEyeError(problem)
        name, _, _, _, px_all, _, _ = _solve_once(G, B, obs, K, dist, S_point, refine=False)
        flag = METHODS[name]
        predicted = np.full(len(idx), np.inf)
        for k in range(len(idx)):
            rest = [j for j in range(len(idx)) if j != k]
            X = _closed_form([G[j] for j in rest], [B[j] for j in rest], flag)
            if X is None or rotation_axes_problem([G[j] for j in rest]):
                continue  # this pose is needed to determine the mount: keep it
            S = mean_pose([G[j] @ X @ B[j] for j in rest])
            predicted[k] = _pose_px(X, S, G[k], obs[k], K, dist)
        finite = predicted[np.isfinite(predicted)]
        if not len(finite):
            break
        limit = max(outlier_factor * float(np.median(finite)), min_outlier_px)
        worst = int(np.argmax(np.where(np.isfinite(predicted), predicted, -1.0)))
        # ... and it must also fit badly with itself included: with few poses a leave-one-out
        # solution extrapolates, and a good pose can be predicted poorly.
        if predicted[worst] <= limit or px_all[worst] <= min_outlier_px:
            break
        used[idx[worst]] = False
        rejected.append((int(idx[worst]), f"outlier: the other poses predict it to {predicted[worst]:.2f} px "
                                          f"(limit {limit:.2f} px)"))
    idx = np.flatnonzero(used)
    G, B, obs = [G_all[i] for i in idx], [B_all[i] for i in idx], [observations[i] for i in idx]
    problem = rotation_axes_problem(G)
    if problem:
        raise HandEyeError(problem)
    name, X, S, scores, _, _, _ = _solve_once(G, B, obs, K, dist, S_point, refine)
    # Residuals for every pose, the rejected ones included (what they would add).
    all_px = np.array([_pose_px(X, S, g, o, K, dist) for g, o in zip(G_all, observations)])
    all_mm, all_deg = np.empty(n), np.empty(n)
    for i, (g, b) in enumerate(zip(G_all, B_all)):
        dp, dr = pose_difference(g @ X @ b @ S_point, S @ S_point)
        all_mm[i], all_deg[i] = dp * 1000.0, math.degrees(dr)
    return HandEyeSolution(mount, X, S, name, refine, scores, used, all_px, all_mm, all_deg, rejected)
