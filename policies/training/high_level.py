"""High-level stage: SplitDQN over the trained primitives (paper, Sections III-D, Appendix A-C).

One Q-network per primitive on that primitive's standardised latent plus the action its frozen
policy proposes (push-target: the actor's unit (theta, d); push-obstacle: the regressor's
theta / pi). Invalid primitives are masked both when acting and in the bootstrap target:
y = r + gamma * max over the next state's valid primitives k of Q_k^-(L_k', pi_k(L_k')).
Two replay buffers (one per primitive); after every step each network with enough samples
takes one update (batch 32, Adam 1e-3, gamma 0.99, soft target update). Exploration:
epsilon-greedy among the valid primitives, epsilon decaying linearly.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from policies.agents.base import valid_primitives
from policies.agents.learned import actor_input, resolve_push_target
from policies.mask import TargetNotVisible
from policies.networks import LATENT_DIM, Actor, ObstacleRegressor, QNet, soft_update
from policies.primitives import action_spaces, push_obstacle
from policies.training.checkpoint import Curve, load_checkpoint, save_checkpoint

PRIMS = ("push_target", "push_obstacle")
ADIM = {"push_target": 2, "push_obstacle": 1}


@dataclass
class SplitDQNSettings:
    gamma: float = 0.99
    lr: float = 1e-3
    batch: int = 32
    tau: float = 0.005
    eps_start: float = 0.9
    eps_end: float = 0.05
    eps_decay_frac: float = 0.5
    hidden: tuple = (400, 300)
    ckpt_every: int = 25
    min_samples: int = 64
    double: bool = False  # Double-DQN target: the online nets pick the next primitive, the target nets value it


class PrimitiveReplay:
    """(z, a, r, terminal, next: z_t', a_t', z_o', a_o', valid_o') for one primitive."""

    KEYS = ("z", "a", "r", "term", "zt2", "at2", "zo2", "ao2", "vo2")

    def __init__(self, adim: int, capacity: int = 100_000):
        D = LATENT_DIM
        self.n, self.i, self.cap = 0, 0, capacity
        self.z, self.a = np.zeros((capacity, D), np.float32), np.zeros((capacity, adim), np.float32)
        self.r, self.term = np.zeros(capacity, np.float32), np.zeros(capacity, np.float32)
        self.zt2, self.at2 = np.zeros((capacity, D), np.float32), np.zeros((capacity, 2), np.float32)
        self.zo2, self.ao2 = np.zeros((capacity, D), np.float32), np.zeros((capacity, 1), np.float32)
        self.vo2 = np.zeros(capacity, np.float32)

    def add(self, **kw) -> None:
        for k in self.KEYS:
            getattr(self, k)[self.i] = kw[k]
        self.i = (self.i + 1) % self.cap
        self.n = min(self.n + 1, self.cap)

    def sample(self, rng, k):
        idx = rng.integers(0, self.n, k)
        return {key: torch.from_numpy(getattr(self, key)[idx]) for key in self.KEYS}

    def state(self) -> dict:
        return {"n": self.n, "i": self.i, **{k: getattr(self, k)[: self.n].copy() for k in self.KEYS}}

    def load(self, st) -> None:
        for k in self.KEYS:
            getattr(self, k)[: st["n"]] = st[k]
        self.n, self.i = st["n"], st["i"]


class SplitDQN:
    def __init__(self, settings: SplitDQNSettings, seed: int = 0):
        torch.manual_seed(seed)
        self.cfg = settings
        self.q = {p: QNet(LATENT_DIM, ADIM[p], settings.hidden) for p in PRIMS}
        self.qt = {p: copy.deepcopy(self.q[p]) for p in PRIMS}
        self.opt = {p: torch.optim.Adam(self.q[p].parameters(), lr=settings.lr) for p in PRIMS}

    def update(self, p: str, b: dict) -> float:
        c = self.cfg
        with torch.no_grad():
            qt2 = self.qt["push_target"](b["zt2"], b["at2"])
            qo2 = self.qt["push_obstacle"](b["zo2"], b["ao2"])
            qo2 = torch.where(b["vo2"] > 0.5, qo2, torch.full_like(qo2, -1e9))
            if c.double:
                pick_o = (self.q["push_obstacle"](b["zo2"], b["ao2"]) > self.q["push_target"](b["zt2"], b["at2"]))
                pick_o = pick_o & (b["vo2"] > 0.5)
                q2 = torch.where(pick_o, qo2, qt2)
            else:
                q2 = torch.maximum(qt2, qo2)
            y = b["r"] + c.gamma * (1.0 - b["term"]) * q2
        loss = torch.mean((self.q[p](b["z"], b["a"]) - y) ** 2)
        self.opt[p].zero_grad()
        loss.backward()
        self.opt[p].step()
        soft_update(self.qt[p], self.q[p], c.tau)
        return loss.item()

    def state(self) -> dict:
        return {"q": {p: m.state_dict() for p, m in self.q.items()}, "qt": {p: m.state_dict() for p, m in self.qt.items()},
                "opt": {p: o.state_dict() for p, o in self.opt.items()}}

    def load(self, st) -> None:
        for p in PRIMS:
            self.q[p].load_state_dict(st["q"][p])
            self.qt[p].load_state_dict(st["qt"][p])
            self.opt[p].load_state_dict(st["opt"][p])


class FrozenPrimitives:
    """Encoder, standardisers, actor and regressor of the earlier stages, for acting."""

    def __init__(self, enc, std_t, std_o, actor, regressor, spec):
        self.enc, self.std_t, self.std_o, self.actor, self.reg = enc, std_t, std_o, actor.eval(), regressor.eval()
        self.spec = spec

    @torch.no_grad()
    def features(self, obs) -> dict:
        V = np.stack([obs.V_push_target, obs.V_push_obstacle]).astype(np.float32)
        z = self.enc(torch.from_numpy(V)[:, None])
        zt, zo = self.std_t(z[:1]), self.std_o(z[1:])
        at = self.actor(actor_input(zt, obs.edge_distances))
        ao = self.reg.angle(zo)[:, None] / math.pi
        valid = valid_primitives(obs, self.spec)
        return {"zt": zt[0].numpy(), "at": at[0].numpy(), "zo": zo[0].numpy(), "ao": ao[0].numpy(),
                "vo": float(valid["push_obstacle"])}


def load_primitives(ctx, symmetric: bool = False) -> FrozenPrimitives:
    from policies.training.ae import load_ae

    enc, std_t, std_o = load_ae(ctx)
    pt = load_checkpoint(ctx.dir("push_target_sym" if symmetric else "push_target") / "final.pt")
    po = load_checkpoint(ctx.dir("push_obstacle") / "final.pt")
    if pt is None or po is None:
        raise RuntimeError("high_level needs the push_target and push_obstacle stages finished")
    actor = Actor(pt["x_dim"], tuple(pt["hidden"]), 2)
    actor.load_state_dict(pt["actor"])
    reg = ObstacleRegressor()
    reg.load_state_dict(po["regressor"])
    return FrozenPrimitives(enc, std_t, std_o, actor, reg, ctx.spec)


def stage(ctx, episodes: int, settings: SplitDQNSettings | None = None) -> Path:
    from policies.training.context import log

    d = ctx.dir("high_level")
    final = d / "final.pt"
    if final.exists() and ctx.resume:
        log(f"high_level: done already ({final})")
        return final
    cfg = settings or SplitDQNSettings()
    log(f"high_level settings: {cfg}")
    prims = load_primitives(ctx)
    dqn = SplitDQN(cfg, seed=ctx.seed)
    buf = {p: PrimitiveReplay(ADIM[p]) for p in PRIMS}
    ck = load_checkpoint(d / "ckpt.pt") if ctx.resume else None
    if ck is not None:
        dqn.load(ck["dqn"])
        for p in PRIMS:
            buf[p].load(ck["replay"][p])
        start, seconds0 = ck["episode"], ck["seconds"]
        rng = np.random.default_rng()
        rng.bit_generator.state = ck["rng"]
        log(f"high_level: resuming after episode {start}")
    else:
        start, seconds0, rng = 0, 0.0, np.random.default_rng([ctx.seed, 11])
        log(f"high_level: SplitDQN over push-target and push-obstacle, {episodes} episodes")
    cols = ["episode", "success", "fell", "steps", "return", "n_push_obstacle", "loss_push_target",
            "loss_push_obstacle", "epsilon", "seconds"]
    curve = Curve(d / "curve.csv", cols, keep_until=start if ck is not None else None)
    env = ctx.make_env()
    space = action_spaces(ctx.spec)["push_target"]
    seed_base = ctx.scene_seed_base("high_level")
    t0 = time.time() - seconds0
    window: list[dict] = []
    def ckpt(ep):
        return {"dqn": dqn.state(), "replay": {p: buf[p].state() for p in PRIMS}, "episode": ep + 1,
                "rng": rng.bit_generator.state, "seconds": time.time() - t0}

    for ep in range(start, episodes):
        eps = cfg.eps_start + (cfg.eps_end - cfg.eps_start) * min(1.0, ep / max(1.0, cfg.eps_decay_frac * episodes))
        try:
            obs, _ = env.reset(seed_base + ep)
        except TargetNotVisible:
            continue
        f = prims.features(obs)
        ret, steps, n_po = 0.0, 0, 0
        losses = {p: [] for p in PRIMS}
        while True:
            valid = [p for p in PRIMS if p == "push_target" or f["vo"] > 0.5]
            if rng.random() < eps:
                p = valid[int(rng.integers(len(valid)))]
            else:
                with torch.no_grad():
                    q = {"push_target": float(dqn.q["push_target"](torch.from_numpy(f["zt"])[None],
                                                                    torch.from_numpy(f["at"])[None])[0])}
                    if "push_obstacle" in valid:
                        q["push_obstacle"] = float(dqn.q["push_obstacle"](torch.from_numpy(f["zo"])[None],
                                                                          torch.from_numpy(f["ao"])[None])[0])
                p = max(q, key=q.get)
            if p == "push_target":
                theta, dist = space.from_unit(f["at"])
                push, th, _ = resolve_push_target(obs, float(theta), float(dist), ctx.spec)
                a = np.clip(space.to_unit([th, dist]), -1, 1).astype(np.float32)
                z = f["zt"]
            else:
                push = push_obstacle(obs, float(f["ao"][0]) * math.pi, ctx.spec)
                a, z = f["ao"], f["zo"]
                n_po += 1
            r = env.step(push)
            f2 = prims.features(r.obs) if r.obs is not None else None
            if r.terminal or f2 is not None:
                g = f2 if (f2 is not None and not r.terminal) else {k: np.zeros_like(v) for k, v in f.items()}
                buf[p].add(z=z, a=a, r=r.reward, term=float(r.terminal), zt2=g["zt"], at2=g["at"], zo2=g["zo"],
                           ao2=g["ao"], vo2=g["vo"])
            for q_p in PRIMS:
                if buf[q_p].n >= cfg.min_samples:
                    losses[q_p].append(dqn.update(q_p, buf[q_p].sample(rng, cfg.batch)))
            ret += r.reward
            steps += 1
            if r.done:
                break
            obs, f = r.obs, f2
        row = dict(episode=ep + 1, success=int(r.info["singulated"]), fell=int(r.info["fell"]), steps=steps,
                   n_push_obstacle=n_po, epsilon=round(eps, 3),
                   loss_push_target=float(np.mean(losses["push_target"])) if losses["push_target"] else "",
                   loss_push_obstacle=float(np.mean(losses["push_obstacle"])) if losses["push_obstacle"] else "")
        row["return"] = round(ret, 3)
        curve.add(**row, seconds=round(time.time() - t0, 1))
        window.append(row)
        if (ep + 1) % ctx.log_every == 0 or ep + 1 == episodes:
            w = window[-ctx.log_every:]

            def mean(k):
                v = [float(a[k]) for a in w if a[k] != ""]
                return float(np.mean(v)) if v else float("nan")

            log(f"high_level ep {ep + 1}/{episodes}: success {mean('success'):.2f}, fell {mean('fell'):.2f}, steps "
                f"{mean('steps'):.1f}, return {mean('return'):.2f}, push-obstacle/ep {mean('n_push_obstacle'):.2f}, "
                f"loss pt {mean('loss_push_target'):.4f} po {mean('loss_push_obstacle'):.4f}, eps {eps:.2f}, "
                f"{time.time() - t0:.0f} s")
            window = window[-ctx.log_every:]
        if (ep + 1) % cfg.ckpt_every == 0 or ep + 1 == episodes:
            save_checkpoint(d / "ckpt.pt", ckpt(ep))
            curve.plot(ys=["success", "return", "steps", "n_push_obstacle", "loss_push_target",
                           "loss_push_obstacle"], smooth=50)
        if ctx.max_seconds is not None and time.time() - t0 > ctx.max_seconds:
            save_checkpoint(d / "ckpt.pt", ckpt(ep))
            log(f"high_level: time budget of {ctx.max_seconds:.0f} s reached after episode {ep + 1}")
            break
    secs = time.time() - t0
    if curve.rows():
        curve.plot(ys=["success", "return", "steps", "n_push_obstacle", "loss_push_target", "loss_push_obstacle"], smooth=50)
    rows = curve.rows()[-200:]
    done_eps = int(rows[-1]["episode"]) if rows else 0
    metrics = {"episodes": done_eps, "episodes_planned": episodes, "seconds": round(secs, 1),
               "gamma": cfg.gamma, "double_dqn": cfg.double, "tau": cfg.tau,
               "train_success_last200": float(np.mean([float(r["success"]) for r in rows])) if rows else None}
    save_checkpoint(final, {"q_push_target": dqn.q["push_target"].state_dict(),
                            "q_push_obstacle": dqn.q["push_obstacle"].state_dict(),
                            "hidden": list(cfg.hidden), "metrics": metrics})
    log(f"high_level: done in {secs:.0f} s -> {final}")
    return final
