"""The emulator's side channel: JSON lines over TCP (port ``Ports.side``, 30100 by default).

One request per line, one reply per line; every reply has ``"ok"`` (and ``"error"`` when it
is false). Requests:

- ``{"cmd": "ping"}``
- ``{"cmd": "state"}``: ``time`` (controller s), ``sim_time``, ``joints`` / ``joint_velocities``
  (rad, rad/s), ``reference`` (the servo reference), ``T_base_flange``, ``tcp_force`` (the
  tool's wrench, base frame), ``max_contact_force`` / ``max_tcp_force`` (N, since the last
  scene or ``reset_stats``), ``objects`` (name -> ``T_table_object`` 4x4 and ``qpos_base``, the
  free-joint position + quaternion in the base frame), ``scene_env`` / ``scene_seed``,
  ``safety_mode``, ``robot_mode``, ``remote_control``, ``faults`` (active fault names),
  ``reason``, ``protective_stops``, ``program_running``, ``programs_started``, ``commands``
  (count per control-script command), ``messages``, ``tcp_offset``, ``payload_mass``,
  ``late_cycles`` / ``worst_lateness_s`` (real-time loop overruns), ``dropped_s`` (wall time
  the loop did not catch up on, lagging more than 0.5 s: controller time fell behind by it),
  ``watchdog`` (the program's RTDE watchdogs: ``armed`` variable -> ``min_frequency``,
  ``action``, ``silent_s`` counted; ``stops`` by a watchdog so far, ``last_stop``,
  ``uncounted_s``: controller time not counted, the loop catching up after a stall).
- ``{"cmd": "log", "since": t}``: the control cycles after controller time t (the last 60 s
  at most), as columns: ``time`` (controller s at the end of each cycle), ``command`` (the
  control-script command code it took, 0 for none), ``target`` (the joint target of the running
  command: the latest servoj point, a movej's end), ``reference`` (what the servos were
  commanded), ``joints`` (measured, after the cycle), ``packages`` (RTDE input packages
  received so far, every client), ``tcp_force`` (N, the norm of the force the cycle's data
  package reports), ``contact_force`` (N, the worst robot contact the safety system judged),
  ``safety_mode`` (after the cycle), ``speed_slider`` (the slider the cycle ran at), ``running``
  (the program runs after the cycle), ``wall_s`` (wall time since the cycle before; the watchdogs
  count it, at most a period).
- ``{"cmd": "scene"}``: the loaded ``SceneSpec`` as a dict (``"scene"``).
- ``{"cmd": "load_scene", "scene": {SceneSpec dict}, "joints": [6 rad] (optional)}``: a new
  table; the arm stays where it is unless ``joints`` is given. Refused while the arm moves.
- ``{"cmd": "set_joints", "q": [6 rad]}``: put the arm there, at rest. Refused while it moves.
- ``{"cmd": "inject", "fault": NAME, "reason": "..."}`` / ``{"cmd": "clear", "fault": NAME}``
  with NAME one of protective_stop, emergency_stop, reduced_mode, enabling_stop, remote_off, drop, silent
  (``hardware.sim.ur_controller.faults``).
- ``{"cmd": "configure", "force_limit": N, "unlock_delay_s": s, "tcp_offset": [6],
  "payload_mass": kg, "payload_cog": [3 m], "robot_model": "UR5", "controller_version": [4 ints],
  "speed_slider": 0..1}`` (any of them): change the controller's settings, as on its pendant
  (the slider at once, mid-motion too; ``state`` has ``speed_slider``); also its safety
  configuration, ``safety_joint_min`` / ``safety_joint_max`` ([6] rad) and ``safety_plane``
  ([nx, ny, nz, d] or null), as ``EmulatorSettings`` describes them.
- ``{"cmd": "reset_stats"}``: zero the maxima, counters (protective_stops, programs_started, watchdog stops,
  commands), messages and the loop's overrun count. ``{"cmd": "shutdown"}``.

``mirror_world`` applies a ``state`` reply to a local ``TwinWorld`` built from the same scene,
so another process (a twin camera, ground truth) sees what the emulator's arm sees.
"""

from __future__ import annotations

import json
import socket

import numpy as np

from hardware.sim.scene import SceneSpec


class SideChannelError(RuntimeError):
    """The emulator refused a request, or did not answer."""


class SideChannel:
    """A client of the side channel (one connection, opened on first use)."""

    def __init__(self, host: str, port: int, timeout_s: float = 5.0):
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""

    def request(self, **req) -> dict:
        try:
            if self._sock is None:
                self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
                self._buf = b""
            self._sock.sendall((json.dumps(req) + "\n").encode())
            while b"\n" not in self._buf:
                chunk = self._sock.recv(1 << 16)
                if not chunk:
                    raise ConnectionError("closed")
                self._buf += chunk
        except OSError as e:
            self.close()
            raise SideChannelError(f"UR emulator side channel {self.host}:{self.port}: {req.get('cmd')} failed "
                                   f"({type(e).__name__}: {e}); is the emulator running?") from None
        line, self._buf = self._buf.split(b"\n", 1)
        reply = json.loads(line)
        if not reply.get("ok"):
            raise SideChannelError(f"UR emulator refused {req.get('cmd')}: {reply.get('error')}")
        return reply

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
            self._sock = None

    # ---- the requests, by name -------------------------------------------------------------
    def ping(self) -> None:
        self.request(cmd="ping")

    def state(self) -> dict:
        return self.request(cmd="state")

    def log(self, since: float = -1.0) -> dict:
        """The control cycles after controller time ``since`` (see ``{"cmd": "log"}``)."""
        reply = self.request(cmd="log", since=float(since))
        del reply["ok"]
        return reply

    def scene(self) -> SceneSpec:
        return SceneSpec.from_dict(self.request(cmd="scene")["scene"])

    def load_scene(self, scene: SceneSpec, joints: np.ndarray | None = None) -> None:
        req = {"cmd": "load_scene", "scene": json.loads(scene.to_json())}
        if joints is not None:
            req["joints"] = [float(x) for x in joints]
        self.request(**req)

    def set_joints(self, q: np.ndarray) -> None:
        self.request(cmd="set_joints", q=[float(x) for x in q])

    def inject(self, fault: str, reason: str = "") -> list[str]:
        return self.request(cmd="inject", fault=fault, reason=reason)["faults"]

    def clear(self, fault: str) -> list[str]:
        return self.request(cmd="clear", fault=fault)["faults"]

    def configure(self, **values) -> dict:
        return self.request(cmd="configure", **values)

    def reset_stats(self) -> None:
        self.request(cmd="reset_stats")

    def shutdown(self) -> None:
        self.request(cmd="shutdown")
        self.close()


def mirror_world(world, state: dict) -> None:
    """Put a local TwinWorld (same scene, arm mode) in the emulator's state: arm joints and
    every object's pose. Objects the local world does not have are ignored."""
    import mujoco

    world.set_arm_joints(np.asarray(state["joints"], dtype=float))
    for name, obj in state["objects"].items():
        if name in world.object_qadr:
            a = world.object_qadr[name]
            world.data.qpos[a:a + 7] = obj["qpos_base"]
    mujoco.mj_forward(world.model, world.data)
