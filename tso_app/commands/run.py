"""``tso-app run``: singulation episodes on the cell — the real UR5e + D415, or the twin (--fake).

Each step: observe (RGB-D -> heightmap, mask, V), decide (policy bundle or baseline), plan
(push -> mink IK -> joint trajectory through the safety gate), optionally confirm, execute,
check. A record folder is written step by step; Ctrl-C, SIGTERM and SIGHUP stop the robot and
flush it (exit 130 / 143 / 129).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING, NamedTuple

from tso_app.commands import positive, seed
from tso_app.errors import BadInput
from tso_app.runtime.record import dumps

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_common(parser: argparse.ArgumentParser) -> None:
    """Options shared by run and eval."""
    parser.add_argument("--episodes", type=positive, default=None, help="number of episodes")
    parser.add_argument("--seed", type=seed, default=0, help="episode k uses scene seed SEED + k (default 0)")
    parser.add_argument("--env", choices=("env1", "env2", "env3"), default=None, help="twin scenes (default: [episode] env)")
    parser.add_argument("--policy", metavar="DIR", default=None, help="policy bundle (default: [policy] dir)")
    parser.add_argument("--baseline", choices=("random", "heuristic"), default=None, help="use a baseline instead of a policy")
    parser.add_argument("--json", action="store_true", help="end stdout with one JSON line of results")
    parser.add_argument("--calibration", metavar="FILE", default=None,
                        help="camera-to-table calibration file (default: [calibration] file; on the twin, "
                        "empty means the twin's truth)")
    add_randomize(parser)


def add_randomize(parser: argparse.ArgumentParser) -> None:
    """--randomize, as run, eval, table and train take it."""
    parser.add_argument("--randomize", choices=("none", "train", "eval"), default="none",
                        help="the twin's randomisation: none (the plain twin, default), or each episode drawn from "
                        "[randomize_train] / [randomize_eval] (physics, shapes, sensing)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tso_app.cell.drivers import real_robot_drivers

    where = parser.add_mutually_exclusive_group()
    where.add_argument("--fake", action="store_true", help="use the MuJoCo twin instead of the real cell")
    where.add_argument("--robot", choices=real_robot_drivers(), default=None, help="use the real robot (drivers from the config)")
    add_common(parser)
    parser.add_argument("--host", default=None, metavar="IP", help="the UR5e controller's address (default: [robot] host)")
    parser.add_argument("--rtde", action="store_true",
                        help="with --fake: the twin's arm in a UR controller emulator (started here on 127.0.0.1), "
                        "moved by the real UR5e driver over ur-rtde")
    parser.add_argument("--record-camera", metavar="FILE.db3", default=None,
                        help="record the camera's frames during the run (a librealsense recording; never overwritten)")
    parser.add_argument("--out", metavar="DIR", default=None, help="record folder (default: a new folder under [run] data_dir)")
    parser.add_argument("--dry-run", action="store_true", help="observe, decide and plan; never move")
    parser.add_argument("--confirm", action="store_true", help="before each motion: Enter goes, s skips, q stops")
    parser.add_argument("--viewer", action="store_true", help="show the twin in MuJoCo's viewer (needs a display)")
    from tso_app import liveview

    liveview.add_arguments(parser)
    parser.add_argument("--mode", choices=("arm", "fingertip"), default=None,
                        help="twin mode (default: arm for run; fingertip is the paper's floating finger)")
    parser.add_argument("--fault", choices=sorted(FAULT_DRILLS), default=None,
                        help="arm-mode twin only: rehearse a fault (the run must end in the safe state: "
                        + "; ".join(f"{k}: {d.ends}" for k, d in FAULT_DRILLS.items()) + ")")


def _camera_faults(drill, cfg) -> dict:
    """The drill's camera faults; a capture count is in observations ([camera] depth_frames each)."""
    faults = dict(drill.camera_faults)
    if "timeout_after" in faults:
        faults["timeout_after"] = faults["timeout_after"] * cfg.camera.depth_frames
    return faults


class FaultDrill(NamedTuple):
    """A fault rehearsed on the twin: what is injected, and what it needs to be injectable
    (the arm-mode twin's camera / robot / planner; a motion, i.e. not --dry-run)."""

    camera_faults: dict
    robot_faults: dict
    planner_offset: float  # m: the table the planner believes in, moved along x
    needs_motion: bool
    ends: str  # what a person sees: the exit code and why


FAULT_DRILLS = {
    # The frame after the first motion never comes (so it needs a motion, not --dry-run).
    "camera_timeout": FaultDrill({"timeout_after": 1}, {}, 0.0, True, "exit 3: no frame from the camera"),
    "depth_holes": FaultDrill({"hole_fraction": 0.8}, {}, 0.0, False, "exit 3: the depth image is mostly missing"),
    "target_hidden": FaultDrill({"hide_target": True}, {}, 0.0, False, "exit 4: the target is not visible"),
    # A calibration 1.5 m off puts every push out of reach.
    "ik_refusal": FaultDrill({}, {}, 1.5, False, "exit 4: the plan is refused"),
    "protective_stop": FaultDrill({}, {"protective_stop_after": 0}, 0.0, True, "exit 3: protective stop"),
    "disconnect": FaultDrill({}, {"disconnect_after": 0}, 0.0, True, "exit 3: the robot connection is lost"),
}


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app import liveview
    from tso_app.cell.agents import make_agent
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord, claim_out_dir, new_run_dir
    from tso_app.cell.session import build_session
    from tso_app.runtime.stopping import hold_signals

    if args.viewer and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise BadInput("needs a display (DISPLAY is not set); run without --viewer or under a desktop", field="--viewer")
    if args.confirm and not sys.stdin.isatty():
        raise BadInput("needs a terminal to answer the prompts (stdin is not a TTY)", field="--confirm")
    env = args.env or cfg.episode.env
    episodes = args.episodes or 1
    fake = args.fake or args.robot is None and cfg.robot.driver == "twin"
    mode = args.mode or "arm"
    if args.rtde and not fake:
        raise BadInput("the UR controller emulator runs the twin's arm; use it with --fake", field="--rtde")
    if args.rtde and mode != "arm":
        raise BadInput("the UR controller emulator runs the UR5e; fingertip mode has no arm", field="--rtde")
    if args.host is not None:
        if fake:
            raise BadInput("the twin has no controller address; --host is for --robot ur5e", field="--host")
        cfg = _with(cfg, "robot.host", args.host)
    if args.record_camera is not None:
        _check_new_file(args.record_camera, "--record-camera")
        if mode != "arm":
            raise BadInput("fingertip mode has no camera to record; use arm mode", field="--record-camera")
    drill = FAULT_DRILLS.get(args.fault) if args.fault else None
    if drill is not None:
        if not fake:
            raise BadInput("fault drills run on the twin only; add --fake", field="--fault")
        if mode != "arm":
            raise BadInput(f"{args.fault} cannot be injected in fingertip mode (no arm, camera or planner); "
                           "drills run in arm mode (--mode arm)", field="--fault")
        if drill.needs_motion and args.dry_run:
            raise BadInput(f"{args.fault} happens during or after a motion, and --dry-run never moves", field="--fault")
    if args.viewer and not fake:
        raise BadInput("the MuJoCo viewer shows the twin; add --fake", field="--viewer")
    if args.randomize != "none" and not fake:
        raise BadInput("randomises the twin; add --fake", field="--randomize")
    if args.randomize != "none" and args.rtde:
        raise BadInput("randomises the local twin, not the UR controller emulator's; run without --rtde",
                       field="--randomize")
    confirm_first = None
    if not fake and not args.dry_run:
        # The real arm's first motion of a run is slow and only after a person says so.
        if not sys.stdin.isatty():
            raise BadInput("the real arm's first motion waits for a person's confirmation, and stdin is not a "
                           "terminal (use --dry-run to observe and plan without moving)", field="--robot")
        confirm_first = _confirm_first_motion
    liveview.check_arguments(args)  # rerun-sdk, a display, a new .rrd: before anything is built
    session = build_session(cfg, fake=fake, mode=mode, env=env, camera_faults=_camera_faults(drill, cfg) if drill else None,
                            robot_faults=drill.robot_faults if drill else None,
                            planner_offset=drill.planner_offset if drill else 0.0, robot=args.robot,
                            calibration=args.calibration, rtde=args.rtde, confirm_first_motion=confirm_first,
                            record_camera=args.record_camera, randomize=args.randomize)
    try:
        agent, agent_desc = make_agent(cfg, session.spec, args.policy, args.baseline, args.seed)
        path = claim_out_dir(args.out) if args.out else new_run_dir(cfg.run.path, "run")
        record = RunRecord(path, cfg.run.save_images, cfg.run.save_animation)
        record.write_text("config.toml", cfg.to_toml())
        record.write_json("calibration.json", session.calibration_record())
        record.write_json("run.json", {"command": "run", "argv": sys.argv[1:], "agent": agent_desc, "env": env,
                                       "episodes": episodes, "seed": args.seed, "mode": session.mode,
                                       "drivers": session.description, "dry_run": args.dry_run,
                                       "fault_drill": args.fault, "record_camera": args.record_camera,
                                       "randomize": args.randomize})
        out = sys.stderr if args.json else sys.stdout
        where = f"the twin ({session.mode} mode)" if fake else f"the real cell ({session.description})"
        if args.rtde:
            where = f"the twin, {session.description}"
        print(f"tso-app run: {episodes} episode(s) of {env} on {where}, agent {agent_desc}", file=out)
        opts = RunOptions(episodes=episodes, seed=args.seed, env=env, max_steps=cfg.episode.max_steps,
                          dry_run=args.dry_run, confirm=args.confirm, success="visual")
        app = App(session, agent, opts, record, out=out)
        if episodes > 1:
            from tso_app.runtime.console import Progress

            progress = Progress(episodes)
            app.on_episode_end = lambda e: progress.update(e["outcome"] == "singulated")
        if args.viewer:
            _attach_viewer(app, session)
        # After the MuJoCo viewer's and the progress bar's hooks, which it keeps.
        with liveview.attached(args, cfg, app, session, name=path.name):
            result = app.run()  # SIGTERM / SIGHUP: Interrupted (tso_app.runtime.stopping, installed by the CLI)
    finally:
        with hold_signals(raise_after=True):
            session.close()
    s = result.summary()
    from tso_app.runtime.console import table

    row = {"policy": agent_desc.split(" (")[0], "env": "real" if not fake else env, **s}
    table([row], stream=out)
    if not fake:
        from tso_app.evaluation.paper import paper_row

        print(f"paper (Table I, TSO on the real robot): {paper_row('TSO', 'real')}", file=out)
    if result.fault:
        print(f"tso-app run: {result.fault}", file=sys.stderr)
    print(f"tso-app run: record in {record.path}", file=out)
    if args.json:
        keys = ("episodes", "success_rate", "mean_actions", "std_actions", "outcomes", "run_dir", "status")
        print(dumps({k: s[k] for k in keys}))
    return result.exit_code


def _with(cfg, key: str, value):
    from tso_app.config import apply_overrides

    return apply_overrides(cfg, key, value)


def _check_new_file(name: str, field: str) -> None:
    from tso_app.runtime.outputs import check_output

    p = check_output(name, field)  # a recording is never overwritten
    if not p.parent.is_dir():
        raise BadInput("its folder does not exist", file=p, field=field)
    if p.suffix != ".db3":
        raise BadInput("must end in .db3 (what the librealsense SDK writes)", file=p, field=field)


def _confirm_first_motion(what: str) -> None:
    """Ask before the real arm's first motion of a run; raises OperatorStopped for anything but
    a plain Enter (or y), the end of input and a terminal gone (tso_app.runtime.prompt)."""
    from tso_app.runtime.prompt import go

    go(f"  first motion of this run: {what}. The arm moves now: Enter = go, q = stop > ", "the first motion")


def _attach_viewer(app, session) -> None:
    """MuJoCo's passive viewer follows the twin: relaunched for each new scene, synced after
    every state."""
    import mujoco.viewer

    state = {"viewer": None, "model": None}

    def sync(_state, _event):
        w = session.twin.world if session.twin is not None and session.twin.scene is not None else None
        if w is None:
            return
        if state["model"] is not w.model:
            if state["viewer"] is not None:
                state["viewer"].close()
            state["viewer"] = mujoco.viewer.launch_passive(w.model, w.data)
            state["model"] = w.model
        state["viewer"].sync()

    app.on_state = sync
