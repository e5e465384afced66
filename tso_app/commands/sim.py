"""``tso-app sim``: build one twin scene (Env-1/2/3 for a seed) and export it to a folder.

The scene itself comes from ``hardware.sim.export_scene``; this command checks the arguments,
refuses to overwrite an earlier export, and reports where it wrote.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
from typing import TYPE_CHECKING

from tso_app.commands import not_built
from tso_app.errors import BadInput

if TYPE_CHECKING:
    from tso_app.config import AppConfig

ENVS = ("env1", "env2", "env3")


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be >= 0")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", choices=ENVS, default=None, help="scene generator (default: [episode] env)")
    parser.add_argument("--seed", type=_seed, default=0, help="scene seed, >= 0 (default: 0)")
    parser.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="folder to write scene.json and its files into (default: out/scene-ENV-seedSEED); "
        "must not already hold a scene.json",
    )


def out_dir_for(args: argparse.Namespace, env: str) -> Path:
    return Path(args.out) if args.out else Path("out") / f"scene-{env}-seed{args.seed}"


def run(args: argparse.Namespace, cfg: AppConfig) -> int:
    env = args.env or cfg.episode.env
    out = out_dir_for(args, env)
    if out.exists() and not out.is_dir():
        raise BadInput("exists and is not a folder", field=f"--out {out}")
    if (out / "scene.json").exists():
        raise BadInput(
            "already holds a scene.json; choose another --out or move it away (never overwritten)",
            field=f"--out {out}",
        )

    try:
        # Lazy: pulls in mujoco, so only now, after the CLI chose the GL backend.
        twin = importlib.import_module("hardware.sim")
    except ModuleNotFoundError as e:
        if e.name != "hardware.sim":
            raise
        twin = None
    export_scene = getattr(twin, "export_scene", None)
    if export_scene is None:
        return not_built("sim", "hardware.sim.export_scene is missing")

    out.mkdir(parents=True, exist_ok=True)
    written = export_scene(env=env, seed=args.seed, out_dir=out, cfg=cfg)
    print(f"tso-app sim: {env} seed {args.seed} -> {written if written is not None else out}")
    return 0
