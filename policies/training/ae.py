"""Autoencoder stage (paper, Appendix A-A): Adam, batch 32, on the collected V of both
primitives with rotation augmentation (a random one of 16 rotations about the target centre
per sample). Afterwards the latent standardisers are fitted (REFERENCE: mean / std on the
training latents), one per primitive, and every collected observation is encoded once
(``latents.npz``) for the later stages.

Loss: binary cross-entropy on the decoder's logits, not the paper's MSE: with MSE after the
sigmoid the decoder collapsed here (on these sparse V, mostly table = 0) to a saturated constant
output within ~50 updates at lr 1e-4 and 1e-3 (vanishing sigmoid gradient); BCE does not
saturate that way. The reconstruction MSE is still what is reported.

Checkpoint after every epoch (``ae_ckpt.pt``); ``ae_final.pt`` holds the trained encoder,
decoder and standardisers.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch

from policies.networks import Autoencoder, Standardizer
from policies.training.checkpoint import Curve, load_checkpoint, save_checkpoint
from policies.training.data import dequantize_V, load_shards, shard_paths
from policies.visual_state import rotate_about_center

N_ROTATIONS = 16


def augment(V: np.ndarray, rng: np.random.Generator, n_rot: int = N_ROTATIONS) -> np.ndarray:
    """Each image rotated by a random multiple of 2 pi / n_rot about its centre pixel."""
    out = np.empty_like(V)
    ks = rng.integers(0, n_rot, len(V))
    for i, (v, k) in enumerate(zip(V, ks)):
        out[i] = v if k == 0 else rotate_about_center(v, 2 * math.pi * k / n_rot)
    return out


def train_autoencoder(ae: Autoencoder, V: np.ndarray, V_val: np.ndarray, epochs: int, *, lr: float = 1e-3,
                      batch: int = 32, seed: int = 0, start_epoch: int = 0, opt_state=None,
                      on_epoch=None, max_batches: int | None = None, log=print) -> list[float]:
    """Train in place; returns the mean training loss of each epoch. ``on_epoch(epoch, ae, opt,
    train_loss, val_loss)`` is called after each (checkpointing)."""
    opt = torch.optim.Adam(ae.parameters(), lr=lr)
    if opt_state is not None:
        opt.load_state_dict(opt_state)
    losses = []
    for epoch in range(start_epoch, epochs):
        rng = np.random.default_rng([seed, epoch])
        order = rng.permutation(len(V))
        t0, tot, n = time.time(), 0.0, 0
        ae.train()
        for b in range(0, len(order), batch):
            if max_batches is not None and n >= max_batches:
                break
            x = torch.from_numpy(augment(V[order[b:b + batch]], rng))[:, None]
            loss = torch.nn.functional.binary_cross_entropy_with_logits(ae.logits(x), x)
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += loss.item()
            n += 1
        train_loss = tot / max(n, 1)
        val_loss = reconstruction_loss(ae, V_val) if len(V_val) else float("nan")
        losses.append(train_loss)
        log(f"ae epoch {epoch + 1}/{epochs}: train bce {train_loss:.5f}, val mse {val_loss:.5f}, "
            f"{time.time() - t0:.0f} s")
        if on_epoch is not None:
            on_epoch(epoch, ae, opt, train_loss, val_loss)
    return losses


@torch.no_grad()
def reconstruction_loss(ae: Autoencoder, V: np.ndarray, batch: int = 128) -> float:
    ae.eval()
    tot = 0.0
    for b in range(0, len(V), batch):
        x = torch.from_numpy(V[b:b + batch])[:, None]
        tot += float(torch.sum((ae(x) - x) ** 2)) / x[0].numel()
    return tot / len(V)


@torch.no_grad()
def encode(encoder, V: np.ndarray, batch: int = 256) -> np.ndarray:
    encoder.eval()
    out = [encoder(torch.from_numpy(np.ascontiguousarray(V[b:b + batch], np.float32))[:, None]).numpy()
           for b in range(0, len(V), batch)]
    return np.concatenate(out) if out else np.zeros((0, encoder.fc.out_features), np.float32)


def stage(ctx, epochs: int) -> Path:
    from policies.training.context import log

    d = ctx.dir("ae")
    final = d / "ae_final.pt"
    if final.exists() and ctx.resume:
        log(f"ae: done already ({final})")
        return final
    data = load_shards(shard_paths(ctx.dir("data")))
    Vt, Vo = dequantize_V(data["Vt"]), dequantize_V(data["Vo"])
    V = np.concatenate([Vt, Vo])
    rng = np.random.default_rng(ctx.seed)
    perm = rng.permutation(len(V))
    n_val = max(1, len(V) // 20)
    V_val, V_train = V[perm[:n_val]], V[perm[n_val:]]
    log(f"ae: {len(V_train)} training V ({len(Vt)} push-target + {len(Vo)} push-obstacle, less {n_val} held out), "
        f"{epochs} epochs, {N_ROTATIONS} rotations")
    torch.manual_seed(ctx.seed)
    ae = Autoencoder(image_px=ctx.spec.pooled_px)
    ck_path = d / "ae_ckpt.pt"
    ck = load_checkpoint(ck_path) if ctx.resume else None
    start, opt_state = 0, None
    if ck is not None:
        ae.load_state_dict(ck["model"])
        start, opt_state = ck["epoch"] + 1, ck["opt"]
        log(f"ae: resuming after epoch {start}")
    curve = Curve(d / "ae_curve.csv", ["epoch", "train_bce", "val_mse", "seconds"],
                  keep_until=start if ck is not None else None)
    t_start = time.time() - (ck["seconds"] if ck is not None else 0.0)

    def on_epoch(epoch, model, opt, tl, vl):
        secs = time.time() - t_start
        curve.add(epoch=epoch + 1, train_bce=tl, val_mse=vl, seconds=round(secs, 1))
        save_checkpoint(ck_path, {"model": model.state_dict(), "opt": opt.state_dict(), "epoch": epoch,
                                  "seconds": secs})
        curve.plot()

    train_autoencoder(ae, V_train, V_val, epochs, seed=ctx.seed, start_epoch=start, opt_state=opt_state,
                      on_epoch=on_epoch, log=log)
    zt, zo = encode(ae.encoder, Vt), encode(ae.encoder, Vo)
    std_t = Standardizer().fit(torch.from_numpy(zt))
    std_o = Standardizer().fit(torch.from_numpy(zo[data["po_valid"]] if data["po_valid"].any() else zo))
    np.savez(d / "latents.npz", zt=zt, zo=zo)
    val = reconstruction_loss(ae, V_val)
    secs = time.time() - t_start
    save_checkpoint(final, {"encoder": ae.encoder.state_dict(), "decoder": ae.decoder.state_dict(),
                            "std_push_target": std_t.state_dict(), "std_push_obstacle": std_o.state_dict(),
                            "metrics": {"val_mse": val, "train_V": int(len(V_train)), "epochs": epochs,
                                        "seconds": round(secs, 1)}})
    log(f"ae: done, val mse {val:.5f}, {secs:.0f} s -> {final}")
    return final


def load_ae(ctx):
    """(encoder, std_push_target, std_push_obstacle) from the finished ae stage."""
    from policies.networks import Encoder

    ck = load_checkpoint(ctx.dir("ae") / "ae_final.pt")
    if ck is None:
        raise RuntimeError("the ae stage has not finished (run tso-app train ae)")
    enc = Encoder(image_px=ctx.spec.pooled_px)
    enc.load_state_dict(ck["encoder"])
    std_t, std_o = Standardizer(), Standardizer()
    std_t.load_state_dict(ck["std_push_target"])
    std_o.load_state_dict(ck["std_push_obstacle"])
    return enc.eval(), std_t, std_o
