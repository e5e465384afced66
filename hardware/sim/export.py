"""Write what the twin camera sees of a scene, a view of the cell and the ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hardware.sim.camera import TwinCamera, TwinCameraSettings
from hardware.sim.ground_truth import footprint
from hardware.sim.strict_json import finite_dumps


def save_png(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(image).save(path)


def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """Depth in metres -> uint16 millimetres (0 = no reading), the usual RealSense format."""
    return np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16)


def scene_record(twin, d_sing: float) -> dict:
    """scene.json content: each object's pose and half-sizes, which is the target, truth."""
    w = twin.world
    gt = twin.ground_truth(d_sing)
    objs = []
    for o in twin.scene.objects:
        T = w.object_pose(o.name)
        objs.append({
            "name": o.name,
            "is_target": o.is_target,
            "half_size": list(o.half_size),
            "position": [float(v) for v in T[:3, 3]],
            "rotation": [[float(v) for v in row] for row in T[:3, :3]],
            "yaw": float(np.arctan2(T[1, 0], T[0, 0])),
            "footprint": footprint(T, o.half_size).round(5).tolist(),
        })
    return {
        "frame": "table (origin at the centre of the surface, z up), metres",
        "env": twin.scene.env,
        "seed": twin.scene.seed,
        "walls": twin.settings.cell.walls,
        "generation": twin.scene.info,
        "T_base_table": w.T_base_table.tolist(),
        "objects": objs,
        "ground_truth": {
            "singulated": gt.singulated,
            "target_fell": gt.target_fell,
            # None: no obstacle on the table (the ground truth says infinitely far; JSON has no infinity)
            "nearest_obstacle_distance": gt.nearest_obstacle_distance if math.isfinite(gt.nearest_obstacle_distance)
            else None,
            "d_sing": d_sing,
        },
    }


def export_scene(twin, out_dir: Path, camera: TwinCameraSettings, view: TwinCameraSettings,
                 d_sing: float) -> list[Path]:
    """Render ``camera`` (the app's camera) and ``view`` (a picture of the cell) of the twin's
    current scene into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    cam = TwinCamera(twin, camera)
    frame = cam.capture()
    cam.stop()
    save_png(out_dir / "rgb.png", frame.color)
    save_png(out_dir / "depth.png", depth_to_png16(frame.depth))
    np.save(out_dir / "depth.npy", frame.depth)
    written += [out_dir / "rgb.png", out_dir / "depth.png", out_dir / "depth.npy"]
    view_cam = TwinCamera(twin, view)
    save_png(out_dir / "cell.png", view_cam.capture().color)
    view_cam.stop()
    written.append(out_dir / "cell.png")
    rec = scene_record(twin, d_sing)
    rec["camera"] = {
        "name": camera.camera,
        "intrinsics": frame.intrinsics.to_dict(),
        "T_base_camera": frame.T_base_camera.tolist(),
        "depth_png": "uint16 millimetres, 0 = no reading",
    }
    (out_dir / "scene.json").write_text(finite_dumps(rec, str(out_dir / "scene.json"), indent=2))
    written.append(out_dir / "scene.json")
    return written
