"""A printed calibration board in the twin: a thin textured box, visual only.

The board exists only in worlds built for calibration (``WorldOptions.calibration_board``
lying on the table, ``WorldOptions.held_board`` fixed to the flange). It never collides
(contype = conaffinity = 0), weighs nothing the physics sees (on the static table, or in the
flange body whose inertia is given explicitly), and sits in geom group 1, which the twin
cameras render but the ray-cast heightmap (groups 0 and 2) does not see.

Image frame: x along the image columns, y down the rows, z = x cross y, into the board
(OpenCV's board convention); origin at the image's top-left corner. MuJoCo maps a 2D texture
onto a box's +z face with column 0 at local -x and row 0 at local +y, so the box's local axes
are the image frame's (x, -y, -z), and its +z face (the one seen) is the printed face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GEOM_PREFIX = "calibration_board"  # geoms named so stay visible to the cameras on the arm too
BOARD_GROUP = 1
_MIN_HALF_THICKNESS = 1e-4


@dataclass(frozen=True, eq=False)
class BoardTexture:
    """``image``: HxWx3 uint8 RGB of the printed sheet; ``size``: its (width, height) in metres;
    ``T_parent_image``: the image frame in the parent body's frame (the table frame for a board
    on the table, the flange frame for a held one); ``thickness``: of the plate, metres (the
    printed face is at the image frame's z = 0, the plate behind it)."""

    image: np.ndarray
    size: tuple[float, float]
    T_parent_image: np.ndarray
    thickness: float = 0.0

    def __post_init__(self) -> None:
        img = self.image
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"BoardTexture.image must be HxWx3 uint8, got {img.shape} {img.dtype}")
        if not (self.size[0] > 0 and self.size[1] > 0 and self.thickness >= 0):
            raise ValueError("BoardTexture: size must be > 0 and thickness >= 0")

    @property
    def half_thickness(self) -> float:
        return max(self.thickness / 2, _MIN_HALF_THICKNESS)

    def geom_pose(self) -> np.ndarray:
        """Pose of the box geom (centre, local axes) in the parent frame."""
        w, h = self.size
        T_image_geom = np.eye(4)
        T_image_geom[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T_image_geom[:3, 3] = (w / 2, h / 2, self.half_thickness)
        return np.asarray(self.T_parent_image, dtype=float) @ T_image_geom


def board_asset_xml(name: str, board: BoardTexture) -> str:
    """Texture + material; the texels are written into the compiled model (``fill_texture``)."""
    hgt, wid = board.image.shape[:2]
    return (f'<texture name="{name}" type="2d" builtin="flat" width="{wid}" height="{hgt}" rgb1="1 1 1"/>'
            f'<material name="{name}" texture="{name}" texrepeat="1 1" reflectance="0" specular="0" shininess="0"/>')


def board_geom_xml(name: str, board: BoardTexture, fmt, quat_of) -> str:
    """The box geom, for the parent body's XML (``fmt``: vector formatter, ``quat_of``: matrix
    to MuJoCo quaternion)."""
    T = board.geom_pose()
    w, h = board.size
    return (f'<geom name="{name}" type="box" size="{fmt((w / 2, h / 2, board.half_thickness))}" '
            f'pos="{fmt(T[:3, 3])}" quat="{fmt(quat_of(T[:3, :3]))}" material="{name}" '
            f'contype="0" conaffinity="0" group="{BOARD_GROUP}"/>')


def fill_texture(model, name: str, board: BoardTexture) -> None:
    """Write the board's texels into the compiled model's texture ``name``."""
    import mujoco

    tid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, name)
    adr = int(model.tex_adr[tid])
    n = int(model.tex_width[tid] * model.tex_height[tid] * model.tex_nchannel[tid])
    model.tex_data[adr:adr + n] = board.image.reshape(-1)
