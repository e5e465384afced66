"""What the live view shows, logged from the App's hooks (``on_state``, ``on_episode_end``)
after each state: nothing here changes the run or its record.

Entities (timelines ``tick``: every state visited, ``episode``, ``step``: the action count;
``motion_s``: seconds of planned motion since the run began, for the joint trajectories):

- ``world`` (the robot base frame, z up): ``world/table``; ``world/robot/<body>/<geom>``
  (the planning model's UR5e, posed at the measured joints after each state: before and
  after each motion); ``world/camera`` (its pose) with ``world/camera/image`` (pinhole) and
  ``…/rgb``, and ``world/camera/depth`` (pinhole at half resolution) and ``…/image`` (the
  depth, seen in 3D as points);
  ``world/push`` (the decided contact paths); ``world/plan/fingertip`` (the fingertip along
  the planned joint trajectory) and ``world/plan/arm/<body>`` (the arm along it, see-through,
  on ``motion_s``); ``world/execution/fingertip`` (the fingertip as the driver measured it
  during the motion, where it keeps that: the twin);
- ``observation/heightmap`` (with ``…/target`` outline and ``…/push`` arrows),
  ``observation/V_push_target``, ``observation/V_push_obstacle``;
- ``decision`` (a line per decision), ``decision/q/<primitive>`` (Q-values);
- ``plan`` (ok or the refusal), ``plan/joints/<joint>`` (deg, on ``motion_s``, every
  PLAN_SAMPLE_S);
- ``robot/joints/<joint>`` (deg, measured); ``app/state`` (state and event);
  ``app/episodes`` (each episode's outcome).

A failure while logging (a full disk, a closed viewer) stops the view with one line on
stderr; the run goes on (the record is what counts).
"""

from __future__ import annotations

import math
import sys

import numpy as np

JPEG_QUALITY = 85
FLUSH_TIMEOUT_S = 10.0  # at the end, for the viewer and the file to take what is left
GHOST_ALPHA = 0.35  # the planned arm, drawn see-through over the measured one
PLAN_SAMPLE_S = 0.1  # the planned joints and arm, shown this far apart in time (the plan: every motion.settings.SAMPLE_DT)
DEPTH_UNITS = 1000  # depth is sent as uint16 millimetres (half of float32 metres)
DEPTH_STRIDE = 2  # and every 2nd row and column (a quarter: the D415's 1280 x 720 is 1.8 MB a frame)


def blueprint():
    """The default layout: the cell in 3D beside the images, plots and logs."""
    import rerun.blueprint as rrb

    images = rrb.Grid(
        rrb.Spatial2DView(origin="world/camera/image", contents="$origin/rgb", name="camera RGB"),
        rrb.Spatial2DView(origin="world/camera/depth", name="camera depth"),
        rrb.Spatial2DView(origin="observation/heightmap", name="heightmap"),
        rrb.Spatial2DView(origin="observation/V_push_target", name="V push-target"),
        rrb.Spatial2DView(origin="observation/V_push_obstacle", name="V push-obstacle"),
    )
    plots = rrb.Tabs(
        rrb.TimeSeriesView(origin="decision/q", name="Q-values"),
        rrb.TimeSeriesView(origin="robot/joints", name="measured joints"),
        rrb.TimeSeriesView(origin="plan/joints", name="planned joints (timeline motion_s)"),
    )
    logs = rrb.Tabs(rrb.TextLogView(origin="app", name="state machine"),
                    rrb.TextLogView(origin="decision", name="decisions"), rrb.TextLogView(origin="plan", name="plans"))
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(rrb.Spatial3DView(origin="world", name="cell"), logs),
                                        rrb.Vertical(images, plots), column_shares=[1, 1]),
                         collapse_panels=False)


class LiveView:
    """Logs a run into ``rec`` (a ``rerun.RecordingStream`` with its sinks set)."""

    def __init__(self, rec, cfg) -> None:
        self.rec = rec
        self.cfg = cfg
        self.enabled = True
        self.tick = 0
        self.motion_t = 0.0
        self._observed = None
        self._arm = None
        self._T_base_table = np.asarray(cfg.table.T_base_table, dtype=float)

    # ---- the App's hooks -------------------------------------------------------------------
    def attach(self, app, session) -> None:
        """Hook into ``app`` (after any hooks already set, which still run first)."""
        from hardware.ur5e.dh import JOINT_NAMES

        self.app, self.session = app, session
        self.joint_names = JOINT_NAMES
        calibration = getattr(session, "calibration", None)
        if calibration is not None:
            self._T_base_table = np.asarray(calibration.T_base_table, dtype=float)
        self._guard(self._static)
        prev_state, prev_end = app.on_state, app.on_episode_end

        def on_state(state, event):
            if prev_state is not None:
                prev_state(state, event)
            self._guard(self._on_state, state, event)

        def on_episode_end(entry):
            if prev_end is not None:
                prev_end(entry)
            self._guard(self._on_episode_end, entry)

        app.on_state, app.on_episode_end = on_state, on_episode_end

    def close(self) -> None:
        """Flush and close the sinks (the .rrd gets its footer). A viewer that went away, or
        never came, is one line on stderr: the run's own result stands."""
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except Exception as e:
            _warn(f"the Rerun live view could not deliver everything: {type(e).__name__}: {e}")
        finally:
            try:
                self.rec.disconnect()
            except Exception as e:
                _warn(f"the Rerun live view did not close cleanly: {type(e).__name__}: {e}")

    def _guard(self, fn, *args) -> None:
        if not self.enabled:
            return
        try:
            fn(*args)
        except Exception as e:  # the view never stops a run
            self.enabled = False
            _warn(f"the Rerun live view stopped: {type(e).__name__}: {e}")

    # ---- what is logged --------------------------------------------------------------------
    def _static(self) -> None:
        import rerun as rr

        rec, t = self.rec, self.cfg.table
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        T = self._T_base_table
        rec.log("world/table", rr.Boxes3D(half_sizes=[[t.size_x / 2, t.size_y / 2, 0.002]],
                                          centers=[(T @ [0, 0, -0.002, 1])[:3]], quaternions=[_quat_xyzw(T[:3, :3])],
                                          colors=[[200, 190, 170, 255]], fill_mode="solid"), static=True)
        if getattr(self.session, "robot", None) is not None:
            from tso_app.cell import arm_spec
            from tso_app.liveview.arm import ArmShapes
            from tso_app.motion.arm import ArmModel

            self._arm = ArmShapes(ArmModel(arm_spec(self.cfg)))
            self._arm.static(rec, "world/robot")
            self._arm.static(rec, "world/plan/arm", alpha=GHOST_ALPHA)

    def _times(self) -> None:
        rec, ep = self.rec, self.app.episode
        rec.set_time("tick", sequence=self.tick)
        if ep is not None:
            rec.set_time("episode", sequence=ep.index)
            rec.set_time("step", sequence=ep.steps)

    def _on_state(self, state, event) -> None:
        import rerun as rr

        self.tick += 1
        self._times()
        name = state.value
        self.rec.log("app/state", rr.TextLog(f"{name} -> {event.value}", level="WARN" if name == "FAULT" else "INFO"))
        self._joints()
        ep = self.app.episode
        if ep is None:
            return
        if name == "OBSERVE" and ep.observed is not None and ep.observed is not self._observed:
            self._observed = ep.observed
            self._observation(ep.observed)
        elif name == "DECIDE" and ep.decision is not None:
            self._decision(ep.decision)
        elif name == "PLAN" and ep.plan is not None:
            self._plan(ep.plan)
        elif name == "EXECUTE":
            self._executed()

    def _on_episode_end(self, entry: dict) -> None:
        import rerun as rr

        self._times()
        level = "INFO" if entry["outcome"] == "singulated" else "WARN"
        self.rec.log("app/episodes", rr.TextLog(f"episode {entry['episode'] + 1} (scene {entry['seed']}): "
                                                f"{entry['outcome']} after {entry['actions']} actions "
                                                f"({entry.get('reason', '')})", level=level))
        for path in ("world/push", "world/plan/fingertip", "world/execution", "observation/heightmap/push"):
            self.rec.log(path, rr.Clear(recursive=True))

    def _joints(self) -> None:
        import rerun as rr

        robot = getattr(self.session, "robot", None)
        if robot is None or self._arm is None:
            return
        try:
            q = np.asarray(robot.joint_positions(), dtype=float)
        except Exception:  # a robot that is gone has no joints to show; the app handles the fault
            return
        self._arm.pose(self.rec, "world/robot", q)
        for n, v in zip(self.joint_names, q):
            self.rec.log(f"robot/joints/{n}", rr.Scalars([math.degrees(v)]))

    def _observation(self, observed) -> None:
        import rerun as rr

        from tso_app.runtime.visualize import heightmap_image

        rec, obs = self.rec, observed.obs
        frame = observed.frame
        if frame is not None:
            k = frame.intrinsics
            if observed.T_table_camera is not None:
                T = self._T_base_table @ observed.T_table_camera
                rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            rec.log("world/camera/image", _pinhole(k, 1))
            rec.log("world/camera/image/rgb", rr.Image(frame.color).compress(jpeg_quality=JPEG_QUALITY))
            depth = frame.depth[::DEPTH_STRIDE, ::DEPTH_STRIDE]
            depth = np.clip(np.rint(depth * DEPTH_UNITS), 0, np.iinfo(np.uint16).max).astype(np.uint16)
            rec.log("world/camera/depth", _pinhole(k, DEPTH_STRIDE))
            rec.log("world/camera/depth/image", rr.DepthImage(depth, meter=DEPTH_UNITS))
        rec.log("observation/heightmap", rr.Image(heightmap_image(obs.H)).compress(jpeg_quality=JPEG_QUALITY))
        hull = np.asarray(obs.target_hull) if obs.target_hull is not None else np.zeros((0, 2))
        if len(hull):
            rec.log("observation/heightmap/target", rr.LineStrips2D([_pixels(obs.grid, np.vstack([hull, hull[:1]]))],
                                                                    colors=[[255, 60, 60]]))
        for name in ("V_push_target", "V_push_obstacle"):
            V = np.clip(np.asarray(getattr(obs, name)) * 255, 0, 255).astype(np.uint8)
            rec.log(f"observation/{name}", rr.Image(V, color_model="L"))

    def _decision(self, d) -> None:
        import rerun as rr

        from policies.agents.base import describe_action
        from policies.primitives import REGISTRY
        from policies.push import Push

        rec = self.rec
        q = {k: float(v) for k, v in d.scores.items() if k in REGISTRY}
        what = f"{d.primitive} {describe_action(d.primitive, d.action, self.session.spec)}".strip()
        if q:
            what += "  Q: " + "  ".join(f"{k} {v:.3f}" for k, v in q.items())
        if not isinstance(d.push, Push):
            what += f"  (invalid: {d.push.reason})"
        rec.log("decision", rr.TextLog(what, level="INFO" if isinstance(d.push, Push) else "WARN"))
        for k, v in q.items():
            rec.log(f"decision/q/{k}", rr.Scalars([v]))
        if not isinstance(d.push, Push):
            return
        grid = self._observed.obs.grid if self._observed is not None else None
        strips = [self._to_base(seg) for seg in d.push.segments]
        rec.log("world/push", rr.LineStrips3D(strips, radii=0.003, colors=[[40, 90, 255]]))
        if grid is not None:
            origins, vectors = [], []
            for seg in d.push.segments:
                px = _pixels(grid, seg[:, :2])
                origins += px[:-1].tolist()
                vectors += (px[1:] - px[:-1]).tolist()
            rec.log("observation/heightmap/push", rr.Arrows2D(origins=origins, vectors=vectors, colors=[[40, 90, 255]],
                                                             radii=1.5))

    def _plan(self, plan) -> None:
        import rerun as rr

        rec = self.rec
        if not plan.ok:
            rec.log("plan", rr.TextLog(plan.reason, level="WARN"))
            return
        traj = plan.trajectory
        if traj is None:  # fingertip mode: the contact paths are the plan
            rec.log("plan", rr.TextLog(f"ok ({plan.mode}), {plan.planning_ms:.0f} ms"))
            return
        rec.log("plan", rr.TextLog(f"ok: {len(traj.times)} points, {traj.duration:.2f} s, "
                                   f"planned in {plan.planning_ms:.0f} ms"))
        if self._arm is not None:
            rec.log("world/plan/fingertip", rr.LineStrips3D([self._arm.fingertip_path(traj.positions)], radii=0.002,
                                                            colors=[[0, 200, 0]]))
        k = _sample(traj.times, PLAN_SAMPLE_S)
        t, q = self.motion_t + traj.times[k], traj.positions[k]
        for i, n in enumerate(self.joint_names):
            rec.send_columns(f"plan/joints/{n}", indexes=[rr.TimeColumn("motion_s", duration=t)],
                             columns=rr.Scalars.columns(scalars=np.degrees(q[:, i])))
        if self._arm is not None:
            self._arm.send_path(rec, "world/plan/arm", "motion_s", t, q)
        self.motion_t += float(traj.duration)

    def _executed(self) -> None:
        """The fingertip as the robot measured it during the motion, where its driver keeps
        that (the twin does: ``last_tracking``)."""
        import rerun as rr

        track = getattr(getattr(self.session, "robot", None), "last_tracking", None)
        if track:
            path = self._to_base(np.array([p for _, p, *_ in track], dtype=float))
            self.rec.log("world/execution/fingertip", rr.LineStrips3D([path], radii=0.0015, colors=[[230, 40, 40]]))

    def _to_base(self, points_table: np.ndarray) -> np.ndarray:
        p = np.asarray(points_table, dtype=float)
        return (np.c_[p, np.ones(len(p))] @ self._T_base_table.T)[:, :3]


def _warn(text: str) -> None:
    print("tso-app: " + " ".join(str(text).split()), file=sys.stderr, flush=True)


def _pinhole(k, stride: int):
    """The camera's pinhole for an image of every ``stride``-th pixel (pixel centres kept)."""
    import rerun as rr

    f = 1.0 / stride
    return rr.Pinhole(focal_length=[k.fx * f, k.fy * f], principal_point=[(k.cx + 0.5) * f - 0.5, (k.cy + 0.5) * f - 0.5],
                      width=-(-k.width // stride), height=-(-k.height // stride), camera_xyz=rr.ViewCoordinates.RDF,
                      image_plane_distance=0.1)


def _sample(times: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of ``times`` at least ``spacing`` apart, the first and last always in."""
    keep, last = [], -np.inf
    for i, t in enumerate(times):
        if t - last >= spacing:
            keep.append(i)
            last = t
    if keep[-1] != len(times) - 1:
        keep.append(len(times) - 1)
    return np.array(keep, dtype=int)


def _pixels(grid, xy) -> np.ndarray:
    """Image (x, y) pixel coordinates of table points on the heightmap grid."""
    rc = grid.xy_to_rc_float(np.asarray(xy, dtype=float))
    return np.stack([rc[..., 1], rc[..., 0]], axis=-1)


def _quat_xyzw(R: np.ndarray) -> list[float]:
    import mujoco

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]
