"""The emulator's network side: the four listening ports, their connections, and the
real-time loop that runs the controller and streams RTDE data.

Threads: one real-time loop (a control cycle every 2 ms of wall time; it sends each started
RTDE client its data package), one accept loop per port, one reader per connection. The
``drop`` and ``silent`` faults act here: ``drop`` closes the UR ports and every connection on
them, ``silent`` stops all answers and sends and parks new connections unanswered. The side
channel is never affected, so a test can always clear what it injected.
"""

from __future__ import annotations

import json
import socket
import struct
import sys
import threading
import time

import numpy as np

from hardware.sim.scene import SceneSpec
from hardware.sim.ur_controller import dashboard, rtde
from hardware.sim.ur_controller.controller import Controller
from hardware.sim.ur_controller.faults import parse_fault
from hardware.sim.ur_controller.settings import CONTROL_PERIOD_S, EmulatorSettings
from hardware.sim.ur_controller.script import CONTROL_PROGRAM

# A loop that falls behind wall time (a busy machine, a scene reload) runs cycles back to
# back to catch up, so controller time keeps wall time; past this much it starts over from
# now instead.
_MAX_LAG_S = 0.5
_ACCEPT_POLL_S = 0.1
_SEND_TIMEOUT_S = 0.5


def _log(msg: str) -> None:
    print(f"ur-emulator: {msg}", file=sys.stderr, flush=True)


class _Listener:
    """A listening port that can be closed (``drop``) and opened again."""

    def __init__(self, server: "EmulatorServer", name: str, port: int, handler, ur_port: bool):
        self.server, self.name, self.port, self.handler, self.ur_port = server, name, port, handler, ur_port
        self.sock: socket.socket | None = None

    def bind(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.server.host, self.port))
        except OSError:
            s.close()
            raise
        s.listen(16)
        s.settimeout(_ACCEPT_POLL_S)
        self.sock = s

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def run(self) -> None:
        srv = self.server
        while not srv.stopping.is_set():
            if self.ur_port and srv.ctl.safety.dropped:
                self.close()
                time.sleep(_ACCEPT_POLL_S)
                continue
            if self.sock is None:
                try:
                    self.bind()
                except OSError:
                    time.sleep(_ACCEPT_POLL_S)
                    continue
            try:
                conn, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.ur_port and srv.ctl.safety.silent:
                srv.park(conn)  # accepted, never answered
                continue
            threading.Thread(target=self._serve, args=(conn,), daemon=True, name=f"{self.name}-conn").start()

    def _serve(self, conn: socket.socket) -> None:
        srv = self.server
        if self.ur_port:
            srv.track(conn)
        try:
            self.handler(conn)
        except (OSError, ValueError, ConnectionError, struct.error):
            pass  # the client went away, or sent something malformed: drop the connection
        finally:
            srv.untrack(conn)
            try:
                conn.close()
            except OSError:
                pass


def _recv_exact(conn: socket.socket, n: int, stopping: threading.Event) -> bytes:
    buf = b""
    while len(buf) < n:
        if stopping.is_set():
            raise ConnectionError("emulator stopping")
        try:
            chunk = conn.recv(n - len(buf))
        except socket.timeout:
            continue
        if not chunk:
            raise ConnectionError("closed by the client")
        buf += chunk
    return buf


class _RtdeConnection:
    def __init__(self, server: "EmulatorServer", conn: socket.socket):
        self.server, self.conn = server, conn
        self.session = rtde.RtdeSession(server.settings.controller_version, server.ctl.write_inputs)
        self.send_lock = threading.Lock()
        self.closed = False

    def send(self, data: bytes) -> None:
        with self.send_lock:
            self.conn.sendall(data)

    def push(self, values: dict, cycle: int) -> None:
        """The cycle's data package, at the frequency the client asked for."""
        f = self.session.frequency
        if f <= 0:
            return
        every = max(1, int(round(1.0 / (f * CONTROL_PERIOD_S))))
        if cycle % every:
            return
        pkg = self.session.data(values)
        if pkg is None:
            return
        try:
            self.send(pkg)
        except OSError:
            self.close()

    def close(self) -> None:
        self.closed = True
        try:
            self.conn.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def serve(self) -> None:
        srv = self.server
        while not srv.stopping.is_set() and not self.closed:
            size, msg_type = rtde.HEADER.unpack(_recv_exact(self.conn, rtde.HEADER.size, srv.stopping))
            payload = _recv_exact(self.conn, max(size - rtde.HEADER.size, 0), srv.stopping)
            if srv.ctl.safety.silent:
                continue
            reply = self.session.handle(msg_type, payload)
            if reply is not None:
                self.send(reply)


class EmulatorServer:
    def __init__(self, settings: EmulatorSettings, host: str = "127.0.0.1"):
        self.settings = settings
        self.host = host
        self.ctl = Controller(settings)
        self.stopping = threading.Event()
        self._conns: set[socket.socket] = set()
        self._parked: list[socket.socket] = []
        self._rtde: set[_RtdeConnection] = set()
        self._guard = threading.Lock()
        p = settings.ports
        self.listeners = [
            _Listener(self, "rtde", p.rtde, self._serve_rtde, True),
            _Listener(self, "dashboard", p.dashboard, self._serve_dashboard, True),
            _Listener(self, "script", p.script, self._serve_script, True),
            _Listener(self, "side", p.side, self._serve_side, False),
        ]
        self.late_cycles = 0
        self.worst_lateness_s = 0.0
        self.dropped_s = 0.0  # wall time the loop gave up catching up on (lag past _MAX_LAG_S)

    # ---- start / stop -------------------------------------------------------------------
    def bind(self) -> None:
        """Open every port; raises OSError (the first port that could not be bound) and
        closes the others."""
        for failing in self.listeners:
            try:
                failing.bind()
            except OSError as e:
                for listener in self.listeners:
                    listener.close()
                raise OSError(e.errno, f"port {failing.port} ({failing.name}): {e.strerror}") from None

    def serve_forever(self) -> None:
        for listener in self.listeners:
            threading.Thread(target=listener.run, daemon=True, name=f"{listener.name}-accept").start()
        try:
            self._realtime_loop()
        finally:
            self.stopping.set()
            for listener in self.listeners:
                listener.close()
            self._close_all()

    def shutdown(self) -> None:
        self.stopping.set()

    # ---- connections --------------------------------------------------------------------
    def track(self, conn: socket.socket) -> None:
        with self._guard:
            self._conns.add(conn)

    def untrack(self, conn: socket.socket) -> None:
        with self._guard:
            self._conns.discard(conn)

    def park(self, conn: socket.socket) -> None:
        with self._guard:
            self._parked.append(conn)

    def _close_parked(self) -> None:
        with self._guard:
            parked, self._parked = self._parked, []
        for c in parked:
            try:
                c.close()
            except OSError:
                pass

    def _close_all(self) -> None:
        with self._guard:
            conns = list(self._conns) + self._parked
            self._parked = []
            rt = list(self._rtde)
        for c in rt:
            c.close()
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            try:
                c.close()
            except OSError:
                pass

    # ---- the real-time loop -----------------------------------------------------------------
    def _realtime_loop(self) -> None:
        next_t = time.perf_counter()
        last_start = next_t - CONTROL_PERIOD_S
        dropped = silent = False
        while not self.stopping.is_set():
            start = time.perf_counter()
            values = self.ctl.cycle(start - last_start)  # the RTDE watchdogs count the wall time, at most a period
            last_start = start
            cycle = self.ctl.cycles
            safety = self.ctl.safety
            if safety.dropped and not dropped:
                self._close_all()
            if silent and not safety.silent:
                self._close_parked()  # their clients gave up long ago
            dropped, silent = safety.dropped, safety.silent
            if not safety.silent and not safety.dropped:
                with self._guard:
                    conns = list(self._rtde)
                for c in conns:
                    if not c.closed:
                        c.push(values, cycle)
            next_t += CONTROL_PERIOD_S
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                self.late_cycles += 1
                self.worst_lateness_s = max(self.worst_lateness_s, -delay)
                if -delay > _MAX_LAG_S:
                    self.dropped_s += -delay
                    next_t = time.perf_counter()

    # ---- per-port handlers ------------------------------------------------------------------
    def _serve_rtde(self, conn: socket.socket) -> None:
        conn.settimeout(_SEND_TIMEOUT_S)
        c = _RtdeConnection(self, conn)
        with self._guard:
            self._rtde.add(c)
        try:
            c.serve()
        finally:
            with self._guard:
                self._rtde.discard(c)

    def _lines(self, conn: socket.socket):
        buf = b""
        conn.settimeout(_ACCEPT_POLL_S)
        while not self.stopping.is_set():
            try:
                chunk = conn.recv(4096)
            except socket.timeout:
                continue
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                yield line.decode("utf-8", "replace")

    def _serve_dashboard(self, conn: socket.socket) -> None:
        conn.sendall((dashboard.BANNER + "\n").encode())
        for line in self._lines(conn):
            if self.ctl.safety.silent:
                continue
            reply, close = dashboard.answer(line, self.ctl)
            conn.sendall((reply + "\n").encode())
            if close:
                return

    def _serve_script(self, conn: socket.socket) -> None:
        """Programs arrive as text: ``def name():`` ... ``end`` (a line at column 0)."""
        program: list[str] | None = None
        for line in self._lines(conn):
            if self.ctl.safety.silent:
                continue
            if program is None:
                if line.startswith(("def ", "sec ")):
                    program = [line]
                elif line.strip():
                    self.ctl.script.messages.append(f"script line outside a program ignored: {line.strip()[:60]}")
                continue
            program.append(line)
            if line.rstrip() == "end":
                self._run_program(program)
                program = None

    def _run_program(self, lines: list[str]) -> None:
        head = lines[0].strip()
        if head != CONTROL_PROGRAM:
            # Another program replaces the running one on a real controller; this emulator
            # only runs ur-rtde's control program, so it stops and says which one it got.
            self.ctl.stop_program(f"program {head!r} is not emulated (only ur-rtde's control script)")
            return
        if not self.ctl.start_program():
            why = "the pendant is in local control" if not self.ctl.safety.remote_control else \
                "the safety system is not in normal mode"
            self.ctl.script.messages.append(f"control program ignored: {why}")
            return
        _log(f"control program started ({len(lines)} lines)")

    def _serve_side(self, conn: socket.socket) -> None:
        for line in self._lines(conn):
            if not line.strip():
                continue
            try:
                reply = self._side_request(json.loads(line))
            except (ValueError, KeyError, TypeError) as e:
                reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            conn.sendall((json.dumps(reply) + "\n").encode())
            if reply.get("shutdown"):
                self.shutdown()
                return

    def _configure(self, req: dict) -> dict:
        """The controller's settings a test may change: force_limit (N), unlock_delay_s, the TCP
        offset / payload (mass, centre of gravity) it is configured with, the robot model and
        software version its dashboard claims, and the speed slider (0..1), as if set on the
        teach pendant; and its safety configuration: safety_joint_min / safety_joint_max (6 rad
        each), safety_plane ((nx, ny, nz, d) or null; ``EmulatorSettings``)."""
        ctl = self.ctl
        with ctl.lock:
            if "force_limit" in req:
                v = float(req["force_limit"])
                if not v > 0:
                    return {"ok": False, "error": "configure: force_limit must be > 0"}
                ctl.force_limit = v
            if "unlock_delay_s" in req:
                ctl.unlock_delay_s = max(float(req["unlock_delay_s"]), 0.0)
            for key, n, what in (("tcp_offset", 6, "numbers"), ("payload_cog", 3, "numbers"),
                                 ("safety_joint_min", 6, "angles (rad)"), ("safety_joint_max", 6, "angles (rad)")):
                if key in req:
                    v = np.asarray(req[key], dtype=float)
                    if v.shape != (n,) or not np.all(np.isfinite(v)):
                        return {"ok": False, "error": f"configure: {key} must be {n} finite {what}"}
                    setattr(ctl, key, v)
            if "payload_mass" in req:
                ctl.payload_mass = float(req["payload_mass"])
            if "robot_model" in req:
                ctl.robot_model = str(req["robot_model"])
            if "controller_version" in req:
                ctl.set_version(req["controller_version"])
            if "speed_slider" in req:
                v = float(req["speed_slider"])
                if not 0.0 <= v <= 1.0:
                    return {"ok": False, "error": "configure: speed_slider must be in [0, 1]"}
                ctl.speed_slider = v
            if "safety_plane" in req:
                plane = None if req["safety_plane"] is None else np.asarray(req["safety_plane"], dtype=float)
                if plane is not None and (plane.shape != (4,) or not np.all(np.isfinite(plane))
                                          or abs(np.linalg.norm(plane[:3]) - 1.0) > 1e-6):
                    return {"ok": False, "error": "configure: safety_plane must be (nx, ny, nz, d), a unit normal, or null"}
                ctl.safety_plane = plane
            return {"ok": True, "force_limit": ctl.force_limit, "unlock_delay_s": ctl.unlock_delay_s,
                    "tcp_offset": [float(x) for x in ctl.tcp_offset], "payload_mass": ctl.payload_mass,
                    "payload_cog": [float(x) for x in ctl.payload_cog], "speed_slider": ctl.speed_slider}

    def _side_request(self, req: dict) -> dict:
        cmd = req.get("cmd")
        ctl = self.ctl
        if cmd == "ping":
            return {"ok": True}
        if cmd == "state":
            st = ctl.state()
            st["late_cycles"], st["worst_lateness_s"] = self.late_cycles, self.worst_lateness_s
            st["dropped_s"] = self.dropped_s
            return {"ok": True, **st}
        if cmd == "log":
            with ctl.lock:
                log = ctl.log.since(float(req.get("since", -1.0)))
            return {"ok": True, **log}
        if cmd == "scene":
            return {"ok": True, "scene": json.loads(ctl.arm.scene.to_json())}
        if cmd in ("load_scene", "set_joints") and ctl.moving:
            return {"ok": False, "error": f"{cmd}: the arm is moving (reference mode {ctl.reference.mode})"}
        if cmd == "load_scene":
            joints = req.get("joints")
            ctl.load_scene(SceneSpec.from_dict(req["scene"]), None if joints is None else np.asarray(joints, float))
            return {"ok": True}
        if cmd == "set_joints":
            q = np.asarray(req["q"], dtype=float)
            if q.shape != (6,) or not np.all(np.isfinite(q)):
                return {"ok": False, "error": "set_joints: q must be 6 finite angles (rad)"}
            ctl.set_joints(q)
            return {"ok": True}
        if cmd == "inject":
            ctl.inject(parse_fault(req["fault"]), str(req.get("reason", "")))
            return {"ok": True, "faults": ctl.safety.active()}
        if cmd == "clear":
            ctl.clear(parse_fault(req["fault"]))
            return {"ok": True, "faults": ctl.safety.active()}
        if cmd == "configure":
            return self._configure(req)
        if cmd == "reset_stats":
            with ctl.lock:
                ctl.max_contact_force = ctl.max_tcp_force = 0.0
                ctl.safety.protective_stops = ctl.programs_started = 0
                ctl.script.counts.clear()
                ctl.script.messages.clear()
                ctl.script.watchdogs.reset_stats()
                self.late_cycles, self.worst_lateness_s, self.dropped_s = 0, 0.0, 0.0
            return {"ok": True}
        if cmd == "shutdown":
            return {"ok": True, "shutdown": True}
        return {"ok": False, "error": f"unknown command {cmd!r}; choose ping, state, log, scene, load_scene, set_joints, "
                                      f"inject, clear, configure, reset_stats or shutdown"}
