"""UR5eSettings: everything the UR5e driver is built with, from the config in one place
(``tso_app.cell``). No field has a default: the config is where defaults live.

Units: metres, radians, seconds, newtons, kilograms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from hardware.types import JointLimits

# Ranges every value must lie in (what a UR5e and ur-rtde can do, and what is sane).
MAX_CONNECT_TIMEOUT_S = 120.0
MAX_RTDE_FREQUENCY_HZ = 500.0  # e-Series RTDE
MAX_START_TOLERANCE = math.radians(5.0)
MAX_CONTACT_FORCE_LIMIT = 250.0  # N; the UR5e's own protective-stop force limit tops out here
MAX_PAYLOAD = 5.0  # kg, the UR5e's rated payload
MAX_TCP_TOLERANCE = 0.05  # m
MAX_TCP_ROTATION_TOLERANCE = math.radians(10.0)
MAX_PAYLOAD_COG = 0.5  # m from the flange: further is a typo, not a tool
MAX_PAYLOAD_COG_TOLERANCE = 0.1  # m
# The RTDE watchdog: the controller stops the control script when the host has sent nothing
# for 1 / watchdog_hz. At least 10 Hz (a host gone for more than 0.1 s is stopped); at most the
# RTDE rate.
MIN_WATCHDOG_HZ = 10.0
# m: a kinematics model further off the controller than this cannot plan a push near the table
MAX_KINEMATICS_TOLERANCE = 0.005


def push_rod_tcp(rod_length: float) -> tuple[float, float, float, float, float, float]:
    """The TCP offset a controller must have for the push rod: ``rod_length`` along the
    flange z axis, no rotation (UR's [x, y, z, rx, ry, rz], metres and radians)."""
    return (0.0, 0.0, float(rod_length), 0.0, 0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class UR5eSettings:
    host: str  # controller address ([robot] host)
    connect_timeout_s: float  # a controller that does not answer fails after this ([robot])
    rtde_frequency_hz: float  # servo and RTDE rate ([robot])
    limits: JointLimits  # what execute() accepts ([safety] speeds, the UR5e's joint range)
    start_tolerance: float  # rad: first trajectory point vs the measured joints ([robot])
    contact_force_limit: float  # N: TCP force that stops a motion outside the contact segments ([safety])
    push_force_limit: float  # N: ... during the contact segments (descend, push, lift), where the
    #                          fingertip is meant to push objects ([safety])
    # N: a push segment whose TCP force (the same mean) passes this ends there, no fault: the
    # arm stops, execute() returns, last_guard_stop says so ([safety] push_guard_force; None:
    # no guard, the protective stop only)
    push_guard_force: float | None
    tcp_offset: tuple[float, ...]  # the TCP the controller must be set to: push_rod_tcp(tool_rod_length)
    tcp_tolerance: float  # m: how far the controller's TCP position may be from tcp_offset
    tcp_rotation_tolerance: float  # rad: how far its TCP rotation may be
    payload_mass: float  # kg: the payload the controller must be set to (rod + camera + bracket)
    payload_tolerance: float  # kg
    payload_cog: tuple[float, float, float]  # m, flange frame: the payload's centre of gravity the controller must have
    payload_cog_tolerance: float  # m: how far the controller's may be from it
    watchdog_hz: float  # the RTDE watchdog's minimum update frequency ([robot] watchdog_hz)
    # m: the most the app's fitted kinematics may disagree with the controller's forward
    # kinematics at the fit's check configurations; beyond it nothing moves ([robot] kinematics_tolerance_mm)
    kinematics_tolerance: float
    # where fits are stored, one file per robot serial (None: fitted at every connect, not stored)
    kinematics_dir: Path | None

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip() or any(c.isspace() for c in self.host.strip()):
            raise ValueError(f"UR5eSettings.host must name the controller (an IP address or host name), got {self.host!r}")
        object.__setattr__(self, "host", self.host.strip())
        _ranged("connect_timeout_s", self.connect_timeout_s, 0.0, MAX_CONNECT_TIMEOUT_S, low_open=True)
        _ranged("rtde_frequency_hz", self.rtde_frequency_hz, 0.0, MAX_RTDE_FREQUENCY_HZ, low_open=True)
        if not isinstance(self.limits, JointLimits) or self.limits.dof != 6:
            raise ValueError("UR5eSettings.limits must be JointLimits for 6 joints")
        _ranged("start_tolerance", self.start_tolerance, 0.0, MAX_START_TOLERANCE)
        _ranged("contact_force_limit", self.contact_force_limit, 0.0, MAX_CONTACT_FORCE_LIMIT, low_open=True)
        _ranged("push_force_limit", self.push_force_limit, 0.0, MAX_CONTACT_FORCE_LIMIT, low_open=True)
        if self.push_guard_force is not None:
            _ranged("push_guard_force", self.push_guard_force, 0.0, self.push_force_limit, low_open=True)
            if self.push_guard_force >= self.push_force_limit:
                raise ValueError(f"UR5eSettings.push_guard_force must be below push_force_limit = "
                                 f"{self.push_force_limit:g}, got {self.push_guard_force!r}")
        tcp = tuple(self.tcp_offset)
        if len(tcp) != 6 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in tcp):
            raise ValueError(f"UR5eSettings.tcp_offset must be 6 finite numbers [x, y, z, rx, ry, rz], got {tcp!r}")
        if math.hypot(*tcp[:3]) > 1.0:
            raise ValueError(f"UR5eSettings.tcp_offset must be within 1 m of the flange, got {tcp[:3]}")
        if math.hypot(*tcp[3:]) > math.pi:
            raise ValueError(f"UR5eSettings.tcp_offset rotation must be at most pi rad, got {tcp[3:]}")
        object.__setattr__(self, "tcp_offset", tuple(float(v) for v in tcp))
        _ranged("tcp_tolerance", self.tcp_tolerance, 0.0, MAX_TCP_TOLERANCE)
        _ranged("tcp_rotation_tolerance", self.tcp_rotation_tolerance, 0.0, MAX_TCP_ROTATION_TOLERANCE)
        _ranged("payload_mass", self.payload_mass, 0.0, MAX_PAYLOAD)
        _ranged("payload_tolerance", self.payload_tolerance, 0.0, MAX_PAYLOAD)
        cog = tuple(self.payload_cog)
        if len(cog) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in cog) or \
                math.hypot(*cog) > MAX_PAYLOAD_COG:
            raise ValueError(f"UR5eSettings.payload_cog must be 3 finite numbers [x, y, z] within {MAX_PAYLOAD_COG:g} m "
                             f"of the flange, got {cog!r}")
        object.__setattr__(self, "payload_cog", tuple(float(v) for v in cog))
        _ranged("payload_cog_tolerance", self.payload_cog_tolerance, 0.0, MAX_PAYLOAD_COG_TOLERANCE)
        _ranged("watchdog_hz", self.watchdog_hz, MIN_WATCHDOG_HZ, MAX_RTDE_FREQUENCY_HZ)
        _ranged("kinematics_tolerance", self.kinematics_tolerance, 0.0, MAX_KINEMATICS_TOLERANCE, low_open=True)
        if self.kinematics_dir is not None:
            object.__setattr__(self, "kinematics_dir", Path(self.kinematics_dir))

    @property
    def period_s(self) -> float:
        return 1.0 / self.rtde_frequency_hz


def _ranged(name: str, v, lo: float, hi: float, *, low_open: bool = False) -> None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    ok = ok and (v > lo if low_open else v >= lo) and v <= hi
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(f"UR5eSettings.{name} must be a finite number in {bracket}{lo:g}, {hi:g}], got {v!r}")
