"""ur-rtde, imported only when the UR5e driver connects, with a one-line error if it cannot load.

``REQUIRED`` lists every ur-rtde 1.6.5 method the driver calls, by class, so a test can check
the installed package has them (the emulator tests exercise them through the real client).
"""

from __future__ import annotations

from types import ModuleType
from typing import NamedTuple

from hardware.errors import DriverUnavailable

UR_RTDE_VERSION = "1.6.5"

REQUIRED: dict[str, tuple[str, ...]] = {
    "rtde_control.RTDEControlInterface": (
        "servoJ", "servoStop", "speedStop", "stopJ", "initPeriod", "waitPeriod", "getTCPOffset", "zeroFtSensor",
        "triggerProtectiveStop", "isProgramRunning", "isConnected", "reuploadScript", "stopScript", "disconnect",
        "isJointsWithinSafetyLimits", "isPoseWithinSafetyLimits",
        "setWatchdog", "kickWatchdog", "getForwardKinematics",
    ),
    "rtde_receive.RTDEReceiveInterface": (
        "getActualQ", "getActualQd", "getActualTCPForce", "getTimestamp", "getSafetyMode", "getRobotMode",
        "isProtectiveStopped", "isEmergencyStopped", "getRuntimeState", "getPayload", "getPayloadCog", "getActualTCPPose",
        "isConnected", "disconnect", "getSpeedScalingCombined",
    ),
    "dashboard_client.DashboardClient": (
        "connect", "isConnected", "isInRemoteControl", "polyscopeVersion", "getSerialNumber", "getRobotModel",
        "safetystatus", "unlockProtectiveStop", "closeSafetyPopup", "disconnect",
    ),
}


class UrRtde(NamedTuple):
    rtde_control: ModuleType
    rtde_receive: ModuleType
    dashboard_client: ModuleType


def load_ur_rtde() -> UrRtde:
    """The three ur-rtde modules; DriverUnavailable (one line) if they cannot be imported."""
    try:
        import dashboard_client
        import rtde_control
        import rtde_receive
    except ImportError as e:
        raise DriverUnavailable(
            f"the UR5e driver needs ur-rtde {UR_RTDE_VERSION} (pip install ur-rtde=={UR_RTDE_VERSION}); "
            f"importing it failed: {e}") from None
    return UrRtde(rtde_control, rtde_receive, dashboard_client)


def missing_methods(lib: UrRtde) -> list[str]:
    """``module.Class.method`` names of REQUIRED the installed ur-rtde lacks."""
    missing = []
    for qual, methods in REQUIRED.items():
        module, cls_name = qual.split(".")
        cls = getattr(getattr(lib, module), cls_name, None)
        missing += [f"{qual}.{m}" for m in methods if cls is None or not hasattr(cls, m)]
    return missing
