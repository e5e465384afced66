"""The twin's UR5e as the emulated controller's arm: joints, servos, tool wrench, contacts.

It owns a ``hardware.sim.world.TwinWorld`` in arm mode and steps it with the position
servos the way ``hardware.sim.robot.TwinRobot`` drives them (reference + velocity
feed-forward), so an arm moved through the emulator behaves like the twin the app knows.
The TCP wrench is what a wrist force/torque sensor would read: the net contact force of the
world on the tool (rod, fingertip, camera, bracket), in the base frame, about the TCP.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hardware.sim.cell import CellSpec
from hardware.sim.contact import worst_robot_contact
from hardware.sim.scene import ObjectSpec, SceneSpec, TARGET_RGBA, yaw_quat
from hardware.sim.ur_controller.settings import EmulatorSettings
from hardware.sim.world import TwinWorld, WorldOptions
from hardware.ur5e.model import ACTUATOR_LAG_S, FLANGE_SITE, TOOL_GEOMS, ArmSpec
from hardware.ur5e.pose import matrix_to_pose, pose_to_matrix


def default_scene() -> SceneSpec:
    """One 3 x 3 x 2 cm target box at the table centre (a world needs a target)."""
    half = (0.015, 0.015, 0.01)
    return SceneSpec("emulator", 0, [ObjectSpec("target", half, (0.0, 0.0, half[2]), yaw_quat(0.0), True, TARGET_RGBA)])


class TwinArm:
    def __init__(self, settings: EmulatorSettings):
        self.settings = settings
        self.cell = CellSpec(T_base_table=np.asarray(settings.T_base_table, dtype=float), size_x=settings.table_size[0],
                             size_y=settings.table_size[1], walls=settings.walls)
        self.spec = ArmSpec(rod_length=settings.rod_length, fingertip_radius=settings.fingertip_radius,
                            camera_fovy_deg=settings.camera_fovy_deg, camera_offset=tuple(settings.camera_offset),
                            dh=settings.dh_table)
        self.world: TwinWorld
        scene = SceneSpec.from_dict(settings.scene) if settings.scene else default_scene()
        self.load_scene(scene, np.asarray(settings.home_joints, dtype=float))

    # ---- world ------------------------------------------------------------------------
    def load_scene(self, scene: SceneSpec, joints: np.ndarray) -> None:
        opts = WorldOptions(mode="arm", timestep=self.settings.timestep, fingertip_radius=self.settings.fingertip_radius,
                            overhead_camera=False, offscreen_size=(64, 64), arm_spec=self.spec,
                            home_joints=np.asarray(joints, dtype=float))
        self.world = TwinWorld(scene, self.cell, opts)
        m = self.world.model
        ids = self.world.arm_joint_ids()
        self._qadr = m.jnt_qposadr[ids]
        self._dadr = m.jnt_dofadr[ids]
        self._flange = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, FLANGE_SITE)
        self._tool = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in TOOL_GEOMS}
        self._tool.discard(-1)
        self._force6 = np.zeros(6)

    @property
    def scene(self) -> SceneSpec:
        return self.world.scene

    def set_joints(self, q: np.ndarray) -> None:
        self.world.set_arm_joints(np.asarray(q, dtype=float))

    # ---- state ------------------------------------------------------------------------
    def q(self) -> np.ndarray:
        return self.world.data.qpos[self._qadr].copy()

    def qd(self) -> np.ndarray:
        return self.world.data.qvel[self._dadr].copy()

    def time(self) -> float:
        return float(self.world.data.time)

    def T_base_flange(self) -> np.ndarray:
        d = self.world.data
        T = np.eye(4)
        T[:3, :3] = d.site_xmat[self._flange].reshape(3, 3)
        T[:3, 3] = d.site_xpos[self._flange]
        return T

    def tcp_pose(self, tcp_offset: np.ndarray) -> np.ndarray:
        """[x, y, z, rx, ry, rz] of the TCP in the base frame (the controller's actual_TCP_pose)."""
        return matrix_to_pose(self.T_base_flange() @ pose_to_matrix(tcp_offset))

    def tool_wrench(self, p_tcp: np.ndarray) -> np.ndarray:
        """[Fx, Fy, Fz, Tx, Ty, Tz]: the world's contact forces on the tool, base frame, N and
        N m about the point p_tcp."""
        m, d = self.world.model, self.world.data
        wrench = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            on1, on2 = int(c.geom1) in self._tool, int(c.geom2) in self._tool
            if on1 == on2:
                continue
            mujoco.mj_contactForce(m, d, i, self._force6)
            # The contact frame's rows are (normal, tangent, tangent); the normal points from
            # geom1 to geom2 and the force is the one geom1 exerts on geom2.
            F = c.frame.reshape(3, 3).T @ self._force6[:3]
            if on1:
                F = -F
            wrench[:3] += F
            wrench[3:] += np.cross(c.pos - p_tcp, F)
        return wrench

    def worst_contact(self) -> tuple[float, str]:
        """The contact a real controller's collision detection would judge (``worst_robot_contact``)."""
        return worst_robot_contact(self.world)

    # ---- motion -----------------------------------------------------------------------
    def step(self, q_ref: np.ndarray, qd_ref: np.ndarray, nstep: int) -> None:
        """Physics steps toward the reference; the feed-forward cancels the servos' lag."""
        d = self.world.data
        d.ctrl[:6] = q_ref + ACTUATOR_LAG_S * qd_ref
        mujoco.mj_step(self.world.model, d, nstep=nstep)

    def brake(self) -> None:
        """Hold where the arm is now, at rest (a stop by the safety system)."""
        d = self.world.data
        d.ctrl[:6] = d.qpos[self._qadr]
        d.qvel[self._dadr] = 0.0

    # ---- the world for other processes ---------------------------------------------------
    def objects(self) -> dict[str, dict]:
        """Every object's pose: table frame (4x4) and base frame (MuJoCo free-joint qpos)."""
        w = self.world
        out = {}
        for name in w.object_names:
            a = w.object_qadr[name]
            out[name] = {"T_table_object": w.object_pose(name).tolist(),
                         "qpos_base": [float(x) for x in w.data.qpos[a:a + 7]]}
        return out
