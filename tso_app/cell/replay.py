"""``replay``: a camera recording through the features, the policy and the planner, never
moving. It is the App in dry-run mode on a session whose camera plays the recording and whose
arm stays parked at the observation pose, one episode per processed frame."""

from __future__ import annotations

import numpy as np

from hardware.errors import MotionRefused
from hardware.types import RobotMode, RobotStatus
from tso_app.errors import BadInput, RunStopped


class ParkedRobot:
    """The arm as replay assumes it: at the observation pose, never moving (the Robot
    interface; ``execute`` refuses)."""

    def __init__(self, q_home: np.ndarray):
        self.q = np.asarray(q_home, dtype=float).copy()

    def connect(self) -> None:
        pass

    def status(self) -> RobotStatus:
        return RobotStatus(True, RobotMode.IDLE, message="replay: the arm is assumed at the observation pose")

    def joint_positions(self) -> np.ndarray:
        return self.q.copy()

    def flange_pose(self) -> np.ndarray:
        from hardware.ur5e.dh import fk_dh

        return fk_dh(self.q)

    last_guard_stop = None  # it never pushes
    identity = None  # no arm is asked

    def execute(self, trajectory) -> np.ndarray:
        raise MotionRefused("replay never moves the arm")

    def stop(self) -> None:
        pass

    def disconnect(self) -> None:
        pass


class RecordingScenarios:
    """Each episode is the next processed frame of the recording: nothing to set up, no
    ground truth."""

    def next_scene(self, env: str, seed: int, index: int, total: int) -> dict:
        return {"scene": {"env": "recording", "frame_index": index}}

    def ground_truth(self, d_sing: float):
        return None


class EveryNth:
    """Perception over a playing recording: observes looks 0, N, 2N, ... (skipping the
    N - 1 between them), a look being [camera] depth_frames frames, as the run that recorded
    it looked; the end of the recording ends the run (RunStopped, exit 0). A recording that
    ends before its first whole look (no frames, too few, or none readable: a damaged file)
    is bad input (exit 2), never a replay that is done; a whole look in which the target is
    not seen is a look all the same. ``frames_read``: every frame taken from the recording."""

    def __init__(self, perception, every: int, recording: str = ""):
        from hardware.realsense.errors import RecordingEnded

        self.inner = perception
        self.every = every
        self.recording = recording
        self.frames_read = 0
        self._ended = RecordingEnded

    def observe(self):
        camera = self.inner.camera
        per_look = self.inner.depth_frames
        before = camera.frames_delivered
        try:
            for _ in range((self.every - 1) * per_look if self.frames_read else 0):
                camera.capture(self.inner.timeout_s)
            return self.inner.observe()
        except self._ended:
            read = self.frames_read + camera.frames_delivered - before
            if read < per_look:  # the first look is frames 0 .. per_look - 1
                raise BadInput(f"the recording gave no whole look ({per_look} frame(s), [camera] depth_frames): "
                               + (f"it ended after {read} frame(s)" if read else
                                  "it has no frames, or they cannot be read"),
                               file=self.recording or None) from None
            raise RunStopped(f"the recording ended after {read} frames") from None
        finally:
            self.frames_read += camera.frames_delivered - before


def replay_session(cfg, recording: str, every: int, calibration: str | None):
    """The session that plays ``recording`` (a .db3 / .bag of the D415 driver's playback)."""
    from hardware.factory import make_camera
    from tso_app import cell
    from tso_app.runtime.execution import ArmExecution
    from tso_app.runtime.perception import CameraPerception
    from tso_app.cell.session import CellSession, _calibration

    spec = cell.feature_spec(cfg)
    device_k = cell.uses_device_intrinsics(cfg, "realsense")
    cal = _calibration(cfg, real=False, path=calibration, device=device_k)  # no file: the nominal mount
    robot = ParkedRobot(cfg.robot.home_joints)
    camera = make_camera("realsense", cell.camera_settings(cfg, "realsense", playback_file=str(recording)))
    perception = CameraPerception(camera, robot, cal, spec, cfg.camera.mount, cfg.camera.timeout_s,
                                  walls=cell.cell_walls(cfg), depth_frames=cfg.camera.depth_frames)  # as the run looked
    planner = cell.make_planner(cfg, cal.T_base_table)
    return CellSession(spec=spec, mode="arm", perception=EveryNth(perception, every, str(recording)),
                       execution=ArmExecution(robot, planner, cfg.robot.home_joints), scenarios=RecordingScenarios(),
                       d_sing=cfg.episode.d_sing, robot=robot, camera=camera, calibration=cal,
                       description=f"recording {recording}, the arm parked at the observation pose",
                       check_camera=device_k)
