"""Push-target stage: DDPG with an asymmetric critic (paper, Sections III-B3 and Appendix A-B).

The actor sees the standardised latent of V_push_target and the 4 edge distances / 0.5 (260);
the critic sees the full state from the twin (asymmetric) or, with ``symmetric=True`` (the
paper's No-Asym ablation), the actor's own input. Adam 1e-3, gamma 0.9, soft target updates
tau = 0.001, batch 32, the replay preloaded with the random transitions of the data stage
(the paper: 1000 random transitions), exploration by Gaussian noise on the unit action plus a
decaying epsilon of uniform random actions, and the actor penalty 0.05 (mean |pre-tanh| - 1)^2
when the mean is above 1.

Checkpoint (networks, optimisers, replay, counters, RNG) every ``ckpt_every`` episodes.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from policies.agents.learned import actor_input, resolve_push_target
from policies.full_state import FULL_STATE_DIM
from policies.mask import TargetNotVisible
from policies.networks import LATENT_DIM, Actor, Critic, soft_update
from policies.primitives import action_spaces
from policies.training.checkpoint import Curve, load_checkpoint, save_checkpoint


@dataclass
class DDPGSettings:
    gamma: float = 0.9
    tau: float = 0.001
    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    batch: int = 32
    noise_std: float = 0.1  # on the unit action (5 % of the range [-1, 1] per coordinate)
    eps_start: float = 0.2  # probability of a uniform random action, decaying linearly ...
    eps_end: float = 0.02
    eps_decay_frac: float = 0.6  # ... over this fraction of the episodes
    updates_per_step: int = 4
    penalty: float = 0.05
    hidden: tuple = (400, 300)
    ckpt_every: int = 25
    # Fine-tuning only: the actor loss adds bc_weight * |a - a_ref|^2 (summed over the unit action,
    # meaned over the batch), a_ref the starting actor's action, so that a young critic's gradient
    # cannot carry the policy far from the one it started as (0: the plain DDPG actor loss).
    bc_weight: float = 0.0


class Replay:
    """Transitions (x, s, a, r, x', s', terminal): x the actor input, s the critic state."""

    def __init__(self, x_dim: int, s_dim: int, capacity: int = 200_000):
        self.cap, self.n, self.i = capacity, 0, 0
        self.x = np.zeros((capacity, x_dim), np.float32)
        self.s = np.zeros((capacity, s_dim), np.float32)
        self.a = np.zeros((capacity, 2), np.float32)
        self.r = np.zeros(capacity, np.float32)
        self.x2 = np.zeros((capacity, x_dim), np.float32)
        self.s2 = np.zeros((capacity, s_dim), np.float32)
        self.term = np.zeros(capacity, np.float32)

    def add(self, x, s, a, r, x2, s2, term) -> None:
        i = self.i
        self.x[i], self.s[i], self.a[i], self.r[i], self.term[i] = x, s, a, r, float(term)
        if x2 is not None:
            self.x2[i], self.s2[i] = x2, s2
        else:
            self.x2[i], self.s2[i] = 0.0, 0.0
        self.i = (i + 1) % self.cap
        self.n = min(self.n + 1, self.cap)

    def sample(self, rng: np.random.Generator, k: int):
        idx = rng.integers(0, self.n, k)
        return tuple(torch.from_numpy(a[idx]) for a in (self.x, self.s, self.a, self.r, self.x2, self.s2, self.term))

    def state(self) -> dict:
        n = self.n
        return {"n": n, "i": self.i, **{k: getattr(self, k)[:n].copy() for k in ("x", "s", "a", "r", "x2", "s2", "term")}}

    def load(self, st: dict) -> None:
        n = st["n"]
        for k in ("x", "s", "a", "r", "x2", "s2", "term"):
            getattr(self, k)[:n] = st[k]
        self.n, self.i = n, st["i"]


class DDPG:
    def __init__(self, x_dim: int, s_dim: int, settings: DDPGSettings, seed: int = 0):
        torch.manual_seed(seed)
        self.cfg = settings
        self.x_dim, self.s_dim = x_dim, s_dim
        self.reference: Actor | None = None  # the starting actor, frozen (set by the fine-tune)
        self.actor = Actor(x_dim, settings.hidden, 2)
        self.critic = Critic(s_dim, 2, settings.hidden)
        self.actor_t = copy.deepcopy(self.actor)
        self.critic_t = copy.deepcopy(self.critic)
        self.opt_a = torch.optim.Adam(self.actor.parameters(), lr=settings.lr_actor)
        self.opt_c = torch.optim.Adam(self.critic.parameters(), lr=settings.lr_critic)

    def update(self, batch, train_actor: bool = True) -> tuple[float, float, float]:
        """One DDPG update; (critic loss, actor loss, mean Q). With ``train_actor=False`` only the
        critic learns (the fine-tune's warm-up: a fresh critic against a frozen actor); the actor
        loss is then still reported, and the actor and its target stay as they are."""
        x, s, a, r, x2, s2, term = batch
        c = self.cfg
        with torch.no_grad():
            q2 = self.critic_t(s2, self.actor_t(x2))
            y = r + c.gamma * (1.0 - term) * q2
        q = self.critic(s, a)
        lc = torch.mean((q - y) ** 2)
        self.opt_c.zero_grad()
        lc.backward()
        self.opt_c.step()
        if not train_actor:
            with torch.no_grad():
                la = -self.critic(s, self.actor(x)).mean()
            soft_update(self.critic_t, self.critic, c.tau)
            return lc.item(), la.item(), q.mean().item()
        pre = self.actor.pre_tanh(x)
        la = -self.critic(s, torch.tanh(pre)).mean()
        if c.bc_weight > 0 and self.reference is not None:
            with torch.no_grad():
                a_ref = self.reference(x)
            la = la + c.bc_weight * ((torch.tanh(pre) - a_ref) ** 2).sum(dim=1).mean()
        m = pre.abs().mean()
        if m > 1:
            la = la + c.penalty * (m - 1) ** 2
        self.opt_a.zero_grad()
        la.backward()
        self.opt_a.step()
        soft_update(self.actor_t, self.actor, c.tau)
        soft_update(self.critic_t, self.critic, c.tau)
        return lc.item(), la.item(), q.mean().item()

    def state(self) -> dict:
        return {k: getattr(self, k).state_dict() for k in ("actor", "critic", "actor_t", "critic_t", "opt_a", "opt_c")}

    def load(self, st: dict) -> None:
        for k, v in st.items():
            getattr(self, k).load_state_dict(v)


def preload(replay: Replay, data: dict, zt_std: np.ndarray, symmetric: bool) -> int:
    """Fill the replay with the data stage's random transitions; returns how many."""
    X = np.concatenate([zt_std, data["edges"] / 0.5], axis=1).astype(np.float32)
    S = X if symmetric else data["fs"]
    n = 0
    for i, j, a, r, t in zip(data["i_obs"], data["i_next"], data["a_unit"], data["reward"], data["terminal"]):
        if j < 0 and not t:
            continue
        replay.add(X[i], S[i], a, r, X[j] if j >= 0 else None, S[j] if j >= 0 else None, t)
        n += 1
    return n


def stage(ctx, episodes: int, symmetric: bool = False, settings: DDPGSettings | None = None) -> Path:
    from policies.training.ae import load_ae
    from policies.training.data import load_shards, shard_paths
    from policies.training.context import log

    name = "push_target_sym" if symmetric else "push_target"
    d = ctx.dir(name)
    final = d / "final.pt"
    if final.exists() and ctx.resume:
        log(f"{name}: done already ({final})")
        return final
    cfg = settings or DDPGSettings()
    enc, std_t, _ = load_ae(ctx)
    x_dim = LATENT_DIM + 4
    s_dim = x_dim if symmetric else FULL_STATE_DIM
    agent = DDPG(x_dim, s_dim, cfg, seed=ctx.seed)
    replay = Replay(x_dim, s_dim)
    ck = load_checkpoint(d / "ckpt.pt") if ctx.resume else None
    if ck is not None:
        start, rng, seconds0 = _resume(ck, agent, replay, name)
    else:
        data = load_shards(shard_paths(ctx.dir("data")))
        zt = np.load(ctx.dir("ae") / "latents.npz")["zt"]
        with torch.no_grad():
            zt_std = std_t(torch.from_numpy(zt)).numpy()
        n = preload(replay, data, zt_std, symmetric)
        start, rng, seconds0 = 0, np.random.default_rng([ctx.seed, 7]), 0.0
        log(f"{name}: replay preloaded with {n} random transitions; {episodes} episodes, "
            f"critic on the {'latent (symmetric)' if symmetric else 'full state (asymmetric)'}")
    seed_base = ctx.scene_seed_base("push_target_sym" if symmetric else "push_target")
    secs, done_eps, rows = _learn(ctx, d, name, agent, replay, enc, std_t, symmetric, cfg, episodes, start, rng, seconds0,
                                  seed_base, resumed=ck is not None)
    return _finish(ctx, final, name, agent, secs, done_eps, episodes, rows, symmetric=symmetric)


def _finish(ctx, final: Path, name: str, agent: DDPG, secs: float, done_eps: int, episodes: int, rows: list,
            **extra) -> Path:
    """Write a stage's final.pt: the networks, their sizes, and its metrics (``extra`` added)."""
    from policies.training.context import log

    metrics = {"episodes": done_eps, "episodes_planned": episodes, "seconds": round(secs, 1), **extra,
               "randomize": ctx.randomize, "mode": ctx.mode,
               "train_success_last200": float(np.mean([float(r["success"]) for r in rows])) if rows else None}
    save_checkpoint(final, {"actor": agent.actor.state_dict(), "critic": agent.critic.state_dict(),
                            "x_dim": agent.x_dim, "s_dim": agent.s_dim,
                            "hidden": list(agent.cfg.hidden), "metrics": metrics})
    log(f"{name}: done in {secs:.0f} s -> {final}")
    return final


def _resume(ck: dict, agent: DDPG, replay: Replay, name: str) -> tuple[int, np.random.Generator, float]:
    """Load a stage's checkpoint into ``agent`` and ``replay``; (next episode, the RNG, seconds so far)."""
    from policies.training.context import log

    agent.load(ck["ddpg"])
    replay.load(ck["replay"])
    rng = np.random.default_rng()
    rng.bit_generator.state = ck["rng"]
    log(f"{name}: resuming after episode {ck['episode']} ({replay.n} transitions in the replay)")
    return ck["episode"], rng, ck["seconds"]


COLUMNS = ["episode", "success", "fell", "steps", "return", "critic_loss", "actor_loss", "q_mean", "seconds", "fault"]


def _learn(ctx, d: Path, name: str, agent: DDPG, replay: Replay, enc, std_t, symmetric: bool, cfg: DDPGSettings,
           episodes: int, start: int, rng: np.random.Generator, seconds0: float, seed_base: int, resumed: bool,
           actor_from: int = 0, min_replay: int = 1, extra_ckpt: dict | None = None) -> tuple[float, int, list]:
    """The online loop of both stages: push-target episodes on scene seeds ``seed_base + ep``,
    a checkpoint every ``cfg.ckpt_every`` episodes. The actor learns from episode ``actor_from``
    on (before it, only the critic), and no update runs while the replay holds fewer than
    ``min_replay`` transitions. Returns (seconds, episodes done, the last 200 curve rows)."""
    from policies.training.context import log

    curve = Curve(d / "curve.csv", COLUMNS, keep_until=start if resumed else None)
    env = ctx.make_env()
    space = action_spaces(ctx.spec)["push_target"]
    t0 = time.time() - seconds0
    window: list[dict] = []

    def features(obs, fs):
        with torch.no_grad():
            z = std_t(enc(torch.from_numpy(obs.V_push_target.astype(np.float32))[None, None]))
            x = actor_input(z, obs.edge_distances)[0].numpy()
        return x, (x if symmetric else fs)

    def ckpt(ep):
        return {"ddpg": agent.state(), "replay": replay.state(), "episode": ep + 1,
                "rng": rng.bit_generator.state, "seconds": time.time() - t0, **(extra_ckpt or {})}

    for ep in range(start, episodes):
        eps = cfg.eps_start + (cfg.eps_end - cfg.eps_start) * min(1.0, ep / max(1.0, cfg.eps_decay_frac * episodes))
        train_actor = ep >= actor_from
        try:
            obs, fs = env.reset(seed_base + ep)
        except TargetNotVisible:
            continue
        x, s = features(obs, fs)
        ret, steps, losses = 0.0, 0, []
        while True:
            if rng.random() < eps:
                u = rng.uniform(-1, 1, 2)
            else:
                with torch.no_grad():
                    u = agent.actor(torch.from_numpy(x)[None])[0].numpy()
                u = np.clip(u + rng.normal(0, cfg.noise_std, 2), -1, 1)
            theta, dist = space.from_unit(u)
            push, th, _ = resolve_push_target(obs, float(theta), float(dist), ctx.spec)
            u = np.clip(space.to_unit([th, dist]), -1, 1).astype(np.float32)
            r = env.step(push)
            x2 = s2 = None
            if r.obs is not None:
                x2, s2 = features(r.obs, r.full_state)
            if r.terminal or x2 is not None:
                replay.add(x, s, u, r.reward, x2 if not r.terminal else None, s2 if not r.terminal else None,
                           r.terminal)
            if replay.n >= min_replay:
                for _ in range(cfg.updates_per_step):
                    losses.append(agent.update(replay.sample(rng, cfg.batch), train_actor=train_actor))
            ret += r.reward
            steps += 1
            if r.done:
                break
            obs, x, s = r.obs, x2, s2
        lc, la, qm = (float(np.mean([l[k] for l in losses])) if losses else float("nan") for k in range(3))
        row = dict(episode=ep + 1, success=int(r.info["singulated"]), fell=int(r.info["fell"]),
                   fault=int(r.info["outcome"] == "fault"), steps=steps,
                   ret=ret, critic_loss=lc, actor_loss=la, q_mean=qm)
        curve.add(**{**row, "return": round(ret, 3), "seconds": round(time.time() - t0, 1)})
        window.append(row)
        if (ep + 1) % ctx.log_every == 0 or ep + 1 == episodes:
            w = window[-ctx.log_every:]
            log(f"{name} ep {ep + 1}/{episodes}: success {np.mean([a['success'] for a in w]):.2f}, fell "
                f"{np.mean([a['fell'] for a in w]):.2f}, fault {np.mean([a['fault'] for a in w]):.2f}, steps "
                f"{np.mean([a['steps'] for a in w]):.1f}, return "
                f"{np.mean([a['ret'] for a in w]):.2f}, critic loss {_mean(w, 'critic_loss', 4)}, "
                f"actor loss {_mean(w, 'actor_loss', 3)}, eps {eps:.2f}"
                f"{'' if train_actor else ' (critic only)'}, {time.time() - t0:.0f} s")
            window = window[-ctx.log_every:]
        if (ep + 1) % cfg.ckpt_every == 0 or ep + 1 == episodes:
            save_checkpoint(d / "ckpt.pt", ckpt(ep))
            curve.plot(ys=["success", "return", "steps", "critic_loss", "actor_loss"], smooth=50)
        if ctx.max_seconds is not None and time.time() - t0 > ctx.max_seconds:
            save_checkpoint(d / "ckpt.pt", ckpt(ep))
            log(f"{name}: time budget of {ctx.max_seconds:.0f} s reached after episode {ep + 1}")
            break
    secs = time.time() - t0
    if curve.rows():
        curve.plot(ys=["success", "return", "steps", "critic_loss", "actor_loss"], smooth=50)
    rows = curve.rows()[-200:]
    return secs, (int(rows[-1]["episode"]) if rows else 0), rows


def _mean(rows: list[dict], key: str, digits: int) -> str:
    """The mean of the rows' ``key`` over those with updates (NaN: an episode without any), or
    "none" while the replay is still filling."""
    v = [r[key] for r in rows if not math.isnan(r[key])]
    return f"{np.mean(v):.{digits}f}" if v else "none"


# Fine-tuning a bundle's push-target policy (e.g. on --randomize train): the actor starts as the
# bundle's, gently (a tenth of the learning rate, little exploration); the bundle has no critic,
# so a fresh asymmetric critic first learns the frozen actor's values for ``critic_warmup``
# episodes, on an empty replay (the data stage's random transitions are another world's).
FINE_TUNE = DDPGSettings(lr_actor=1e-4, eps_start=0.05, eps_end=0.02, tau=0.005)
FINE_TUNE_WARMUP = 150
FINE_TUNE_MIN_REPLAY = 256


def bundle_push_target(path, spec):
    """(encoder, push-target standardiser, actor) of a bundle, float32, as the agent wires them."""
    from policies.bundle import MANIFEST, BundleError, load_bundle

    b = load_bundle(path, spec)
    wiring = b.manifest["primitives"].get("push_target")
    if not wiring or not wiring.get("policy"):
        raise BundleError("the bundle has no push-target policy to fine-tune", file=Path(path) / MANIFEST,
                          field="primitives.push_target")
    actor = b.nets[wiring["policy"]]
    if not isinstance(actor, Actor) or actor.net[0].in_features != LATENT_DIM + 4:
        raise BundleError(f"its push-target policy is not a DDPG actor on the latent and 4 edge distances "
                          f"({type(actor).__name__})", file=Path(path) / MANIFEST, field=f"networks.{wiring['policy']}")
    return b.nets["encoder"], b.nets[wiring["latent"]], actor


def fine_tune_stage(ctx, episodes: int, from_bundle: Path, critic_warmup: int = FINE_TUNE_WARMUP,
                    settings: DDPGSettings | None = None, min_replay: int = FINE_TUNE_MIN_REPLAY) -> Path:
    """Fine-tune ``from_bundle``'s push-target actor in ``ctx``'s twin (folder push_target_ft;
    resumable). The bundle's encoder and standardiser stay frozen, as its other primitives."""
    from policies.training.context import log

    name = "push_target_ft"
    final = Path(ctx.work) / name / "final.pt"
    if final.exists() and ctx.resume:
        log(f"{name}: done already ({final})")
        return final
    if not 0 <= critic_warmup <= episodes:
        raise ValueError(f"critic_warmup must be within 0..{episodes} episodes, got {critic_warmup}")
    cfg = settings or FINE_TUNE
    enc, std_t, actor = bundle_push_target(from_bundle, ctx.spec)
    d = ctx.dir(name)  # only once the bundle is known to be fine-tunable
    x_dim = LATENT_DIM + 4
    hidden = tuple(m.out_features for m in actor.net if isinstance(m, torch.nn.Linear))[:-1]
    agent = DDPG(x_dim, FULL_STATE_DIM, dataclasses.replace(cfg, hidden=hidden), seed=ctx.seed)
    agent.actor.load_state_dict(actor.state_dict())
    agent.actor_t.load_state_dict(actor.state_dict())
    agent.reference = copy.deepcopy(agent.actor).eval().requires_grad_(False)
    cfg = agent.cfg
    replay = Replay(x_dim, FULL_STATE_DIM)
    ck = load_checkpoint(d / "ckpt.pt") if ctx.resume else None
    if ck is not None:
        if ck.get("from_bundle") != str(from_bundle):
            from policies.bundle import BundleError

            raise BundleError(f"the checkpoint {d / 'ckpt.pt'} fine-tunes {ck.get('from_bundle')}, not this bundle; "
                              "resume with that one, or use a new --out", file=from_bundle, field="--from-bundle")
        if ck.get("mode", "fingertip") != ctx.mode:
            from policies.bundle import BundleError

            raise BundleError(f"the checkpoint {d / 'ckpt.pt'} fine-tunes in {ck.get('mode', 'fingertip')} mode, not "
                              f"{ctx.mode}; resume in that mode, or use a new --out", file=d / "ckpt.pt", field="--mode")
        start, rng, seconds0 = _resume(ck, agent, replay, name)
    else:
        start, rng, seconds0 = 0, np.random.default_rng([ctx.seed, 11]), 0.0
        log(f"{name}: fine-tuning {from_bundle}'s push-target actor for {episodes} episodes; a fresh critic "
            f"(full state) alone for the first {critic_warmup}; actor lr {cfg.lr_actor:g}, epsilon "
            f"{cfg.eps_start:g} -> {cfg.eps_end:g}, pull to the starting actor {cfg.bc_weight:g}, {ctx.mode} mode")
    secs, done_eps, rows = _learn(ctx, d, name, agent, replay, enc, std_t, False, cfg, episodes, start, rng, seconds0,
                                  ctx.scene_seed_base(name), resumed=ck is not None, actor_from=critic_warmup,
                                  min_replay=min_replay, extra_ckpt={"from_bundle": str(from_bundle), "mode": ctx.mode})
    return _finish(ctx, final, name, agent, secs, done_eps, episodes, rows, symmetric=False,
                   from_bundle=str(from_bundle), critic_warmup=critic_warmup, lr_actor=cfg.lr_actor,
                   eps_start=cfg.eps_start, eps_end=cfg.eps_end, tau=cfg.tau, bc_weight=cfg.bc_weight)
