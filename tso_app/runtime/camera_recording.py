"""``run --record-camera`` on the twin: the twin camera's frames written, as the run goes, to a
librealsense recording (the SDK's own software device and recorder), so ``replay`` can play a
twin run exactly as it plays a real D415's. The real D415 records through its driver
(``RealSenseSettings.record_file``) instead."""

from __future__ import annotations

import queue
import threading
from pathlib import Path

from hardware.errors import HardwareFault


class RecordingCamera:
    """A Camera that passes every frame of ``camera`` through and records it to ``path``."""

    def __init__(self, camera, path: str | Path, fps: int):
        self.camera = camera
        self.path = Path(path)
        self.fps = fps
        self.frames = 0
        self._queue: queue.Queue | None = None
        self._writer: threading.Thread | None = None
        self._error: BaseException | None = None

    def __getattr__(self, name):
        return getattr(self.camera, name)

    def start(self) -> None:
        self.camera.start()

    def capture(self, timeout_s: float | None = None):
        frame = self.camera.capture() if timeout_s is None else self.camera.capture(timeout_s)
        if self._writer is None:
            self._begin(frame)
        if self._error is not None:
            raise HardwareFault(f"camera recording {self.path}: {self._error}")
        self._queue.put((frame.color.copy(), frame.depth.copy()))
        self.frames += 1
        return frame

    def _begin(self, frame) -> None:
        from hardware.realsense.synthetic import SyntheticCamera, write_recording

        k = frame.intrinsics
        device = SyntheticCamera(color=k, depth=k, depth_scale=0.0001, fps=self.fps, serial="twin-d415")
        self._queue = queue.Queue(maxsize=64)

        def frames():
            while (item := self._queue.get()) is not None:
                yield item

        def write():
            try:
                write_recording(self.path, frames(), device)
            except BaseException as e:  # noqa: BLE001 - reported at the next capture / stop
                self._error = e
                while self._queue.get() is not None:  # let capture() go on
                    pass

        self._writer = threading.Thread(target=write, name="camera-recording", daemon=True)
        self._writer.start()

    def stop(self) -> None:
        try:
            if self._writer is not None:
                self._queue.put(None)
                self._writer.join(timeout=60.0)
                self._writer = None
        finally:
            self.camera.stop()

