"""The ChArUco board: its spec, the OpenCV board built from it, and printable images.

Board frame (OpenCV's): origin at the outer corner of the first square (top-left of the
printed image), x along the ``squares_x`` side, y along the ``squares_y`` side (down the
image), z = x cross y, into the board; the printed face lies in z = 0. ``T_table_board`` says
where that frame is in the table frame when the board lies face up on the table (its z then
points down into the table).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibration.transforms import homogeneous, rot_z

# Mirror of the table frame about its x axis: board x = table x, board y = -table y, board z
# = -table z (a face-up board seen from above reads like the printed page).
_FACE_UP = np.diag([1.0, -1.0, -1.0])
INCH = 0.0254


def dictionary_names() -> list[str]:
    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))


@dataclass(frozen=True, eq=False)
class BoardSpec:
    """A ChArUco board and where it lies on the table. Lengths in metres."""

    squares_x: int
    squares_y: int
    square_length: float
    marker_length: float
    dictionary: str
    T_table_board: np.ndarray = field(default_factory=lambda: np.eye(4))
    legacy_pattern: bool = False  # OpenCV < 4.6 layout (old or calib.io boards with even rows)

    def __post_init__(self) -> None:
        if self.squares_x < 2 or self.squares_y < 2 or self.squares_x * self.squares_y < 6:
            raise ValueError(f"BoardSpec: {self.squares_x}x{self.squares_y} squares is too small (>= 2x3)")
        if not (0 < self.marker_length < self.square_length <= 1.0):
            raise ValueError("BoardSpec: need 0 < marker_length < square_length <= 1 m")
        if self.dictionary not in dictionary_names():
            raise ValueError(f"BoardSpec: unknown ArUco dictionary {self.dictionary!r}; "
                             f"choose from {', '.join(dictionary_names())}")
        needed = (self.squares_x * self.squares_y) // 2
        if needed > self.dictionary_size:
            raise ValueError(f"BoardSpec: {needed} markers do not fit {self.dictionary} ({self.dictionary_size})")

    @property
    def dictionary_size(self) -> int:
        return int(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList.shape[0])

    @property
    def size(self) -> tuple[float, float]:
        """(width along x, height along y) of the squares, metres."""
        return self.squares_x * self.square_length, self.squares_y * self.square_length

    def board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        b = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_length, self.marker_length, d)
        b.setLegacyPattern(self.legacy_pattern)
        return b

    def corners(self) -> np.ndarray:
        """(N, 3) inner chessboard corners in the board frame; row k is ChArUco corner id k."""
        return np.asarray(self.board().getChessboardCorners(), dtype=float).reshape(-1, 3)

    def outline(self) -> np.ndarray:
        """(4, 3) outer corners of the squares in the board frame."""
        w, h = self.size
        return np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], dtype=float)

    @property
    def T_board_center(self) -> np.ndarray:
        w, h = self.size
        return homogeneous(np.eye(3), (w / 2, h / 2, 0.0))

    def describe(self) -> str:
        return (f"ChArUco {self.squares_x}x{self.squares_y} squares, square {self.square_length * 1000:.1f} mm, "
                f"marker {self.marker_length * 1000:.1f} mm, {self.dictionary}"
                + (", legacy pattern" if self.legacy_pattern else ""))

    def to_dict(self) -> dict:
        return {"squares_x": self.squares_x, "squares_y": self.squares_y, "square_length": self.square_length,
                "marker_length": self.marker_length, "dictionary": self.dictionary,
                "legacy_pattern": self.legacy_pattern, "T_table_board": np.asarray(self.T_table_board).tolist()}


def board_on_table(squares_x: int, squares_y: int, square_length: float, center_xy, yaw: float,
                   surface_height: float) -> np.ndarray:
    """T_table_board of a face-up board whose centre is at ``center_xy`` (table frame), its x
    axis turned by ``yaw`` (rad) from the table's x, its printed face ``surface_height`` above
    the table surface (the board's thickness)."""
    w, h = squares_x * square_length, squares_y * square_length
    T_table_center = homogeneous(rot_z(yaw) @ _FACE_UP, (center_xy[0], center_xy[1], surface_height))
    return T_table_center @ homogeneous(np.eye(3), (-w / 2, -h / 2, 0.0))


def board_image(spec: BoardSpec, square_px: int, margin_px: int = 0) -> np.ndarray:
    """Gray uint8 image of the board at exactly ``square_px`` pixels per square, with a white
    margin of ``margin_px`` on every side (image row 0 is the board's y = 0 edge)."""
    w, h = spec.squares_x * square_px, spec.squares_y * square_px
    img = spec.board().generateImage((w, h), marginSize=0, borderBits=1)
    return cv2.copyMakeBorder(img, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255)


def texture_image(spec: BoardSpec, px_per_m: float = 4000.0, margin: float | None = None) -> tuple[np.ndarray, float]:
    """RGB texture of the board with a white margin (default half a square) for the twin, and
    the margin actually used (m). Squares are a whole number of texels."""
    square_px = max(8, int(round(spec.square_length * px_per_m)))
    margin = 0.5 * spec.square_length if margin is None else margin
    margin_px = int(round(margin * square_px / spec.square_length))
    img = board_image(spec, square_px, margin_px)
    return np.ascontiguousarray(np.stack([img] * 3, axis=-1)), margin_px * spec.square_length / square_px


def _png_with_dpi(gray: np.ndarray, px_per_m: int) -> bytes:
    """PNG bytes with a pHYs chunk (pixels per metre), so a viewer prints it at true scale."""
    ok, buf = cv2.imencode(".png", gray)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    png = buf.tobytes()
    data = struct.pack(">IIB", px_per_m, px_per_m, 1)
    chunk = struct.pack(">I", len(data)) + b"pHYs" + data + struct.pack(">I", zlib.crc32(b"pHYs" + data) & 0xFFFFFFFF)
    ihdr_end = 8 + 4 + 4 + 13 + 4  # signature, IHDR length, type, data, crc
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def png_pixels_per_metre(path: str | Path) -> tuple[int, int] | None:
    """(x, y) pixels per metre from a PNG's pHYs chunk, or None if it has none."""
    data = Path(path).read_bytes()
    pos = 8
    while pos + 8 <= len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if kind == b"pHYs":
            x, y, unit = struct.unpack(">IIB", data[pos + 8:pos + 17])
            return (x, y) if unit == 1 else None
        if kind == b"IDAT":
            return None
        pos += 12 + n
    return None


def write_printable_board(spec: BoardSpec, path: str | Path, dpi: float = 300.0) -> dict:
    """Write a printable PNG of the board at true scale; never overwrites an existing file.

    The squares are a whole number of pixels, so the effective resolution is the one nearest
    ``dpi`` that makes them so; it is what the PNG's pHYs chunk says. Below the board: the spec,
    the print instruction and a 100 mm scale bar to check the print with a ruler. Returns
    {path, dpi, px_per_m, square_px, width_mm, height_mm} (the sheet's printed size).
    Raises FileExistsError if ``path`` exists.
    """
    path = Path(path)
    if not (50 <= dpi <= 2400):
        raise ValueError(f"dpi must be in [50, 2400], got {dpi}")
    square_px = int(round(spec.square_length * dpi / INCH))
    px_per_m = square_px / spec.square_length
    margin_px = int(round(0.015 * px_per_m))  # 15 mm of white around the squares
    board = board_image(spec, square_px, margin_px)
    # A text strip below: spec, instruction, scale bar.
    line_h = int(round(0.006 * px_per_m))
    strip = np.full((6 * line_h, board.shape[1]), 255, np.uint8)
    scale = line_h / 30.0
    thick = max(1, int(round(line_h / 12)))
    texts = [spec.describe(),
             f"print at 100 % ({px_per_m * INCH:.1f} dpi): {spec.squares_x} x {spec.squares_y} squares "
             f"= {spec.size[0] * 1000:.0f} x {spec.size[1] * 1000:.0f} mm; check the bar below is 100 mm",
             "origin: top-left corner of the squares; x to the right, y down; lay it face up, x along the table's x"]
    for k, text in enumerate(texts):
        cv2.putText(strip, text, (margin_px, int((k + 1) * line_h * 1.3)), cv2.FONT_HERSHEY_SIMPLEX, scale, 0, thick,
                    cv2.LINE_AA)
    bar_y = int(4.6 * line_h)
    bar_px = int(round(0.1 * px_per_m))
    cv2.rectangle(strip, (margin_px, bar_y), (margin_px + bar_px, bar_y + line_h // 2), 0, -1)
    sheet = np.vstack([board, strip])
    ppm = int(round(px_per_m))
    png = _png_with_dpi(sheet, ppm)
    with open(path, "xb") as f:  # "x": refuse to overwrite
        f.write(png)
    return {"path": str(path), "dpi": round(ppm * INCH, 2), "px_per_m": ppm, "square_px": square_px,
            "width_mm": round(sheet.shape[1] / ppm * 1000, 1), "height_mm": round(sheet.shape[0] / ppm * 1000, 1)}
