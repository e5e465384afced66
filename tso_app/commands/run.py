"""``tso-app run``: singulation episodes on the cell — the real UR5e + D415, or the twin (--fake).

Each step: observe (RGB-D -> heightmap, mask, V), decide (policy bundle or baseline), plan
(push -> mink IK -> joint trajectory through the safety gate), optionally confirm, execute,
check. A record folder is written step by step; Ctrl-C stops the robot and flushes it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import TYPE_CHECKING

from tso_app.commands import positive, seed
from tso_app.errors import BadInput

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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--fake", action="store_true", help="use the MuJoCo twin instead of the real cell")
    where.add_argument("--robot", choices=("ur5e",), default=None, help="use the real robot (drivers from the config)")
    add_common(parser)
    parser.add_argument("--out", metavar="DIR", default=None, help="record folder (default: a new folder under [run] data_dir)")
    parser.add_argument("--dry-run", action="store_true", help="observe, decide and plan; never move")
    parser.add_argument("--confirm", action="store_true", help="before each motion: Enter goes, s skips, q stops")
    parser.add_argument("--viewer", action="store_true", help="show the twin in MuJoCo's viewer (needs a display)")
    parser.add_argument("--mode", choices=("arm", "fingertip"), default=None,
                        help="twin mode (default: arm for run; fingertip is the paper's floating finger)")
    parser.add_argument("--fault", choices=sorted(FAULT_DRILLS), default=None,
                        help="twin only: rehearse a fault (the run must end in the safe state, exit 3)")


# Fault drills on the twin: (camera faults, robot faults, planner table offset in metres).
FAULT_DRILLS = {
    "camera_timeout": ({"timeout_after": 1}, {}, 0.0),
    "depth_holes": ({"hole_fraction": 0.8}, {}, 0.0),
    "target_hidden": ({"hide_target": True}, {}, 0.0),
    "ik_refusal": ({}, {}, 1.5),  # a calibration 1.5 m off puts every push out of reach
    "protective_stop": ({}, {"protective_stop_after": 0}, 0.0),
    "disconnect": ({}, {"disconnect_after": 0}, 0.0),
}


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app.app import App, RunOptions
    from tso_app.agent_setup import make_agent
    from tso_app.record import RunRecord, claim_out_dir, new_run_dir
    from tso_app.session import build_session

    if args.viewer and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise BadInput("needs a display (DISPLAY is not set); run without --viewer or under a desktop", field="--viewer")
    if args.confirm and not sys.stdin.isatty():
        raise BadInput("needs a terminal to answer the prompts (stdin is not a TTY)", field="--confirm")
    env = args.env or cfg.episode.env
    episodes = args.episodes or 1
    fake = args.fake or args.robot is None and cfg.robot.driver == "twin"
    if args.fault and not fake:
        raise BadInput("fault drills run on the twin only; add --fake", field="--fault")
    cam_f, rob_f, offset = FAULT_DRILLS.get(args.fault, ({}, {}, 0.0))
    session = build_session(cfg, fake=fake, mode=args.mode or "arm", env=env, camera_faults=cam_f, robot_faults=rob_f,
                            planner_offset=offset, robot=args.robot)
    agent, agent_desc = make_agent(cfg, session.spec, args.policy, args.baseline, args.seed)
    path = claim_out_dir(args.out) if args.out else new_run_dir(cfg.run.path, "run")
    record = RunRecord(path, cfg.run.save_images, cfg.run.save_animation)
    record.write_text("config.toml", cfg.to_toml())
    record.write_json("calibration.json", session.calibration_record())
    record.write_json("run.json", {"command": "run", "argv": sys.argv[1:], "agent": agent_desc, "env": env,
                                   "episodes": episodes, "seed": args.seed, "mode": session.mode,
                                   "dry_run": args.dry_run, "fault_drill": args.fault})
    out = sys.stderr if args.json else sys.stdout
    print(f"tso-app run: {episodes} episode(s) of {env} on the {'twin (' + session.mode + ' mode)' if fake else 'real cell'}, "
          f"agent {agent_desc}", file=out)
    opts = RunOptions(episodes=episodes, seed=args.seed, env=env, max_steps=cfg.episode.max_steps,
                      dry_run=args.dry_run, confirm=args.confirm, success="visual")
    app = App(session, agent, opts, record, out=out)
    if episodes > 1:
        from tso_app.console import Progress

        progress = Progress(episodes)
        app.on_episode_end = lambda e: progress.update(e["outcome"] == "singulated")
    if args.viewer:
        _attach_viewer(app, session)
    try:
        result = app.run()
    finally:
        session.close()
    s = result.summary()
    from tso_app.console import table

    table([{"policy": agent_desc.split(" (")[0], "env": env, **s}], stream=out)
    if result.fault:
        print(f"tso-app run: {result.fault}", file=sys.stderr)
    print(f"tso-app run: record in {record.path}", file=out)
    if args.json:
        keys = ("episodes", "success_rate", "mean_actions", "std_actions", "outcomes", "run_dir")
        print(json.dumps({k: s[k] for k in keys}))
    return result.exit_code


def _attach_viewer(app, session) -> None:
    """MuJoCo's passive viewer follows the twin: relaunched for each new scene, synced after
    every state."""
    import mujoco.viewer

    state = {"viewer": None, "model": None}

    def sync():
        w = session.twin.world
        if state["model"] is not w.model:
            if state["viewer"] is not None:
                state["viewer"].close()
            state["viewer"] = mujoco.viewer.launch_passive(w.model, w.data)
            state["model"] = w.model
        state["viewer"].sync()

    orig_execute = app.execute
    orig_observe = app.observe

    def execute():
        ev = orig_execute()
        sync()
        return ev

    def observe():
        sync()
        return orig_observe()

    app.execute, app.observe = execute, observe
