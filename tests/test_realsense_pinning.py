"""The D415's settings pinned (hardware.realsense.pinning), on pyrealsense2's own software
sensors with writable options standing in for a camera's (a software device has no advanced
mode, so a JSON preset is tested as far as its parsing)."""

from __future__ import annotations

import json

import pytest

rs = pytest.importorskip("pyrealsense2")

from hardware.realsense.pinning import (  # noqa: E402
    SettingsUnavailable,
    lock_color,
    pin_depth,
    preset_kind,
    read_json_preset,
    start_auto,
)


def _sensors():
    """A depth and a colour software sensor with the options a D415 has (ranges and defaults
    of a D415). pyrealsense2 2.59's option_range takes (min, max, default, step), in that order
    (its repr prints "min-max/step [default]")."""
    device = rs.software_device()
    depth, color = device.add_sensor("Stereo Module"), device.add_sensor("RGB Camera")
    for sensor, options in ((depth, {"visual_preset": (0, 6, 0), "laser_power": (0, 360, 150)}),
                            (color, {"enable_auto_exposure": (0, 1, 1), "exposure": (1, 10000, 156),
                                     "gain": (0, 128, 64), "enable_auto_white_balance": (0, 1, 1),
                                     "white_balance": (2800, 6500, 4600)})):
        for name, (lo, hi, start) in options.items():
            option = getattr(rs.option, name)
            sensor.add_option(option, rs.option_range(lo, hi, start, 1), True)
    return device, depth, color


def test_a_builtin_preset_and_the_laser_power_are_set_by_name():
    device, depth, _ = _sensors()
    pinned = pin_depth(rs, device, depth, "High Accuracy", 210.0, "camera 1")
    assert depth.get_option(rs.option.visual_preset) == float(int(rs.rs400_visual_preset.high_accuracy))
    assert pinned == {"visual_preset": "High Accuracy", "laser_power": 210.0}
    with pytest.raises(SettingsUnavailable, match=r"laser_power = 400 is outside the camera's range \[0, 360\]"):
        pin_depth(rs, device, depth, "Default", 400.0, "camera 1")


def test_colour_runs_auto_through_the_warm_up_then_locks_at_what_it_reached():
    _, _, color = _sensors()
    color.set_option(rs.option.enable_auto_exposure, 0.0)
    start_auto(rs, color, {"color_exposure": 0.0, "color_gain": 0.0, "white_balance": 0.0})
    assert color.get_option(rs.option.enable_auto_exposure) == 1.0
    metadata = {"actual_exposure": 333.0, "gain_level": 72.0, "white_balance": 5100.0}
    pinned = lock_color(rs, color, {"color_exposure": 0.0, "color_gain": 0.0, "white_balance": 0.0}, metadata, "camera 1")
    assert (pinned["color_exposure"], pinned["color_gain"], pinned["white_balance"]) == (333.0, 72.0, 5100.0)
    assert color.get_option(rs.option.enable_auto_exposure) == 0.0
    assert color.get_option(rs.option.enable_auto_white_balance) == 0.0
    assert pinned["color_exposure_from"].startswith("auto-exposure")


def test_values_given_win_over_the_metadata_and_no_metadata_needs_them():
    _, _, color = _sensors()
    manual = {"color_exposure": 200.0, "color_gain": 16.0, "white_balance": 4000.0}
    pinned = lock_color(rs, color, manual, {"actual_exposure": 333.0}, "camera 1")
    assert (color.get_option(rs.option.exposure), color.get_option(rs.option.gain),
            color.get_option(rs.option.white_balance)) == (200.0, 16.0, 4000.0)
    assert pinned["white_balance_from"] == "[camera]"
    with pytest.raises(SettingsUnavailable, match=r"no actual_exposure metadata .* set \[camera\] color_exposure"):
        lock_color(rs, color, {"color_exposure": 0.0, "color_gain": 0.0, "white_balance": 0.0}, {}, "camera 1")


def test_a_json_preset_is_parsed_and_needs_advanced_mode(tmp_path):
    good = tmp_path / "preset.json"
    good.write_text(json.dumps({"parameters": {"controls-laserpower": "150", "param-depthunits": "1000"}}))
    assert preset_kind(str(good)) == "json" and "laserpower" in read_json_preset(good)
    for text, why in (("{not json", "not valid JSON"), ("[1, 2]", "not a RealSense preset"),
                      ('{"parameters": {"a": [1]}}', "parameter 'a'")):
        bad = tmp_path / "bad.json"
        bad.write_text(text)
        with pytest.raises(ValueError, match=why):
            read_json_preset(bad)
    with pytest.raises(ValueError, match="unknown visual preset 'Sharp'"):
        preset_kind("Sharp")
    device, depth, _ = _sensors()
    with pytest.raises(SettingsUnavailable, match="needs the camera's advanced mode"):
        pin_depth(rs, device, depth, str(good), 150.0, "camera 1")


def test_the_config_refuses_an_unknown_preset(config_file):
    from tso_app.config import load_config
    from tso_app.errors import BadInput

    with pytest.raises(BadInput, match=r"\[camera\] preset.*unknown visual preset"):
        load_config(config_file('preset = "Default"', 'preset = "Sharp"'))


def _colour_frame_metadata(metadata: dict) -> dict:
    """``frame_metadata`` of one frame pushed through a software colour sensor that attaches
    ``metadata`` (frame_metadata_value name: value) to its frames."""
    import threading

    import numpy as np

    from hardware.realsense.pinning import frame_metadata

    device = rs.software_device()
    sensor = device.add_sensor("RGB Camera")
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = rs.stream.color, 0, 1, 8, 6, 30, 3, \
        rs.format.rgb8
    k = rs.intrinsics()
    k.width, k.height, k.fx, k.fy, k.ppx, k.ppy = 8, 6, 5.0, 5.0, 4.0, 3.0
    vs.intrinsics = k
    profile = sensor.add_video_stream(vs)
    seen: list[dict] = []
    arrived = threading.Event()

    def on_frame(frame) -> None:
        seen.append(frame_metadata(rs, frame))
        arrived.set()

    sensor.open(profile)
    sensor.start(on_frame)
    try:
        for name, value in metadata.items():
            sensor.set_metadata(getattr(rs.frame_metadata_value, name), int(value))
        frame = rs.software_video_frame()
        frame.pixels, frame.bpp, frame.stride, frame.timestamp = np.zeros((6, 8, 3), np.uint8), 3, 24, 0.0
        frame.domain, frame.frame_number, frame.profile = rs.timestamp_domain.hardware_clock, 1, \
            profile.as_video_stream_profile()
        sensor.on_video_frame(frame)
        assert arrived.wait(5.0)
    finally:
        sensor.stop()
        sensor.close()
    return seen[0]


def test_frame_metadata_reads_what_a_frame_carries():
    assert _colour_frame_metadata({"actual_exposure": 333, "gain_level": 72, "white_balance": 5100}) == \
        {"actual_exposure": 333.0, "gain_level": 72.0, "white_balance": 5100.0}
    assert _colour_frame_metadata({"actual_exposure": 333}) == {"actual_exposure": 333.0}
