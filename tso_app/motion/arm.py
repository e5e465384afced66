"""The arm's kinematic model for planning: a compiled standalone UR5e with its tool.

It is only ever posed (forward kinematics), never stepped; it holds no world. The planner,
the IK solver and the gate each keep what they derive from it (solver state, geometry
tables) themselves.
"""

from __future__ import annotations

from functools import lru_cache

import mujoco
import numpy as np

from hardware.ur5e.model import (
    ARM_GEOM_PREFIX,
    BASE_BODY,
    FINGERTIP_SITE,
    FLANGE_SITE,
    LINK_BODIES,
    ArmSpec,
    standalone_arm_xml,
)


class ArmModel:
    """A compiled UR5e + tool for FK, IK and safety checks (never stepped; no world in it).

    Its base frame is the UR base frame, so every pose here is ``T_base_*``. ``joint_range``
    ((lower, upper), radians): the range the IK keeps to (the cell's [robot] joint range); the
    UR5e's own +-360 deg without it.
    """

    def __init__(self, spec: ArmSpec, joint_range: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.spec = spec
        self.model = mujoco.MjModel.from_xml_string(standalone_arm_xml(self.spec))
        if joint_range is not None:
            lower, upper = (np.asarray(v, dtype=float).reshape(-1) for v in joint_range)
            if lower.shape != (self.model.njnt,) or upper.shape != lower.shape or np.any(upper <= lower):
                raise ValueError(f"ArmModel: joint_range must be (lower, upper), {self.model.njnt} values each, upper "
                                 f"above lower")
            self.model.jnt_range[:] = np.stack([lower, upper], axis=1)
        self.data = mujoco.MjData(self.model)
        self.fingertip_site = self.model.site(FINGERTIP_SITE).id
        self.flange_site = self.model.site(FLANGE_SITE).id
        self.q_lower = self.model.jnt_range[:, 0].copy()
        self.q_upper = self.model.jnt_range[:, 1].copy()
        names = [self.model.geom(i).name for i in range(self.model.ngeom)]
        self.geom_names: tuple[str, ...] = tuple(names)
        self.arm_geoms = np.array(
            [i for i, n in enumerate(names) if n.startswith(ARM_GEOM_PREFIX) or n == "fingertip"], dtype=int
        )
        # Bodies whose height cannot change with q: the base and the shoulder (it only turns
        # about the base's vertical axis). Their geoms sit at the mount's height by design.
        static = {self.model.body(BASE_BODY).id, self.model.body(LINK_BODIES[0]).id}
        self.moving_geoms = np.array(
            [g for g in self.arm_geoms if int(self.model.geom_bodyid[g]) not in static], dtype=int
        )

        self._chain = _hinge_chain(self.model)
        if self._chain is not None:  # numba's import and compile (or cache load) now, while building,
            self.batch_kinematics(np.zeros((1, self.nq)))  # not in the first plan's gate (1-2 s on a busy host)

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    def set_q(self, q: np.ndarray) -> None:
        """Forward kinematics into ``self.data`` (site, geom and body poses)."""
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)

    def site_pose(self, q: np.ndarray, site: str | int = FINGERTIP_SITE) -> np.ndarray:
        """T_base_site (4x4) at joints q."""
        self.set_q(q)
        sid = site if isinstance(site, int) else self.model.site(site).id
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[sid].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[sid]
        return T

    def site_positions(self, qs: np.ndarray, site: int) -> np.ndarray:
        """(N, 3) position of site ``site`` (an id) at each joint vector of ``qs`` (N x nq)."""
        m, d = self.model, self.data
        qpos, xpos = d.qpos, d.site_xpos
        out = np.empty((len(qs), 3))
        for i, q in enumerate(qs):
            qpos[:] = q
            mujoco.mj_kinematics(m, d)
            out[i] = xpos[site]
        return out

    def batch_kinematics(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(geom positions N x ngeom x 3, geom rotations N x ngeom x 9 row-major, site positions
        N x nsite x 3) at each joint vector of ``qs`` (N x nq), all at once.

        MuJoCo's forward kinematics of this model's tree (its body frames, joint axes and
        anchors, geom and site frames), compiled with numba for a tree of hinge joints, one
        per body at most (the UR5e); equal to mj_kinematics to rounding (~1e-15, the tests
        compare them). Any other model gets one mj_kinematics per joint vector."""
        qs = np.ascontiguousarray(np.asarray(qs, dtype=float).reshape(-1, self.nq))
        m = self.model
        n = len(qs)
        xpos, xmat, sites = np.empty((n, m.ngeom, 3)), np.empty((n, m.ngeom, 9)), np.empty((n, m.nsite, 3))
        if self._chain is None:
            d = self.data
            for i, q in enumerate(qs):
                d.qpos[:] = q
                mujoco.mj_kinematics(m, d)
                xpos[i], xmat[i], sites[i] = d.geom_xpos, d.geom_xmat, d.site_xpos
            return xpos, xmat, sites
        _compiled_tree_kinematics()(qs, *self._chain, xpos, xmat, sites)
        return xpos, xmat, sites

    def fingertip_pose(self, q: np.ndarray) -> np.ndarray:
        return self.site_pose(q, self.fingertip_site)

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        return self.site_pose(q, self.flange_site)


def _quat_mat(quat: np.ndarray) -> np.ndarray:
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=float))
    return R.reshape(3, 3)


def _hinge_chain(m: mujoco.MjModel):
    """The arrays _tree_kinematics reads, or None when a body has more than one joint, a
    joint that is not a hinge, is a mocap body, or comes before its parent."""
    nb = m.nbody
    jnt = np.full(nb, -1, np.int64)
    for b in range(1, nb):
        if m.body_jntnum[b] > 1 or m.body_mocapid[b] >= 0 or m.body_parentid[b] >= b:
            return None
        if m.body_jntnum[b] == 1:
            j = int(m.body_jntadr[b])
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                return None
            jnt[b] = j
    body_R = np.array([_quat_mat(q) for q in m.body_quat])
    geom_R = np.array([_quat_mat(q) for q in m.geom_quat]).reshape(-1, 3, 3)
    qadr = np.array([m.jnt_qposadr[j] if j >= 0 else -1 for j in jnt], np.int64)
    axis = np.array([m.jnt_axis[j] if j >= 0 else (0.0, 0.0, 1.0) for j in jnt], float)
    anchor = np.array([m.jnt_pos[j] if j >= 0 else (0.0, 0.0, 0.0) for j in jnt], float)
    q0 = np.array([m.qpos0[qadr[b]] if qadr[b] >= 0 else 0.0 for b in range(nb)], float)
    return (m.body_parentid.astype(np.int64), qadr, q0, np.ascontiguousarray(m.body_pos), body_R, axis, anchor,
            m.geom_bodyid.astype(np.int64), np.ascontiguousarray(m.geom_pos), geom_R,
            m.site_bodyid.astype(np.int64), np.ascontiguousarray(m.site_pos))


def _tree_kinematics(qs, parent, qadr, q0, body_pos, body_R, axis, anchor, geom_body, geom_pos, geom_R,
                     site_body, site_pos, xpos, xmat, sites):
    """Forward kinematics of a tree of hinge joints for each row of qs (see
    ArmModel.batch_kinematics): a body's frame is its parent's moved by body_pos and turned
    by body_R, then turned about its hinge (axis through anchor, body frame) by q - qpos0."""
    nb = parent.shape[0]
    bp = np.zeros((nb, 3))
    bR = np.zeros((nb, 3, 3))
    Rl = np.zeros((3, 3))
    Rj = np.zeros((3, 3))
    for r in range(3):
        bR[0, r, r] = 1.0  # the world frame
    for i in range(qs.shape[0]):
        for b in range(1, nb):
            p = parent[b]
            for r in range(3):
                bp[b, r] = bp[p, r] + bR[p, r, 0] * body_pos[b, 0] + bR[p, r, 1] * body_pos[b, 1] + bR[p, r, 2] * body_pos[b, 2]
                for c in range(3):
                    Rl[r, c] = bR[p, r, 0] * body_R[b, 0, c] + bR[p, r, 1] * body_R[b, 1, c] + bR[p, r, 2] * body_R[b, 2, c]
            if qadr[b] >= 0:
                th = qs[i, qadr[b]] - q0[b]
                ax, ay, az = axis[b, 0], axis[b, 1], axis[b, 2]
                cth, sth = np.cos(th), np.sin(th)
                v = 1.0 - cth
                Rj[0, 0], Rj[0, 1], Rj[0, 2] = cth + ax * ax * v, ax * ay * v - az * sth, ax * az * v + ay * sth
                Rj[1, 0], Rj[1, 1], Rj[1, 2] = ay * ax * v + az * sth, cth + ay * ay * v, ay * az * v - ax * sth
                Rj[2, 0], Rj[2, 1], Rj[2, 2] = az * ax * v - ay * sth, az * ay * v + ax * sth, cth + az * az * v
                for r in range(3):
                    # the anchor stays where it was: p' = p + Rl a - (Rl Rj) a
                    wa = Rl[r, 0] * anchor[b, 0] + Rl[r, 1] * anchor[b, 1] + Rl[r, 2] * anchor[b, 2]
                    for c in range(3):
                        bR[b, r, c] = Rl[r, 0] * Rj[0, c] + Rl[r, 1] * Rj[1, c] + Rl[r, 2] * Rj[2, c]
                    bp[b, r] += wa
                for r in range(3):
                    bp[b, r] -= bR[b, r, 0] * anchor[b, 0] + bR[b, r, 1] * anchor[b, 1] + bR[b, r, 2] * anchor[b, 2]
            else:
                for r in range(3):
                    for c in range(3):
                        bR[b, r, c] = Rl[r, c]
        for g in range(geom_body.shape[0]):
            b = geom_body[g]
            for r in range(3):
                xpos[i, g, r] = bp[b, r] + bR[b, r, 0] * geom_pos[g, 0] + bR[b, r, 1] * geom_pos[g, 1] + bR[b, r, 2] * geom_pos[g, 2]
                for c in range(3):
                    xmat[i, g, 3 * r + c] = bR[b, r, 0] * geom_R[g, 0, c] + bR[b, r, 1] * geom_R[g, 1, c] + bR[b, r, 2] * geom_R[g, 2, c]
        for k in range(site_body.shape[0]):
            b = site_body[k]
            for r in range(3):
                sites[i, k, r] = bp[b, r] + bR[b, r, 0] * site_pos[k, 0] + bR[b, r, 1] * site_pos[k, 1] + bR[b, r, 2] * site_pos[k, 2]


@lru_cache(maxsize=1)
def _compiled_tree_kinematics():
    """_tree_kinematics compiled by numba (once per process; cached on disk beside this file)."""
    import numba

    return numba.njit(cache=True, nogil=True)(_tree_kinematics)
