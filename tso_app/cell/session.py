"""A session is the app's view of one cell: perception, execution, the scenes and, where a
simulator knows it, the ground truth. ``CellSession`` runs on whatever drivers the factory
(``hardware.factory``) builds from the config; the App only ever sees the ``Session``
interface below and never asks which drivers it has.

``build_session(cfg, ...)`` is the one place that turns the config into a session:
- the twin, arm mode: the UR5e twin with its rendered wrist D415 (what ``run --fake`` uses);
- the twin, fingertip mode: the paper's floating finger seen from straight above
  (evaluation, training);
- the real cell: the drivers named in the config (``[robot] driver``, ``[camera] driver``),
  with a person resetting the table between episodes.
A twin camera may stand beside any robot driver: it looks at the twin's world, wherever the
arm that moves it runs (the UR controller emulator runs it in another process).
"""

from __future__ import annotations

from functools import partial
from typing import Protocol

from tso_app.config import AppConfig
from tso_app.errors import BadInput


# The real cell's first motion of a run goes at this fraction of the configured speeds.
FIRST_MOTION_SCALE = 0.25


class Session(Protocol):
    """What the App needs of a cell."""

    spec: object  # policies.features.FeatureSpec
    mode: str  # "arm" or "fingertip"
    perception: object  # observe() -> tso_app.runtime.perception.Observed
    execution: object  # plan(push) -> PlanResult; execute(plan) -> dict

    def connect(self) -> None: ...

    def begin_episode(self, env: str, seed: int, index: int, total: int) -> dict: ...

    def go_home(self) -> None: ...

    def ground_truth(self): ...

    def robot_status(self): ...

    def stop_robot(self) -> None: ...

    def calibration_record(self) -> dict: ...

    def devices(self) -> list[dict]: ...

    def close(self) -> None: ...


class CellSession:
    """Any drivers, one cell. ``robot`` / ``camera`` are None where there is none (fingertip
    mode has neither: the finger and the top view are parts of the twin)."""

    def __init__(self, *, spec, mode: str, perception, execution, scenarios, d_sing: float,
                 robot=None, camera=None, calibration=None, twin=None, description: str = "", closers=(),
                 check_camera: bool = False):
        self.spec = spec
        self.mode = mode
        self.perception = perception
        self.execution = execution
        self.scenarios = scenarios
        self.d_sing = d_sing
        self.robot = robot
        self.camera = camera
        self.calibration = calibration
        self.twin = twin  # the local twin where there is one (tests, the MuJoCo viewer)
        self.description = description
        self.closers = list(closers)  # what else close() ends (the UR controller emulator)
        # the calibration file was loaded before the camera streamed: compare them at connect
        self.check_camera = check_camera

    def connect(self) -> None:
        # The camera first: its start (warm-up frames, a USB link coming up) can take seconds,
        # and a connected arm's watchdog wants the main loop to check in (hardware.liveness).
        if self.camera is not None:
            self.camera.start()
            if self.check_camera:
                from tso_app.cell import check_camera

                check_camera(self.calibration, self.camera)  # the camera the file was made with (exit 2)
        if self.robot is not None:
            self.robot.connect()
            # The arm's own kinematics, as its driver fitted them to the controller: planning,
            # the gate and IK use the same model as the driver's flange pose (perception).
            table = getattr(self.robot, "kinematics", None)
            if table is not None and hasattr(self.execution, "use_kinematics"):
                self.execution.use_kinematics(table)

    def begin_episode(self, env: str, seed: int, index: int, total: int) -> dict:
        return self.scenarios.next_scene(env, seed, index, total)

    def go_home(self) -> None:
        if self.robot is not None:
            self.execution.go_home()

    def ground_truth(self):
        return self.scenarios.ground_truth(self.d_sing)

    def robot_status(self):
        return None if self.robot is None else self.robot.status()

    def stop_robot(self) -> None:
        if self.robot is not None:
            self.robot.stop()

    def devices(self) -> list[dict]:
        """The identity of each device (``hardware.types.DeviceIdentity``), as read at connect:
        the robot's (its controller's model, serial, firmware; the twin's own)."""
        out = []
        for device in (self.robot, self.camera):
            identity = getattr(device, "identity", None) if device is not None else None
            if identity is not None:
                out.append(identity.to_dict())
        return out

    def calibration_record(self) -> dict:
        if self.calibration is None:
            return {"source": "twin fingertip mode: no camera, the heightmap is the twin's top view in the table frame"}
        return self.calibration.to_dict()

    def close(self) -> None:
        try:
            if self.camera is not None:
                self.camera.stop()
        finally:
            try:
                if self.robot is not None:
                    self.robot.disconnect()
            finally:
                for close in self.closers:
                    close()


def build_session(cfg: AppConfig, *, fake: bool, mode: str | None = None, env: str | None = None,
                  camera_faults: dict | None = None, robot_faults: dict | None = None,
                  planner_offset: float = 0.0, robot: str | None = None, camera: str | None = None,
                  calibration: str | None = None, rtde: bool = False, confirm_first_motion=None,
                  record_camera: str | None = None, ask=None, randomize="none") -> CellSession:
    """--fake replaces both drivers by the twin's; otherwise the config's drivers are used
    ([robot] driver, [camera] driver), ``robot`` / ``camera`` naming others (--robot ur5e).

    Where the camera and the table are comes from ``calibration`` (a file, as --calibration
    gives it), else [calibration] file, else (the twin only) the twin's own truth; the real
    cell refuses to run without a calibration file. ``planner_offset`` (m, fault drills only)
    shifts the table the planner believes in, as a calibration that is far off would. ``ask``
    is how the real cell's person is prompted.

    ``rtde`` (with ``fake``): the twin's arm runs in a UR controller emulator started here, moved
    by the real UR5e driver over ur-rtde; the twin camera and the ground truth look at a local
    mirror of its world. ``confirm_first_motion(what)``: the real cell's first motion of the
    run goes at FIRST_MOTION_SCALE of the configured speeds, once this returns (it raises
    tso_app.runtime.scenarios.OperatorStopped to stop). ``record_camera``: record the camera's frames to
    this .db3 (the D415 through its driver; the twin camera through the SDK's recorder).
    ``randomize``: the twin's randomisation profile ("none": the plain twin; "train", "eval":
    tso_app.cell.randomization), for the local twin only."""
    from tso_app import cell

    env = env or cfg.episode.env
    mode = mode or cfg.sim.mode
    spec = cell.feature_spec(cfg)
    robot_driver = "twin" if fake else (robot or cfg.robot.driver)
    camera_driver = "twin" if fake else (camera or cfg.camera.driver)
    cell.check_real_arm_camera(cfg, robot_driver, camera_driver, "--camera" if camera else "[camera] driver")
    randomized = cell.randomization(cfg, randomize) is not None
    if randomized and (rtde or not (robot_driver == "twin" and camera_driver == "twin")):
        raise BadInput("randomises the local twin only: both drivers the twin's (--fake), without the UR controller "
                       "emulator (--rtde)", field="--randomize")
    if robot_driver == "twin" and mode == "fingertip":
        if calibration:
            raise BadInput("fingertip mode has no camera to calibrate (the finger is seen from straight above); "
                           "use it with arm mode", field="--calibration")
        if cfg.calibration.path is not None:
            # Unused here, but named in the config: a broken file is found now, not on the real cell.
            cell.calibration_from_file(cfg, device=cfg.camera.intrinsics == "device")
        return _fingertip_session(cfg, spec, env, randomize)
    from hardware.factory import make_camera, make_robot
    from tso_app.runtime.execution import ArmExecution
    from tso_app.runtime.perception import CameraPerception
    from tso_app.runtime.scenarios import OperatorScenarios, TwinScenarios

    # A twin camera has the twin's truth to fall back on; a real one needs its calibration.
    device_k = cell.uses_device_intrinsics(cfg, camera_driver)
    calibration_used = _calibration(cfg, real=camera_driver != "twin", path=calibration, device=device_k)
    closers = []
    if rtde:
        twin, robot_obj, closers = _emulated_arm(cfg, env, robot_faults)
        robot_driver = "ur5e (over ur-rtde to the UR controller emulator)"
    else:
        twin = cell.make_twin(cfg, "arm", env, randomize) if "twin" in (robot_driver, camera_driver) else None
        robot_obj = make_robot(robot_driver, cell.robot_settings(cfg, robot_driver), twin=twin, faults=robot_faults)
    try:
        camera_obj = make_camera(camera_driver, cell.camera_settings(cfg, camera_driver, record_file=record_camera),
                                 twin=twin, faults=camera_faults)
        if record_camera and camera_driver == "twin":
            from tso_app.runtime.camera_recording import RecordingCamera

            camera_obj = RecordingCamera(camera_obj, record_camera, cfg.camera.fps)
    except BaseException:
        for close in closers:
            close()
        raise
    T_plan = calibration_used.T_base_table.copy()
    if planner_offset:
        T_plan[0, 3] += planner_offset  # fault drill: a calibration that is far off
    planner = cell.make_planner(cfg, T_plan)
    if cfg.camera.mount == "wrist":
        problem = planner.observation_pose_problem(cfg.robot.home_joints, calibration_used.T_flange_camera)
        if problem and not planner_offset:
            raise BadInput(f"{problem}; set the home pose for this table", file=cfg.origin("robot", "home_joints_deg"),
                           field="[robot] home_joints_deg")
    perception = CameraPerception(camera_obj, robot_obj, calibration_used, spec, cfg.camera.mount,
                                  cfg.camera.timeout_s, walls=cell.cell_walls(cfg, env),
                                  depth_frames=cfg.camera.depth_frames)
    scenarios = TwinScenarios(twin, partial(cell.scene_generation_input, cfg)) if twin is not None else OperatorScenarios(ask)
    first = None
    if confirm_first_motion is not None:
        from tso_app.runtime.execution import FirstMotion

        first = FirstMotion(cell.make_planner(cfg, T_plan, FIRST_MOTION_SCALE), confirm_first_motion, FIRST_MOTION_SCALE)
    execution = ArmExecution(robot_obj, planner, cfg.robot.home_joints, first_motion=first)
    return CellSession(spec=spec, mode="arm", perception=perception, execution=execution, scenarios=scenarios,
                       d_sing=cfg.episode.d_sing, robot=robot_obj, camera=camera_obj, calibration=calibration_used,
                       twin=twin, description=f"robot {robot_driver}, camera {camera_driver}", closers=closers,
                       check_camera=device_k)


def _emulated_arm(cfg: AppConfig, env: str, faults: dict | None):
    """(mirrored twin, UR5e driver on 127.0.0.1, [stop the emulator]): the twin's arm in a UR
    controller emulator of its own process, with a fault drill armed if asked."""
    from hardware.factory import make_robot
    from hardware.sim.mirror import MirroredTwin
    from hardware.sim.ur_controller import EmulatorPortsBusy, start_emulator
    from tso_app import cell

    host = "127.0.0.1"
    try:
        emulator = start_emulator(cell.ur_emulator_settings(cfg, env=env), host)
    except EmulatorPortsBusy as e:
        raise BadInput(str(e), field="--rtde") from None
    try:
        twin = MirroredTwin(cell.twin_settings(cfg, "arm", env), emulator.side)
        robot = make_robot("ur5e", cell.ur5e_settings(cfg, host=host))
    except BaseException:
        emulator.stop()
        raise
    closers = [emulator.stop]
    if faults:
        from tso_app.runtime.drills import EmulatorDrill

        drill = EmulatorDrill(emulator, faults)
        robot = drill.wrap(robot)
        closers.insert(0, drill.stop)
    return twin, robot, closers


def _calibration(cfg: AppConfig, *, real: bool, path: str | None, device: bool = False):
    """The calibration the session perceives and plans with (see build_session); ``device``:
    the camera's intrinsics are compared with the file's once it streams (cell.check_camera)."""
    from pathlib import Path

    from tso_app import cell

    if path:
        return cell.calibration_from_file(cfg, Path(path), device=device)
    if cfg.calibration.path is not None:
        return cell.calibration_from_file(cfg, device=device)
    if real:
        raise BadInput("the real cell needs a calibration file: run tso-app calibrate, then set it here or pass "
                       "--calibration FILE", file=cfg.origin("calibration", "file"), field="[calibration] file")
    return cell.twin_calibration(cfg) if cfg.camera.mount == "wrist" else cell.overhead_calibration(cfg)


def _fingertip_session(cfg: AppConfig, spec, env: str, randomize="none") -> CellSession:
    """The paper's setting: the floating finger, seen from straight above. A randomised twin
    is seen through the paper's rendered overhead camera, whatever [sim] fingertip_camera
    says: the exact top views see neither its noise nor its colours (nor, "boxes", its shapes)."""
    from hardware.sim.camera import TwinCamera
    from hardware.sim.fingertip import FingertipPusher
    from tso_app import cell
    from tso_app.runtime.execution import FingertipExecution
    from tso_app.runtime.perception import CameraPerception, TopViewPerception
    from tso_app.runtime.scenarios import TwinScenarios

    twin = cell.make_twin(cfg, "fingertip", env, randomize)
    camera = calibration = None
    walls = cell.cell_walls(cfg, env)
    if cfg.sim.fingertip_camera == "render" or cell.randomization(cfg, randomize) is not None:
        # The paper's simulated camera: 640x480, straight down from 0.75 m, fixed.
        camera = TwinCamera(twin, cell.twin_camera_settings(cfg, "overhead"))
        calibration = cell.overhead_calibration(cfg)
        perception = CameraPerception(camera, None, calibration, spec, "fixed", cfg.camera.timeout_s, walls=walls,
                                      depth_frames=cfg.camera.depth_frames)
    else:
        perception = TopViewPerception(twin, spec, cfg.sim.fingertip_camera)
    pusher = FingertipPusher(twin, push_speed=cfg.motion.push_speed, settle_time=cfg.sim.settle_time,
                             force_limit=cfg.safety.contact_force_limit)
    execution = FingertipExecution(pusher, cfg.safety.workspace_min, cfg.safety.workspace_max, cfg.robot.fingertip_radius)
    return CellSession(spec=spec, mode="fingertip", perception=perception, execution=execution,
                       scenarios=TwinScenarios(twin, partial(cell.scene_generation_input, cfg)), d_sing=cfg.episode.d_sing, camera=camera,
                       calibration=calibration, twin=twin, description="twin, fingertip mode")

