"""Every command that writes a file or a folder refuses a path it cannot write before any work:
exit 2, one line naming the flag and the path, and nothing the path points at is touched (a
link, a device, a user's file)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from tso_app.cli import main

# command -> (argv before the path, the flag, file or folder, where the path goes)
FILE_OUTPUTS = {
    "calibrate --out": (["calibrate", "--fake", "--out"], "--out", ".json"),
    "calibrate --print-board": (["calibrate", "--print-board"], "--print-board", ".png"),
    "calibrate --config-out": (["calibrate", "--target-color", "--fake", "--config-out"], "--config-out", ".toml"),
    "run --record-camera": (["run", "--fake", "--dry-run", "--record-camera"], "--record-camera", ".db3"),
    "run --rerun-save": (["run", "--fake", "--dry-run", "--rerun-save"], "--rerun-save", ".rrd"),
}
FOLDER_OUTPUTS = {
    "run --out": (["run", "--fake", "--mode", "fingertip", "--dry-run", "--baseline", "heuristic", "--out"], "--out"),
    "eval --out": (["eval", "--episodes", "1", "--workers", "1", "--baseline", "heuristic", "--out"], "--out"),
    "sim --out": (["sim", "--mode", "fingertip", "--out"], "--out"),
    "sweep --out": (["sweep", "--factors", "friction", "--episodes", "1", "--out"], "--out"),
    "train data --out": (["train", "data", "--out"], "--out"),
    "train export --bundle": (["train", "export", "--out", "{tmp}/work", "--bundle"], "--bundle"),
}


class Places:
    """The bad places, with what each holds now, to show afterwards that nothing changed."""

    def __init__(self, tmp_path: Path, read_only: Path, suffix: str):
        self.a_file = tmp_path / f"mine{suffix}"
        self.a_file.write_text("the user's own")
        self.loop = tmp_path / f"loop{suffix}"
        os.symlink(self.loop.name, self.loop)
        self.link = tmp_path / f"link{suffix}"
        os.symlink(self.a_file.name, self.link)
        self.read_only = read_only
        self.fifo = tmp_path / f"fifo{suffix}"  # not a regular file, with the name the command wants
        os.mkfifo(self.fifo)
        self.paths = {
            "under a file": self.a_file / f"sub{suffix}",
            "in a read-only folder": read_only / f"new{suffix}",
            "a 300-character name": tmp_path / ("n" * 300 + suffix),
            "a symbolic-link loop": self.loop,
            "a link to the user's file": self.link,
            "a character device": Path("/dev/null"),
            "a pipe": self.fifo,
        }

    def untouched(self) -> None:
        assert self.a_file.read_text() == "the user's own"
        assert os.readlink(self.loop) == self.loop.name and os.readlink(self.link) == self.a_file.name
        assert stat.S_ISCHR(os.stat("/dev/null").st_mode) and stat.S_ISFIFO(os.lstat(self.fifo).st_mode)
        assert list(self.read_only.iterdir()) == []
        assert sorted(p.name for p in self.a_file.parent.iterdir() if p.name.startswith("mine")) == [self.a_file.name]


def _refused(argv: list[str], flag: str, path: Path, capsys) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, (argv[-1][:80], err)
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert flag in err[0] and str(path)[:60] in err[0], err
    return err[0]


@pytest.mark.parametrize("output", list(FILE_OUTPUTS))
def test_a_file_output_that_cannot_be_written_is_refused_first_and_nothing_is_touched(output, tmp_path, read_only_dir,
                                                                                     capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv, flag, suffix = FILE_OUTPUTS[output]
    places = Places(tmp_path, read_only_dir, suffix)
    cases = dict(places.paths, **{"an existing file": places.a_file}) if output != "calibrate --out" else places.paths
    lines = {what: _refused(argv + [str(path)], flag, path, capsys) for what, path in cases.items()}
    places.untouched()
    assert "through a file" in lines["under a file"]
    assert "Read-only file system" in lines["in a read-only folder"] or "Permission denied" in lines["in a read-only folder"]
    assert "bytes long" in lines["a 300-character name"]
    assert "symbolic link" in lines["a symbolic-link loop"] and "symbolic link" in lines["a link to the user's file"]
    assert "not a regular file" in lines["a pipe"]
    assert "not a regular file" in lines["a character device"] or "must end in" in lines["a character device"]


def test_calibrate_keeps_an_existing_calibration_and_refuses_a_name_its_backup_cannot_take(tmp_path, capsys):
    # The backup (<stem>.<stamp>.bak.json) and the report folder add to the name: a name that
    # fits alone but not with them is refused before the poses, not after.
    name = tmp_path / ("c" * 240 + ".json")
    line = _refused(["calibrate", "--fake", "--out", str(name)], "--out", name, capsys)
    assert "adds up to" in line and not name.exists()


@pytest.mark.parametrize("output", list(FOLDER_OUTPUTS))
def test_a_folder_output_that_cannot_be_written_is_refused_first(output, tmp_path, read_only_dir, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv, flag = FOLDER_OUTPUTS[output]
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if output == "train export --bundle":
        (tmp_path / "work").mkdir()
        (tmp_path / "work" / "stage.json").write_text("{}")
    places = Places(tmp_path, read_only_dir, "")
    lines = {what: _refused(argv + [str(path)], flag, path, capsys) for what, path in places.paths.items()}
    places.untouched()
    assert "through a file" in lines["under a file"]
    assert "Read-only file system" in lines["in a read-only folder"] or "Permission denied" in lines["in a read-only folder"]


def test_rerun_save_into_a_read_only_folder_leaves_no_record_at_all(tmp_path, read_only_dir, capsys):
    runs = tmp_path / "runs"
    rc = main(["run", "--fake", "--dry-run", "--rerun-save", str(read_only_dir / "x.rrd"),
               "--set", f'run.data_dir="{runs}"'])
    assert rc == 2 and "--rerun-save" in capsys.readouterr().err
    assert not runs.exists() or list(runs.iterdir()) == []
