"""Pictures of randomised twin scenes: what ``--randomize eval`` (or train) means.

One row per scene seed: the paper's overhead camera's colour image and its depth through the
D415 noise model (the randomised episode's), the heightmap the features build from that frame,
and the target mask they find (outlined in yellow) over the orthographic colour image. With --mode arm the
camera is the UR5e's wrist D415 at the observation pose.

    PYTHONPATH=. MUJOCO_GL=egl .venv/bin/python scripts/randomized_scenes.py --out docs/randomized_scenes.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="PNG to write (never overwritten)")
    ap.add_argument("--randomize", choices=("train", "eval"), default="eval")
    ap.add_argument("--env", default="env1")
    ap.add_argument("--seeds", default="0,1,2,3", help="scene seeds, one row each")
    ap.add_argument("--mode", choices=("fingertip", "arm"), default="fingertip")
    args = ap.parse_args()
    out = Path(args.out)
    if out.exists():
        raise SystemExit(f"{out}: exists; pick a new name")

    from policies.features import observe_rgbd
    from policies.mask import TargetNotVisible
    from tso_app.config import load_config
    from tso_app.cell.session import build_session
    from tso_app.runtime.visualize import depth_image, heightmap_image

    cfg = load_config(None)
    session = build_session(cfg, fake=True, mode=args.mode, env=args.env, randomize=args.randomize)
    session.connect()
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        session.begin_episode(args.env, seed, 0, 1)
        session.go_home()
        frame = session.camera.capture()
        T = session.perception.camera_pose_in_table()
        tiles = [frame.color, depth_image(frame.depth)]
        try:
            obs = observe_rgbd(frame, T, session.spec.grid(), session.spec, walls=False)
            ortho = np.ascontiguousarray(obs.color.copy())
            contours, _ = cv2.findContours(obs.M.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(ortho, contours, -1, (255, 230, 0), 2)
            tiles += [heightmap_image(obs.H), ortho]
            label = f"seed {seed}: target found ({obs.target_pixels} px)"
        except TargetNotVisible as e:
            tiles += [np.zeros_like(tiles[0]), np.zeros_like(tiles[0])]
            label = f"seed {seed}: {e}"
        draw = session.twin.draw
        shapes = ", ".join(sorted({o.shape for o in session.twin.scene.objects}))
        label += (f" | noise x{draw.depth_noise_scale:.2f}, light x{draw.light_scale:.2f}, "
                  f"friction {draw.contact.table_friction:.2f} | {shapes}")
        h = 300
        tiles = [cv2.resize(t, (int(t.shape[1] * h / t.shape[0]), h), interpolation=cv2.INTER_AREA) for t in tiles]
        row = np.concatenate(tiles, axis=1)
        bar = np.full((24, row.shape[1], 3), 255, np.uint8)
        cv2.putText(bar, label, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([bar, row], axis=0))
    session.close()
    head = np.full((28, rows[0].shape[1], 3), 255, np.uint8)
    w = rows[0].shape[1] // 4
    for i, name in enumerate(("camera colour", "camera depth (D415 model)", "heightmap", "target mask (yellow outline)")):
        cv2.putText(head, name, (6 + i * w, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    img = np.concatenate([head, *rows], axis=0)
    cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    print(f"wrote {out} ({img.shape[1]} x {img.shape[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
