"""The arm's kinematic model for planning: a compiled standalone UR5e with its tool.

It is only ever posed (forward kinematics), never stepped; it holds no world. The planner,
the IK solver and the gate each keep what they derive from it (solver state, geometry
tables) themselves.
"""

from __future__ import annotations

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

    Its base frame is the UR base frame, so every pose here is ``T_base_*``.
    """

    def __init__(self, spec: ArmSpec) -> None:
        self.spec = spec
        self.model = mujoco.MjModel.from_xml_string(standalone_arm_xml(self.spec))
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

    def fingertip_pose(self, q: np.ndarray) -> np.ndarray:
        return self.site_pose(q, self.fingertip_site)

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        return self.site_pose(q, self.flange_site)
