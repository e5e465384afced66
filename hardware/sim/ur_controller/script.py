"""ur-rtde's control script, carried out: the register protocol between the client and the
URScript program it uploads to port 30003.

The client writes a command code to ``input_int_register_0`` and its arguments to input double
registers (and ``input_int_register_1``); the program answers on ``output_int_register_0``:
1 = ready for a command, 2 = done with it. Real-time commands (servoj, speedj) are taken every
cycle and answered "ready" at once; any other command runs once and answers "done"; the client
then writes 0 and the program answers "ready" again. This follows the main loop of the script
embedded in ur-rtde 1.6.5 (``strings librtde.so``: ``process_cmd``, ``signal_ready``,
``signal_done_with_cmd``).

Implemented commands: movej (1, blocking or async), zero_ftsensor (8), speedj (9),
servoj (11), speed_stop (15), servo_stop (16), set_payload (17), set_tcp (29),
protective_stop (31), stopj (34, blocking or async), set_watchdog (35, ``watchdog.RtdeWatchdogs``),
is_pose_within_safety_limits (36), is_joints_within_safety_limits (37), get_tcp_offset (40),
get_forward_kin at the actual joints and TCP (43) or at given joints (input double registers
0-5) and TCP (6-11) (44), the pose answered in output double registers 0-5, stop script (255). The two safety checks take the pose or joints in input double registers 0-5
and answer 1 (within) or 0 on ``output_int_register_1``, which ur-rtde reads.
Any other command stops the program with a message, as a script error would on a real
controller, so a client never gets "done" for something that did not happen.
"""

from __future__ import annotations

from collections import Counter
from typing import Callable, Protocol

import numpy as np

from hardware.sim.ur_controller.reference import JointReference
from hardware.sim.ur_controller.settings import CONTROL_PERIOD_S
from hardware.sim.ur_controller.watchdog import RtdeWatchdogs

MOVEJ, ZERO_FT_SENSOR, SPEEDJ, SERVOJ = 1, 8, 9, 11
SPEED_STOP, SERVO_STOP, SET_PAYLOAD, SET_TCP = 15, 16, 17, 29
PROTECTIVE_STOP, STOPJ, SET_WATCHDOG, GET_TCP_OFFSET, STOP_SCRIPT = 31, 34, 35, 40, 255
GET_FORWARD_KIN_DEFAULT, GET_FORWARD_KIN_ARGS = 43, 44
IS_POSE_WITHIN_SAFETY_LIMITS, IS_JOINTS_WITHIN_SAFETY_LIMITS = 36, 37

# Commands the script takes every cycle without the ready/done handshake (from its main loop).
REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})

COMMAND_NAMES = {MOVEJ: "movej", ZERO_FT_SENSOR: "zero_ftsensor", SPEEDJ: "speedj", SERVOJ: "servoj",
                 SPEED_STOP: "speed_stop", SERVO_STOP: "servo_stop", SET_PAYLOAD: "set_payload",
                 SET_TCP: "set_tcp", PROTECTIVE_STOP: "protective_stop", STOPJ: "stopj", SET_WATCHDOG: "set_watchdog",
                 GET_TCP_OFFSET: "get_tcp_offset", STOP_SCRIPT: "stop_script",
                 IS_POSE_WITHIN_SAFETY_LIMITS: "is_pose_within_safety_limits",
                 IS_JOINTS_WITHIN_SAFETY_LIMITS: "is_joints_within_safety_limits",
                 GET_FORWARD_KIN_DEFAULT: "get_forward_kin", GET_FORWARD_KIN_ARGS: "get_forward_kin_args"}

READY, DONE = 1, 2
CMD, ARG = "input_int_register_0", "input_int_register_1"
STATE = "output_int_register_0"
ANSWER = "output_int_register_1"
# What the script's set_watchdog watches (reg_offset_int is 0 in its header) and does.
WATCHDOG_VARIABLE, WATCHDOG_ACTION = CMD, "stop"
# rad/s^2: how a stopped program brings the arm to rest (as stop_program does).
PROGRAM_STOP_DECELERATION = 10.0

# The marker of ur-rtde's control program (``def rtde_control():`` ... ``end``).
CONTROL_PROGRAM = "def rtde_control():"


def _dbl(inputs: dict, i: int) -> float:
    return float(inputs.get(f"input_double_register_{i}", 0.0))


def _vec(inputs: dict, first: int, n: int = 6) -> np.ndarray:
    return np.array([_dbl(inputs, first + k) for k in range(n)])


class ScriptHost(Protocol):
    """What the program can ask of the controller."""

    reference: JointReference
    tcp_offset: np.ndarray
    input_packages: int  # RTDE input packages received, every client

    def zero_ft_sensor(self) -> None: ...

    def set_payload(self, mass: float, cog: np.ndarray) -> None: ...

    def trigger_protective_stop(self, reason: str) -> None: ...

    def pose_within_safety_limits(self, pose: np.ndarray) -> bool: ...

    def joints_within_safety_limits(self, q: np.ndarray) -> bool: ...

    def forward_kinematics(self, q: np.ndarray | None = None, tcp_offset: np.ndarray | None = None) -> np.ndarray: ...


class ControlScript:
    def __init__(self, host: ScriptHost):
        self.host = host
        self.running = False
        self._executing = False
        self._busy: Callable[[], bool] | None = None
        self.counts: Counter[str] = Counter()
        self.messages: list[str] = []  # why the program last stopped, unsupported commands
        self._packages = 0  # the host's input packages at the last servoj taken
        self.watchdogs = RtdeWatchdogs(CONTROL_PERIOD_S)

    def start(self, outputs: dict) -> None:
        self.running = True
        self._executing = False
        self._busy = None
        outputs[STATE] = READY

    def stop(self, why: str) -> None:
        if self.running:
            self.messages.append(why)
            del self.messages[:-20]
        self.running = False
        self._busy = None
        self.watchdogs.clear()

    def tick(self, inputs: dict, outputs: dict, wall_s: float = CONTROL_PERIOD_S) -> None:
        """One pass of the program's main loop (one control cycle), ``wall_s`` of wall time
        after the one before (what the watchdogs count, at most a period)."""
        if not self.running:
            return
        tripped = self.watchdogs.tick(wall_s)
        if tripped is not None:
            self.host.reference.stop(PROGRAM_STOP_DECELERATION)
            self.stop(tripped)
            return
        if self._busy is not None:
            if self._busy():
                self._busy = None
                outputs[STATE] = DONE
            return
        cmd = int(inputs.get(CMD, 0))
        if cmd in REALTIME_COMMANDS:
            self._realtime(cmd, inputs)
            if self.running:
                outputs[STATE] = READY
        elif cmd == 0:
            self._executing = False
            outputs[STATE] = READY
        elif not self._executing:
            self._executing = True
            self._command(cmd, inputs, outputs)

    def _realtime(self, cmd: int, inputs: dict) -> None:
        ref = self.host.reference
        if cmd == SERVOJ:
            packages = self.host.input_packages
            ref.servo(_vec(inputs, 0), max(_dbl(inputs, 8), 1e-4), packages - self._packages)
            self._packages = packages
        elif cmd == SPEEDJ:
            ref.speed(_vec(inputs, 0), _dbl(inputs, 6))
        else:
            self._unsupported(cmd)
            return
        self.counts[COMMAND_NAMES[cmd]] += 1

    def _command(self, cmd: int, inputs: dict, outputs: dict) -> None:
        ref = self.host.reference
        name = COMMAND_NAMES.get(cmd)
        if name is None:
            self._unsupported(cmd)
            return
        self.counts[name] += 1
        if cmd == MOVEJ:
            ref.move(_vec(inputs, 0), _dbl(inputs, 6), _dbl(inputs, 7))
            if int(inputs.get(ARG, 0)) == 0:
                self._busy = lambda: ref.at_rest
                return
        elif cmd in (SERVO_STOP, SPEED_STOP, STOPJ):
            ref.stop(_dbl(inputs, 0))
            if not (cmd == STOPJ and int(inputs.get(ARG, 0)) == 1):
                self._busy = lambda: ref.at_rest
                return
        elif cmd == ZERO_FT_SENSOR:
            self.host.zero_ft_sensor()
        elif cmd == SET_PAYLOAD:
            self.host.set_payload(_dbl(inputs, 0), _vec(inputs, 1, 3))
        elif cmd == SET_TCP:
            self.host.tcp_offset = _vec(inputs, 0)
        elif cmd == SET_WATCHDOG:
            self.watchdogs.arm(WATCHDOG_VARIABLE, _dbl(inputs, 0), WATCHDOG_ACTION)
        elif cmd == GET_TCP_OFFSET:
            for i, v in enumerate(self.host.tcp_offset):
                outputs[f"output_double_register_{i}"] = float(v)
        elif cmd in (GET_FORWARD_KIN_DEFAULT, GET_FORWARD_KIN_ARGS):
            pose = (self.host.forward_kinematics() if cmd == GET_FORWARD_KIN_DEFAULT
                    else self.host.forward_kinematics(_vec(inputs, 0), _vec(inputs, 6)))
            for i, v in enumerate(pose):
                outputs[f"output_double_register_{i}"] = float(v)
        elif cmd == IS_POSE_WITHIN_SAFETY_LIMITS:
            outputs[ANSWER] = int(self.host.pose_within_safety_limits(_vec(inputs, 0)))
        elif cmd == IS_JOINTS_WITHIN_SAFETY_LIMITS:
            outputs[ANSWER] = int(self.host.joints_within_safety_limits(_vec(inputs, 0)))
        elif cmd == PROTECTIVE_STOP:
            self.host.trigger_protective_stop("protective stop requested by the client (protective_stop())")
            return
        elif cmd == STOP_SCRIPT:
            self.stop("stopped by the client (stopScript)")
            return
        outputs[STATE] = DONE

    def _unsupported(self, cmd: int) -> None:
        self.counts["unsupported"] += 1
        self.stop(f"command {cmd} is not emulated: the program stopped (as a script error would)")
