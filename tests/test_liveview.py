"""The Rerun live view (tso_app.liveview): `run --fake --rerun-save FILE.rrd` writes a
recording that Rerun's own reader opens, with the entities the view promises; the arm drawn
where the planning model puts it; the record untouched; bad input in one line; a failing view
never stops a run."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import rerun as rr  # the test extras install it: a missing one fails, never skips

from tso_app.cli import main

PROMISED = [
    "/world/camera/image/rgb", "/world/camera/depth/image", "/world/camera/image", "/world/camera/depth", "/world/camera",
    "/observation/heightmap", "/observation/V_push_target", "/observation/V_push_obstacle",
    "/decision", "/decision/q/push_target", "/decision/q/push_obstacle",
    "/world/push", "/observation/heightmap/push", "/plan", "/world/plan/fingertip",
    *[f"/plan/joints/{j}" for j in ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")],
    *[f"/robot/joints/{j}" for j in ("shoulder_pan", "elbow", "wrist_3")],
    "/world/robot/ur5e_flange", "/world/robot/ur5e_flange/fingertip", "/world/robot/ur5e_base/ur5e_base",
    "/world/table", "/app/state", "/app/episodes",
]


def _rows(path):
    """entity path -> list of (tick or None, row dict) from the .rrd, read by Rerun's SDK."""
    reader = rr.chunk.RrdReader(path)
    assert [s.application_id for s in reader.recordings()] == ["tso-app"]
    import pyarrow as pa

    out: dict[str, list] = {}
    for chunk in reader.stream():
        rb = chunk.to_record_batch()
        # Timestamps and durations (log_time, motion_s) as whole nanoseconds.
        cols = [c.cast(pa.int64()) if pa.types.is_temporal(c.type) else c for c in rb.columns]
        for row in pa.RecordBatch.from_arrays(cols, names=rb.schema.names).to_pylist():
            out.setdefault(chunk.entity_path, []).append((row.get("tick"), row))
    return out


def _matrix(xyzw) -> np.ndarray:
    x, y, z, w = xyzw
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _latest(rows, component):
    """The first instance of ``component`` in the last row (by tick) that has it."""
    return max((r for r in rows if r[1].get(component) is not None), key=lambda r: r[0] or 0)[1][component][0]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One arm-mode twin run with the shipped policy (Q-values), at most 3 actions."""
    d = tmp_path_factory.mktemp("live")
    rrd, rec = d / "run.rrd", d / "rec"
    rc = main(["run", "--fake", "--seed", "1", "--out", str(rec), "--rerun-save", str(rrd),
               "--set", "episode.max_steps=3"])
    return rc, rrd, rec


def test_run_fake_rerun_save_writes_what_rerun_opens(recorded):
    rc, rrd, rec = recorded
    assert rc == 0 and rrd.stat().st_size > 10_000
    rows = _rows(rrd)
    missing = [p for p in PROMISED if p not in rows]
    assert missing == []
    summary = json.loads((rec / "summary.json").read_text())
    states = [r["TextLog:text"][0] for _, r in sorted(rows["/app/state"], key=lambda r: r[0])]
    assert states == [f"{s} -> {e}" for s, e in summary["trace"]]  # every state the App went through, in order
    q = [r for _, r in rows["/decision/q/push_target"]]
    steps = [json.loads(x) for x in (rec / "steps.jsonl").read_text().splitlines()]
    assert [r["Scalars:scalars"][0] for r in q] == pytest.approx([s["decision"]["scores"]["push_target"] for s in steps])


def test_the_record_is_complete_beside_the_view(recorded):
    _, _, rec = recorded
    steps = [json.loads(x) for x in (rec / "steps.jsonl").read_text().splitlines()]
    assert steps
    for s in steps:
        for name in ("rgb.png", "depth.png", "heightmap.png", "V_push_target.png", "push.png"):
            assert (rec / "episode_000" / f"step_{s['step']:02d}_{name}").exists(), name


def _matrix(xyzw) -> np.ndarray:
    x, y, z, w = xyzw
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_the_arm_is_drawn_where_the_planning_model_puts_it(recorded, cfg):
    """Each body's logged transform (Rerun's x, y, z, w quaternion) is the planning model's
    pose of that body: the measured arm at the joints logged with it, at every state; the
    planned arm along every trajectory of the record, at its times on ``motion_s``."""
    from tso_app.cell import arm_spec
    from tso_app.liveview.view import PLAN_SAMPLE_S, _sample
    from tso_app.motion.arm import ArmModel

    _, rrd, rec = recorded
    rows = _rows(rrd)
    arm = ArmModel(arm_spec(cfg))
    names = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
    bodies = [p.rsplit("/", 1)[1] for p in rows if p.count("/") == 3 and p.startswith("/world/robot/")]
    assert len(bodies) == 8

    def check(row, q, body):
        arm.set_q(q)
        b = arm.model.body(body).id
        assert np.allclose(_matrix(row["Transform3D:quaternion"][0]), arm.data.xmat[b].reshape(3, 3), atol=1e-6), body
        assert np.allclose(row["Transform3D:translation"][0], arm.data.xpos[b], atol=1e-6), body

    joints = {n: {t: r["Scalars:scalars"][0] for t, r in rows[f"/robot/joints/{n}"]} for n in names}
    for t in sorted(joints["elbow"]):
        for body in bodies:
            check(dict(rows[f"/world/robot/{body}"])[t], np.radians([joints[n][t] for n in names]), body)
    # The planned arm: the record's trajectories one after another on motion_s.
    planned, offset = [], 0.0
    for f in sorted((rec / "episode_000").glob("step_*_trajectory.npz")):
        z = np.load(f)
        k = _sample(z["times"], PLAN_SAMPLE_S)
        planned += [(round((offset + t) * 1e9), q) for t, q in zip(z["times"][k], z["positions"][k])]
        offset += float(z["times"][-1])
    assert len(planned) > 10
    for body in bodies:
        ghost = sorted(((r["motion_s"], r) for _, r in rows[f"/world/plan/arm/{body}"] if r.get("motion_s") is not None),
                       key=lambda x: x[0])
        assert [t for t, _ in ghost] == pytest.approx([t for t, _ in planned], abs=2)
        for (_, row), (_, q) in zip(ghost, planned):
            check(row, q, body)
    assert "/world/execution/fingertip" in rows


def test_an_existing_rrd_is_never_overwritten(tmp_path, capsys):
    f = tmp_path / "old.rrd"
    f.write_bytes(b"keep me")
    rc = main(["run", "--fake", "--mode", "fingertip", "--out", str(tmp_path / "r"), "--rerun-save", str(f)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "never overwritten" in err[0] and str(f) in err[0]
    assert f.read_bytes() == b"keep me" and not (tmp_path / "r").exists()


@pytest.mark.parametrize("name, problem", [("x.txt", "must end in .rrd"), ("no/such/x.rrd", "does not exist")])
def test_a_bad_rrd_name_is_one_line(name, problem, tmp_path, capsys):
    rc = main(["run", "--fake", "--out", str(tmp_path / "r"), "--rerun-save", str(tmp_path / name)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and problem in err[0]


def test_missing_rerun_sdk_is_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun raises ImportError
    rc = main(["run", "--fake", "--out", str(tmp_path / "r"), "--rerun-save", str(tmp_path / "a.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "rerun-sdk is not installed" in err[0] and "tso-app[rerun]" in err[0]
    assert not (tmp_path / "a.rrd").exists()


def test_rerun_viewer_without_a_display_is_bad_input(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rc = main(["run", "--fake", "--rerun", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--rerun" in err[0] and "display" in err[0]


def test_a_failing_view_stops_itself_not_the_run(cfg, capsys):
    from policies.agents import HeuristicAgent
    from tso_app.runtime.app import App, RunOptions
    from tso_app.liveview.view import LiveView
    from tso_app.cell.session import build_session

    class BrokenDisk:
        calls = 0

        def log(self, *a, **k):
            BrokenDisk.calls += 1
            if BrokenDisk.calls > 3:
                raise OSError(28, "No space left on device")

        def set_time(self, *a, **k):
            pass

        def flush(self, timeout_sec):
            raise RuntimeError("gRPC has been unable to connect for 7s")

        def disconnect(self):
            BrokenDisk.disconnected = True

    session = build_session(cfg, fake=True, mode="fingertip", env="env1")
    app = App(session, HeuristicAgent(session.spec), RunOptions(episodes=1, seed=1, verbose=False))
    ended = []
    app.on_episode_end = ended.append  # a hook set before the view's still runs
    view = LiveView(BrokenDisk(), cfg)
    view.attach(app, session)
    res = app.run()
    err = capsys.readouterr().err.strip().splitlines()
    assert res.exit_code == 0 and res.episodes[0]["outcome"] == "singulated" and len(ended) == 1
    assert len(err) == 1 and "live view stopped" in err[0] and "No space left" in err[0]
    view.close()  # a viewer that never came: one line, and the sinks are closed all the same
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "could not deliver" in err[0] and BrokenDisk.disconnected


def test_check_rerun_save_shows_each_step_and_the_dry_run_push(tmp_path, capsys):
    """`check --fake --rerun-save`: a state per checklist step in order, and the dry-run
    push's observation, decision and plan, as a run shows them."""
    rrd = tmp_path / "check.rrd"
    rc = main(["check", "--fake", "--yes", "--baseline", "heuristic", "--out", str(tmp_path / "c"),
               "--rerun-save", str(rrd), "--json"])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and res["passed"] == res["steps"]
    rows = _rows(rrd)
    for p in ("/app/state", "/observation/heightmap", "/world/push", "/plan", "/world/camera/image/rgb"):
        assert p in rows, p
    states = [r["TextLog:text"][0] for _, r in sorted(rows["/app/state"], key=lambda r: r[0] or 0)]
    assert states == ["CHECK -> ok", "CONNECT -> ok", "CHECK -> ok", "CHECK -> ok", "HOME -> ok",  # camera .. home
                      "OBSERVE -> ok", "DECIDE -> ok", "PLAN -> ok", "EXECUTE -> ok"]  # dry-run push, air push


def cfg_depth_frames() -> int:
    from tso_app.config import load_config

    return load_config(None).camera.depth_frames


def test_replay_rerun_save_shows_every_look(tmp_path, capsys):
    """`replay --rerun-save`: each look at the recording ([camera] depth_frames frames) reaches the view."""
    rec = tmp_path / "cam.db3"
    assert main(["run", "--fake", "--baseline", "heuristic", "--episodes", "1", "--seed", "3",
                 "--set", "episode.max_steps=2", "--record-camera", str(rec), "--out", str(tmp_path / "r")]) == 0
    capsys.readouterr()
    rrd = tmp_path / "replay.rrd"
    rc = main(["replay", str(rec), "--baseline", "heuristic", "--out", str(tmp_path / "p"), "--rerun-save", str(rrd),
               "--json"])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and res["frames"] >= 2
    rows = _rows(rrd)
    assert len(rows["/world/camera/image/rgb"]) == res["frames"]
    assert res["frames_read"] == res["frames"] * cfg_depth_frames()
    assert "/observation/heightmap" in rows and "/app/state" in rows
