"""The D415 driver on the real pyrealsense2 2.59, without a camera.

Recordings are written by the SDK's own software device and recorder
(hardware.realsense.synthetic) and played by the driver as files; for the live path they are
loaded into a pyrealsense2 context, where the SDK lists them as devices (serial, USB type,
firmware as recorded) and streams them in real time, standing in for cameras.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

import pyrealsense2 as rs

from hardware.errors import CameraTimeout, HardwareFault
from hardware.realsense import driver as driver_module
from hardware.realsense.driver import RealSenseCamera
from hardware.realsense.errors import (
    CameraNotFound,
    IntrinsicsMismatch,
    NoCamera,
    PlaybackUnavailable,
    RecordingEnded,
    RecordingRefused,
    SeveralCameras,
    StreamStopped,
    Usb2Link,
)
from hardware.realsense.settings import RealSenseSettings
from hardware.realsense.synthetic import SyntheticCamera, write_recording
from hardware.types import Intrinsics

W, H = 96, 72
K = Intrinsics(W, H, 80.0, 80.0, 47.5, 35.5)


def _settings(**kw) -> RealSenseSettings:
    base = dict(serial="", width=W, height=H, fps=30, depth_width=W, depth_height=H, depth_min=0.1, depth_max=2.0,
                timeout_s=1.0, warmup_frames=0, filters=(), fx=K.fx, fy=K.fy, cx=K.cx, cy=K.cy,
                intrinsics_tolerance=1.0, intrinsics_source="config", playback_file="", record_file="")
    base.update(kw)
    return RealSenseSettings(**base)


def _camera(**kw) -> SyntheticCamera:
    base = dict(color=K, depth=K, depth_scale=0.0001, fps=30)
    base.update(kw)
    return SyntheticCamera(**base)


def _frames(n: int, seed: int = 0, depth: float = 0.5) -> list[tuple[np.ndarray, np.ndarray]]:
    """n frames, each different: random colour, a depth ramp offset per frame."""
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0.0, 0.2, W, dtype=np.float32)[None, :].repeat(H, 0)
    return [(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), depth + 0.01 * i + ramp) for i in range(n)]


@pytest.fixture
def stand_ins(tmp_path):
    """stand_ins(*cameras, frames=n): a context listing a paced recording of each camera as a
    device (the context only keeps weak references: the fixture holds the devices)."""
    held = []

    def make(*cameras: SyntheticCamera, frames: int = 12):
        ctx = rs.context()
        for cam in cameras:
            path = tmp_path / f"standin-{cam.serial}.db3"
            write_recording(path, _frames(frames), cam, paced=True)
            held.append(ctx.load_device(str(path)))
        return ctx

    yield make
    held.clear()


# ----------------------------------------------------------------------------- settings


@pytest.mark.parametrize("field, value, words", [
    ("fps", 25, "fps must be one of"),
    ("filters", ("median",), "unknown 'median'"),
    ("filters", ("spatial", "spatial"), "twice"),
    ("depth_min", 3.0, "depth_min < depth_max"),
    ("fx", float("nan"), "fx must be a finite number"),
    ("cx", 200.0, "cx must be inside the image"),
    ("intrinsics_tolerance", 0.0, "intrinsics_tolerance must be in"),
    ("warmup_frames", -1, "warmup_frames must be in"),
    ("timeout_s", 0.0, "timeout_s must be in"),
    ("record_file", "run.bag", "record_file must end in .db3"),
    ("playback_file", "run.mp4", "playback_file must end in .db3 or .bag"),
])
def test_settings_refuse_bad_values_naming_the_field(field, value, words):
    with pytest.raises(ValueError, match=words):
        _settings(**{field: value})
    _settings()  # and the base is fine


def test_settings_refuse_playback_and_record_together():
    with pytest.raises(ValueError, match="playback_file and record_file"):
        _settings(playback_file="a.db3", record_file="b.db3")


def test_settings_from_the_config(cfg):
    from tso_app.cell import realsense_settings

    s = realsense_settings(cfg)
    c = cfg.camera
    fields = ("serial", "width", "height", "fx", "fy", "cx", "cy", "depth_min", "depth_max", "timeout_s")
    assert [getattr(s, f) for f in fields] == [getattr(c, f) for f in fields]
    assert s.live and realsense_settings(cfg, playback_file="x.db3").playback_file == "x.db3"


def test_importing_the_driver_does_not_import_the_sdk():
    code = ("import sys, hardware.realsense.settings, hardware.realsense.driver, hardware.realsense.synthetic; "
            "from hardware.factory import camera_entry; camera_entry('realsense').driver_class(); "
            "sys.exit(1 if 'pyrealsense2' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


# ----------------------------------------------------------------------------- finding the camera


def test_no_camera_is_reported_at_once():
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    t0 = time.monotonic()
    with pytest.raises(NoCamera, match="no RealSense camera found; check the USB cable"):
        RealSenseCamera(_settings()).start()
    assert time.monotonic() - t0 < 5.0  # a hang guard: pipeline.start() would block ~15 s


def test_wrong_serial_and_several_cameras_are_refused_listing_them(stand_ins):
    ctx = stand_ins(_camera(serial="111"), _camera(serial="222"), frames=2)
    with pytest.raises(CameraNotFound, match="serial 333; found: 111, 222"):
        RealSenseCamera(_settings(serial="333"), context=ctx).start()
    with pytest.raises(SeveralCameras, match=r"2 RealSense cameras found \(111, 222\)"):
        RealSenseCamera(_settings(), context=ctx).start()


def test_usb2_link_is_refused(stand_ins):
    ctx = stand_ins(_camera(serial="222", usb_type="2.1"), frames=2)
    with pytest.raises(Usb2Link, match="camera 222 is on a USB 2.1 link.*USB 3 port"):
        RealSenseCamera(_settings(serial="222"), context=ctx).start()


# ----------------------------------------------------------------------------- live path (stand-ins)


def test_live_capture_times_out_resets_and_streams_again(stand_ins, monkeypatch):
    # A recording never leaves the device list after a reset: do not wait long for that.
    monkeypatch.setattr(driver_module, "RESET_GONE_S", 0.1)
    ctx = stand_ins(_camera(serial="111"), frames=12)
    cam = RealSenseCamera(_settings(serial="111", warmup_frames=2, timeout_s=0.3), context=ctx)
    cam.start()
    try:
        assert cam.device.serial == "111" and cam.device.usb_type == "3.2" and cam.device.firmware == "5.16.0.1"
        stamps = []
        with pytest.raises(CameraTimeout, match=r"camera 111: no frame within 2 x 0.3 s; it was reset") as e:
            for _ in range(20):
                stamps.append(cam.capture(0.3).timestamp)
        # The stand-in streamed, then stopped: frames of its 10 after the warm-up, each a later
        # one (how many a loaded host's capture loop caught of them is its pace, not the driver's).
        assert 1 <= len(stamps) <= 10 and np.all(np.diff(stamps) > 0)
        assert not isinstance(e.value, RecordingEnded)
        frame = cam.capture(0.5)  # the stream was restarted after the reset
        assert frame.depth.shape == (H, W)
    finally:
        cam.stop()


def test_live_capture_gives_a_frame_taken_after_the_call(stand_ins):
    ctx = stand_ins(_camera(serial="111"), frames=16)
    cam = RealSenseCamera(_settings(serial="111", warmup_frames=1), context=ctx)
    cam.start()
    try:
        t0 = cam.capture().timestamp
        wait = 6.5 / 30  # frames queued meanwhile are stale: the arm may have moved since
        time.sleep(wait)
        t1 = cam.capture().timestamp
    finally:
        cam.stop()
    # Frames come 1/30 s apart: the first one after the call is 7 periods on; a frame queued
    # during the wait would be 6 (or fewer).
    assert t1 - t0 > wait


def test_a_camera_that_vanishes_is_a_stopped_stream(tmp_path):
    path = tmp_path / "standin.db3"
    write_recording(path, _frames(4), _camera(serial="111"), paced=True)
    ctx = rs.context()
    held = ctx.load_device(str(path))
    cam = RealSenseCamera(_settings(serial="111", timeout_s=0.2), context=ctx)
    cam.start()
    try:
        ctx.unload_device(str(path))  # unplugged
        del held
        with pytest.raises(StreamStopped, match="camera 111 stopped streaming .* no longer connected"):
            for _ in range(10):
                cam.capture(0.2)
    finally:
        cam.stop()
        cam.stop()  # twice is fine


def test_record_file_is_never_overwritten(tmp_path, stand_ins):
    ctx = stand_ins(_camera(serial="111"), frames=2)
    existing = tmp_path / "run.db3"
    existing.write_bytes(b"an earlier recording")
    with pytest.raises(RecordingRefused, match="run.db3 exists; recordings are never overwritten"):
        RealSenseCamera(_settings(serial="111", record_file=str(existing)), context=ctx).start()
    assert existing.read_bytes() == b"an earlier recording"
    # A recording standing in for a camera cannot be recorded (the SDK would abort the process).
    fresh = tmp_path / "new.db3"
    with pytest.raises(RecordingRefused, match="record only a live camera"):
        RealSenseCamera(_settings(serial="111", record_file=str(fresh)), context=ctx).start()
    assert not fresh.exists()
    with pytest.raises(RecordingRefused, match="does not exist"):
        RealSenseCamera(_settings(record_file=str(tmp_path / "no" / "x.db3")), context=ctx).start()


def test_capture_before_start_and_stop_twice():
    cam = RealSenseCamera(_settings())
    with pytest.raises(StreamStopped, match="not started"):
        cam.capture()
    cam.stop()
    cam.stop()


def test_factory_builds_the_driver():
    from hardware.factory import make_camera
    from hardware.interfaces import Camera

    cam = make_camera("realsense", _settings())
    assert isinstance(cam, RealSenseCamera) and isinstance(cam, Camera)


# ----------------------------------------------------------------------------- playback


def test_playback_gives_every_frame_in_order_then_recording_ended(tmp_path):
    path = tmp_path / "rec.db3"
    frames = _frames(6)
    assert write_recording(path, frames, _camera()) == 6
    cam = RealSenseCamera(_settings(playback_file=str(path), timeout_s=5.0))
    cam.start()
    try:
        time.sleep(0.3)  # longer than the whole recording in real time: nothing may be skipped
        for i, (color, depth) in enumerate(frames):
            f = cam.capture(5.0)
            assert np.array_equal(f.color, color), f"frame {i}"
            assert np.abs(f.depth - depth).max() <= 0.5e-4 + 1e-6
            assert f.timestamp == pytest.approx(i / 30, abs=1e-6)
            time.sleep(0.05)
        t0 = time.monotonic()
        with pytest.raises(RecordingEnded, match="rec.db3 ended after 6 frames") as e:
            cam.capture(5.0)
        assert time.monotonic() - t0 < 2.5  # told at once, not after the 5 s timeout (a hang guard)
        assert not isinstance(e.value, CameraTimeout)
    finally:
        cam.stop()


def test_intrinsics_and_distortion_come_from_the_recording(tmp_path):
    color = Intrinsics(W, H, 80.0, 81.0, 47.0, 36.0, (0.12, -0.25, 0.001, -0.002, 0.05), "inverse_brown_conrady")
    depth = Intrinsics(W, H, 70.0, 70.0, 48.0, 35.0, (0.0,) * 5, "brown_conrady")
    path = tmp_path / "rec.db3"
    write_recording(path, _frames(2), _camera(color=color, depth=depth))
    cam = RealSenseCamera(_settings(playback_file=str(path), fx=80.5, fy=80.5, cx=47.5, cy=35.5))
    cam.start()
    try:
        f = cam.capture()
        k = f.intrinsics
        assert k == cam.intrinsics and k.distortion_model == "inverse_brown_conrady"
        assert (k.width, k.height) == (W, H)
        assert np.allclose([k.fx, k.fy, k.cx, k.cy], [80.0, 81.0, 47.0, 36.0])
        assert np.allclose(k.distortion, color.distortion, atol=1e-7)
        kd = cam.depth_intrinsics
        assert np.allclose([kd.fx, kd.cx, kd.cy], [70.0, 48.0, 35.0]) and kd.distortion_model == "brown_conrady"
    finally:
        cam.stop()


def test_intrinsics_disagreeing_with_the_config_are_refused(tmp_path):
    path = tmp_path / "rec.db3"
    write_recording(path, _frames(1), _camera())
    with pytest.raises(IntrinsicsMismatch, match=r"fx=80.0 .* disagree with the config's .* fx=84.0 .*tolerance 2 px"):
        RealSenseCamera(_settings(playback_file=str(path), fx=84.0, intrinsics_tolerance=2.0)).start()
    cam = RealSenseCamera(_settings(playback_file=str(path), fx=81.5, intrinsics_tolerance=2.0))
    cam.start()  # within the tolerance
    cam.stop()


def test_depth_is_aligned_to_colour(tmp_path):
    """Depth and colour differ in size, intrinsics and position (15 mm apart, as on a D415):
    a patch seen at one depth pixel must land where the colour camera sees that point."""
    kd = Intrinsics(80, 60, 60.0, 60.0, 40.0, 30.0)
    kc = Intrinsics(W, H, 90.0, 90.0, 45.0, 33.0)
    T_color_depth = np.eye(4)
    T_color_depth[0, 3] = 0.015
    depth = np.full((60, 80), 0.8, np.float32)
    ud, vd, z = 60, 45, 0.5
    depth[vd - 2:vd + 2, ud - 2:ud + 2] = z  # pixels 58..61: centre 59.5, 44.5
    path = tmp_path / "rec.db3"
    write_recording(path, [(np.zeros((H, W, 3), np.uint8), depth)],
                    _camera(color=kc, depth=kd, T_color_depth=T_color_depth, depth_scale=0.001))
    cam = RealSenseCamera(_settings(playback_file=str(path), fx=90.0, fy=90.0, cx=45.0, cy=33.0,
                                    depth_width=80, depth_height=60))
    cam.start()
    try:
        f = cam.capture()
    finally:
        cam.stop()
    # Where the patch centre is, in the colour image.
    x = (ud - 0.5 - kd.cx) / kd.fx * z + 0.015
    y = (vd - 0.5 - kd.cy) / kd.fy * z
    uc, vc = kc.fx * x / z + kc.cx, kc.fy * y / z + kc.cy
    near = (f.depth > 0) & (f.depth < 0.6)
    vs, us = np.nonzero(near)
    assert abs(us.mean() - uc) < 1.0 and abs(vs.mean() - vc) < 1.0
    assert f.depth[int(round(vc)), int(round(uc))] == pytest.approx(z, abs=1e-3)
    # Unaligned, the patch would sit 10+ px away: the test tells the difference.
    assert np.hypot(uc - ud, vc - vd) > 10
    # The plane behind it, seen through the colour camera, keeps its depth.
    assert f.depth[10, 60] == pytest.approx(0.8, abs=1e-3)


def test_depth_scale_and_range_cut(tmp_path):
    depth = np.zeros((H, W), np.float32)
    depth[:, 20:40] = 0.15  # below depth_min 0.2
    depth[:, 40:60] = 0.7
    depth[:, 60:80] = 1.6  # beyond depth_max 1.5
    path = tmp_path / "rec.db3"
    write_recording(path, [(np.zeros((H, W, 3), np.uint8), depth)], _camera(depth_scale=0.0005))
    cam = RealSenseCamera(_settings(playback_file=str(path), depth_min=0.2, depth_max=1.5))
    cam.start()
    try:
        assert cam.depth_scale == pytest.approx(0.0005)
        f = cam.capture()
    finally:
        cam.stop()
    assert f.depth.dtype == np.float32
    assert np.all(f.depth[:, :40] == 0) and np.all(f.depth[:, 60:] == 0)
    assert np.allclose(f.depth[:, 40:60], 0.7, atol=0.00025 + 1e-6)  # at 0.001 m/unit it would read 0.35


def test_bgr_recording_is_delivered_as_rgb(tmp_path):
    path = tmp_path / "rec.db3"
    frames = _frames(1)
    write_recording(path, frames, _camera(color_format="bgr8"))
    cam = RealSenseCamera(_settings(playback_file=str(path)))
    cam.start()
    try:
        assert np.array_equal(cam.capture().color, frames[0][0])
    finally:
        cam.stop()


def test_hole_filling_filter(tmp_path):
    depth = np.full((H, W), 0.6, np.float32)
    depth[30:34, 40:44] = 0.0  # a hole
    path = tmp_path / "rec.db3"
    write_recording(path, [(np.zeros((H, W, 3), np.uint8), depth)] * 2, _camera())
    holes = {}
    for filters in ((), ("hole_filling",)):
        cam = RealSenseCamera(_settings(playback_file=str(path), filters=filters))
        cam.start()
        try:
            holes[filters] = int((cam.capture().depth[30:34, 40:44] == 0).sum())
        finally:
            cam.stop()
    assert holes[()] == 16 and holes[("hole_filling",)] == 0


def test_temporal_filter_takes_a_burst_of_frames(tmp_path):
    path = tmp_path / "rec.db3"
    n = driver_module.TEMPORAL_FRAMES + 1
    write_recording(path, _frames(n), _camera())
    cam = RealSenseCamera(_settings(playback_file=str(path), filters=("spatial", "temporal")))
    cam.start()
    try:
        assert cam.capture().depth.shape == (H, W)  # TEMPORAL_FRAMES frames went into it
        cam.capture()  # the last frame: a short burst at the end of the recording still gives a frame
        with pytest.raises(RecordingEnded):
            cam.capture()
    finally:
        cam.stop()


def test_missing_or_unreadable_playback_files(tmp_path):
    with pytest.raises(PlaybackUnavailable, match="gone.db3 does not exist"):
        RealSenseCamera(_settings(playback_file=str(tmp_path / "gone.db3"))).start()
    junk = tmp_path / "junk.bag"
    junk.write_text("not a bag")
    with pytest.raises(PlaybackUnavailable, match="junk.bag: not a recording pyrealsense2 can read"):
        RealSenseCamera(_settings(playback_file=str(junk))).start()
    path = tmp_path / "small.db3"
    write_recording(path, _frames(1), _camera())
    with pytest.raises(PlaybackUnavailable, match=r"has no colour 128x96 at 30 fps.*color 96x72 rgb8 30 fps"):
        RealSenseCamera(_settings(playback_file=str(path), width=128, height=96, cx=64, cy=48)).start()


def test_recording_refuses_what_the_sdk_cannot_write(tmp_path):
    with pytest.raises(ValueError, match="records only to .db3"):
        write_recording(tmp_path / "x.bag", _frames(1), _camera())
    (tmp_path / "x.db3").write_bytes(b"")
    with pytest.raises(FileExistsError):
        write_recording(tmp_path / "x.db3", _frames(1), _camera())


# ----------------------------------------------------------------------------- twin frames, check


def test_twin_frames_round_trip_through_a_recording(tmp_path):
    from hardware.sim.cell import CellSpec
    from hardware.sim.twin import Twin, TwinSettings
    from hardware.sim.camera import TwinCamera, TwinCameraSettings

    T = np.eye(4)
    T[:3, 3] = (0.4, 0.0, 0.0)
    twin = Twin(TwinSettings(CellSpec(T_base_table=T, size_x=0.5, size_y=0.5, walls=False), mode="fingertip"))
    twin_cam = TwinCamera(twin, TwinCameraSettings(camera="overhead", width=320, height=240, depth_min=0.2,
                                                   depth_max=1.5, depth_noise=0.0))
    frames = []
    for seed in (1, 2):
        twin.new_scene("env1", seed)
        frames.append(twin_cam.capture())
    twin_cam.stop()
    k = frames[0].intrinsics
    path = tmp_path / "twin.db3"
    write_recording(path, [(f.color, f.depth) for f in frames], _camera(color=k, depth=k, depth_scale=0.0001))
    cam = RealSenseCamera(_settings(playback_file=str(path), width=320, height=240, depth_width=320,
                                    depth_height=240, fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, depth_min=0.2,
                                    depth_max=1.5))
    cam.start()
    try:
        for twin_frame in frames:
            f = cam.capture()
            assert np.array_equal(f.color, twin_frame.color)
            assert np.array_equal(f.depth > 0, twin_frame.depth > 0)
            assert np.abs(f.depth - twin_frame.depth).max() <= 0.5e-4 + 1e-6
            assert np.allclose(f.intrinsics.matrix(), k.matrix(), atol=1e-4) and f.intrinsics.distortion_model == ""
        with pytest.raises(RecordingEnded):
            cam.capture()
    finally:
        cam.stop()


def test_manual_check_on_a_stand_in(stand_ins):
    from hardware.realsense.check import CheckRequest, run_check

    ctx = stand_ins(_camera(serial="111"), frames=14)
    lines: list[str] = []
    request = CheckRequest(serial="", width=W, height=H, depth_width=W, depth_height=H, fps=30, warmup_frames=2,
                           frames=5, timeout_s=1.0, depth_min=0.0, depth_max=20.0)
    run_check(request, out=lines.append, context=ctx)
    text = "\n".join(lines)
    assert "Intel RealSense D415 111 (USB 3.2, firmware 5.16.0.1, a recording)" in text
    assert f"fx = {K.fx:.2f}, fy = {K.fy:.2f}, cx = {K.cx:.2f}, cy = {K.cy:.2f}" in text
    assert "depth scale 0.0001 m" in text and "30.0 fps by frame timestamps" in text


def test_the_checks_frame_rate_is_the_cameras_with_skipped_frames_counted_apart():
    from hardware.realsense.check import frame_rate

    assert frame_rate([i / 30 for i in range(5)]) == (pytest.approx(30.0), 0)
    # the host missed frame 2 (a real-time playback on a loaded machine does this)
    assert frame_rate([0, 1 / 30, 3 / 30, 4 / 30, 5 / 30]) == (pytest.approx(30.0), 1)
    assert frame_rate([0.0, 0.2, 0.4]) == (pytest.approx(5.0), 0)
    assert frame_rate([1.0]) == (0.0, 0) and frame_rate([1.0, 1.0]) == (0.0, 0)


def test_check_command_without_a_camera_exits_3():
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    r = subprocess.run([sys.executable, "-m", "hardware.realsense", "--check"], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 3 and r.stderr.strip().startswith("realsense check: no RealSense camera found")
    assert len(r.stderr.strip().splitlines()) == 1


def test_faults_are_hardware_faults():
    for cls in (NoCamera, CameraNotFound, SeveralCameras, Usb2Link, StreamStopped, IntrinsicsMismatch, RecordingEnded):
        assert issubclass(cls, HardwareFault)
    assert not issubclass(RecordingEnded, CameraTimeout)
