"""Finding the board in one colour image and estimating its pose (OpenCV >= 4.7 API:
``CharucoDetector.detectBoard``, ``board.matchImagePoints``, ``solvePnP``)."""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from calibration.board import BoardSpec
from calibration.transforms import from_rvec_tvec

# Fewer corners than this give a pose too weak to calibrate with (and IPPE needs 4).
MIN_CORNERS = 6


class BoardNotFound(ValueError):
    """The board is not in the image, or too little of it to estimate its pose."""


class BoardObservation(NamedTuple):
    """One sighting of the board. Points are the ChArUco corners that were found."""

    corner_ids: np.ndarray  # (N,) int
    image_points: np.ndarray  # (N, 2) pixels
    object_points: np.ndarray  # (N, 3) board frame, metres
    T_camera_board: np.ndarray  # 4x4
    reprojection_px: float  # RMS of the PnP fit over the N corners
    markers: int  # ArUco markers decoded

    @property
    def n(self) -> int:
        return int(len(self.corner_ids))


class BoardDetector:
    """ChArUco detection + PnP for one board and one camera (intrinsics K, distortion)."""

    def __init__(self, spec: BoardSpec, K: np.ndarray, dist: np.ndarray | None = None,
                 min_corners: int = MIN_CORNERS):
        self.spec = spec
        self.board = spec.board()
        self.K = np.asarray(K, dtype=float)
        self.dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).reshape(-1)
        self.min_corners = max(4, int(min_corners))
        params = cv2.aruco.DetectorParameters()
        # Subpixel marker corners: the ChArUco corners are interpolated from them.
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        charuco = cv2.aruco.CharucoParameters()
        charuco.tryRefineMarkers = True
        self.detector = cv2.aruco.CharucoDetector(self.board, charuco, params)

    def detect(self, color_rgb: np.ndarray) -> BoardObservation:
        """The board's pose in this image; raises BoardNotFound (with the reason)."""
        gray = cv2.cvtColor(np.ascontiguousarray(color_rgb, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
        ch_corners, ch_ids, _, marker_ids = self.detector.detectBoard(gray)
        markers = 0 if marker_ids is None else len(marker_ids)
        n = 0 if ch_ids is None else len(ch_ids)
        if n < self.min_corners:
            raise BoardNotFound(f"board not found: {n} corners ({markers} markers), need {self.min_corners}")
        if self.board.checkCharucoCornersCollinear(ch_ids):
            raise BoardNotFound(f"board corners found ({n}) lie on one line; no pose")
        obj, img = self.board.matchImagePoints(ch_corners, ch_ids)
        obj = np.asarray(obj, dtype=float).reshape(-1, 3)
        img = np.asarray(img, dtype=float).reshape(-1, 2)
        ok, rvec, tvec = cv2.solvePnP(obj, img, self.K, self.dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            raise BoardNotFound("board pose: solvePnP failed")
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, self.K, self.dist, rvec, tvec)
        proj, _ = cv2.projectPoints(obj, rvec, tvec, self.K, self.dist)
        rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
        T = from_rvec_tvec(rvec.reshape(3), tvec.reshape(3))
        if T[2, 3] <= 0:
            raise BoardNotFound("board pose: behind the camera (a PnP mirror solution)")
        return BoardObservation(np.asarray(ch_ids, dtype=int).reshape(-1), img, obj, T, rms, markers)
