"""Where the agent breaks: one randomised factor at a time, over its range and beyond.

Each point of a factor's grid is an evaluation (the same seeds at every point) on the neutral
profile (hardware.sim.randomize.neutral: the plain twin's physics, boxes, no noise, the camera
where the app believes it) with that one factor fixed at the point's value. Fingertip mode (the
paper's floating finger, seen through the rendered overhead camera) by default; arm mode is
the UR5e twin, its rod, its rendered wrist D415, the planner and the gate (the real cell's
physics: a lying roller rolls on from the rod). The plain twin of the same mode on the same
seeds is the reference line. Success rates carry 95 % Wilson intervals (tso_app.evaluation.table.wilson).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from tso_app.evaluation.table import wilson


class Factor(NamedTuple):
    name: str
    field: str  # hardware.sim.randomize.RandomizationRanges field
    values: tuple  # the grid, in ``unit``
    unit: str
    scale: float  # ``unit`` -> the field's SI unit
    eval_key: str | None  # its [randomize_eval] key (the range drawn for the Real-proxy row)
    what: str


FACTORS: tuple[Factor, ...] = (
    Factor("friction", "friction", (0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.4), "", 1.0, "friction",
           "sliding friction of objects, table and finger"),
    Factor("mass", "mass", (10, 20, 50, 100, 200, 400), "g", 1e-3, "mass_kg", "each object's mass"),
    Factor("finger_softness", "finger_timeconst", (0.004, 0.01, 0.02, 0.04, 0.08), "s", 1.0, "finger_timeconst_s",
           "finger contact time constant (solref)"),
    Factor("push_speed", "push_speed_scale", (0.8, 0.9, 1.0, 1.1, 1.2), "x", 1.0, "push_speed_scale",
           "finger speed / commanded push speed"),
    Factor("push_offset", "push_offset", (0, 1, 2, 4, 8), "mm", 1e-3, "push_offset_m",
           "finger path shifted sideways"),
    Factor("shape", "shapes", ("box", "cylinder", "capsule", "ellipsoid", "convex", "L", "T"), "", 1.0, "shapes",
           "every obstacle of one family (the target: one-part families, else a box)"),
    Factor("size", "size_scale", (0.8, 1.0, 1.3, 1.6, 2.0), "x", 1.0, "size_scale", "object size scale"),
    Factor("depth_noise", "depth_noise_scale", (0, 0.5, 1, 2, 4, 8), "x", 1.0, "depth_noise_scale",
           "D415 noise model scale"),
    Factor("lighting", "light_scale", (0.3, 0.5, 0.7, 1.0, 1.3, 1.6, 2.0), "x", 1.0, "light_scale",
           "scene light intensity"),
    Factor("calibration_mm", "camera_offset", (0, 1, 2, 4, 8, 16), "mm", 1e-3, "camera_offset_m",
           "true camera vs believed: translation"),
    Factor("calibration_deg", "camera_rotation", (0, 0.15, 0.3, 0.6, 1.2, 2.4), "deg", math.pi / 180, "camera_rotation_deg",
           "true camera vs believed: rotation"),
)
FACTOR_NAMES = tuple(f.name for f in FACTORS)


def factor(name: str) -> Factor:
    for f in FACTORS:
        if f.name == name:
            return f
    raise ValueError(f"unknown factor {name!r}; factors: {', '.join(FACTOR_NAMES)}")


def point_ranges(f: Factor, value):
    """The neutral profile with ``f`` fixed at ``value`` (in f.unit)."""
    from hardware.sim.randomize import neutral

    base = neutral(f"sweep {f.name}={value}{f.unit}")
    if f.field == "shapes":
        return base.with_values(shapes=(value,))
    if f.field == "friction":  # the finger's too (the neutral profile keeps the twin's rubber tip's)
        return base.with_values(friction=float(value), finger_friction=float(value))
    return base.with_values(**{f.field: float(value) * f.scale})


def point_result(value, entries: list[dict]) -> dict:
    from tso_app.runtime.app import summarize

    s = summarize(entries)
    wins = s["outcomes"].get("singulated", 0)
    return {"value": value, "episodes": s["episodes"], "successes": wins, "success_rate": s["success_rate"],
            "success_rate_95": list(wilson(wins, s["episodes"])), "mean_actions": s["mean_actions"],
            "outcomes": {k: v for k, v in s["outcomes"].items() if v}}


def eval_range(cfg, f: Factor):
    """What [randomize_eval] draws of this factor, in f.unit (the Real-proxy row's range)."""
    if f.eval_key is None:
        return None
    v = getattr(cfg.randomize_eval, f.eval_key)
    if f.field == "shapes":
        return list(v)
    unit = {"camera_rotation_deg": math.pi / 180}.get(f.eval_key, 1.0)  # the key's own unit -> SI
    return [float(x) * unit / f.scale for x in v]


def run_sweep(cfg, *, policy: str | None, env: str, episodes: int, seed: int, workers: int, factors,
              mode: str = "fingertip", log=print, on_point=None, on_run=None) -> dict:
    """Every point of every factor (a name list), N episodes each on seeds seed..seed+N-1, in
    ``mode`` (fingertip or arm). ``on_point(result)`` after every point; ``on_run(name, entries)``
    with each evaluation's episode entries ("plain", then "factor=value")."""
    from tso_app.evaluation.evaluate import EvalJob, evaluate

    def job(randomize):
        return EvalJob(cfg, env, seed, mode, policy, None, cfg.episode.max_steps, None, "tso", randomize)

    if mode not in ("fingertip", "arm"):
        raise ValueError(f"mode must be fingertip or arm, not {mode!r}")
    out = {"env": env, "episodes": episodes, "seed": seed, "mode": mode, "factors": {}}
    entries, desc, wall = evaluate(job("none"), episodes, workers)
    if on_run is not None:
        on_run("plain", entries)
    out["policy"] = desc.split(" (")[0]
    out["plain_twin"] = point_result("plain", entries) | {"wall_s": wall}
    log(f"sweep: plain twin ({mode} mode) {100 * out['plain_twin']['success_rate']:.1f} % ({wall:.0f} s)")
    for name in factors:
        f = factor(name)
        points: list[dict] = []
        out["factors"][f.name] = {"unit": f.unit, "what": f.what, "eval_range": eval_range(cfg, f), "points": points}
        for v in f.values:
            entries, _, wall = evaluate(job(point_ranges(f, v)), episodes, workers)
            if on_run is not None:
                on_run(f"{f.name}={v}", entries)
            p = point_result(v, entries) | {"wall_s": wall}
            points.append(p)
            log(f"sweep: {f.name} = {v}{f.unit}: {100 * p['success_rate']:.1f} % "
                f"({p['successes']}/{p['episodes']}, {wall:.0f} s)")
            if on_point is not None:
                on_point(out)
    return out


# --- leave one group out ---------------------------------------------------------------------
# The Real-proxy profile ([randomize_eval]) with one group of its factors back at the plain
# twin's values (hardware.sim.randomize.neutral) and every other factor still drawn: what each
# kind of real condition costs among all the others, which a one-factor sweep cannot show.
# "plain" (nothing drawn) and "all" (the Real-proxy profile itself) are the two references.
GROUPS: dict[str, tuple[str, ...]] = {
    "physics": ("friction", "finger_friction", "mass", "finger_timeconst", "finger_dampratio", "finger_impedance",
                "push_speed_scale", "push_offset"),
    "shapes": ("shapes", "size_scale"),
    "sensing": ("depth_noise_scale", "light_scale", "color_gain", "color_noise", "target_hue_offset"),
    "calibration": ("camera_offset", "camera_rotation", "focal_error", "principal_point_error"),
}
GROUP_WHAT = {"physics": "plain friction, mass, finger, push", "shapes": "boxes, plain sizes",
              "sensing": "no depth noise, plain light and colour", "calibration": "the camera where believed"}
LEAVE_OUT_RUNS = ("plain", "all", *GROUPS)


def leave_out_ranges(cfg, group: str):
    """[randomize_eval] with ``group``'s factors at the plain twin's values."""
    from hardware.sim.randomize import neutral
    from tso_app.cell import randomization

    if group not in GROUPS:
        raise ValueError(f"unknown group {group!r}; groups: {', '.join(GROUPS)}")
    base, plain = randomization(cfg, "eval"), neutral()
    return base.with_values(name=f"eval without {group}", **{k: getattr(plain, k) for k in GROUPS[group]})


def leave_out_label(name: str) -> str:
    return {"plain": "plain twin: nothing drawn", "all": "Real-proxy: everything drawn"}.get(
        name, f"all but {name}: {GROUP_WHAT.get(name, '')}")


def run_leave_one_out(cfg, *, policy: str | None, env: str, episodes: int, seed: int, workers: int, runs,
                      mode: str = "fingertip", log=print, on_point=None, on_run=None) -> dict:
    """Each of ``runs`` (names from LEAVE_OUT_RUNS) over the same N seeds in ``mode``;
    ``on_point`` and ``on_run`` as run_sweep's."""
    from tso_app.evaluation.evaluate import EvalJob, evaluate

    if mode not in ("fingertip", "arm"):
        raise ValueError(f"mode must be fingertip or arm, not {mode!r}")
    unknown = [r for r in runs if r not in LEAVE_OUT_RUNS]
    if unknown or not runs:
        raise ValueError(f"unknown run {unknown[0] if unknown else '(none)'!r}; runs: {', '.join(LEAVE_OUT_RUNS)}")
    out = {"kind": "leave_one_out", "env": env, "episodes": episodes, "seed": seed, "mode": mode, "runs": {}}
    for name in runs:
        randomize = {"plain": "none", "all": "eval"}.get(name) or leave_out_ranges(cfg, name)
        job = EvalJob(cfg, env, seed, mode, policy, None, cfg.episode.max_steps, None, "tso", randomize)
        entries, desc, wall = evaluate(job, episodes, workers)
        if on_run is not None:
            on_run(name, entries)
        out["policy"] = desc.split(" (")[0]
        p = point_result(name, entries) | {"wall_s": wall, "what": leave_out_label(name)}
        out["runs"][name] = p
        log(f"sweep: {name}: {100 * p['success_rate']:.1f} % ({p['successes']}/{p['episodes']}, {wall:.0f} s)")
        if on_point is not None:
            on_point(out)
    return out


def plot_leave_one_out(result: dict, png) -> None:
    """One bar a run: success (%) with its 95 % Wilson interval, the references first."""
    from PIL import Image, ImageDraw

    runs = result["runs"]
    title = (f"{result.get('policy', '')} on {result['env']}, {result.get('mode', 'fingertip')} mode, {result['episodes']} "
             f"episodes a run (seeds {result['seed']}..{result['seed'] + result['episodes'] - 1}); leave one group out of "
             f"--randomize eval; bars: 95 % Wilson")
    label_w, bar_w, row_h = 370, 520, 30
    width = max(label_w + bar_w + 90, int(ImageDraw.Draw(Image.new("RGB", (1, 1))).textlength(title)) + 20)
    img = Image.new("RGB", (width, 60 + row_h * len(runs) + 24), "white")
    d = ImageDraw.Draw(img)
    d.text((10, 6), title, fill="black")
    lo_pct = 50.0  # the axis starts at 50 %: every run of interest is above it

    def px(rate):
        return label_w + max(0.0, (100 * rate - lo_pct) / (100 - lo_pct)) * bar_w

    y0 = 34
    for g in (0.5, 0.6, 0.7, 0.8, 0.9, 1.0):
        d.line([(px(g), y0), (px(g), y0 + row_h * len(runs))], fill=(225, 225, 225))
        d.text((px(g) - 10, y0 + row_h * len(runs) + 4), f"{100 * g:.0f}%", fill="black")
    for i, (name, p) in enumerate(runs.items()):
        y = y0 + i * row_h
        d.text((10, y + 8), p.get("what") or leave_out_label(name), fill="black")
        colour = (120, 120, 120) if name in ("plain", "all") else (31, 119, 180)
        d.rectangle([px(0.5), y + 6, px(p["success_rate"]), y + row_h - 6], fill=colour)
        lo, hi = p["success_rate_95"]
        ym = y + row_h // 2
        d.line([(px(lo), ym), (px(hi), ym)], fill="black", width=2)
        d.text((px(1.0) + 8, y + 8), f"{100 * p['success_rate']:.1f} %", fill="black")
    img.save(png)


# --- the picture ---------------------------------------------------------------------------
_W, _H, _COLS = 380, 230, 3


def plot_sweep(result: dict, png) -> None:
    """One panel per factor: success (%) with 95 % Wilson bars against the grid's values (even
    spacing); filled dots inside the [randomize_eval] range, open ones outside; the plain twin's
    success as a dashed line."""
    from PIL import Image, ImageDraw

    names = list(result["factors"])
    cols = max(1, min(_COLS, len(names)))
    rows = max(1, math.ceil(len(names) / cols))
    plain = result.get("plain_twin", {}).get("success_rate")
    title = (f"{result.get('policy', '')} on {result['env']}, {result.get('mode', 'fingertip')} mode, {result['episodes']} "
             f"episodes per point (seeds {result['seed']}..{result['seed'] + result['episodes'] - 1}); bars: 95 % Wilson; "
             f"filled: inside --randomize eval's range; dashed: the plain twin "
             f"({'' if plain is None else f'{100 * plain:.0f} %'})")
    width = max(_W * cols, int(ImageDraw.Draw(Image.new("RGB", (1, 1))).textlength(title)) + 20)
    img = Image.new("RGB", (width, 34 + _H * rows), "white")
    d = ImageDraw.Draw(img)
    d.text((10, 6), title, fill="black")
    for i, name in enumerate(names):
        fr = result["factors"][name]
        x0, y0 = (i % cols) * _W, 34 + (i // cols) * _H
        box = (x0 + 42, y0 + 22, x0 + _W - 14, y0 + _H - 40)
        d.rectangle(box, outline=(150, 150, 150))
        d.text((x0 + 42, y0 + 6), f"{name}" + (f" ({fr['unit']})" if fr["unit"] else ""), fill="black")

        def py(rate):
            return box[3] - rate * (box[3] - box[1])

        for g in (0.0, 0.5, 1.0):
            d.line([(box[0], py(g)), (box[2], py(g))], fill=(225, 225, 225))
            d.text((x0 + 8, py(g) - 6), f"{100 * g:.0f}%", fill="black")
        if plain is not None:
            for xx in range(box[0], box[2], 8):
                d.line([(xx, py(plain)), (xx + 4, py(plain))], fill=(120, 120, 120))
        pts = fr["points"]
        n = len(pts)
        xs = [box[0] + (k + 0.5) * (box[2] - box[0]) / n for k in range(n)]
        inside = _inside(fr)
        d.line([(x, py(p["success_rate"])) for x, p in zip(xs, pts)], fill=(31, 119, 180), width=2)
        for x, p, ins in zip(xs, pts, inside):
            lo, hi = p["success_rate_95"]
            d.line([(x, py(lo)), (x, py(hi))], fill=(31, 119, 180), width=1)
            d.line([(x - 3, py(lo)), (x + 3, py(lo))], fill=(31, 119, 180))
            d.line([(x - 3, py(hi)), (x + 3, py(hi))], fill=(31, 119, 180))
            r = 4
            yy = py(p["success_rate"])
            d.ellipse([x - r, yy - r, x + r, yy + r], outline=(31, 119, 180), width=2,
                      fill=(31, 119, 180) if ins else "white")
            label = str(p["value"])
            d.text((x - 3 * len(label), box[3] + 6), label, fill="black")
    img.save(png)


def _inside(fr: dict) -> list[bool]:
    rng = fr.get("eval_range")
    if rng is None:
        return [False] * len(fr["points"])
    if rng and isinstance(rng[0], str):
        return [p["value"] in rng for p in fr["points"]]
    lo, hi = rng
    return [lo - 1e-9 <= float(p["value"]) <= hi + 1e-9 for p in fr["points"]]
