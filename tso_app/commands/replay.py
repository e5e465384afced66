"""``tso-app replay FILE``: a camera recording (what ``run --record-camera`` or the RealSense
SDK wrote) through the camera driver, the features, the policy and the planner, never moving.

Every ``--every`` th look gets a record step (images, heightmap, V, decision, plan); a look is
``[camera] depth_frames`` frames merged, as the run that recorded them looked (``--set
camera.depth_frames=1`` plays each frame on its own). The
camera's pose is the calibration's (``--calibration``, else ``[calibration] file``, else the
twin's nominal mount) with the arm at the observation pose.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from tso_app.commands import positive
from tso_app.errors import BadInput
from tso_app.runtime.record import dumps

if TYPE_CHECKING:
    from tso_app.config import AppConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="FILE", help="a librealsense recording (.db3; .bag where the SDK reads it)")
    parser.add_argument("--every", type=positive, default=1, metavar="N", help="process every Nth look ([camera] depth_frames frames each; default 1)")
    parser.add_argument("--policy", metavar="DIR", default=None, help="policy bundle (default: [policy] dir)")
    parser.add_argument("--baseline", choices=("random", "heuristic"), default=None, help="a baseline instead")
    parser.add_argument("--calibration", metavar="FILE", default=None, help="calibration file (default: [calibration] file)")
    parser.add_argument("--out", metavar="DIR", default=None, help="record folder (default: a new folder under [run] data_dir)")
    parser.add_argument("--json", action="store_true", help="end stdout with one JSON line: frames, target_visible, ...")
    from tso_app import liveview

    liveview.add_arguments(parser)


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    from tso_app.cell.agents import make_agent
    from tso_app.runtime.app import App, RunOptions
    from tso_app.runtime.record import RunRecord, claim_out_dir, new_run_dir
    from tso_app.cell.replay import replay_session

    from tso_app import liveview

    recording = Path(args.recording)
    if not recording.is_file():
        raise BadInput("no such recording", file=recording)
    liveview.check_arguments(args)
    session = replay_session(cfg, str(recording), args.every, args.calibration)
    try:
        agent, desc = make_agent(cfg, session.spec, args.policy, args.baseline)
        path = claim_out_dir(args.out) if args.out else new_run_dir(cfg.run.path, "replay")
        record = RunRecord(path, cfg.run.save_images, save_animation=False)
        record.write_text("config.toml", cfg.to_toml())
        record.write_json("calibration.json", session.calibration_record())
        record.write_json("run.json", {"command": "replay", "argv": sys.argv[1:], "recording": str(recording),
                                       "every": args.every, "agent": desc})
        out = sys.stderr if args.json else sys.stdout
        print(f"tso-app replay: {recording}, every {args.every} frame(s), agent {desc}; never moves", file=out)
        opts = RunOptions(episodes=1_000_000, max_steps=1, dry_run=True, success="visual", attention_outcomes=(),
                          env=cfg.episode.env, verbose=False)
        app = App(session, agent, opts, record, out=out)
        with liveview.attached(args, cfg, app, session, name=path.name):
            result = app.run()
    finally:
        session.close()
    frames = [e for e in result.episodes if e["outcome"] != "stopped"]  # the last one met the recording's end
    visible = [e for e in frames if e["outcome"] != "lost"]
    planned = sum(e["outcome"] == "dry_run" for e in frames)
    summary = {"recording": str(recording), "frames": len(frames), "frames_read": session.perception.frames_read,
               "target_visible": len(visible), "planned": planned,
               "refused": sum(e["outcome"] == "refused" for e in frames),
               "singulated": sum(e["outcome"] == "singulated" for e in frames), "run_dir": str(record.path),
               "status": result.status}
    print(f"tso-app replay: {summary['frames']} frames observed ({summary['frames_read']} read), target visible in "
          f"{summary['target_visible']}, {planned} planned, {summary['refused']} refused, "
          f"{summary['singulated']} already singulated; record in {record.path}", file=out)
    if result.status not in ("stopped", "done"):
        print(f"tso-app replay: {result.fault}", file=sys.stderr)
    if args.json:
        print(dumps(summary))
    return result.exit_code
