"""The one place pyrealsense2 is imported, lazily, with a helpful error when it cannot load."""

from __future__ import annotations

from types import ModuleType

from hardware.realsense.errors import SdkUnavailable


def load_sdk() -> ModuleType:
    """pyrealsense2, or SdkUnavailable saying what to install."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        # The wheel links libusb-1.0 from the system; without it the import fails.
        raise SdkUnavailable(f"pyrealsense2 cannot be imported ({e}); install libusb-1.0-0 "
                             "(scripts/setup.sh does) and pyrealsense2==2.59.*") from None
    return rs
