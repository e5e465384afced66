"""RealSenseCamera: the wrist D415 (or a recording of one) as a ``hardware.interfaces.Camera``.

One pyrealsense2 pipeline streams colour and depth; every frame is depth-aligned to colour
(``rs.align``), so the frame's intrinsics are the colour stream's, as the device reports them
(with its distortion). Depth is float32 metres (the device's depth scale applied), 0 = no
reading, readings outside [depth_min, depth_max] = 0; colour is RGB uint8.

Live: the camera is found by serial before the pipeline starts (``pipeline.start()`` with no
camera blocks ~15 s), a USB 2 link is refused, auto-exposure gets ``warmup_frames`` to settle.
A capture waits ``timeout_s``, once more, then resets this camera only (the reset is
asynchronous: the driver waits for it to leave and re-enumerate), restarts the stream and
raises CameraTimeout. With ``record_file`` the SDK records the streams (.db3, never over an
existing file).

Playback: with ``playback_file`` the same driver plays a recording, not in real time (every
frame, in order, however slowly the caller takes them); its end raises RecordingEnded.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from hardware.errors import CameraTimeout
from hardware.realsense.devices import DeviceInfo, device_info, list_devices, require_usb3, select_device
from hardware.realsense.errors import (
    IntrinsicsMismatch,
    PlaybackUnavailable,
    RecordingEnded,
    RecordingRefused,
    StreamStopped,
)
from hardware.realsense.frames import color_rgb, color_supported, depth_metres, enum_name, intrinsics_from_sdk
from hardware.realsense.pinning import frame_metadata, lock_color, pin_depth, start_auto
from hardware.realsense.sdk import load_sdk
from hardware.realsense.settings import RealSenseSettings
from hardware.types import DeviceIdentity, Intrinsics, RGBDFrame

# After a hardware reset a D415 drops off the bus within about a second and is back within a
# few; wait this long for each step before calling it lost.
RESET_GONE_S = 3.0
RESET_BACK_S = 10.0
RESET_POLL_S = 0.1
# Playback: how often to look whether the recording has run out while waiting for a frame.
PLAYBACK_POLL_S = 0.05
# The temporal filter averages consecutive frames; each capture runs a fresh one over this
# many, so a capture never blends in the scene of an earlier capture.
TEMPORAL_FRAMES = 4
# Framesets already queued when a live capture starts are older than the request; drop at
# most this many (the pipeline keeps only a few).
MAX_STALE_FRAMESETS = 16


class RealSenseCamera:
    """Implements hardware.Camera on a D415 over pyrealsense2 2.59, or on a recording.

    ``context``: the pyrealsense2 context to look for cameras in; default a new one. Tests
    load recordings into a context as stand-ins for cameras (``context.load_device``).
    """

    def __init__(self, settings: RealSenseSettings, *, context: Any = None):
        self.settings = settings
        self._context = context
        self._rs: Any = None
        self._pipeline: Any = None
        self._config: Any = None
        self._playback: Any = None
        self._align: Any = None
        self._depth_scale = 0.0
        self._intrinsics: Intrinsics | None = None
        self._depth_intrinsics: Intrinsics | None = None
        self.device: DeviceInfo | None = None
        self._readback: dict = {}  # the settings the device runs with, read back at start
        self.recordings: list[Path] = []  # files this camera has written (a reset starts a new one)
        self.frames_delivered = 0  # captures returned
        self._frames_read = 0  # framesets taken from the pipeline (a temporal burst takes several)

    # ------------------------------------------------------------------ what the camera says

    @property
    def source(self) -> str:
        """Who the frames come from, for messages: "camera 123..." or "recording x.db3"."""
        if not self.settings.live:
            return f"recording {self.settings.playback_file}"
        serial = self.device.serial if self.device else self.settings.serial
        return f"camera {serial}" if serial else "RealSense camera"

    @property
    def intrinsics(self) -> Intrinsics:
        """The colour stream's intrinsics and distortion, as the device (or recording) reports
        them; the frames are in this image. Known after start()."""
        if self._intrinsics is None:
            raise StreamStopped(f"{self.source}: not started; call start() first")
        return self._intrinsics

    @property
    def depth_intrinsics(self) -> Intrinsics:
        """The depth stream's own intrinsics (before alignment to colour)."""
        if self._depth_intrinsics is None:
            raise StreamStopped(f"{self.source}: not started; call start() first")
        return self._depth_intrinsics

    @property
    def identity(self) -> DeviceIdentity | None:
        """Which camera this is and what it runs with, read back from the device (or the
        recording) at start: model, serial, firmware, and its settings (``settings``)."""
        if self.device is None:
            return None
        return DeviceIdentity("camera", self.device.name or "RealSense", self.device.serial,
                              f"firmware {self.device.firmware or 'unknown'}", dict(self._readback))

    @property
    def depth_scale(self) -> float:
        """Metres per depth unit, from the device (a D415: 0.001 unless changed)."""
        return self._depth_scale

    # ------------------------------------------------------------------ Camera

    def start(self) -> None:
        """Open the camera (or recording) and start streaming; a second call does nothing.
        On any failure the pipeline is stopped again before the error propagates."""
        if self._pipeline is not None:
            return
        self._rs = load_sdk()
        try:
            if self.settings.live:
                self._start_live()
            else:
                self._start_playback()
        except BaseException:
            self.stop()
            raise

    def capture(self, timeout_s: float | None = None) -> RGBDFrame:
        """One depth-aligned RGB-D frame taken after this call began (live) or the next frame
        of the recording (playback); ``timeout_s`` per wait, default the settings' timeout_s.
        Raises CameraTimeout, RecordingEnded or StreamStopped.

        ``timestamp``: the colour frame's SDK time in seconds (live: the host clock, as the
        driver turns the SDK's global time on; playback: the time recorded)."""
        if self._pipeline is None:
            raise StreamStopped(f"{self.source}: not started; call start() first")
        timeout_s = self.settings.timeout_s if timeout_s is None else timeout_s
        if self.settings.live:
            self._drop_stale()
        burst = TEMPORAL_FRAMES if "temporal" in self.settings.filters else 1
        chain = self._filter_chain()
        filtered = None
        for _ in range(burst):
            try:
                frameset = self._next_frameset(timeout_s)
            except RecordingEnded:
                if filtered is None:
                    raise
                break  # the recording ran out inside a temporal burst: use what came
            for block in chain:
                frameset = block.process(frameset)
            filtered = frameset.as_frameset()
        aligned = self._align.process(filtered) if self._align is not None else filtered
        color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
        s = self.settings
        frame = RGBDFrame(color_rgb(color), depth_metres(depth, self._depth_scale, s.depth_min, s.depth_max),
                          self.intrinsics, color.get_timestamp() / 1000.0)
        self.frames_delivered += 1
        return frame

    def stop(self) -> None:
        """Stop streaming (and recording); safe to call twice, and after a failed start."""
        pipeline, self._pipeline = self._pipeline, None
        self._playback = None
        if pipeline is not None:
            try:
                pipeline.stop()
            except RuntimeError:  # never started, or the device is already gone
                pass

    def __enter__(self) -> "RealSenseCamera":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ live

    def _ctx(self) -> Any:
        if self._context is None:
            self._context = self._rs.context()
        return self._context

    def _start_live(self) -> None:
        rs, s = self._rs, self.settings
        record = self._record_path(first=True) if s.record_file else None
        self.device = select_device(list_devices(rs, self._ctx()), s.serial)
        require_usb3(self.device)
        if record is not None and self.device.playback:
            # The SDK aborts the whole process when asked to record a recording.
            raise RecordingRefused(f"{self.source} is a recording loaded as a device; record only a live camera")
        config = rs.config()
        config.enable_device(self.device.serial)
        config.enable_stream(rs.stream.color, s.width, s.height, rs.format.rgb8, s.fps)
        config.enable_stream(rs.stream.depth, s.depth_width, s.depth_height, rs.format.z16, s.fps)
        self._config = config
        self._start_pipeline(record)
        self._pin_and_warm_up()

    def _start_pipeline(self, record: Path | None) -> None:
        rs, s = self._rs, self.settings
        if record is not None:
            self._config.enable_record_to_file(str(record))
        pipeline = rs.pipeline(self._ctx())
        try:
            profile = pipeline.start(self._config)
        except RuntimeError as e:
            raise StreamStopped(
                f"{self.source} cannot stream colour {s.width}x{s.height} and depth {s.depth_width}x{s.depth_height} "
                f"at {s.fps} fps ({e}); check [camera] width/height/fps and that no other program holds the camera"
            ) from None
        self._pipeline = pipeline
        if record is not None:
            self.recordings.append(record)
        self._use_global_time(profile)
        self._read_streams(profile)

    def _use_global_time(self, profile: Any) -> None:
        # Host-comparable timestamps: the SDK maps the camera clock onto the host's.
        option = self._rs.option.global_time_enabled
        for sensor in profile.get_device().query_sensors():
            if sensor.supports(option) and not sensor.is_option_read_only(option):
                sensor.set_option(option, 1.0)

    def _warm_up(self) -> Any:
        """Drop ``warmup_frames`` framesets; the last one (None if none was asked for)."""
        s = self.settings
        last = None
        for _ in range(s.warmup_frames):
            ok, frames = self._pipeline.try_wait_for_frames(_ms(s.timeout_s))
            if not ok:
                raise CameraTimeout(f"{self.source} started but sent no frame within {s.timeout_s:.1f} s; check the "
                                    "USB 3 cable and port")
            last = frames
        return last

    def _pin_and_warm_up(self) -> None:
        """A live camera's settings pinned (``hardware.realsense.pinning``): the depth preset and
        laser power, auto-exposure through the warm-up, then exposure, gain and white balance
        locked. A recording loaded as a device cannot take settings: they are read back only."""
        rs, s = self._rs, self.settings
        device = self._pipeline.get_active_profile().get_device()
        if self.device is not None and self.device.playback:
            self._warm_up()
            self._readback["note"] = "a recording loaded as a camera: its settings are read back, not set"
            return
        depth_sensor = device.first_depth_sensor()
        color_sensor = next((x for x in device.query_sensors() if x.is_color_sensor()), None)
        manual = {"color_exposure": s.color_exposure, "color_gain": s.color_gain, "white_balance": s.white_balance}
        pinned = pin_depth(rs, device, depth_sensor, s.preset, s.laser_power, self.source)
        start_auto(rs, color_sensor, manual)
        last = self._warm_up()
        color = last.get_color_frame() if last is not None else None
        pinned.update(lock_color(rs, color_sensor, manual, frame_metadata(rs, color) if color else {}, self.source))
        self._readback = {**read_settings(rs, device, self._depth_scale, live=True), "pinned": pinned}

    def _record_path(self, first: bool) -> Path:
        """The file to record to: the configured one (refused if it exists), or after a reset
        the next free ``name.N.db3`` beside it, so no recording is ever overwritten."""
        path = Path(self.settings.record_file)
        if not path.parent.is_dir():
            raise RecordingRefused(f"record file {path}: folder {path.parent} does not exist")
        if first:
            if path.exists():
                raise RecordingRefused(f"record file {path} exists; recordings are never overwritten: "
                                       "choose a new [camera] record_file")
            return path
        n = 2
        while (candidate := path.with_name(f"{path.stem}.{n}{path.suffix}")).exists():
            n += 1
        return candidate

    def _drop_stale(self) -> None:
        for _ in range(MAX_STALE_FRAMESETS):
            if not self._pipeline.poll_for_frames():
                return

    def _recover_and_raise(self, timeout_s: float) -> None:
        """Two waits in a row came back empty: reset this camera, wait for it to come back,
        restart the stream, and raise CameraTimeout (or StreamStopped if it does not return)."""
        serial = self.device.serial
        waited = f"no frame within 2 x {timeout_s:.1f} s"
        self.stop()
        ctx = self._ctx()
        dev = next((d for d in ctx.query_devices() if _serial(self._rs, d) == serial), None)
        if dev is None:
            raise StreamStopped(f"{self.source} stopped streaming ({waited}) and is no longer connected; "
                                "check the USB cable")
        try:
            dev.hardware_reset()
        except RuntimeError as e:
            raise StreamStopped(f"{self.source} stopped streaming ({waited}) and refused a reset ({e}); "
                                "replug it") from None
        _wait_for(lambda: serial not in _serials(self._rs, ctx), RESET_GONE_S)
        if not _wait_for(lambda: serial in _serials(self._rs, ctx), RESET_BACK_S):
            raise StreamStopped(f"{self.source} stopped streaming ({waited}) and did not come back within "
                                f"{RESET_BACK_S:.0f} s of a hardware reset; replug it")
        self._start_pipeline(self._record_path(first=False) if self.settings.record_file else None)
        self._pin_and_warm_up()
        raise CameraTimeout(f"{self.source}: {waited}; it was reset and streams again; check the USB 3 cable "
                            "and port if this repeats")

    # ------------------------------------------------------------------ playback

    def _start_playback(self) -> None:
        rs, s = self._rs, self.settings
        path = Path(s.playback_file)
        if not path.is_file():
            raise PlaybackUnavailable(f"playback file {path} does not exist")
        config = rs.config()
        config.enable_device_from_file(str(path), repeat_playback=False)
        # A recording keeps the colour format it was recorded in; any of the RGB ones will do.
        config.enable_stream(rs.stream.color, s.width, s.height, rs.format.any, s.fps)
        config.enable_stream(rs.stream.depth, 0, 0, rs.format.z16, s.fps)
        pipeline = rs.pipeline()
        try:
            # Resolve first and switch real time off before the playback starts: switched
            # after start(), the frames played meanwhile would be dropped.
            device = config.resolve(rs.pipeline_wrapper(pipeline)).get_device()
        except RuntimeError as e:
            raise PlaybackUnavailable(f"{path}: {self._why_unplayable(path, e)}") from None
        self.device = device_info(rs, device)
        device.as_playback().set_real_time(False)
        try:
            profile = pipeline.start(config)
        except RuntimeError as e:
            raise PlaybackUnavailable(f"{path}: the SDK could not start playing it ({e})") from None
        self._pipeline = pipeline
        self._playback = profile.get_device().as_playback()
        self._read_streams(profile)

    def _why_unplayable(self, path: Path, error: RuntimeError) -> str:
        s = self.settings
        try:
            streams = _recorded_streams(self._rs, path)
        except RuntimeError:  # not a recording at all: the SDK's own words say why
            return f"not a recording pyrealsense2 can read ({error})"
        if not streams:  # the SDK writes a stream's description with its first frame
            return "holds no stream: no frame was ever recorded in it"
        return (f"has no colour {s.width}x{s.height} at {s.fps} fps with depth; it holds {'; '.join(streams)} "
                "(check [camera] width/height/fps)")

    def _next_frameset(self, timeout_s: float) -> Any:
        """The next frameset holding colour and depth; live: two tries then recovery."""
        if self.settings.live:
            for _ in range(2):
                try:
                    ok, frames = self._pipeline.try_wait_for_frames(_ms(timeout_s))
                except RuntimeError as e:  # the SDK lost the device under the pipeline
                    raise StreamStopped(f"{self.source} stopped streaming ({e}); check the USB cable") from None
                if ok and frames.get_color_frame() and frames.get_depth_frame():
                    self._frames_read += 1
                    return frames
            self._recover_and_raise(timeout_s)
        deadline = time.monotonic() + timeout_s
        ended = False
        while True:
            ok, frames = self._pipeline.try_wait_for_frames(_ms(PLAYBACK_POLL_S))
            if ok and frames.get_color_frame() and frames.get_depth_frame():
                self._frames_read += 1
                return frames
            if ended:  # one more look after the end: the last frame may still have been in flight
                raise RecordingEnded(f"{self.source} ended after {self._frames_read} frames")
            ended = self._playback.current_status() == self._rs.playback_status.stopped
            if not ended and time.monotonic() > deadline:
                raise CameraTimeout(f"{self.source}: no frame within {timeout_s:.1f} s while playing")

    # ------------------------------------------------------------------ both

    def _read_streams(self, profile: Any) -> None:
        rs, s = self._rs, self.settings
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        depth = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        fmt = enum_name(color.format())
        if not color_supported(fmt):
            raise PlaybackUnavailable(f"{self.source}: colour is {fmt}; the driver reads rgb8, bgr8, rgba8, bgra8")
        self._intrinsics = intrinsics_from_sdk(color.get_intrinsics())
        self._depth_intrinsics = intrinsics_from_sdk(depth.get_intrinsics())
        if s.intrinsics_source == "config":
            check_intrinsics(self._intrinsics, s.expected_intrinsics, s.intrinsics_tolerance, self.source)
        self._depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        self._readback = read_settings(rs, profile.get_device(), self._depth_scale, live=s.live)
        extr = depth.get_extrinsics_to(color)
        already_aligned = (self._depth_intrinsics == self._intrinsics and np.allclose(extr.rotation, np.eye(3).ravel())
                           and not np.any(extr.translation))
        # A depth stream already in the colour camera's image (a recording of aligned frames)
        # passes as it is: rs.align would only add rounding holes to it.
        self._align = None if already_aligned else rs.align(rs.stream.color)

    def _filter_chain(self) -> list[Any]:
        rs, names = self._rs, self.settings.filters
        chain: list[Any] = []
        smooth = [n for n in ("spatial", "temporal") if n in names]
        if smooth:  # the SDK's recommended order: smooth in disparity, fill holes in depth
            chain.append(rs.disparity_transform(True))
            chain += [rs.spatial_filter() if n == "spatial" else rs.temporal_filter() for n in smooth]
            chain.append(rs.disparity_transform(False))
        if "hole_filling" in names:
            chain.append(rs.hole_filling_filter())
        return chain


# What a run record says of a D415's settings: (key, sensor kind, option name). A recording
# holds the options its recorder saw; a software device those it registered.
READBACK_OPTIONS: tuple[tuple[str, str, str], ...] = (
    ("visual_preset", "depth", "visual_preset"), ("laser_power", "depth", "laser_power"),
    ("emitter_enabled", "depth", "emitter_enabled"), ("depth_exposure", "depth", "exposure"),
    ("color_auto_exposure", "color", "enable_auto_exposure"), ("color_exposure", "color", "exposure"),
    ("color_gain", "color", "gain"), ("color_auto_white_balance", "color", "enable_auto_white_balance"),
    ("color_white_balance", "color", "white_balance"),
)


def read_settings(rs: Any, device: Any, depth_scale: float, *, live: bool) -> dict:
    """The settings the device runs with, as it reports them: READBACK_OPTIONS where a sensor
    supports them (None where none does; the visual preset by its name), the depth units, and
    the firmware against the SDK's recommended one (a mismatch is a warning, not a refusal)."""
    sensors = {}
    for sensor in device.query_sensors():
        kind = "depth" if sensor.is_depth_sensor() else ("color" if sensor.is_color_sensor() else None)
        if kind is None:
            name = sensor.get_info(rs.camera_info.name) if sensor.supports(rs.camera_info.name) else ""
            kind = "depth" if "stereo" in name.lower() or "depth" in name.lower() else (
                "color" if "rgb" in name.lower() or "color" in name.lower() else None)
        if kind is not None and kind not in sensors:
            sensors[kind] = sensor
    out: dict = {"depth_units_m": depth_scale, "source": "live camera" if live else "recording (read back, not set)"}
    if not live:
        out["note"] = "a recording: its settings are read back as recorded, not set"
    for key, kind, option_name in READBACK_OPTIONS:
        sensor, option = sensors.get(kind), getattr(rs.option, option_name, None)
        value = None
        if sensor is not None and option is not None and sensor.supports(option):
            try:
                value = float(sensor.get_option(option))
                if option_name == "visual_preset":
                    value = sensor.get_option_value_description(option, value) or value
            except RuntimeError:
                value = None
        out[key] = value

    def info(key: Any) -> str:
        return device.get_info(key) if device.supports(key) else ""

    firmware, recommended = info(rs.camera_info.firmware_version), info(rs.camera_info.recommended_firmware_version)
    out["firmware"], out["recommended_firmware"] = firmware or None, recommended or None
    if firmware and recommended and firmware != recommended:
        out["warning"] = (f"firmware {firmware} is not the SDK's recommended {recommended}: update it with the "
                          f"RealSense Viewer")
    return out


def check_intrinsics(device: Intrinsics, expected: Intrinsics, tolerance: float, source: str) -> None:
    """Refuse the device's colour intrinsics when they differ from the config's by more than
    ``tolerance`` px in any of fx, fy, cx, cy (or in image size)."""
    diffs = [abs(getattr(device, k) - getattr(expected, k)) for k in ("fx", "fy", "cx", "cy")]
    size_ok = (device.width, device.height) == (expected.width, expected.height)
    if size_ok and max(diffs) <= tolerance:
        return

    def show(k: Intrinsics) -> str:
        return f"{k.width}x{k.height} fx={k.fx:.1f} fy={k.fy:.1f} cx={k.cx:.1f} cy={k.cy:.1f}"

    raise IntrinsicsMismatch(f"{source}: colour intrinsics {show(device)} disagree with the config's {show(expected)} "
                             f"(tolerance {tolerance:g} px); put the device's values in [camera] fx, fy, cx, cy")


def _ms(seconds: float) -> int:
    return max(1, int(round(seconds * 1000)))


def _serial(rs: Any, dev: Any) -> str:
    key = rs.camera_info.serial_number
    return dev.get_info(key) if dev.supports(key) else ""


def _serials(rs: Any, ctx: Any) -> set[str]:
    return {_serial(rs, d) for d in ctx.query_devices()}


def _wait_for(condition: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(RESET_POLL_S)
    return True


def _recorded_streams(rs: Any, path: Path) -> list[str]:
    """What a recording holds, as "color 1280x720 rgb8 30 fps" (raises RuntimeError if the
    SDK cannot read it)."""
    device = rs.context().load_device(str(path))
    out = []
    for sensor in device.query_sensors():
        for p in sensor.get_stream_profiles():
            v = p.as_video_stream_profile()
            out.append(f"{enum_name(p.stream_type())} {v.width()}x{v.height()} {enum_name(p.format())} {p.fps()} fps")
    return out
