"""SDQN stage ([23], the paper's discrete baseline): a SplitDQN over discrete push directions.

One ``DiscreteQNet`` per primitive (push-target, always the longest push; push-obstacle) on
that primitive's standardised latent from the same frozen encoder the modular agent uses (a
bundle's, ``--from-bundle``, or the work folder's autoencoder), with Q-values for BINS
directions. Deep Q-learning with the same environment, rewards and outcome rule:
y = r + gamma * max over the next state's valid primitives and their directions of Q^-,
epsilon-greedy over the valid (primitive, direction) pairs, one replay for all, Adam, soft
target updates. Checkpointed and resumable like every stage.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from policies.agents.learned import resolve_with_turns
from policies.mask import TargetNotVisible
from policies.networks import LATENT_DIM, DiscreteQNet, soft_update
from policies.primitives import REGISTRY
from policies.training.checkpoint import Curve, load_checkpoint, save_checkpoint
from policies.training.replay import ArrayReplay
from hardware.sim.randomize import PLAIN_FINGER_FRICTION

PRIMS = ("push_target", "push_obstacle")
BINS = 16


@dataclass
class SDQNSettings:
    gamma: float = 0.9
    lr: float = 1e-3
    batch: int = 32
    tau: float = 0.005
    eps_start: float = 0.9
    eps_end: float = 0.05
    eps_decay_frac: float = 0.5
    hidden: tuple = (400, 300)
    ckpt_every: int = 25
    min_samples: int = 64
    double: bool = True


class Replay(ArrayReplay):
    """(primitive index, bin, z, r, terminal, next z per primitive, next validity per primitive)."""

    def __init__(self, capacity: int = 100_000):
        D, P = LATENT_DIM, len(PRIMS)
        super().__init__(capacity, {
            "p": np.zeros(capacity, np.int64), "k": np.zeros(capacity, np.int64),
            "z": np.zeros((capacity, D), np.float32), "r": np.zeros(capacity, np.float32),
            "term": np.zeros(capacity, np.float32), "z2": np.zeros((capacity, P, D), np.float32),
            "v2": np.zeros((capacity, P), np.float32)})

    def add(self, p: int, k: int, z, r: float, term: bool, z2, v2) -> None:
        A, i = self.arrays, self.i
        A["p"][i], A["k"][i], A["z"][i], A["r"][i], A["term"][i] = p, k, z, r, float(term)
        A["z2"][i], A["v2"][i] = (0.0, 0.0) if z2 is None else (z2, v2)
        self._advance()


class SDQN:
    def __init__(self, settings: SDQNSettings, seed: int = 0):
        torch.manual_seed(seed)
        self.cfg = settings
        self.q = {p: DiscreteQNet(LATENT_DIM, BINS, len(REGISTRY[p].params), settings.hidden) for p in PRIMS}
        self.qt = {p: copy.deepcopy(self.q[p]) for p in PRIMS}
        params = [w for p in PRIMS for w in self.q[p].parameters()]
        self.opt = torch.optim.Adam(params, lr=settings.lr)

    def update(self, b: dict) -> float:
        c = self.cfg
        with torch.no_grad():
            nets = self.q if c.double else self.qt
            best = []
            for j, p in enumerate(PRIMS):
                qv = nets[p].q_values(b["z2"][:, j])
                if c.double:  # the online net picks the direction, the target net values it
                    qv = self.qt[p].q_values(b["z2"][:, j]).gather(1, qv.argmax(1, keepdim=True))[:, 0]
                else:
                    qv = qv.max(dim=1).values
                best.append(torch.where(b["v2"][:, j] > 0.5, qv, torch.full_like(qv, -1e9)))
            q2 = torch.stack(best).max(dim=0).values
            q2 = torch.where(q2 < -1e8, torch.zeros_like(q2), q2)
            y = b["r"] + c.gamma * (1.0 - b["term"]) * q2
        q = torch.zeros_like(y)
        for j, p in enumerate(PRIMS):
            mask = b["p"] == j
            if mask.any():
                q[mask] = self.q[p].q_values(b["z"][mask]).gather(1, b["k"][mask][:, None])[:, 0]
        loss = torch.mean((q - y) ** 2)
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        for p in PRIMS:
            soft_update(self.qt[p], self.q[p], c.tau)
        return loss.item()

    def state(self) -> dict:
        return {"q": {p: m.state_dict() for p, m in self.q.items()}, "qt": {p: m.state_dict() for p, m in self.qt.items()},
                "opt": self.opt.state_dict()}

    def load(self, st) -> None:
        for p in PRIMS:
            self.q[p].load_state_dict(st["q"][p])
            self.qt[p].load_state_dict(st["qt"][p])
        self.opt.load_state_dict(st["opt"])


def _latents(ctx, from_bundle: Path | None):
    """(encoder, {primitive: standardiser}) the SDQN heads see."""
    if from_bundle is not None:
        from policies.bundle import load_bundle

        b = load_bundle(from_bundle, ctx.spec)
        return b.nets["encoder"].eval(), {p: b.nets[b.manifest["primitives"][p]["latent"]] for p in PRIMS}
    from policies.training.ae import load_ae

    enc, std_t, std_o = load_ae(ctx)
    return enc, {"push_target": std_t, "push_obstacle": std_o}


def stage(ctx, episodes: int, settings: SDQNSettings | None = None, from_bundle: Path | None = None) -> Path:
    from policies.training.context import log

    d = ctx.dir("sdqn")
    final = d / "final.pt"
    if final.exists() and ctx.resume:
        log(f"sdqn: done already ({final})")
        return final
    cfg = settings or SDQNSettings()
    enc, stds = _latents(ctx, from_bundle)
    agent = SDQN(cfg, seed=ctx.seed)
    replay = Replay()
    ck = load_checkpoint(d / "ckpt.pt") if ctx.resume else None
    if ck is not None:
        agent.load(ck["sdqn"])
        replay.load(ck["replay"])
        start, seconds0 = ck["episode"], ck["seconds"]
        rng = np.random.default_rng()
        rng.bit_generator.state = ck["rng"]
        log(f"sdqn: resuming after episode {start}")
    else:
        start, seconds0, rng = 0, 0.0, np.random.default_rng([ctx.seed, 23])
        log(f"sdqn: {BINS} directions per primitive, {episodes} episodes; {cfg}")
    cols = ["episode", "success", "fell", "steps", "return", "loss", "epsilon", "seconds"]
    curve = Curve(d / "curve.csv", cols, keep_until=start if ck is not None else None)
    env = ctx.make_env()
    spaces = {p: REGISTRY[p].action_space(ctx.spec) for p in PRIMS}
    seed_base = ctx.scene_seed_base("sdqn")
    t0 = time.time() - seconds0
    window: list[dict] = []

    @torch.no_grad()
    def features(obs):
        V = np.stack([REGISTRY[p].visual_state(obs) for p in PRIMS]).astype(np.float32)
        z = enc(torch.from_numpy(V)[:, None])
        zs = np.stack([stds[p](z[j:j + 1])[0].numpy() for j, p in enumerate(PRIMS)])
        valid = np.array([REGISTRY[p].valid(obs, ctx.spec)[0] for p in PRIMS], np.float32)
        return zs, valid

    def ckpt(ep):
        return {"sdqn": agent.state(), "replay": replay.state(), "episode": ep + 1, "rng": rng.bit_generator.state,
                "seconds": time.time() - t0}

    for ep in range(start, episodes):
        eps = cfg.eps_start + (cfg.eps_end - cfg.eps_start) * min(1.0, ep / max(1.0, cfg.eps_decay_frac * episodes))
        try:
            obs, _ = env.reset(seed_base + ep)
        except TargetNotVisible:
            continue
        zs, valid = features(obs)
        ret, steps, losses = 0.0, 0, []
        while True:
            choices = [j for j in range(len(PRIMS)) if valid[j] > 0.5] or [0]
            if rng.random() < eps:
                j, k = choices[int(rng.integers(len(choices)))], int(rng.integers(BINS))
            else:
                with torch.no_grad():
                    qs = {jj: agent.q[PRIMS[jj]].q_values(torch.from_numpy(zs[jj])[None])[0] for jj in choices}
                j = max(qs, key=lambda jj: float(qs[jj].max()))
                k = int(qs[j].argmax())
            p = PRIMS[j]
            u = agent.q[p].unit_of(torch.tensor([k]))[0].numpy()
            action = tuple(float(v) for v in spaces[p].from_unit(u))
            push, _, _ = resolve_with_turns(obs, p, action, ctx.spec)
            r = env.step(push)
            nxt = features(r.obs) if r.obs is not None else None
            if r.terminal or nxt is not None:
                replay.add(j, k, zs[j], r.reward, r.terminal, None if r.terminal else nxt[0],
                           None if r.terminal else nxt[1])
            if replay.n >= cfg.min_samples:
                losses.append(agent.update(replay.sample(rng, cfg.batch)))
            ret += r.reward
            steps += 1
            if r.done:
                break
            obs, (zs, valid) = r.obs, nxt
        row = dict(episode=ep + 1, success=int(r.info["singulated"]), fell=int(r.info["fell"]), steps=steps,
                   loss=float(np.mean(losses)) if losses else "", epsilon=round(eps, 3))
        row["return"] = round(ret, 3)
        curve.add(**row, seconds=round(time.time() - t0, 1))
        window.append(row)
        if (ep + 1) % ctx.log_every == 0 or ep + 1 == episodes:
            w = window[-ctx.log_every:]
            log(f"sdqn ep {ep + 1}/{episodes}: success {np.mean([a['success'] for a in w]):.2f}, fell "
                f"{np.mean([a['fell'] for a in w]):.2f}, steps {np.mean([a['steps'] for a in w]):.1f}, eps {eps:.2f}, "
                f"{time.time() - t0:.0f} s")
            window = window[-ctx.log_every:]
        if (ep + 1) % cfg.ckpt_every == 0 or ep + 1 == episodes:
            save_checkpoint(d / "ckpt.pt", ckpt(ep))
            curve.plot(ys=["success", "return", "steps", "loss"], smooth=50)
        if ctx.max_seconds is not None and time.time() - t0 > ctx.max_seconds:
            save_checkpoint(d / "ckpt.pt", ckpt(ep))
            log(f"sdqn: time budget of {ctx.max_seconds:.0f} s reached after episode {ep + 1}")
            break
    secs = time.time() - t0
    rows = curve.rows()[-200:]
    metrics = {"episodes": int(rows[-1]["episode"]) if rows else 0, "episodes_planned": episodes,
               "seconds": round(secs, 1), "bins": BINS, "gamma": cfg.gamma, "double_dqn": cfg.double,
               "randomize": ctx.randomize,
               "from_bundle": None if from_bundle is None else str(from_bundle),
               "train_success_last200": float(np.mean([float(r["success"]) for r in rows])) if rows else None}
    save_checkpoint(final, {**{f"sdqn_{p}": agent.q[p].state_dict() for p in PRIMS}, "hidden": list(cfg.hidden),
                            "metrics": metrics})
    log(f"sdqn: done in {secs:.0f} s -> {final}")
    return final


def export(ctx, bundle: Path, from_bundle: Path | None = None, dtype: str = "float16") -> Path:
    """The SDQN bundle: the encoder and latent standardisers, and one DiscreteQNet per
    primitive serving as both its policy and its Q-network."""
    from policies.bundle import save_bundle
    from policies.training.context import log

    ck = load_checkpoint(ctx.dir("sdqn") / "final.pt")
    if ck is None:
        raise FileNotFoundError("the sdqn stage has not finished")
    enc, stds = _latents(ctx, from_bundle)
    nets = {"encoder": enc}
    primitives = {}
    for p in PRIMS:
        head = DiscreteQNet(LATENT_DIM, BINS, len(REGISTRY[p].params), tuple(ck["hidden"]))
        head.load_state_dict(ck[f"sdqn_{p}"])
        nets[f"std_{p}"] = stds[p]
        nets[f"sdqn_{p}"] = head
        primitives[p] = {"latent": f"std_{p}", "policy": f"sdqn_{p}", "q": f"sdqn_{p}"}
    training = {"env": ctx.env, "seed": ctx.seed, "mode": "fingertip",
                "timestep": float(ctx.twin.settings.timestep),
                "scene_timestep": float(ctx.twin.settings.generator.timestep), "settle_time": ctx.settle_time,
                "finger_friction": float(PLAIN_FINGER_FRICTION),  # the plain twin's fingertip at export
                "max_steps": ctx.max_steps, "stages": {"sdqn": ck.get("metrics", {}),
                                                       "features_from": None if from_bundle is None else str(from_bundle)},
                "randomize": {"sdqn": ck.get("metrics", {}).get("randomize", "unrecorded")}}
    save_bundle(bundle, nets, ctx.spec, name=f"sdqn-{ctx.env}", primitives=primitives, kind="sdqn", training=training,
                dtype=dtype)
    log(f"export: sdqn bundle -> {bundle}")
    return Path(bundle)

