"""A Session is the app's view of one cell: perception, execution, scenes and ground truth.

`build_session(cfg, ...)` is the one place that turns the config into drivers (through
hardware.factory) and the pieces the state machine calls. Three kinds:
- twin, arm mode: the UR5e twin with its rendered wrist D415 (what `run --fake` uses);
- twin, fingertip mode: the paper's floating finger seen from straight above (evaluation,
  training);
- real: the RealSense and UR5e drivers (their drivers are not built yet: bad input, exit 2).
"""

from __future__ import annotations

from hardware.errors import DriverUnavailable
from tso_app.config import AppConfig
from tso_app.errors import BadInput
from tso_app.execution import ArmExecution, FingertipExecution


class TwinSession:
    def __init__(self, cfg: AppConfig, mode: str, env: str, camera_faults: dict | None = None,
                 robot_faults: dict | None = None, planner_offset: float = 0.0):
        from hardware.factory import make_camera, make_robot
        from hardware.sim.fingertip import FingertipPusher
        from tso_app.cell import feature_spec, make_twin, twin_calibration, twin_camera_settings, twin_robot_settings

        self.cfg = cfg
        self.mode = mode
        self.spec = feature_spec(cfg, env)
        self.twin = make_twin(cfg, mode)
        self.d_sing = cfg.episode.d_sing
        self.home_joints = cfg.robot.home_joints
        if mode == "arm":
            self.camera = make_camera("twin", twin_camera_settings(cfg), twin=self.twin, faults=camera_faults)
            self.robot = make_robot("twin", twin_robot_settings(cfg), twin=self.twin, faults=robot_faults)
            self.calibration = twin_calibration(cfg)
            from tso_app.motion_setup import make_planner, observation_pose_problem
            from tso_app.perception import CameraPerception

            self.perception = CameraPerception(self.camera, self.robot, self.calibration, self.spec,
                                               cfg.camera.mount, cfg.camera.timeout_s)
            planner = make_planner(cfg)
            problem = observation_pose_problem(planner, self.home_joints, self.calibration.T_flange_camera)
            if problem:
                raise BadInput(f"{problem}; set the home pose for this table", file=cfg.source or "config.toml",
                               field="[robot] home_joints_deg")
            if planner_offset:
                T_plan = cfg.table.T_base_table.copy()
                T_plan[0, 3] += planner_offset  # fault drill: a calibration that is far off
                planner = make_planner(cfg, T_plan)
            self.execution = ArmExecution(self.robot, planner)
        else:
            from tso_app.perception import CameraPerception, TopViewPerception

            self.camera = self.robot = None
            self.calibration = None
            if cfg.sim.fingertip_camera == "render":
                # The paper's simulated camera: 640x480, straight down from 0.75 m, fixed.
                from hardware.sim.camera import TwinCamera
                from tso_app.cell import overhead_calibration

                self.camera = TwinCamera(self.twin, twin_camera_settings(cfg, "overhead"))
                self.calibration = overhead_calibration(cfg)
                self.perception = CameraPerception(self.camera, None, self.calibration, self.spec, "fixed")
            else:
                self.perception = TopViewPerception(self.twin, self.spec, cfg.sim.fingertip_camera)
            pusher = FingertipPusher(self.twin, push_speed=cfg.motion.push_speed, settle_time=cfg.sim.settle_time,
                                     force_limit=cfg.safety.contact_force_limit)
            self.execution = FingertipExecution(pusher, cfg.safety.workspace_min, cfg.safety.workspace_max,
                                                cfg.robot.fingertip_radius)

    def connect(self) -> None:
        if self.robot is not None:
            self.robot.connect()  # the twin camera opens its renderer with the first scene

    def begin_episode(self, env: str, seed: int) -> dict:
        scene = self.twin.new_scene(env, seed)
        if self.robot is not None:
            if not self.robot.status().connected:
                self.robot.connect()
        return {"scene": {"env": scene.env, "seed": scene.seed, "objects": len(scene.objects), **scene.info}}

    def go_home(self) -> None:
        if self.robot is not None:
            self.execution.go_home(self.home_joints)

    def ground_truth(self):
        if self.twin.scene is None:
            return None
        return self.twin.ground_truth(self.d_sing)

    def robot_status(self):
        return None if self.robot is None else self.robot.status()

    def stop_robot(self) -> None:
        if self.robot is not None:
            self.robot.stop()

    def calibration_record(self) -> dict:
        if self.calibration is None:
            return {"source": "twin fingertip mode: no camera, ray-cast heightmap in the table frame",
                    "T_base_table": self.twin.settings.cell.T_base_table.tolist()}
        return self.calibration.to_dict()

    def close(self) -> None:
        if self.camera is not None:
            self.camera.stop()


def build_session(cfg: AppConfig, *, fake: bool, mode: str | None = None, env: str | None = None,
                  camera_faults: dict | None = None, robot_faults: dict | None = None,
                  planner_offset: float = 0.0, robot: str | None = None):
    """--fake replaces both drivers by the twin; otherwise the config's drivers are used, and
    --robot ur5e picks the real arm (with the real D415 unless the config names a camera)."""
    from hardware.factory import camera_entry, robot_entry

    env = env or cfg.episode.env
    robot_driver = "twin" if fake else (robot or cfg.robot.driver)
    camera_driver = "twin" if fake else cfg.camera.driver
    if robot_driver != "twin" and camera_driver == "twin":
        camera_driver = "realsense"
    if robot_driver == "twin" and camera_driver == "twin":
        return TwinSession(cfg, mode or cfg.sim.mode, env, camera_faults, robot_faults, planner_offset)
    if "twin" in (robot_driver, camera_driver):
        raise DriverUnavailable(
            f"robot driver {robot_driver!r} with camera driver {camera_driver!r}: the twin camera needs the twin "
            "robot and the other way round; set both to \"twin\" or neither"
        )
    robot_entry(robot_driver).driver_class()  # a driver that cannot load: one line, exit 2
    camera_entry(camera_driver).driver_class()
    raise DriverUnavailable("the real cell session is not built yet; use --fake for the twin")
