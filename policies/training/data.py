"""Data collection: random push-target episodes in fingertip mode (paper, Appendix A).

Each shard ``shard_XXXX.npz`` holds the observations of a block of episodes and the
transitions between them, so one collection feeds three stages: the autoencoder (every V), the
DDPG replay preload (random transitions) and the push-obstacle labels. V is stored exactly as
uint8 (pooled values are multiples of 1/8). Shards are written atomically; a resumed
collection skips the shards already on disk.

Observation arrays (length N_obs): Vt, Vo (N x P x P uint8 = 8 V), fs (full state), edges (4,),
po_valid (bool), po_label (float, NaN when no scripted label).
Transition arrays (length N_tr): i_obs, i_next (-1 when terminal), a_unit (2,), reward, terminal.
"""

from __future__ import annotations

import glob
import os
import time
from pathlib import Path

import numpy as np

from policies.agents.learned import resolve_push_target
from policies.full_state import push_obstacle_label, scene_boxes
from policies.mask import TargetNotVisible
from policies.primitives import action_spaces, push_obstacle_valid
from policies.training.env import SingulationEnv

V_SCALE = 8


def quantize_V(V: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(V) * V_SCALE).astype(np.uint8)


def dequantize_V(q: np.ndarray) -> np.ndarray:
    return q.astype(np.float32) / V_SCALE


def atomic_savez(path: Path, **arrays) -> None:
    tmp = Path(str(path) + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


class _ObsBuffer:
    def __init__(self):
        self.cols: dict[str, list] = {k: [] for k in ("Vt", "Vo", "fs", "edges", "po_valid", "po_label")}

    def add(self, env: SingulationEnv, obs, fs) -> int:
        spec = env.spec
        c = self.cols
        c["Vt"].append(quantize_V(obs.V_push_target))
        c["Vo"].append(quantize_V(obs.V_push_obstacle))
        c["fs"].append(fs)
        c["edges"].append(np.asarray(obs.edge_distances, np.float32))
        valid = bool(push_obstacle_valid(obs, spec))
        c["po_valid"].append(valid)
        label = np.nan
        if valid:
            target, obstacles, _, _ = scene_boxes(env.twin)
            lab = push_obstacle_label(target, obstacles, spec, obs.target_height, obs.push_obstacle_radius)
            label = np.nan if lab is None else lab
        c["po_label"].append(label)
        return len(c["Vt"]) - 1

    def arrays(self) -> dict[str, np.ndarray]:
        c = self.cols
        return {
            "Vt": np.array(c["Vt"], np.uint8), "Vo": np.array(c["Vo"], np.uint8),
            "fs": np.array(c["fs"], np.float32), "edges": np.array(c["edges"], np.float32),
            "po_valid": np.array(c["po_valid"], bool), "po_label": np.array(c["po_label"], np.float32),
        }


def collect(env: SingulationEnv, out_dir: Path, n_episodes: int, *, seed_base: int, steps_per_episode: int = 6,
            shard_episodes: int = 50, rng_seed: int = 0, log=print) -> list[Path]:
    """Random push-target episodes (uniform theta, d), ``steps_per_episode`` at most each, in
    shards of ``shard_episodes``. Episode e uses scene seed ``seed_base + e``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    space = action_spaces(env.spec)["push_target"]
    n_shards = (n_episodes + shard_episodes - 1) // shard_episodes
    paths = []
    for s in range(n_shards):
        path = out_dir / f"shard_{s:04d}.npz"
        paths.append(path)
        if path.exists():
            continue
        t0 = time.time()
        rng = np.random.default_rng([rng_seed, s])
        ob = _ObsBuffer()
        tr = {k: [] for k in ("i_obs", "i_next", "a_unit", "reward", "terminal")}
        n_ok = n_fail = 0
        for e in range(s * shard_episodes, min(n_episodes, (s + 1) * shard_episodes)):
            try:
                obs, fs = env.reset(seed_base + e)
            except TargetNotVisible:
                continue
            env.max_steps = steps_per_episode
            i = ob.add(env, obs, fs)
            while True:
                u = rng.uniform(-1, 1, 2)
                theta, d = space.from_unit(u)
                push, th, _ = resolve_push_target(obs, float(theta), float(d), env.spec)
                u = space.to_unit([th, d])
                r = env.step(push)
                j = ob.add(env, r.obs, r.full_state) if r.obs is not None else -1
                tr["i_obs"].append(i)
                tr["i_next"].append(j if not r.terminal else -1)
                tr["a_unit"].append(u.astype(np.float32))
                tr["reward"].append(r.reward)
                tr["terminal"].append(r.terminal)
                if r.done:
                    n_ok += r.info["singulated"]
                    n_fail += r.terminal and not r.info["singulated"]
                    break
                obs, i = r.obs, j
        atomic_savez(path, **ob.arrays(), i_obs=np.array(tr["i_obs"], np.int64),
                     i_next=np.array(tr["i_next"], np.int64), a_unit=np.array(tr["a_unit"], np.float32),
                     reward=np.array(tr["reward"], np.float32), terminal=np.array(tr["terminal"], bool))
        log(f"data shard {s + 1}/{n_shards}: {len(ob.cols['Vt'])} observations, {len(tr['reward'])} transitions, "
            f"singulated {n_ok}, failed {n_fail}, {time.time() - t0:.0f} s")
    return paths


def load_shards(paths) -> dict[str, np.ndarray]:
    """Concatenate shards; transition indices are offset to the joined observation arrays."""
    out: dict[str, list] = {}
    offset = 0
    for p in sorted(paths):
        with np.load(p) as z:
            n_obs = len(z["Vt"])
            for k in z.files:
                a = z[k]
                if k in ("i_obs", "i_next"):
                    a = np.where(a >= 0, a + offset, -1)
                out.setdefault(k, []).append(a)
            offset += n_obs
    return {k: np.concatenate(v) for k, v in out.items()}


def shard_paths(folder: Path) -> list[Path]:
    return [Path(p) for p in sorted(glob.glob(str(Path(folder) / "shard_*.npz")))]
