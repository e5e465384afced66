"""The D415's settings pinned, so that a colour threshold means the same from frame to frame.

- **Depth.** The visual preset by name (``PRESETS``, the SDK's built-in ones; "Default" is the
  one the depth noise model's published figures describe) or a JSON preset file as the
  RealSense Viewer saves one, which needs the camera's advanced mode; then the laser power.
- **Colour.** Auto-exposure and auto white balance run through the warm-up frames, then are
  locked at manual values: a value given in the settings (``color_exposure``, ``color_gain``,
  ``white_balance``; 0 = not given) is set as it is; otherwise the value auto-exposure reached,
  from the last warm-up frame's metadata (``actual_exposure``, ``gain_level``,
  ``white_balance``). D400 colour sensors do not report the auto-exposure value through their
  options, and a frame without that metadata leaves nothing to lock at: then the value must
  be given (``SettingsUnavailable`` names the key).

The sensors are duck-typed pyrealsense2 sensors (``supports``, ``get_option``, ``set_option``,
``get_option_range``, ``is_option_read_only``), so real software sensors stand in for a camera
in the tests.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from hardware.errors import HardwareFault

# The SDK's built-in D400 visual presets (rs.rs400_visual_preset), by the name a config gives.
PRESETS: dict[str, str] = {"custom": "custom", "default": "default", "hand": "hand", "high accuracy": "high_accuracy",
                           "high density": "high_density", "medium density": "medium_density",
                           "remove ir pattern": "remove_ir_pattern"}
# What a colour lock sets, from which metadata: (settings field, auto option, option, metadata).
COLOR_LOCKS: tuple[tuple[str, str, str, str], ...] = (
    ("color_exposure", "enable_auto_exposure", "exposure", "actual_exposure"),
    ("color_gain", "enable_auto_exposure", "gain", "gain_level"),
    ("white_balance", "enable_auto_white_balance", "white_balance", "white_balance"),
)


class SettingsUnavailable(HardwareFault):
    """A setting the camera cannot take (out of its range, not supported where it must be, a
    JSON preset without advanced mode) or cannot lock (no metadata to lock at); one line."""


def preset_kind(preset: str) -> str:
    """"json" for a path to a .json preset file, else "builtin" (ValueError for a name the
    SDK does not have)."""
    if preset.lower().endswith(".json"):
        return "json"
    if preset.strip().lower() not in PRESETS:
        raise ValueError(f"unknown visual preset {preset!r}; choose one of "
                         f"{', '.join(n.title() for n in PRESETS)} or a .json preset file")
    return "builtin"


def read_json_preset(path: str | Path) -> str:
    """The text of a RealSense Viewer preset file, checked: a JSON object whose "parameters"
    (or top level) holds string or number values. ValueError (one line) otherwise."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"{path}: cannot read the preset file ({e.strerror or e})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e.msg}, line {e.lineno})") from None
    params = doc.get("parameters", doc) if isinstance(doc, dict) else None
    if not isinstance(params, dict) or not params:
        raise ValueError(f"{path}: not a RealSense preset (a JSON object of parameters)")
    bad = [k for k, v in params.items() if not isinstance(v, (str, int, float)) or isinstance(v, bool)]
    if bad:
        raise ValueError(f"{path}: parameter {bad[0]!r} is not a string or a number")
    return text


def _set(rs: Any, sensor: Any, name: str, value: float, where: str) -> float:
    option = getattr(rs.option, name)
    if sensor is None or not sensor.supports(option):
        raise SettingsUnavailable(f"{where}: the camera has no {name} option to set")
    if sensor.is_option_read_only(option):
        raise SettingsUnavailable(f"{where}: {name} is read-only on this camera")
    r = sensor.get_option_range(option)
    if not r.min <= value <= r.max:
        raise SettingsUnavailable(f"{where}: {name} = {value:g} is outside the camera's range [{r.min:g}, {r.max:g}]")
    try:
        sensor.set_option(option, float(value))
    except RuntimeError as e:
        raise SettingsUnavailable(f"{where}: the camera refused {name} = {value:g} ({e})") from None
    return float(sensor.get_option(option))


def pin_depth(rs: Any, device: Any, depth_sensor: Any, preset: str, laser_power: float, where: str) -> dict:
    """The visual preset, then the laser power (a preset sets its own; the config's wins)."""
    out = {}
    if preset_kind(preset) == "json":
        text = read_json_preset(preset)
        advanced = rs.rs400_advanced_mode(device) if hasattr(rs, "rs400_advanced_mode") else None
        try:
            enabled = advanced is not None and advanced.is_enabled()
        except RuntimeError:
            enabled = False
        if not enabled:
            raise SettingsUnavailable(f"{where}: the preset file {preset} needs the camera's advanced mode (turn it on "
                                      "in the RealSense Viewer), or name a built-in preset")
        advanced.load_json(text)
        out["visual_preset"] = str(preset)
    else:
        value = float(int(getattr(rs.rs400_visual_preset, PRESETS[preset.strip().lower()])))
        _set(rs, depth_sensor, "visual_preset", value, where)
        out["visual_preset"] = preset
    out["laser_power"] = _set(rs, depth_sensor, "laser_power", laser_power, where)
    return out


def start_auto(rs: Any, color_sensor: Any, manual: dict) -> None:
    """Auto-exposure and auto white balance on for the warm-up, where a lock will follow from
    what they reach (a value given in ``manual`` is set after the warm-up instead)."""
    if color_sensor is None:
        return
    for field_name, auto, _, _ in COLOR_LOCKS:
        option = getattr(rs.option, auto)
        if not manual.get(field_name) and color_sensor.supports(option) and not color_sensor.is_option_read_only(option):
            color_sensor.set_option(option, 1.0)


def lock_color(rs: Any, color_sensor: Any, manual: dict, metadata: dict, where: str) -> dict:
    """Lock exposure, gain and white balance: each at ``manual``'s value where given (> 0),
    else at the last warm-up frame's ``metadata`` value; the auto modes off. Returns what the
    camera reads back, and where each value came from."""
    out = {}
    if color_sensor is None:
        raise SettingsUnavailable(f"{where}: the camera has no colour sensor to lock")
    for field_name, auto, option_name, meta in COLOR_LOCKS:
        given = float(manual.get(field_name) or 0.0)
        value = given if given > 0 else metadata.get(meta)
        if value is None or not math.isfinite(float(value)):
            raise SettingsUnavailable(
                f"{where}: its frames carry no {meta} metadata to lock {option_name} at (D400 colour sensors do not "
                f"report the auto-exposure value as an option): set [camera] {field_name}; tso-app check prints the "
                f"value auto-exposure reaches")
        auto_option = getattr(rs.option, auto)
        if color_sensor.supports(auto_option) and not color_sensor.is_option_read_only(auto_option):
            color_sensor.set_option(auto_option, 0.0)
        out[field_name] = _set(rs, color_sensor, option_name, float(value), where)
        out[f"{field_name}_from"] = "[camera]" if given > 0 else "auto-exposure at the end of the warm-up (metadata)"
    return out


def frame_metadata(rs: Any, frame: Any) -> dict:
    """The colour frame's exposure, gain and white balance metadata that it carries."""
    out = {}
    for _, _, _, meta in COLOR_LOCKS:
        key = getattr(rs.frame_metadata_value, meta)
        try:
            if frame.supports_frame_metadata(key):
                out[meta] = float(frame.get_frame_metadata(key))
        except RuntimeError:
            continue
    return out
