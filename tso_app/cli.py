"""``tso-app``: the command line.

Each command is a module under ``tso_app/commands/`` (``add_arguments(parser)`` and
``run(args, cfg) -> int``), listed once in ``COMMANDS`` below. Only the module of the command
being run is imported, so one command's heavy or broken imports never block another.

Exit codes (docs/design.md), one meaning each: 0 done; 1 an internal error, with the traceback
and, where the command set one, the run record's folder; 2 bad input, one line on stderr, no
traceback; 3 a hardware fault (the command has already brought the robot to the safe state);
4 stopped for a person to look (the target lost or a plan refused, a failed check step);
130 / 143 / 129 after the safe stop on Ctrl-C / SIGTERM / SIGHUP.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from types import ModuleType
from typing import Iterable, Sequence

from hardware.errors import DriverUnavailable, HardwareFault
from tso_app import __version__
from tso_app.config import apply_overrides, load_config, parse_override
from tso_app.errors import EXIT_BAD_INPUT, EXIT_HARDWARE, EXIT_INTERNAL, BadInput, Interrupted
from tso_app.glsetup import choose_gl_backend
from tso_app.runtime.stopping import stop_signals

# Bad-input errors of the layers below, which cannot import tso_app (DESIGN.md: arrows point
# one way): shown like BadInput, one line, exit 2.
LOWER_BAD_INPUT: tuple[type[Exception], ...] = (DriverUnavailable,)

# name -> (module, one-line help). The order here is the order in --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("tso_app.commands.run", "run singulation episodes on the UR5e + D415 (--fake: on the twin)"),
    "replay": ("tso_app.commands.replay", "a camera recording through features, policy and planner, never moving"),
    "home": ("tso_app.commands.home", "move the arm slowly to the observation pose, after a confirmation"),
    "sim": ("tso_app.commands.sim", "build a twin scene (env1/env2/env3, seed) and export it"),
    "calibrate": ("tso_app.commands.calibrate", "camera-to-table calibration with a ChArUco board"),
    "check": ("tso_app.commands.check", "check the config, calibration, policy bundle and devices"),
    "eval": ("tso_app.commands.eval", "evaluate a policy bundle or a baseline on the twin"),
    "table": ("tso_app.commands.table", "every Table I row the twin can reach, beside the paper's figures"),
    "sweep": ("tso_app.commands.sweep", "success against each randomised factor alone (where the agent breaks)"),
    "train": ("tso_app.commands.train", "train the modular agent on the twin"),
    "bench": ("tso_app.commands.bench", "time the stages of one step"),
    "emulate-ur": ("tso_app.commands.emulate_ur", "serve a UR controller emulator (the twin's UR5e) for ur-rtde clients"),
}


def _module(name: str) -> ModuleType:
    return importlib.import_module(COMMANDS[name][0])


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line naming the flag, and one hint line, not the
    usage block (exit 2, as for any bad input)."""

    def error(self, message: str):
        print(f"{self.prog}: {_one_line(message)}", file=sys.stderr)
        print(f"see: {self.prog} --help", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _common_options() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--config",
        metavar="PATH",
        default=None,
        help="config file (default: the packaged config.toml; copy it and edit)",
    )
    common.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        dest="overrides",
        action="append",
        default=[],
        help="override one config value, e.g. --set episode.max_steps=5 (repeatable)",
    )
    return common


def build_parser(load: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The full parser. ``load`` names the commands whose own arguments to add (None: all)."""
    wanted = set(COMMANDS if load is None else load)
    parser = _Parser(
        prog="tso-app",
        description="Total singulation of a target object by pushing, on a UR5e + RealSense "
        "D415 or its MuJoCo twin.",
    )
    parser.add_argument("--version", action="version", version=f"tso-app {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    common = _common_options()
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, parents=[common], help=help_text, description=help_text)
        if name in wanted:
            _module(name).add_arguments(p)
    return parser


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _scene_input(e: Exception, cfg):
    """The BadInput for a twin scene generator's refusal that a config setting caused, else None.
    Only looked for when the generator was imported (so the CLI imports no MuJoCo for it)."""
    scenes = sys.modules.get("hardware.sim.scenes")
    if scenes is not None and isinstance(getattr(e, "cause", None), scenes.SceneGenerationError):
        e = e.cause  # raised in a Ray worker: Ray's error carries the worker's as its cause
    if cfg is None or scenes is None or not isinstance(e, scenes.SceneGenerationError):
        return None
    from tso_app.cell import scene_generation_input

    return scene_generation_input(cfg, e)


def main(argv: Sequence[str] | None = None) -> int:
    from tso_app.runtime.console import ClosedPipeSafe

    stdout = sys.stdout
    sys.stdout = ClosedPipeSafe(stdout)  # `tso-app run | head -1`: no BrokenPipe traceback
    try:
        return _main(argv)
    finally:
        if isinstance(sys.stdout, ClosedPipeSafe):
            sys.stdout.flush()
            sys.stdout = stdout


def _main(argv: Sequence[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # Import only the chosen command's module (the first word that is not an option).
    command = next((a for a in argv if not a.startswith("-")), None)
    label = f"tso-app {command}" if command in COMMANDS else "tso-app"
    cfg = None
    try:
        parser = build_parser([command] if command in COMMANDS else [])
        try:
            stray = [a for a in argv if a.startswith("-") and a not in ("-h", "--help", "--version")]
            if command is None and stray:  # argparse would only say that COMMAND is missing
                parser.error(f"{stray[0]}: not an option of tso-app itself; options follow a command")
            args, extra = parser.parse_known_args(argv)
            if extra:  # said by the command's parser, so the hint is its --help
                sub = parser._subparsers._group_actions[0].choices[args.command]
                sub.error(f"unrecognized argument{'s' if len(extra) > 1 else ''}: {' '.join(extra)}")
        except SystemExit as e:  # --help, --version, usage errors (one line and a hint, exit 2)
            return e.code if isinstance(e.code, int) else (0 if e.code is None else EXIT_BAD_INPUT)
        cfg = load_config(args.config)
        cfg = apply_overrides(cfg, [parse_override(text) for text in args.overrides])
        # Before any command can import mujoco: it reads MUJOCO_GL once, on import.
        choose_gl_backend(cfg.sim.gl_backend)
        # SIGTERM / SIGHUP stop every command as Ctrl-C does (tso_app.runtime.stopping): its stop path runs
        with stop_signals():
            return int(_module(args.command).run(args, cfg) or 0)
    except BadInput as e:
        if isinstance(getattr(e, "cause", None), BadInput):
            e = e.cause  # found in a Ray worker: its own line, not Ray's traceback around it
        run_dir = getattr(e, "run_dir", None)  # found while running: the App attached its record
        print(_one_line(e) + (f"; run record: {run_dir}" if run_dir else ""), file=sys.stderr)
        return EXIT_BAD_INPUT
    except LOWER_BAD_INPUT as e:
        print(f"{label}: {_one_line(e)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except HardwareFault as e:
        print(f"{label}: hardware fault: {type(e).__name__}: {_one_line(e)}", file=sys.stderr)
        return EXIT_HARDWARE
    except KeyboardInterrupt as e:
        e = Interrupted.of(e)
        print(f"{label}: stopped by {e.name}", file=sys.stderr)
        return e.exit_code
    except Exception as e:
        bad = _scene_input(e, cfg)
        if bad is not None:  # a setting that refuses every twin scene (outside a run: training, bench)
            print(_one_line(bad), file=sys.stderr)
            return EXIT_BAD_INPUT
        traceback.print_exc()
        run_dir = getattr(e, "run_dir", None)  # a command may attach its run record folder
        where = f"; run record: {run_dir}" if run_dir else ""
        print(f"{label}: internal error{where}", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
