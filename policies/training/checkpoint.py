"""Checkpoints (atomic torch.save) and learning curves (CSV + a PNG drawn with PIL)."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import torch


def save_checkpoint(path: Path, obj: dict) -> None:
    """Write atomically, so an interruption never leaves a half-written checkpoint."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict | None:
    path = Path(path)
    if not path.exists():
        return None
    return torch.load(path, map_location="cpu", weights_only=False)


class Curve:
    """A CSV learning curve, appended row by row (flushed), truncated to ``keep_until`` on resume
    so rows after the checkpoint are not duplicated."""

    def __init__(self, path: Path, columns: list[str], keep_until: float | None = None, key: str | None = None):
        self.path = Path(path)
        self.columns = list(columns)
        rows = []
        if keep_until is not None and self.path.exists():
            with open(self.path, newline="") as f:
                for r in csv.DictReader(f):
                    if float(r[key or columns[0]]) <= keep_until:
                        rows.append(r)
        with open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns)
            w.writeheader()
            w.writerows(rows)

    def add(self, **row) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns).writerow({k: row.get(k, "") for k in self.columns})

    def rows(self) -> list[dict]:
        with open(self.path, newline="") as f:
            return list(csv.DictReader(f))

    def plot(self, png: Path | None = None, x: str | None = None, ys: list[str] | None = None,
             smooth: int = 1) -> Path:
        return plot_curves(self.rows(), png or self.path.with_suffix(".png"), x or self.columns[0],
                           ys or self.columns[1:], smooth=smooth, title=self.path.stem)


_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def _moving_average(v: list[float], k: int) -> list[float]:
    if k <= 1:
        return v
    out, acc, q = [], 0.0, []
    for a in v:
        q.append(a)
        acc += a
        if len(q) > k:
            acc -= q.pop(0)
        out.append(acc / len(q))
    return out


def plot_curves(rows: list[dict], png: Path, x: str, ys: list[str], smooth: int = 1, title: str = "") -> Path:
    """One panel per series (each with its own y range), drawn with PIL (no matplotlib)."""
    from PIL import Image, ImageDraw

    W, ph, pad = 640, 150, 40
    img = Image.new("RGB", (W, 24 + ph * max(1, len(ys))), "white")
    d = ImageDraw.Draw(img)
    d.text((pad, 4), f"{title} ({x}; moving average {smooth})" if smooth > 1 else f"{title} ({x})", fill="black")
    xs_all = [float(r[x]) for r in rows]
    for k, name in enumerate(ys):
        top = 24 + k * ph
        box = (pad, top + 16, W - 10, top + ph - 18)
        d.rectangle(box, outline=(160, 160, 160))
        pts = [(float(r[x]), float(r[name])) for r in rows if r.get(name) not in ("", None)
               and math.isfinite(float(r[name]))]
        d.text((pad, top + 2), name, fill=_COLOURS[k % len(_COLOURS)])
        if len(pts) < 2:
            continue
        xv = [p[0] for p in pts]
        yv = _moving_average([p[1] for p in pts], smooth)
        x0, x1 = min(xs_all), max(xs_all)
        y0, y1 = min(yv), max(yv)
        if y1 - y0 < 1e-12:
            y0, y1 = y0 - 1, y1 + 1
        d.text((2, box[1]), f"{y1:.3g}", fill="black")
        d.text((2, box[3] - 10), f"{y0:.3g}", fill="black")
        d.text((box[2] - 60, box[3] + 2), f"{x1:.0f}", fill="black")

        def px(a, b):
            return (box[0] + (a - x0) / max(x1 - x0, 1e-12) * (box[2] - box[0]),
                    box[3] - (b - y0) / (y1 - y0) * (box[3] - box[1]))

        d.line([px(a, b) for a, b in zip(xv, yv)], fill=_COLOURS[k % len(_COLOURS)], width=2)
    img.save(png)
    return Path(png)
