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
import zipfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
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
    """Like ``np.savez_compressed``, atomically, and the same bytes for the same arrays: the
    zip entries carry a fixed date (numpy's own stamp the time of writing), so a shard's
    sha256 is a function of its content, wherever and whenever it was collected. The
    temporary name does not match ``shard_*.npz``, so a crash mid-write is never loaded."""
    tmp = Path(str(path) + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, a in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=False)
    os.replace(tmp, path)


_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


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


@dataclass(frozen=True)
class Shard:
    """One collected shard: its arrays (the file's content) and what the log line says."""

    arrays: dict
    singulated: int
    failed: int
    seconds: float


def collect_shard(env: SingulationEnv, s: int, n_episodes: int, *, seed_base: int, steps_per_episode: int,
                  shard_episodes: int, rng_seed: int) -> Shard:
    """Shard ``s``: episodes ``s * shard_episodes`` .. (at most ``n_episodes``), scene seed
    ``seed_base + e``, actions from ``default_rng([rng_seed, s])``. Every scene is built from
    its seed, so the shard depends on these numbers only, not on what ``env`` did before."""
    t0 = time.time()
    space = action_spaces(env.spec)["push_target"]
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
    arrays = ob.arrays() | {"i_obs": np.array(tr["i_obs"], np.int64), "i_next": np.array(tr["i_next"], np.int64),
                            "a_unit": np.array(tr["a_unit"], np.float32),
                            "reward": np.array(tr["reward"], np.float32),
                            "terminal": np.array(tr["terminal"], bool)}
    return Shard(arrays, n_ok, n_fail, time.time() - t0)


@dataclass(frozen=True)
class ShardJob:
    """``collect_shard`` as a picklable function of the shard index, for another process or
    machine: it builds its own twin from the settings (the twin itself does not travel)."""

    twin_settings: object  # hardware.sim.twin.TwinSettings, fingertip mode
    spec: object
    episode: object  # EpisodeSettings
    n_episodes: int
    seed_base: int
    steps_per_episode: int
    shard_episodes: int
    rng_seed: int

    def __call__(self, s: int) -> Shard:
        from hardware.sim.twin import Twin

        env = SingulationEnv(Twin(self.twin_settings), self.spec, self.episode)
        return collect_shard(env, s, self.n_episodes, seed_base=self.seed_base,
                             steps_per_episode=self.steps_per_episode, shard_episodes=self.shard_episodes,
                             rng_seed=self.rng_seed)


# How shards may run elsewhere: map_shards(job, shard_indices) yields (s, Shard) in any order
# (tso_app.evaluation.ray_backend.map_tasks is one).
ShardMap = Callable[[ShardJob, Iterable[int]], Iterator[tuple[int, Shard]]]


def collect(env: SingulationEnv, out_dir: Path, n_episodes: int, *, seed_base: int, steps_per_episode: int = 6,
            shard_episodes: int = 50, rng_seed: int = 0, log=print, map_shards: ShardMap | None = None) -> list[Path]:
    """Random push-target episodes (uniform theta, d), ``steps_per_episode`` at most each, in
    shards of ``shard_episodes``. Episode e uses scene seed ``seed_base + e``. The shards
    missing on disk are collected here on ``env``, one after another, or with ``map_shards``
    (each on a twin of its own, built from ``env``'s settings): the same files either way."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    n_shards = (n_episodes + shard_episodes - 1) // shard_episodes
    paths = [out_dir / f"shard_{s:04d}.npz" for s in range(n_shards)]
    todo = [s for s in range(n_shards) if not paths[s].exists()]
    job = ShardJob(env.twin.settings, env.spec, env.settings, n_episodes, seed_base, steps_per_episode,
                   shard_episodes, rng_seed)
    if map_shards is None:
        results = ((s, collect_shard(env, s, n_episodes, seed_base=seed_base, steps_per_episode=steps_per_episode,
                                     shard_episodes=shard_episodes, rng_seed=rng_seed)) for s in todo)
    else:
        results = map_shards(job, todo)
    for s, shard in results:
        atomic_savez(paths[s], **shard.arrays)
        log(f"data shard {s + 1}/{n_shards}: {len(shard.arrays['Vt'])} observations, "
            f"{len(shard.arrays['reward'])} transitions, singulated {shard.singulated}, failed {shard.failed}, "
            f"{shard.seconds:.0f} s")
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
