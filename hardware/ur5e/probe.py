"""Is a UR controller answering? Checked with plain sockets and a deadline, before ur-rtde's
constructors run: they block forever (holding the GIL) on a host that accepts a connection
and never answers, and nothing can interrupt them.

The dashboard (29999) must send its banner line; RTDE (30004) must answer a protocol request.
"""

from __future__ import annotations

import socket
import struct
import time

DASHBOARD_PORT = 29999
RTDE_PORT = 30004
_RTDE_PROTOCOL = 2


class ProbeFailed(Exception):
    def __init__(self, host: str, port: int, service: str, detail: str):
        super().__init__(f"{service} at {host}:{port} {detail}")
        self.host, self.port, self.service, self.detail = host, port, service, detail


def _remaining(deadline: float) -> float:
    return max(deadline - time.monotonic(), 0.001)


def _connect(host: str, port: int, service: str, deadline: float) -> socket.socket:
    try:
        return socket.create_connection((host, port), timeout=_remaining(deadline))
    except socket.timeout:
        raise ProbeFailed(host, port, service, "did not accept a connection in time") from None
    except OSError as e:
        raise ProbeFailed(host, port, service, f"refused the connection ({e.strerror or e})") from None


def _read(sock: socket.socket, n: int, until: bytes | None, host: str, port: int, service: str,
          deadline: float) -> bytes:
    buf = b""
    while (until is None and len(buf) < n) or (until is not None and until not in buf):
        sock.settimeout(_remaining(deadline))
        try:
            chunk = sock.recv(4096 if until is not None else n - len(buf))
        except socket.timeout:
            raise ProbeFailed(host, port, service, "accepted the connection but did not answer in time") from None
        except OSError as e:
            raise ProbeFailed(host, port, service, f"dropped the connection ({e.strerror or e})") from None
        if not chunk:
            raise ProbeFailed(host, port, service, "closed the connection without answering")
        buf += chunk
    return buf


def probe_dashboard(host: str, deadline: float, port: int = DASHBOARD_PORT) -> str:
    """The dashboard server's banner line."""
    with _connect(host, port, "the dashboard server", deadline) as s:
        return _read(s, 0, b"\n", host, port, "the dashboard server", deadline).decode("utf-8", "replace").strip()


def probe_rtde(host: str, deadline: float, port: int = RTDE_PORT) -> None:
    """RTDE answers a protocol-version request (and accepts version 2)."""
    with _connect(host, port, "the RTDE interface", deadline) as s:
        s.sendall(struct.pack(">HBH", 5, ord("V"), _RTDE_PROTOCOL))
        size, kind = struct.unpack(">HB", _read(s, 3, None, host, port, "the RTDE interface", deadline))
        body = _read(s, max(size - 3, 0), None, host, port, "the RTDE interface", deadline) if size > 3 else b""
        if kind != ord("V") or not body or body[0] != 1:
            raise ProbeFailed(host, port, "the RTDE interface", "refused RTDE protocol version 2")


def probe_controller(host: str, deadline: float) -> str:
    """Both checks; the dashboard banner. Raises ProbeFailed naming the port that failed."""
    banner = probe_dashboard(host, deadline)
    probe_rtde(host, deadline)
    return banner
