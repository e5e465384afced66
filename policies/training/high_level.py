"""High-level stage: SplitDQN over the trained primitives (paper, Sections III-D, IV-C,
Appendix A-C).

One Q-network per primitive on that primitive's standardised latent plus the action its frozen
policy proposes (push-target: the actor's unit (theta, d); push-obstacle: the regressor's
theta / pi; slide: no action). Invalid primitives are masked both when acting and in the
bootstrap target: y = r + gamma * max over the next state's valid primitives k of
Q_k^-(L_k', pi_k(L_k')). One replay buffer per primitive; after every step each network with
enough samples takes one update (batch 32, Adam 1e-3, soft target update). Exploration:
epsilon-greedy among the valid primitives, epsilon decaying linearly.

The primitives come frozen from the earlier stages of a work folder, or from a policy bundle
(``--from-bundle``: the paper's walls experiment retrains only the high level, with slide as a
third head, on top of the Env-1 primitives). Which primitives get a head: those of the env
(``primitives_for``: slide only where the cell has walls).

Fine-tuning (``fine_tune``, with a bundle): the heads start from the bundle's own Q-networks
(a head the bundle lacks starts fresh) and exploration starts low (``FINE_TUNE_EPS_START``), so
the high level adapts to a changed twin (e.g. ``--randomize train``) instead of relearning.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from policies.agents.learned import PrimitiveNets
from policies.mask import TargetNotVisible
from policies.networks import LATENT_DIM, QNet, soft_update
from policies.primitives import REGISTRY
from policies.training.checkpoint import Curve, load_checkpoint, save_checkpoint
from policies.training.replay import ArrayReplay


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
    # The agent's fall guard (policies.agents.learned.guard_push_target), m; 0 = off. The high
    # level learns the values of the guarded push-target it will run with; export gives the
    # bundle the same agent option (fall_guard_margin).
    fall_guard: float = 0.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.fall_guard <= 0.1):
            raise ValueError(f"SplitDQNSettings.fall_guard must be within 0 and 0.1 m, got {self.fall_guard!r}")


FINE_TUNE_EPS_START = 0.2


def primitives_for(walls: bool) -> tuple[str, ...]:
    """The primitives a high level chooses among: slide only where the cell has walls."""
    return tuple(p for p in REGISTRY if walls or p != "slide")


def adim(p: str) -> int:
    return len(REGISTRY[p].params)


class PrimitiveReplay(ArrayReplay):
    """One primitive's transitions: (z, a, r, terminal) and, for every primitive q, the next
    state's (z_q', a_q', valid_q')."""

    def __init__(self, prims: tuple[str, ...], p: str, capacity: int = 100_000):
        D = LATENT_DIM
        arrays = {"z": np.zeros((capacity, D), np.float32), "a": np.zeros((capacity, adim(p)), np.float32),
                  "r": np.zeros(capacity, np.float32), "term": np.zeros(capacity, np.float32)}
        for q in prims:
            arrays[f"z2_{q}"] = np.zeros((capacity, D), np.float32)
            arrays[f"a2_{q}"] = np.zeros((capacity, adim(q)), np.float32)
            arrays[f"v2_{q}"] = np.zeros(capacity, np.float32)
        super().__init__(capacity, arrays)
        self.prims = prims

    def add(self, z, a, r, term, nxt: dict | None) -> None:
        i, A = self.i, self.arrays
        A["z"][i], A["a"][i], A["r"][i], A["term"][i] = z, a, r, float(term)
        for q in self.prims:
            if nxt is None:
                A[f"z2_{q}"][i], A[f"a2_{q}"][i], A[f"v2_{q}"][i] = 0.0, 0.0, 0.0
            else:
                A[f"z2_{q}"][i], A[f"a2_{q}"][i], A[f"v2_{q}"][i] = nxt[q]["z"], nxt[q]["a"], float(nxt[q]["valid"])
        self._advance()


class SplitDQN:
    def __init__(self, prims: tuple[str, ...], settings: SplitDQNSettings, seed: int = 0):
        torch.manual_seed(seed)
        self.prims = prims
        self.cfg = settings
        self.q = {p: QNet(LATENT_DIM, adim(p), settings.hidden) for p in prims}
        self.qt = {p: copy.deepcopy(self.q[p]) for p in prims}
        self.opt = {p: torch.optim.Adam(self.q[p].parameters(), lr=settings.lr) for p in prims}

    def update(self, p: str, b: dict) -> float:
        c = self.cfg
        with torch.no_grad():
            nets = self.q if c.double else self.qt
            pick = torch.stack([torch.where(b[f"v2_{q}"] > 0.5, nets[q](b[f"z2_{q}"], b[f"a2_{q}"]),
                                            torch.full_like(b["r"], -1e9)) for q in self.prims])
            if c.double:
                best = pick.argmax(dim=0)
                value = torch.stack([self.qt[q](b[f"z2_{q}"], b[f"a2_{q}"]) for q in self.prims])
                q2 = value.gather(0, best[None])[0]
            else:
                q2 = pick.max(dim=0).values
            q2 = torch.where(q2 < -1e8, torch.zeros_like(q2), q2)  # no valid primitive: terminal-like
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
        for p in self.prims:
            self.q[p].load_state_dict(st["q"][p])
            self.qt[p].load_state_dict(st["qt"][p])
            self.opt[p].load_state_dict(st["opt"][p])


class FrozenPrimitives:
    """The earlier stages' networks (encoder, standardisers, policies), for acting; the same
    wiring as a bundle's (``PrimitiveNets`` per primitive)."""

    def __init__(self, nets: dict, wiring: dict[str, PrimitiveNets], spec):
        self.nets = {k: v.eval() for k, v in nets.items()}
        self.wiring = dict(wiring)
        self.spec = spec

    @property
    def enc(self):
        return self.nets["encoder"]

    @torch.no_grad()
    def features(self, obs) -> dict:
        """Per primitive: its standardised latent z, its policy's unit action a, its validity."""
        names = list(self.wiring)
        V = np.stack([REGISTRY[p].visual_state(obs) for p in names]).astype(np.float32)
        z = self.nets["encoder"](torch.from_numpy(V)[:, None])
        edges = torch.as_tensor(np.asarray(obs.edge_distances, np.float32)).reshape(1, 4)
        out = {}
        for i, p in enumerate(names):
            w = self.wiring[p]
            zp = self.nets[w.latent](z[i:i + 1])
            if w.policy is None:
                a = np.zeros(0, np.float32)
            else:
                head = self.nets[w.policy]
                u = head.policy_action(zp, edges)
                if not head.outputs_unit:  # radians: the unit action is theta / pi
                    u = u / math.pi
                a = u[0].numpy().astype(np.float32)
            out[p] = {"z": zp[0].numpy(), "a": a, "valid": bool(REGISTRY[p].valid(obs, self.spec)[0])}
        return out


# Which earlier networks serve which primitive (slide sees the push-target visual state).
_WIRING = {"push_target": PrimitiveNets("std_push_target", "actor", None),
           "push_obstacle": PrimitiveNets("std_push_obstacle", "regressor", None),
           "slide": PrimitiveNets("std_push_target", None, None)}


def load_primitives(ctx, symmetric: bool = False, prims: tuple[str, ...] | None = None) -> FrozenPrimitives:
    """From the work folder's finished stages."""
    from policies.networks import Actor, ObstacleRegressor
    from policies.training.ae import load_ae

    prims = prims or ("push_target", "push_obstacle")
    enc, std_t, std_o = load_ae(ctx)
    stage = "push_target_sym" if symmetric else "push_target"
    pt = load_checkpoint(ctx.dir(stage) / "final.pt")
    if pt is None:
        raise FileNotFoundError(f"the {stage} stage has not finished")
    actor = Actor(pt["x_dim"], tuple(pt["hidden"]), 2)
    actor.load_state_dict(pt["actor"])
    nets = {"encoder": enc, "std_push_target": std_t, "std_push_obstacle": std_o, "actor": actor}
    if "push_obstacle" in prims:
        po = load_checkpoint(ctx.dir("push_obstacle") / "final.pt")
        if po is None:
            raise FileNotFoundError("the push_obstacle stage has not finished")
        reg = ObstacleRegressor()
        reg.load_state_dict(po["regressor"])
        nets["regressor"] = reg
    return FrozenPrimitives(nets, {p: _WIRING[p] for p in prims}, ctx.spec)


def primitives_from_bundle(path, spec, prims: tuple[str, ...]) -> FrozenPrimitives:
    """From a policy bundle's encoder, standardisers and policies (its Q-networks unused)."""
    from policies.bundle import load_bundle

    b = load_bundle(path, spec)
    wiring = {}
    for p in prims:
        have = b.manifest["primitives"].get(p)
        wiring[p] = PrimitiveNets(have["latent"], have["policy"], None) if have else _WIRING[p]
    return FrozenPrimitives(b.nets, wiring, spec)


def init_from_bundle(dqn: SplitDQN, path, spec) -> list[str]:
    """Load the bundle's Q-networks into the online and target heads (float32); returns the
    primitives so initialised."""
    from policies.bundle import load_bundle

    b = load_bundle(path, spec)
    done = []
    for p in dqn.prims:
        have = b.manifest["primitives"].get(p)
        if not have or not have.get("q"):
            continue
        sd = {k: v.float() for k, v in b.nets[have["q"]].state_dict().items()}
        try:
            dqn.q[p].load_state_dict(sd)
        except RuntimeError as e:
            raise ValueError(f"{path}: {p}'s Q-network does not fit the high level's heads ({e})") from None
        dqn.qt[p].load_state_dict(sd)
        done.append(p)
    return done


def stage(ctx, episodes: int, settings: SplitDQNSettings | None = None, from_bundle: Path | None = None,
          fine_tune: bool = False) -> Path:
    from policies.training.context import log

    if fine_tune and from_bundle is None:
        raise ValueError("fine-tuning needs a bundle (from_bundle)")
    d = ctx.dir("high_level")
    final = d / "final.pt"
    if final.exists() and ctx.resume:
        log(f"high_level: done already ({final})")
        return final
    cfg = settings or SplitDQNSettings()
    prims_names = primitives_for(ctx.twin.settings.cell.walls)
    log(f"high_level settings: {cfg}; primitives {', '.join(prims_names)}"
        + (f"; policies from {from_bundle}" if from_bundle else ""))
    prims = primitives_from_bundle(from_bundle, ctx.spec, prims_names) if from_bundle else \
        load_primitives(ctx, prims=prims_names)
    dqn = SplitDQN(prims_names, cfg, seed=ctx.seed)
    if fine_tune:
        cfg = replace(cfg, eps_start=FINE_TUNE_EPS_START)
        dqn.cfg = cfg
        heads = init_from_bundle(dqn, from_bundle, ctx.spec)
        log(f"high_level: fine-tuning the Q-networks of {', '.join(heads) or 'no head'} "
            f"from {from_bundle}; epsilon from {cfg.eps_start}")
    buf = {p: PrimitiveReplay(prims_names, p) for p in prims_names}
    ck = load_checkpoint(d / "ckpt.pt") if ctx.resume else None
    if ck is not None:
        dqn.load(ck["dqn"])
        for p in prims_names:
            buf[p].load(ck["replay"][p])
        start, seconds0 = ck["episode"], ck["seconds"]
        rng = np.random.default_rng()
        rng.bit_generator.state = ck["rng"]
        log(f"high_level: resuming after episode {start}")
    else:
        start, seconds0, rng = 0, 0.0, np.random.default_rng([ctx.seed, 11])
        log(f"high_level: SplitDQN over {', '.join(prims_names)}, {episodes} episodes")
    cols = ["episode", "success", "fell", "steps", "return", "epsilon", "seconds"] + \
        [f"n_{p}" for p in prims_names] + [f"loss_{p}" for p in prims_names]
    curve = Curve(d / "curve.csv", cols, keep_until=start if ck is not None else None)
    env = ctx.make_env()
    spaces = {p: REGISTRY[p].action_space(ctx.spec) for p in prims_names}
    seed_base = ctx.scene_seed_base("high_level")
    t0 = time.time() - seconds0
    window: list[dict] = []

    def ckpt(ep):
        return {"dqn": dqn.state(), "replay": {p: buf[p].state() for p in prims_names}, "episode": ep + 1,
                "rng": rng.bit_generator.state, "seconds": time.time() - t0, "primitives": list(prims_names)}

    def act(p, f, obs):
        """The push of primitive p with its frozen policy's action, and the unit action stored."""
        from policies.agents.learned import resolve_with_turns

        a = f[p]["a"]
        action = tuple(float(v) for v in spaces[p].from_unit(a)) if len(a) else ()
        push, used, _ = resolve_with_turns(obs, p, action, ctx.spec, fall_guard=cfg.fall_guard)
        stored = np.clip(spaces[p].to_unit(used), -1, 1).astype(np.float32) if len(used) else a
        return push, stored

    plot_ys = ["success", "return", "steps"] + [f"n_{p}" for p in prims_names] + [f"loss_{p}" for p in prims_names]
    for ep in range(start, episodes):
        eps = cfg.eps_start + (cfg.eps_end - cfg.eps_start) * min(1.0, ep / max(1.0, cfg.eps_decay_frac * episodes))
        try:
            obs, _ = env.reset(seed_base + ep)
        except TargetNotVisible:
            continue
        f = prims.features(obs)
        ret, steps = 0.0, 0
        counts = {p: 0 for p in prims_names}
        losses = {p: [] for p in prims_names}
        while True:
            valid = [p for p in prims_names if f[p]["valid"]] or [prims_names[0]]
            if rng.random() < eps:
                p = valid[int(rng.integers(len(valid)))]
            else:
                with torch.no_grad():
                    q = {v: float(dqn.q[v](torch.from_numpy(f[v]["z"])[None], torch.from_numpy(f[v]["a"])[None])[0])
                         for v in valid}
                p = max(q, key=q.get)
            push, a = act(p, f, obs)
            counts[p] += 1
            r = env.step(push)
            f2 = prims.features(r.obs) if r.obs is not None else None
            if r.terminal or f2 is not None:
                buf[p].add(f[p]["z"], a, r.reward, r.terminal, None if r.terminal else f2)
            for q_p in prims_names:
                if buf[q_p].n >= cfg.min_samples:
                    losses[q_p].append(dqn.update(q_p, buf[q_p].sample(rng, cfg.batch)))
            ret += r.reward
            steps += 1
            if r.done:
                break
            obs, f = r.obs, f2
        row = dict(episode=ep + 1, success=int(r.info["singulated"]), fell=int(r.info["fell"]), steps=steps,
                   epsilon=round(eps, 3))
        row["return"] = round(ret, 3)
        for p in prims_names:
            row[f"n_{p}"] = counts[p]
            row[f"loss_{p}"] = float(np.mean(losses[p])) if losses[p] else ""
        curve.add(**row, seconds=round(time.time() - t0, 1))
        window.append(row)
        if (ep + 1) % ctx.log_every == 0 or ep + 1 == episodes:
            w = window[-ctx.log_every:]

            def mean(k):
                v = [float(a[k]) for a in w if a[k] != ""]
                return float(np.mean(v)) if v else float("nan")

            per = ", ".join(f"{p.replace('_', '-')}/ep {mean(f'n_{p}'):.2f}" for p in prims_names)
            log(f"high_level ep {ep + 1}/{episodes}: success {mean('success'):.2f}, fell {mean('fell'):.2f}, steps "
                f"{mean('steps'):.1f}, return {mean('return'):.2f}, {per}, eps {eps:.2f}, {time.time() - t0:.0f} s")
            window = window[-ctx.log_every:]
        if (ep + 1) % cfg.ckpt_every == 0 or ep + 1 == episodes:
            save_checkpoint(d / "ckpt.pt", ckpt(ep))
            curve.plot(ys=plot_ys, smooth=50)
        if ctx.max_seconds is not None and time.time() - t0 > ctx.max_seconds:
            save_checkpoint(d / "ckpt.pt", ckpt(ep))
            log(f"high_level: time budget of {ctx.max_seconds:.0f} s reached after episode {ep + 1}")
            break
    secs = time.time() - t0
    if curve.rows():
        curve.plot(ys=plot_ys, smooth=50)
    rows = curve.rows()[-200:]
    done_eps = int(rows[-1]["episode"]) if rows else 0
    metrics = {"episodes": done_eps, "episodes_planned": episodes, "seconds": round(secs, 1),
               "gamma": cfg.gamma, "double_dqn": cfg.double, "tau": cfg.tau, "fall_guard": cfg.fall_guard,
               "primitives": list(prims_names), "randomize": ctx.randomize,
               "from_bundle": None if from_bundle is None else str(from_bundle), "fine_tune": bool(fine_tune),
               "eps_start": cfg.eps_start,
               "train_success_last200": float(np.mean([float(r["success"]) for r in rows])) if rows else None}
    save_checkpoint(final, {**{f"q_{p}": dqn.q[p].state_dict() for p in prims_names}, "primitives": list(prims_names),
                            "hidden": list(cfg.hidden), "metrics": metrics})
    log(f"high_level: done in {secs:.0f} s -> {final}")
    return final
