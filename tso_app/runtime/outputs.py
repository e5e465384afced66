"""Files and folders a command is told to write (``--out``, ``--print-board``, ``--config-out``,
``--record-camera``, ``--rerun-save``, ``--bundle``): checked before any work starts, so a
path that cannot be written is bad input (one line naming the flag and the path, exit 2)
found in the first second, not an internal error after a calibration's minutes.

A path is refused when:
- a name in it is longer than the file system allows, or the whole path is;
- it goes through a file as if it were a folder, or through a symbolic-link loop;
- it is itself a symbolic link, a device, a pipe or a socket (written "through", it would
  change something the user never named: ``/dev/null``, a link's target);
- it exists and the command does not keep the old file (``keep_old=False``), or names a folder;
- its folder (or the nearest one that exists, when the folders are to be made) cannot be
  written: a read-only mount, no permission. That is tried for real, with a probe file that
  is removed at once, so it holds for root too.

Nothing is created here but that probe: the command makes its folders and files itself.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from pathlib import Path

from tso_app.errors import BadInput

# What a command may add to the name it is given: calibrate's backup
# (``<stem>.YYYYmmdd-HHMMSS-999.bak<suffix>``) and report folder (``<stem>_report``).
NAME_ROOM = 24


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def _path_max() -> int:
    try:
        return os.pathconf("/", "PC_PATH_MAX")
    except (OSError, ValueError):
        return 4096


def _nearest_existing(path: Path) -> Path:
    for parent in path.parents:
        try:
            os.stat(parent)
            return parent
        except OSError:  # absent, or a loop / a file on the way: the caller's lstat says which
            continue
    return Path(".")


def _probe_writable(folder: Path) -> str:
    try:
        fd, probe = tempfile.mkstemp(prefix=".tso-app-write-test.", dir=folder)
    except OSError as e:
        return f"cannot write in {folder}: {e.strerror or e}"
    os.close(fd)
    os.unlink(probe)
    return ""


def output_problem(path: Path, *, folder: bool = False, keep_old: bool = False, room: int = 0) -> str:
    """Why a command cannot write ``path`` ("" when it can). ``folder``: the path is a folder
    the command makes (an existing, empty folder is fine; the caller judges its contents);
    ``keep_old``: an existing regular file may be there (the command keeps it as a backup);
    ``room``: characters the command may add to the last name."""
    path = Path(path)
    text = os.fsencode(str(path))
    if not text:
        return "is empty; give a path"
    if len(text) >= _path_max():
        return f"the path is {len(text)} bytes long; the file system allows {_path_max() - 1}"
    limit = _name_max(_nearest_existing(path))
    for part in path.parts:
        n = len(os.fsencode(part))
        if n > limit or (part == path.name and n + room > limit):
            return (f"a name in it is {n} bytes long; the file system allows {limit}"
                    + (f" (and this command adds up to {room} to it)" if room and n <= limit else ""))
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        st = None
    except OSError as e:
        if e.errno == errno.ELOOP:
            return "goes through a loop of symbolic links"
        if e.errno == errno.ENOTDIR:
            return "goes through a file as if it were a folder"
        return e.strerror or str(e)
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            try:
                os.stat(path)
                kind = "a symbolic link"
            except OSError:
                kind = "a broken symbolic link (or a loop of them)"
            return f"is {kind}; name the file itself: the link and what it points at are left alone"
        if folder:
            if not stat.S_ISDIR(st.st_mode):
                return "exists and is not a folder"
        elif stat.S_ISDIR(st.st_mode):
            return "is a folder; give a file name"
        elif not stat.S_ISREG(st.st_mode):
            return "is not a regular file (a device, a pipe or a socket); it is never written"
        elif not keep_old:
            return "exists; it is never overwritten, choose a new name"
    try:
        where = path if folder and st is not None else _nearest_existing(path)
        if not where.is_dir():
            return f"{where} is a file, not a folder"
    except OSError as e:
        if e.errno == errno.ELOOP:
            return "goes through a loop of symbolic links"
        return e.strerror or str(e)
    return _probe_writable(where)


def check_output(path: str | Path, field: str, *, folder: bool = False, keep_old: bool = False,
                 room: int = 0) -> Path:
    """``path`` as a Path, or BadInput (exit 2) naming ``field`` and the path: see output_problem."""
    path = Path(path)
    problem = output_problem(path, folder=folder, keep_old=keep_old, room=room)
    if problem:
        raise BadInput(problem, file=path, field=field)
    return path
