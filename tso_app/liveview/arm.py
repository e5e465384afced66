"""The UR5e in Rerun: the planning model's geoms (cylinders, capsules, spheres, boxes), each
logged once (static) under its body, and one transform per body for a joint vector (the
measured arm) or along a joint path (the planned arm, as columns on a timeline)."""

from __future__ import annotations

import numpy as np

_CYLINDER, _CAPSULE, _SPHERE, _BOX = 5, 3, 2, 6  # mujoco.mjtGeom values


def _xyzw(wxyz) -> list[float]:
    """MuJoCo's (w, x, y, z) quaternion as Rerun's (x, y, z, w)."""
    w, x, y, z = (float(v) for v in wxyz)
    return [x, y, z, w]


def _rgb(rgba) -> list[int]:
    return [int(round(255 * float(c))) for c in rgba]


class ArmShapes:
    """``static(rec, root)`` logs the shapes; ``pose(rec, root, q)`` moves them to joints q."""

    def __init__(self, arm_model) -> None:
        self.arm = arm_model
        m = arm_model.model
        self.bodies = sorted({int(b) for b in m.geom_bodyid})
        self.body_names = {b: m.body(b).name or f"body_{b}" for b in self.bodies}

    def static(self, rec, root: str, alpha: float = 1.0) -> None:
        import mujoco
        import rerun as rr

        m = self.arm.model
        for g in range(m.ngeom):
            body = self.body_names[int(m.geom_bodyid[g])]
            name = m.geom(g).name or f"geom_{g}"
            path = f"{root}/{body}/{name}"
            kind, size, pos, quat = int(m.geom_type[g]), m.geom_size[g], m.geom_pos[g], _xyzw(m.geom_quat[g])
            color = [_rgb(m.geom_rgba[g])[:3] + [int(round(255 * alpha))]]
            if kind == _CYLINDER:
                shape = rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], centers=[pos], quaternions=[quat],
                                       colors=color, fill_mode="solid")
            elif kind == _CAPSULE:  # Rerun's capsule starts at its origin and runs along +z
                R = np.empty(9)
                mujoco.mju_quat2Mat(R, m.geom_quat[g])
                start = pos - R.reshape(3, 3)[:, 2] * size[1]
                shape = rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[start], quaternions=[quat],
                                      colors=color, fill_mode="solid")
            elif kind == _SPHERE:
                shape = rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], centers=[pos], colors=color, fill_mode="solid")
            elif kind == _BOX:
                shape = rr.Boxes3D(half_sizes=[size], centers=[pos], quaternions=[quat], colors=color, fill_mode="solid")
            else:
                continue
            rec.log(path, shape, static=True)

    def pose(self, rec, root: str, q) -> None:
        import rerun as rr

        self.arm.set_q(np.asarray(q, dtype=float))
        d = self.arm.data
        for b in self.bodies:
            rec.log(f"{root}/{self.body_names[b]}",
                    rr.Transform3D(translation=d.xpos[b].tolist(), quaternion=_xyzw(d.xquat[b])))

    def send_path(self, rec, root: str, timeline: str, times, positions) -> None:
        """Each body's pose along a joint path (N x 6) at ``times`` (s) on ``timeline``."""
        import rerun as rr

        poses = {b: ([], []) for b in self.bodies}
        d = self.arm.data
        for q in np.asarray(positions, dtype=float):
            self.arm.set_q(q)
            for b in self.bodies:
                poses[b][0].append(d.xpos[b].tolist())
                poses[b][1].append(_xyzw(d.xquat[b]))
        index = [rr.TimeColumn(timeline, duration=np.asarray(times, dtype=float))]
        for b, (t, quat) in poses.items():
            rec.send_columns(f"{root}/{self.body_names[b]}", indexes=index,
                             columns=rr.Transform3D.columns(translation=t, quaternion=quat))

    def fingertip_path(self, positions) -> np.ndarray:
        """N x 3 fingertip positions (base frame) along a joint path (N x 6)."""
        return np.array([self.arm.fingertip_pose(q)[:3, 3] for q in np.asarray(positions, dtype=float)])
