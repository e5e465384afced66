"""``tso-app sim``: build one twin scene (Env-1/2/3 for a seed) and export it to a folder.

Writes what the twin's camera sees at the observation pose (rgb.png, depth.png in uint16
millimetres, depth.npy in metres), a view of the whole cell (cell.png) and scene.json with the
ground truth (each object's pose and half-sizes, which is the target). An earlier export is
never overwritten.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from tso_app.commands import seed

if TYPE_CHECKING:
    from tso_app.config import AppConfig

ENVS = ("env1", "env2", "env3")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", choices=ENVS, default=None, help="scene generator (default: [episode] env)")
    parser.add_argument("--seed", type=seed, default=0, help="scene seed, >= 0 (default: 0)")
    parser.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="folder to write scene.json and its files into (default: out/scene-ENV-seedSEED); "
        "must be new or empty (an export is never overwritten)",
    )
    parser.add_argument("--mode", choices=("arm", "fingertip"), default=None,
                        help="twin mode (default: [sim] mode); arm renders the wrist camera at the home pose, "
                        "fingertip the paper's overhead camera")


def out_dir_for(args: argparse.Namespace, env: str) -> Path:
    return Path(args.out) if args.out else Path("out") / f"scene-{env}-seed{args.seed}"


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    import time

    from hardware.sim.export import export_scene
    from tso_app.cell import make_twin, twin_camera_settings
    from tso_app.runtime.record import claim_out_dir

    env = args.env or cfg.episode.env
    out = claim_out_dir(out_dir_for(args, env))
    mode = args.mode or cfg.sim.mode
    twin = make_twin(cfg, mode, env)
    t0 = time.perf_counter()
    twin.new_scene(env, args.seed)
    gen_ms = (time.perf_counter() - t0) * 1e3
    camera = twin_camera_settings(cfg, "wrist_camera" if mode == "arm" else "overhead")
    view = twin_camera_settings(cfg, "cell_view", show_robot=True)
    written = export_scene(twin, out, camera, view, cfg.episode.d_sing)
    scene = twin.scene
    print(f"tso-app sim: {env} seed {args.seed}: {len(scene.objects)} objects "
          f"(target + {len(scene.objects) - 1} obstacles), generated in {gen_ms:.0f} ms")
    for p in written:
        print(f"  {p}")
    return 0
