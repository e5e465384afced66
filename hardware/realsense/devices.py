"""Finding the camera: the connected RealSense devices, the one the settings name, its link."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hardware.realsense.errors import CameraNotFound, NoCamera, SeveralCameras, Usb2Link


@dataclass(frozen=True)
class DeviceInfo:
    """What the SDK tells about a device before it is opened ("" where it does not say)."""

    serial: str
    name: str
    usb_type: str  # "3.2", "2.1", ...
    firmware: str
    playback: bool  # a recording loaded into the context, not a camera

    def describe(self) -> str:
        usb = f"USB {self.usb_type}" if self.usb_type else "USB type unknown"
        fw = f"firmware {self.firmware}" if self.firmware else "firmware unknown"
        return f"{self.name or 'RealSense'} {self.serial} ({usb}, {fw}{', a recording' if self.playback else ''})"


def device_info(rs: Any, dev: Any) -> DeviceInfo:
    def info(key: Any) -> str:
        return dev.get_info(key) if dev.supports(key) else ""

    ci = rs.camera_info
    return DeviceInfo(serial=info(ci.serial_number), name=info(ci.name), usb_type=info(ci.usb_type_descriptor),
                      firmware=info(ci.firmware_version), playback=bool(dev.is_playback()))


def list_devices(rs: Any, context: Any) -> list[DeviceInfo]:
    """The devices the context sees now (answers at once; pipeline.start() without a camera
    would block for ~15 s before failing)."""
    return [device_info(rs, d) for d in context.query_devices()]


def _listing(devices: list[DeviceInfo]) -> str:
    return ", ".join(d.serial or "(no serial)" for d in devices)


def select_device(devices: list[DeviceInfo], serial: str) -> DeviceInfo:
    """The device with ``serial``, or the only one when ``serial`` is ""."""
    if not devices:
        raise NoCamera("no RealSense camera found; check the USB cable and that the D415 is plugged into a "
                       "USB 3 port (rs-enumerate-devices lists what the SDK sees)")
    if serial:
        for d in devices:
            if d.serial == serial:
                return d
        raise CameraNotFound(f"no RealSense camera with serial {serial}; found: {_listing(devices)}; "
                             "check [camera] serial")
    if len(devices) > 1:
        raise SeveralCameras(f"{len(devices)} RealSense cameras found ({_listing(devices)}) and no serial "
                             "configured; set [camera] serial to one of them")
    return devices[0]


def require_usb3(device: DeviceInfo) -> None:
    """Refuse a USB 2 link (the SDK reports "2.x"); an unknown link type passes."""
    if device.usb_type.startswith("2"):
        raise Usb2Link(f"camera {device.serial} is on a USB {device.usb_type} link; the D415 needs USB 3 for "
                       "1280x720 depth + colour: plug it into a USB 3 port with a USB 3 cable")
