"""A live view of a run in Rerun (``pip install 'tso-app[rerun]'``): optional, off by default,
beside the run record (which it replaces in nothing).

A command takes it like this (``run`` today; ``replay`` and ``check`` the same way)::

    liveview.add_arguments(parser)        # --rerun, --rerun-save FILE.rrd
    liveview.check_arguments(args)        # bad input (exit 2) before anything is built
    ...                                   # the session, the agent, the record, the App
    with liveview.attached(args, cfg, app, session):
        app.run()                         # nothing happens when neither flag is given

(``open_view`` and ``LiveView.attach`` / ``close`` are the same in pieces.)

``--rerun`` spawns a Rerun viewer (it needs a display); ``--rerun-save FILE.rrd`` streams the
same to a file, with no display needed, and never overwrites one; both together do both.
Missing rerun-sdk is one line, exit 2. What is shown: ``tso_app.liveview.view``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from tso_app.errors import BadInput

INSTALL_HINT = "pip install 'tso-app[rerun]'"
VIEWER_MEMORY = "25%"  # a spawned viewer drops its oldest data past this (its default 75% can wedge a desktop)
APPLICATION_ID = "tso-app"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rerun", action="store_true",
                        help=f"show the run live in a Rerun viewer (needs a display; {INSTALL_HINT})")
    parser.add_argument("--rerun-save", metavar="FILE.rrd", default=None,
                        help="stream the live view into a new .rrd file (no display needed; never overwritten; "
                        "open it with: rerun FILE.rrd)")


def check_arguments(args: argparse.Namespace) -> None:
    """Refuse (BadInput, exit 2) what a person can fix, before anything is built: rerun-sdk
    missing, --rerun without a display, a --rerun-save that is not a new .rrd in a folder."""
    spawn, save = _flags(args)
    if not spawn and not save:
        return
    try:
        import rerun  # noqa: F401
    except ImportError:
        raise BadInput(f"rerun-sdk is not installed; {INSTALL_HINT}", field="--rerun" if spawn else "--rerun-save") from None
    if spawn and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise BadInput("needs a display for the viewer (DISPLAY is not set); use --rerun-save FILE.rrd and open "
                       "it elsewhere with: rerun FILE.rrd", field="--rerun")
    if save:
        _check_path(Path(save))


def open_view(args: argparse.Namespace, cfg, *, name: str = "run"):
    """A ``LiveView`` streaming to the viewer and/or the file the flags ask for, or None when
    they ask for neither. Checks as ``check_arguments`` does, then claims the .rrd (created
    here, exclusively: two runs never write one file) and starts the viewer."""
    check_arguments(args)
    spawn, save = _flags(args)
    if not spawn and not save:
        return None
    import rerun as rr

    from tso_app.liveview.view import LiveView, blueprint

    rec = rr.RecordingStream(APPLICATION_ID)
    rec.send_recording_name(name)
    sinks = []
    if spawn:
        try:
            rr.spawn(connect=False, memory_limit=VIEWER_MEMORY, executable_path=_viewer(), recording=rec)
        except RuntimeError as e:
            raise BadInput(f"the Rerun viewer did not start: {str(e).splitlines()[0]}", field="--rerun") from None
        sinks.append(rr.GrpcSink())
    path = _claim(Path(save)) if save else None
    if path is not None:
        sinks.append(rr.FileSink(path))
    rec.set_sinks(*sinks, default_blueprint=blueprint())
    return LiveView(rec, cfg)


@contextlib.contextmanager
def attached(args: argparse.Namespace, cfg, app, session, *, name: str = "run") -> Iterator[object]:
    """The live view the flags ask for, hooked to ``app`` for the block and closed after it
    (whatever ends the block); yields the LiveView, or None when the flags ask for none."""
    view = open_view(args, cfg, name=name)
    if view is None:
        yield None
        return
    view.attach(app, session)
    try:
        yield view
    finally:
        view.close()


def _viewer() -> str | None:
    """The viewer of this environment's rerun-sdk (the same version as the SDK), else PATH's."""
    import shutil
    import sys

    here = Path(sys.executable).with_name("rerun")
    return str(here) if here.is_file() else shutil.which("rerun")


def _flags(args: argparse.Namespace) -> tuple[bool, str | None]:
    return bool(getattr(args, "rerun", False)), getattr(args, "rerun_save", None)


def _check_path(path: Path) -> None:
    field = f"--rerun-save {path}"
    if path.suffix != ".rrd":
        raise BadInput("must end in .rrd", field=field)
    from tso_app.runtime.outputs import output_problem

    problem = output_problem(path)  # a new file, in a folder that can be written: a recording is never overwritten
    if problem:
        raise BadInput(problem, field=field)
    if not path.parent.is_dir():
        raise BadInput(f"folder {path.parent} does not exist", field=field)


def _claim(path: Path) -> Path:
    """Create ``path`` empty, exclusively: an existing file is refused, never overwritten."""
    _check_path(path)
    field = f"--rerun-save {path}"
    try:
        with open(path, "x"):
            pass
    except FileExistsError:
        raise BadInput("exists; a recording is never overwritten: give a new file name", field=field) from None
    except OSError as e:
        raise BadInput(f"cannot create it: {e.strerror}", field=field) from None
    return path.resolve()
