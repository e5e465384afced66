"""The MuJoCo twin of the cell: one model built from a scene, a cell and a mode.

The MuJoCo world frame is the UR5e base frame in both modes, so poses read off the twin are
directly comparable with the real robot's. "arm" puts the UR5e with its tool and wrist camera
on its base; "fingertip" replaces the arm with a floating finger on three slide joints (the
paper's setting), which is much cheaper and is used for training and large evaluations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hardware.sim.calibration_board import (
    GEOM_PREFIX as BOARD_GEOM_PREFIX,
    BoardTexture,
    board_asset_xml,
    board_geom_xml,
    fill_texture,
)
from hardware.sim.cell import TABLE_THICKNESS, CellSpec, matrix_quat, pose_matrix
from hardware.sim.randomize import PLAIN_FINGER_FRICTION, PLAIN_FRICTION, PLAIN_SOLIMP, PLAIN_SOLREF, ContactDraw, apply_contact, apply_lighting
from hardware.sim.scene import SceneSpec
from hardware.sim.shapes import contact_attrs, mesh_assets_xml, parts_xml

FINGER_PARK_HEIGHT = 0.35  # fingertip-mode finger rests this far above the table, out of view
OBJECT_GROUP = 2  # geom group of the scene objects (ray casting looks at groups 0 and 2)
ROBOT_GROUP = 3  # geom group of the arm / finger (never seen by the ray-cast heightmap)
# TwinWorld.settle_still: the scene is still when no point of any object moves faster than
# STILL_SPEED at STILL_CHECKS consecutive checks STILL_CHECK_S apart.
STILL_SPEED = 0.002  # m/s
STILL_CHECK_S = 0.01
STILL_CHECKS = 3


@dataclass
class WorldOptions:
    mode: str = "arm"  # "arm" or "fingertip"
    timestep: float = 0.002
    fingertip_radius: float = 0.005
    overhead_camera: bool = True
    # Offscreen framebuffer must hold the largest image any camera renders.
    offscreen_size: tuple[int, int] = (1280, 720)
    paper_camera_fovy_deg: float = 45.0
    arm_spec: object | None = None  # hardware.ur5e.model.ArmSpec in arm mode
    home_joints: np.ndarray | None = None
    extra_worldbody: list[str] = field(default_factory=list)
    # Calibration worlds only (all off by default, leaving the model as it was):
    # multisample anti-aliasing of offscreen renders (board corners do not alias), a printed
    # board on the table or held by the flange (visual only; see calibration_board.py), and
    # an offset of the overhead camera from its nominal pose (OpenCV camera frame,
    # T_nominal_true), so a fixed camera's true pose can differ from the nominal one.
    offsamples: int = 0
    calibration_board: BoardTexture | None = None
    held_board: BoardTexture | None = None
    overhead_offset: np.ndarray | None = None
    # Randomised twins only (hardware.sim.randomize; off by default): the episode's table and
    # finger contact parameters, and the lights' intensity scale.
    contact: ContactDraw | None = None
    light_scale: float = 1.0


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _look_at_axes(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """MuJoCo camera xyaxes (right, up) for a camera at eye looking at target, z up."""
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return np.concatenate([right, up])


def build_world_xml(scene: SceneSpec, cell: CellSpec, opts: WorldOptions) -> str:
    T = cell.T_base_table
    table_pos = T[:3, 3]
    table_quat = matrix_quat(T[:3, :3])
    top = []
    top.append(f'<mujoco model="tso_twin_{scene.env}_{scene.seed}">')
    top.append('<compiler angle="radian" autolimits="true"/>')
    top.append(
        f'<option timestep="{opts.timestep}" integrator="implicitfast" cone="pyramidal" '
        f'impratio="1"><flag warmstart="enable"/></option>'
    )
    ow, oh = opts.offscreen_size
    top.append(
        f'<visual><global offwidth="{ow}" offheight="{oh}"/>'
        f'<quality shadowsize="0" offsamples="{int(opts.offsamples)}"/><map znear="0.01" zfar="5"/>'
        '<headlight ambient="0.35 0.35 0.35" diffuse="0.25 0.25 0.25" specular="0 0 0"/></visual>'
    )
    top.append(
        "<default>"
        f'<geom friction="{_fmt(PLAIN_FRICTION)}" solref="{_fmt(PLAIN_SOLREF)}" solimp="{_fmt(PLAIN_SOLIMP)}"/>'
        "</default>"
    )
    top.append(
        "<asset>"
        '<texture name="grid" type="2d" builtin="checker" rgb1="0.35 0.35 0.35" rgb2="0.3 0.3 0.3" width="64" height="64"/>'
        '<material name="floor" texture="grid" texrepeat="8 8" reflectance="0"/>'
        '<material name="table" rgba="0.78 0.78 0.76 1" reflectance="0"/>'
        + "".join(board_asset_xml(n, b) for n, b in _boards(opts))
        + "".join(mesh_assets_xml(o.name, o.parts) for o in scene.objects)
        + "</asset>"
    )
    if opts.mode == "arm" and opts.arm_spec is not None:
        from hardware.ur5e import model as ur5e_model

        defaults = getattr(ur5e_model, "arm_defaults_xml", None)
        if defaults is not None:
            top.append(defaults())
    wb = ["<worldbody>"]
    floor_z = table_pos[2] - 0.4
    wb.append(f'<geom name="floor" type="plane" size="3 3 0.1" pos="0 0 {floor_z:.4f}" material="floor" group="0"/>')
    wb.append(f'<body name="table" pos="{_fmt(table_pos)}" quat="{_fmt(table_quat)}">')
    wb.append(
        f'<geom name="table_top" type="box" size="{cell.half_x} {cell.half_y} {TABLE_THICKNESS / 2}" '
        f'pos="0 0 {-TABLE_THICKNESS / 2}" material="table" group="0"/>'
    )
    if cell.walls:
        for i, (c, h) in enumerate(cell.wall_boxes()):
            wb.append(f'<geom name="wall_{i}" type="box" size="{_fmt(h)}" pos="{_fmt(c)}" rgba="0.55 0.45 0.35 1" group="0"/>')
    # The paper's simulated camera: straight down from 0.75 m, 640x480, fovy 45 deg.
    # MuJoCo cameras look along their -z with +y up; this one has image up = table +y.
    if opts.overhead_camera and opts.overhead_offset is None:
        wb.append(f'<camera name="overhead" pos="0 0 0.75" xyaxes="1 0 0 0 1 0" fovy="{opts.paper_camera_fovy_deg}"/>')
    elif opts.overhead_camera:
        # OpenCV frame of the nominal overhead camera (x = table x, y = -table y, z down), moved
        # by the offset; MuJoCo's camera frame is that one turned by pi about its x axis.
        T_cv = np.eye(4)
        T_cv[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T_cv[2, 3] = 0.75
        T_cv = T_cv @ np.asarray(opts.overhead_offset, dtype=float)
        q = matrix_quat(T_cv[:3, :3] @ np.diag([1.0, -1.0, -1.0]))
        wb.append(f'<camera name="overhead" pos="{_fmt(T_cv[:3, 3])}" quat="{_fmt(q)}" fovy="{opts.paper_camera_fovy_deg}"/>')
    if opts.calibration_board is not None:
        wb.append(board_geom_xml(BOARD_GEOM_PREFIX, opts.calibration_board, _fmt, matrix_quat))
    wb.append('<site name="table_frame" pos="0 0 0" size="0.005" rgba="0 0 0 0" group="5"/>')
    wb.append("</body>")
    # A view of the whole cell for people (scene export, records); not used by the app.
    # It looks at the point half-way between the robot base and the table centre.
    look = 0.5 * table_pos
    eye = look + T[:3, :3] @ np.array([0.35, -1.25, 0.9])
    wb.append(f'<camera name="cell_view" pos="{_fmt(eye)}" xyaxes="{_fmt(_look_at_axes(eye, look))}" fovy="50"/>')
    # Light from above without shadows (shadows are off in the renderer too).
    wb.append(f'<light name="top" pos="{_fmt(table_pos + [0, 0, 1.5])}" dir="0 0 -1" directional="true" castshadow="false" diffuse="0.35 0.35 0.35" specular="0 0 0"/>')
    for o in scene.objects:
        Tw = T @ pose_matrix(o.pos, o.quat)
        q = matrix_quat(Tw[:3, :3])
        wb.append(f'<body name="obj_{o.name}" pos="{_fmt(Tw[:3, 3])}" quat="{_fmt(q)}">')
        wb.append(f'<freejoint name="obj_{o.name}_free"/>')
        attrs = f'rgba="{_fmt(o.rgba)}" group="{OBJECT_GROUP}" {contact_attrs(o.shape)}'
        if o.friction is not None:
            attrs += f' friction="{_fmt((o.friction, *PLAIN_FRICTION[1:]))}"'
        if o.parts:
            wb.append(parts_xml(o.name, o.parts, o.mass, attrs))
        else:
            wb.append(f'<geom name="{o.name}" type="box" size="{_fmt(o.half_size)}" mass="{o.mass}" {attrs}/>')
        wb.append("</body>")
    actuators: list[str] = []
    if opts.mode == "fingertip":
        park = T @ np.array([0.0, 0.0, FINGER_PARK_HEIGHT, 1.0])
        # Slide joints in the world frame; position actuators stiff enough that pushing a 50 g
        # box deflects the finger by well under a millimetre.
        wb.append(f'<body name="finger" pos="{_fmt(park[:3])}" gravcomp="1">')
        for ax, name in ((("1 0 0"), "finger_x"), (("0 1 0"), "finger_y"), (("0 0 1"), "finger_z")):
            wb.append(f'<joint name="{name}" type="slide" axis="{ax}" range="-2 2" damping="0" armature="0.01"/>')
        wb.append(
            f'<geom name="fingertip" type="sphere" size="{opts.fingertip_radius}" mass="0.5" '
            f'rgba="0.2 0.8 0.2 1" group="{ROBOT_GROUP}" condim="3"/>'
        )
        wb.append('<site name="fingertip" pos="0 0 0" size="0.002" group="5"/>')
        wb.append("</body>")
        for name in ("finger_x", "finger_y", "finger_z"):
            actuators.append(f'<position name="{name}" joint="{name}" kp="4000" kv="90" ctrlrange="-2 2"/>')
    elif opts.mode == "arm":
        if opts.arm_spec is None:
            raise ValueError("arm mode needs WorldOptions.arm_spec (hardware.ur5e.model.ArmSpec)")
        from hardware.ur5e import model as ur5e_model

        held = "" if opts.held_board is None else board_geom_xml(
            BOARD_GEOM_PREFIX + "_held", opts.held_board, _fmt, matrix_quat)
        wb.append(ur5e_model.arm_body_xml(opts.arm_spec, flange_attachments=held))
        actuators.append(ur5e_model.arm_actuators_xml(opts.arm_spec))
    else:
        raise ValueError(f"unknown twin mode {opts.mode!r}; choose 'arm' or 'fingertip'")
    wb.extend(opts.extra_worldbody)
    wb.append("</worldbody>")
    body = top + wb
    if actuators:
        body.append("<actuator>" + "".join(actuators) + "</actuator>")
    body.append("</mujoco>")
    return "\n".join(body)


def _boards(opts: WorldOptions) -> list[tuple[str, BoardTexture]]:
    out = []
    if opts.calibration_board is not None:
        out.append((BOARD_GEOM_PREFIX, opts.calibration_board))
    if opts.held_board is not None and opts.mode == "arm":
        out.append((BOARD_GEOM_PREFIX + "_held", opts.held_board))
    return out


class TwinWorld:
    """A compiled twin: model, data and named handles, plus table-frame helpers."""

    def __init__(self, scene: SceneSpec, cell: CellSpec, opts: WorldOptions):
        self.scene = scene
        self.cell = cell
        self.opts = opts
        self.xml = build_world_xml(scene, cell, opts)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        for name, board in _boards(opts):
            fill_texture(self.model, name, board)
        self.data = mujoco.MjData(self.model)
        self.T_base_table = cell.T_base_table.copy()
        self.T_table_base = np.linalg.inv(self.T_base_table)
        m = self.model
        self.object_names = [o.name for o in scene.objects]
        self.object_body = {o.name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"obj_{o.name}") for o in scene.objects}
        self.object_geom = {o.name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, o.name) for o in scene.objects}
        # Every geom of each object (a two-part object has two; the first is object_geom's).
        self.object_geoms = {n: [g for g in range(m.ngeom) if m.geom_bodyid[g] == b] for n, b in self.object_body.items()}
        self.object_qadr = {
            n: m.jnt_qposadr[m.body_jntadr[b]] for n, b in self.object_body.items()
        }
        self.object_dadr = {n: m.jnt_dofadr[m.body_jntadr[b]] for n, b in self.object_body.items()}
        self._dofs = self._radius = None  # point_speed's, built on first use
        # A calibration world has an empty table: no target.
        has_target = any(o.is_target for o in scene.objects)
        self.target_name = scene.target.name if has_target else None
        self.target_geom = self.object_geom[self.target_name] if has_target else None
        self.table_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table_top")
        self.wall_geoms = [
            g for g in range(m.ngeom) if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith("wall_")
        ]
        self.fingertip_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "fingertip")
        # The pushing end of the tool: the fingertip and, on the arm, the rod's lowest section
        # (hardware.ur5e.model.ROD_TIP_GEOM), which meets a tall object's side while the
        # fingertip pushes at half its height; the gate treats the two alike.
        from hardware.ur5e.model import ROD_TIP_GEOM

        rod_tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, ROD_TIP_GEOM)
        self.push_tool_geoms = frozenset(g for g in (self.fingertip_geom, rod_tip) if g >= 0)
        # Every robot geom goes to ROBOT_GROUP so cameras and ray casts can leave it out.
        self.robot_geoms = np.array([
            g for g in range(m.ngeom)
            if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith(("ur5e_", "fingertip"))
            or m.body_rootid[m.geom_bodyid[g]] in self._robot_roots()
            if not (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith(BOARD_GEOM_PREFIX)
        ], dtype=int)
        m.geom_group[self.robot_geoms] = ROBOT_GROUP
        self.robot_geom_set = set(int(g) for g in self.robot_geoms)
        self.object_geom_set = {g for gs in self.object_geoms.values() for g in gs}
        # The same sets as lookups by geom id, for the per-step contact pass (hardware.sim.contact).
        self.robot_geom_mask = np.zeros(m.ngeom, dtype=bool)
        self.robot_geom_mask[self.robot_geoms] = True
        self.push_tool_mask = np.zeros(m.ngeom, dtype=bool)
        self.push_tool_mask[list(self.push_tool_geoms)] = True
        self.object_geom_mask = np.zeros(m.ngeom, dtype=bool)
        self.object_geom_mask[list(self.object_geom_set)] = True
        if opts.contact is not None:
            apply_contact(m, self.table_geom, self.fingertip_geom, opts.contact)
        elif self.fingertip_geom >= 0:
            m.geom_friction[self.fingertip_geom, 0] = PLAIN_FINGER_FRICTION
        if opts.light_scale != 1.0:
            apply_lighting(m, opts.light_scale)
        if opts.mode == "arm" and opts.home_joints is not None:
            self.set_arm_joints(opts.home_joints)
        if opts.mode == "fingertip":
            park = self.T_base_table @ np.array([0.0, 0.0, FINGER_PARK_HEIGHT, 1.0])
            fj = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ("finger_x", "finger_y", "finger_z")]
            self.finger_qadr = np.array([m.jnt_qposadr[j] for j in fj])
            self.finger_dadr = np.array([m.jnt_dofadr[j] for j in fj])
            self.finger_body_pos0 = park[:3].copy()
            self.data.qpos[self.finger_qadr] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _robot_roots(self) -> set[int]:
        m = self.model
        roots = set()
        for name in ("ur5e_base", "finger"):
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            if b >= 0:
                roots.add(int(m.body_rootid[b]))
        return roots

    # ---- arm -------------------------------------------------------------------------
    def arm_joint_ids(self) -> np.ndarray:
        from hardware.ur5e.dh import JOINT_NAMES

        return np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES])

    def set_arm_joints(self, q: np.ndarray) -> None:
        ids = self.arm_joint_ids()
        self.data.qpos[self.model.jnt_qposadr[ids]] = q
        self.data.qvel[self.model.jnt_dofadr[ids]] = 0.0
        self.data.ctrl[: len(q)] = q
        mujoco.mj_forward(self.model, self.data)

    # ---- objects, in the table frame ----------------------------------------------------
    def object_pose(self, name: str) -> np.ndarray:
        """T_table_object (4x4)."""
        b = self.object_body[name]
        Tw = np.eye(4)
        Tw[:3, :3] = self.data.xmat[b].reshape(3, 3)
        Tw[:3, 3] = self.data.xpos[b]
        return self.T_table_base @ Tw

    def poses(self) -> dict[str, np.ndarray]:
        return {n: self.object_pose(n) for n in self.object_names}

    def object_speed(self) -> float:
        """Largest linear speed of any object (m/s), to tell when the scene has settled."""
        best = 0.0
        for n in self.object_names:
            a = self.object_dadr[n]
            best = max(best, float(np.linalg.norm(self.data.qvel[a : a + 3])))
        return best

    def point_speed(self) -> float:
        """Largest speed of any point of any object (m/s): |v| + |w| r per box, v its centre's
        velocity, w its angular velocity and r its half-diagonal (a box spinning or rocking in
        place moves, though its centre may not)."""
        speeds = self._point_speeds()
        return float(np.max(speeds)) if len(speeds) else 0.0

    def object_point_speeds(self) -> dict[str, float]:
        """point_speed of each object by itself."""
        return dict(zip(self.object_names, (float(v) for v in self._point_speeds())))

    def _point_speeds(self) -> np.ndarray:
        if self._dofs is None:
            self._dofs = np.array([np.arange(self.object_dadr[n], self.object_dadr[n] + 6) for n in self.object_names],
                                  dtype=int).reshape(-1, 6)
            self._radius = np.array([np.linalg.norm(o.half_size) for o in self.scene.objects], dtype=float)
        v = self.data.qvel[self._dofs]
        return np.linalg.norm(v[:, :3], axis=1) + np.linalg.norm(v[:, 3:], axis=1) * self._radius

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def settle(self, seconds: float, speed_tol: float = 0.002) -> float:
        """Step until no object's centre moves faster than `speed_tol` (checked every 50 ms)
        or `seconds` have passed; returns the simulated time spent. The scene generators
        settle this way (their scenes depend on it, so it stays as it is); pushes settle with
        settle_still."""
        chunk = max(1, int(round(0.05 / self.model.opt.timestep)))
        steps = int(round(seconds / self.model.opt.timestep))
        done = 0
        while done < steps:
            self.step(chunk)
            done += chunk
            if self.object_speed() < speed_tol:
                break
        return done * self.model.opt.timestep

    def settle_still(self, seconds: float, speed_tol: float = STILL_SPEED, every: float = STILL_CHECK_S,
                     checks: int = STILL_CHECKS) -> float:
        """Step until nothing moves: no point of any object faster than `speed_tol` at `checks`
        consecutive checks `every` seconds apart (one check could catch a rocking box at the
        turn), or until `seconds` have passed. Returns the simulated time spent."""
        dt = self.model.opt.timestep
        chunk = max(1, int(round(every / dt)))
        steps = int(round(seconds / dt))
        done = still = 0
        while done < steps:
            n = min(chunk, steps - done)
            self.step(n)
            done += n
            still = still + 1 if self.point_speed() < speed_tol else 0
            if still >= checks:
                break
        return done * dt
