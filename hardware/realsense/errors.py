"""The D415 driver's faults: one line each, saying what to check.

Hardware faults (exit 3) subclass ``HardwareFault``; settings that cannot be used here (a
recording that would be overwritten, a playback file that is missing, the SDK not loading)
subclass ``DriverUnavailable`` (bad input, exit 2).
"""

from __future__ import annotations

from hardware.errors import CameraTimeout, DriverUnavailable, HardwareFault

__all__ = [
    "CameraTimeout", "NoCamera", "CameraNotFound", "SeveralCameras", "Usb2Link", "StreamStopped",
    "IntrinsicsMismatch", "RecordingEnded", "RecordingRefused", "PlaybackUnavailable", "SdkUnavailable",
]


class NoCamera(HardwareFault):
    """No RealSense camera is connected (or none that this user may open)."""


class CameraNotFound(HardwareFault):
    """The configured serial is not among the connected cameras; the message lists them."""


class SeveralCameras(HardwareFault):
    """No serial configured and more than one camera connected; the message lists them."""


class Usb2Link(HardwareFault):
    """The camera enumerated on a USB 2 link: too slow for 1280x720 depth + colour."""


class StreamStopped(HardwareFault):
    """The camera vanished or its stream could not be (re)started."""


class IntrinsicsMismatch(HardwareFault):
    """The device's colour intrinsics disagree with the config beyond the tolerance."""


class RecordingEnded(HardwareFault):
    """A played recording has no more frames. Not a timeout: ``replay`` stops cleanly on it."""


class RecordingRefused(DriverUnavailable):
    """The record file cannot be written (it exists: recordings are never overwritten)."""


class PlaybackUnavailable(DriverUnavailable):
    """The playback file is missing or not a recording the SDK can read."""


class SdkUnavailable(DriverUnavailable):
    """pyrealsense2 cannot be imported on this machine."""
