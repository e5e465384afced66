"""Push-obstacle stage: supervised regression of the push angle (paper, Appendix A-B).

Labels are scripted from the full state (policies.full_state.push_obstacle_label: the angle
toward the nearest obstacle taller than the push height that reaches into the push disc), on
the data stage's observations where push-obstacle is valid. Each labelled V_push_obstacle is
rotated ``n_rot`` times about the target centre (the label turns with it), encoded and
standardised; the regressor 256 -> 400 -> 300 -> 1 is trained with the loss
1 - cos(theta_hat - theta), Adam 1e-3, batch 8 (the paper's). 10 % of the observations are held
out; the mean angular error on them is reported.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch

from policies.networks import ObstacleRegressor, cosine_angle_loss
from policies.training.checkpoint import Curve, load_checkpoint, save_checkpoint
from policies.visual_state import rotate_about_center


def rotated_dataset(V: np.ndarray, labels: np.ndarray, n_rot: int) -> tuple[np.ndarray, np.ndarray]:
    """Every V rotated by 2 pi k / n_rot (k = 0..n_rot-1), label + the same angle (wrapped)."""
    Vs, ls = [], []
    for k in range(n_rot):
        a = 2 * math.pi * k / n_rot
        Vs.append(V if k == 0 else np.stack([rotate_about_center(v, a) for v in V]))
        ls.append(np.remainder(labels + a + math.pi, 2 * math.pi) - math.pi)
    return np.concatenate(Vs), np.concatenate(ls).astype(np.float32)


def train_regressor(reg: ObstacleRegressor, z: torch.Tensor, th: torch.Tensor, epochs: int, *, lr: float = 1e-3,
                    batch: int = 8, seed: int = 0, z_val=None, th_val=None, on_epoch=None, log=print) -> list[float]:
    opt = torch.optim.Adam(reg.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    losses = []
    for epoch in range(epochs):
        perm = torch.randperm(len(z), generator=g)
        tot, n = 0.0, 0
        reg.train()
        for b in range(0, len(z), batch):
            idx = perm[b:b + batch]
            loss = cosine_angle_loss(reg.angle(z[idx]), th[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += loss.item() * len(idx)
            n += len(idx)
        losses.append(tot / max(n, 1))
        val = angular_error_deg(reg, z_val, th_val) if z_val is not None and len(z_val) else float("nan")
        if on_epoch is not None:
            on_epoch(epoch, losses[-1], val)
    return losses


@torch.no_grad()
def angular_error_deg(reg: ObstacleRegressor, z: torch.Tensor, th: torch.Tensor) -> float:
    reg.eval()
    e = torch.remainder(reg.angle(z) - th + math.pi, 2 * math.pi) - math.pi
    return float(torch.rad2deg(e.abs()).mean())


def stage(ctx, epochs: int, n_rot: int = 8) -> Path:
    from policies.training.ae import encode, load_ae
    from policies.training.data import dequantize_V, load_shards, shard_paths
    from policies.training.context import log

    d = ctx.dir("push_obstacle")
    final = d / "final.pt"
    if final.exists() and ctx.resume:
        log(f"push_obstacle: done already ({final})")
        return final
    t0 = time.time()
    enc, _, std_o = load_ae(ctx)
    data = load_shards(shard_paths(ctx.dir("data")))
    ok = data["po_valid"] & np.isfinite(data["po_label"])
    idx = np.nonzero(ok)[0]
    rng = np.random.default_rng(ctx.seed)
    rng.shuffle(idx)
    n_val = max(1, len(idx) // 10)
    parts = {}
    for part, ids, rot in (("val", idx[:n_val], 1), ("train", idx[n_val:], n_rot)):
        V, lab = rotated_dataset(dequantize_V(data["Vo"][ids]), data["po_label"][ids], rot)
        with torch.no_grad():
            z = std_o(torch.from_numpy(encode(enc, V)))
        parts[part] = (z, torch.from_numpy(lab))
    log(f"push_obstacle: {len(idx) - n_val} labelled observations x {n_rot} rotations, {n_val} held out; "
        f"encoded in {time.time() - t0:.0f} s")
    torch.manual_seed(ctx.seed)
    reg = ObstacleRegressor()
    curve = Curve(d / "curve.csv", ["epoch", "train_loss", "val_error_deg", "seconds"])

    def on_epoch(epoch, loss, val):
        curve.add(epoch=epoch + 1, train_loss=loss, val_error_deg=val, seconds=round(time.time() - t0, 1))
        if (epoch + 1) % 5 == 0 or epoch + 1 == epochs:
            log(f"push_obstacle epoch {epoch + 1}/{epochs}: loss {loss:.4f}, held-out error {val:.1f} deg")

    z, th = parts["train"]
    train_regressor(reg, z, th, epochs, seed=ctx.seed, z_val=parts["val"][0], th_val=parts["val"][1],
                    on_epoch=on_epoch, log=log)
    curve.plot()
    err = angular_error_deg(reg, *parts["val"])
    secs = time.time() - t0
    save_checkpoint(final, {"regressor": reg.state_dict(), "metrics": {
        "labelled_observations": int(len(idx)), "rotations": n_rot, "epochs": epochs,
        "val_error_deg": round(err, 2), "seconds": round(secs, 1)}})
    log(f"push_obstacle: done, held-out error {err:.1f} deg, {secs:.0f} s -> {final}")
    return final
