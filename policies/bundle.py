"""Policy bundles: a folder with ``manifest.json`` and one weight file per network.

Layout::

    tso-env1/
      manifest.json        format_version, name, kind, feature_spec (FeatureSpec.to_dict()),
                           primitives {name: {latent, policy, q}} (which networks serve which
                           registered primitive; policy / q may be null), agent_options
                           (LearnedAgent options, e.g. mask_unchanged_push_obstacle), networks
                           {name: {class, kwargs, file, dtype}}, files [{path, sha256, bytes}],
                           training {env, seed, stages...}, metrics {measured results}
      encoder.pt           torch.save of a state_dict (tensors only), one per network:
      std_push_target.pt   latent standardisers (mean / std buffers)
      std_push_obstacle.pt
      actor.pt             push-target actor
      regressor.pt         push-obstacle regressor
      q_push_target.pt     SplitDQN Q-networks (absent in push-target-only bundles)
      q_push_obstacle.pt

Weights are stored as float16 by default (``dtype``; the standardisers always as float32) and
loaded as float32; the bundle's networks ARE those stored values, so export -> load -> export
reproduces the files byte for byte and the loaded networks bit for bit.

Loading checks, in order: the manifest (present, JSON, format_version, the shape of each
section), the feature spec against the app's (a mismatch names the first differing field),
the primitives (registered, their networks present), every listed file (present, readable,
sha256), then each network (known class, its kwargs, its state_dict loads). Any failure raises
``BundleError``: ``str(e)`` is one line saying what is wrong; ``e.file`` and ``e.field`` (either
may be None) say where, so the app can print "FILE: FIELD: PROBLEM" (exit 2).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from policies import networks as N

# 2: "primitives" maps each primitive to its networks; walls left the feature spec (they are
# cell geometry), so a bundle trained without walls can run in a walled cell.
FORMAT_VERSION = 2
MANIFEST = "manifest.json"
MAX_MANIFEST_BYTES = 1 << 20

NETWORK_CLASSES = {
    "Encoder": N.Encoder,
    "Standardizer": N.Standardizer,
    "Actor": N.Actor,
    "ObstacleRegressor": N.ObstacleRegressor,
    "QNet": N.QNet,
    "DiscreteQNet": N.DiscreteQNet,
}
REQUIRED = ("encoder",)
# What a bundle is (export.py): the modular agent, its push-target-only ablation, the SDQN baseline.
KINDS = ("tso", "push_target_only", "sdqn")
# How weights may be stored (manifest networks.<name>.dtype); they are loaded as float32.
DTYPES = {"float16": torch.float16, "float32": torch.float32}
SECTIONS = ("format_version", "name", "kind", "feature_spec", "primitives", "agent_options", "networks", "files",
            "training", "metrics")
# The network classes each role may take, and what their shapes must be (_check_wiring).
POLICY_CLASSES = ("Actor", "ObstacleRegressor", "DiscreteQNet")
Q_CLASSES = ("QNet", "DiscreteQNet")
# Largest layer a bundle may ask for: a manifest cannot make the loader allocate gigabytes.
_MAX_WIDTH = 1 << 16

__all__ = ["BundleError", "Bundle", "save_bundle", "load_bundle", "load_agent", "record_metrics", "update_manifest", "FORMAT_VERSION"]


class BundleError(Exception):
    """A policy bundle we refuse. ``str()`` is one line (the problem); ``file`` / ``field`` say
    where (either may be None)."""

    def __init__(self, problem: str, file: str | Path | None = None, field: str | None = None):
        self.problem = " ".join(str(problem).split())
        self.file = None if file is None else str(file)
        self.field = field
        super().__init__(self.problem)

    def __str__(self) -> str:
        return self.problem

    def line(self) -> str:
        """FILE: FIELD: PROBLEM, for printing on its own."""
        return ": ".join(p for p in (self.file, self.field, self.problem) if p)


@dataclass
class Bundle:
    path: Path
    manifest: dict
    nets: dict  # name -> torch module (eval mode, float32)

    @property
    def name(self) -> str:
        return self.manifest.get("name", self.path.name)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def network_config(module: torch.nn.Module) -> tuple[str, dict]:
    """(class name, constructor kwargs) that rebuild ``module``'s shapes."""
    cls = type(module).__name__
    lin = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
    if isinstance(module, N.Encoder):
        chans = [m.out_channels for m in module.conv if isinstance(m, torch.nn.Conv2d)]
        return cls, {"image_px": module.feat_side * 16, "latent_dim": module.fc.out_features, "channels": chans}
    if isinstance(module, N.Standardizer):
        return cls, {"dim": int(module.mean.numel())}
    hidden = [m.out_features for m in lin[:-1]]
    if isinstance(module, N.Actor):
        return cls, {"n_in": lin[0].in_features, "hidden": hidden, "n_out": lin[-1].out_features}
    if isinstance(module, N.ObstacleRegressor):
        return cls, {"n_in": lin[0].in_features, "hidden": hidden}
    if isinstance(module, N.DiscreteQNet):
        return cls, {"latent_dim": lin[0].in_features, "bins": module.bins, "action_dim": module.action_dim,
                     "hidden": hidden}
    if isinstance(module, N.QNet):
        return cls, {"latent_dim": lin[0].in_features - module.action_dim, "action_dim": module.action_dim,
                     "hidden": hidden}
    raise TypeError(f"bundle: no config for network class {cls}")


def _tensor_bytes(state: dict) -> bytes:
    buf = io.BytesIO()
    torch.save(state, buf)
    return buf.getvalue()


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _write_manifest(folder: Path, manifest: dict) -> None:
    tmp = folder / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(_json_safe(manifest), indent=2, sort_keys=False, allow_nan=False) + "\n")
    os.replace(tmp, folder / MANIFEST)


def save_bundle(folder, nets: dict, spec, *, name: str, primitives: dict[str, dict], kind: str = "tso",
                training: dict | None = None, metrics: dict | None = None, dtype: str = "float16",
                agent_options: dict | None = None) -> Path:
    """Write ``nets`` (name -> torch module) and the manifest into ``folder`` (created; files of
    the same names replaced). ``primitives``: {primitive: {"latent": net, "policy": net or None,
    "q": net or None}}. Returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    missing = [k for k in REQUIRED if k not in nets]
    if missing:
        raise ValueError(f"save_bundle: networks {missing} are required")
    _check_primitives(primitives, set(nets), folder / MANIFEST)
    store = {"float16": torch.float16, "float32": torch.float32}[dtype]
    entries, files = {}, []
    for net_name, module in nets.items():
        cls, kwargs = network_config(module)
        dt = torch.float32 if cls == "Standardizer" else store
        state = {k: v.detach().to(dt).contiguous().clone() for k, v in module.state_dict().items()}
        fname = f"{net_name}.pt"
        data = _tensor_bytes(state)
        tmp = folder / (fname + ".tmp")
        tmp.write_bytes(data)
        os.replace(tmp, folder / fname)
        entries[net_name] = {"class": cls, "kwargs": kwargs, "file": fname, "dtype": str(dt).replace("torch.", "")}
        files.append({"path": fname, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)})
    manifest = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "kind": kind,
        "feature_spec": spec.to_dict(),
        "primitives": {k: dict(v) for k, v in primitives.items()},
        "agent_options": agent_options or {},
        "networks": entries,
        "files": files,
        "training": training or {},
        "metrics": metrics or {},
    }
    _write_manifest(folder, manifest)
    return folder


def update_manifest(folder, section: str, key: str, value) -> None:
    """Set manifest[section][key] = value ("metrics", "training" or "agent_options"; weights
    untouched)."""
    if section not in ("metrics", "training", "agent_options"):
        raise ValueError(f"update_manifest: section must be metrics or training, got {section!r}")
    folder = Path(folder)
    manifest = json.loads((folder / MANIFEST).read_text())
    manifest.setdefault(section, {})[key] = value
    _write_manifest(folder, manifest)


def record_metrics(folder, key: str, result: dict) -> None:
    """Add a measured result under manifest["metrics"][key] (weights untouched)."""
    update_manifest(folder, "metrics", key, result)


def _read_manifest(folder: Path) -> dict:
    mpath = folder / MANIFEST
    if not folder.is_dir():
        raise BundleError("no policy bundle folder here", file=folder)
    if not mpath.is_file():
        raise BundleError("manifest.json missing (not a policy bundle)", file=mpath)
    try:
        if mpath.stat().st_size > MAX_MANIFEST_BYTES:
            raise BundleError(f"larger than {MAX_MANIFEST_BYTES} bytes; not a manifest", file=mpath)
        manifest = json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise BundleError(f"not readable JSON ({type(e).__name__}: {_first_line(e)})", file=mpath) from None
    if not isinstance(manifest, dict):
        raise BundleError("must be a JSON object", file=mpath)
    fv = manifest.get("format_version")
    if fv != FORMAT_VERSION:
        hint = "; re-export it with tso-app train export" if isinstance(fv, int) and fv < FORMAT_VERSION else ""
        raise BundleError(f"format_version {fv!r} is not supported (this app reads {FORMAT_VERSION}){hint}",
                          file=mpath, field="format_version")
    for key, kind in (("feature_spec", dict), ("primitives", dict), ("networks", dict), ("files", list)):
        if not isinstance(manifest.get(key), kind):
            what = "an object" if kind is dict else "a list"
            raise BundleError(f"must be {what}, got {type(manifest.get(key)).__name__}", file=mpath, field=key)
    for key in ("agent_options", "training", "metrics"):
        if not isinstance(manifest.get(key, {}), dict):
            raise BundleError("must be an object", file=mpath, field=key)
    extra = [k for k in manifest if k not in SECTIONS]
    if extra:
        raise BundleError(f"unknown section {extra[0]!r}; a manifest has {', '.join(SECTIONS)}", file=mpath,
                          field=str(extra[0]))
    if not isinstance(manifest.get("name"), str) or not manifest["name"].strip():
        raise BundleError(f"must be a non-empty string, got {manifest.get('name')!r}", file=mpath, field="name")
    if manifest.get("kind") not in KINDS:
        raise BundleError(f"unknown bundle kind {manifest.get('kind')!r}; this app reads {', '.join(KINDS)}",
                          file=mpath, field="kind")
    return manifest


def _first_line(e: BaseException) -> str:
    return " ".join(str(e).split())[:200]


def _check_primitives(primitives, net_names: set[str], mpath: Path) -> None:
    """Each primitive registered, with its latent (and policy iff it has parameters) among
    the networks; Q-networks for all or none."""
    from policies.primitives import REGISTRY

    if not isinstance(primitives, dict) or not primitives:
        raise BundleError("must name at least one primitive", file=mpath, field="primitives")
    with_q = 0
    for name, entry in primitives.items():
        field = f"primitives.{name}"
        if name not in REGISTRY:
            raise BundleError(f"unknown primitive {name!r}; this app knows {', '.join(REGISTRY)}", file=mpath, field=field)
        if not isinstance(entry, dict) or set(entry) != {"latent", "policy", "q"}:
            raise BundleError("must be an object with keys latent, policy, q", file=mpath, field=field)
        for role in ("latent", "policy", "q"):
            net = entry[role]
            if net is None and role != "latent":
                continue
            if not isinstance(net, str) or net not in net_names:
                raise BundleError(f"{role} network {net!r} is not among the bundle's networks", file=mpath,
                                  field=f"{field}.{role}")
        has_params = bool(REGISTRY[name].params)
        if has_params != (entry["policy"] is not None):
            need = "needs a policy network" if has_params else "has no parameters, so no policy network"
            raise BundleError(need, file=mpath, field=f"{field}.policy")
        with_q += entry["q"] is not None
    if with_q not in (0, len(primitives)):
        raise BundleError("either every primitive has a Q-network (a high level) or none", file=mpath,
                          field="primitives")



def check_spec(manifest: dict, spec, mpath: Path) -> None:
    theirs = manifest["feature_spec"]
    ours = spec.to_dict()
    if not isinstance(theirs, dict):
        raise BundleError("feature_spec must be an object", file=mpath, field="feature_spec")
    for key in ours:
        if key not in theirs:
            raise BundleError(f"the bundle's feature spec has no {key} (the app's is {ours[key]!r})",
                              file=mpath, field=f"feature_spec.{key}")
        a, b = theirs[key], ours[key]
        same = a == b and isinstance(a, bool) == isinstance(b, bool)
        if not same:
            raise BundleError(f"the bundle was trained with {key} = {a!r} but the app uses {b!r}; "
                              "retrain, or set the app's config to match", file=mpath, field=f"feature_spec.{key}")
    extra = sorted(set(theirs) - set(ours))
    if extra:
        raise BundleError(f"the bundle's feature spec has fields this app does not know: {extra}",
                          file=mpath, field=f"feature_spec.{extra[0]}")


def load_bundle(folder, spec) -> Bundle:
    """Check and load a bundle against the app's FeatureSpec; raises BundleError."""
    folder = Path(folder)
    manifest = _read_manifest(folder)
    mpath = folder / MANIFEST
    check_spec(manifest, spec, mpath)
    missing = [k for k in REQUIRED if k not in manifest["networks"]]
    if missing:
        raise BundleError(f"networks {missing} missing", file=mpath, field="networks")
    _check_primitives(manifest["primitives"], set(manifest["networks"]), mpath)
    listed = {}
    for i, f in enumerate(manifest["files"]):
        if not isinstance(f, dict) or not isinstance(f.get("path"), str) or not isinstance(f.get("sha256"), str):
            raise BundleError("each file entry needs a path and a sha256 (strings)", file=mpath, field=f"files[{i}]")
        p = folder / f["path"]
        if Path(f["path"]).is_absolute() or ".." in Path(f["path"]).parts:
            raise BundleError("file paths must stay inside the bundle folder", file=mpath, field=f"files[{i}].path")
        if not p.is_file():
            raise BundleError("weight file listed in the manifest is missing", file=p, field=f"files[{i}]")
        try:
            digest = _sha256(p)
        except OSError as e:
            raise BundleError(f"cannot read the weight file ({e.strerror or e})", file=p, field=f"files[{i}]") from None
        if digest != f["sha256"]:
            raise BundleError("sha256 does not match the manifest (file changed or corrupted)", file=p,
                              field=f"files[{i}].sha256")
        listed[f["path"]] = p
    nets = {}
    for net_name, entry in manifest["networks"].items():
        field = f"networks.{net_name}"
        if not isinstance(entry, dict) or entry.get("class") not in NETWORK_CLASSES:
            raise BundleError(f"unknown network class {entry.get('class') if isinstance(entry, dict) else entry!r}; "
                              f"known: {sorted(NETWORK_CLASSES)}", file=mpath, field=field)
        p = listed.get(entry.get("file"))
        if p is None:
            raise BundleError(f"file {entry.get('file')!r} is not in the manifest's file list", file=mpath,
                              field=f"{field}.file")
        dtype = entry.get("dtype")
        if dtype not in DTYPES:
            raise BundleError(f"weight dtype {dtype!r} is not one this app loads ({', '.join(DTYPES)})", file=mpath,
                              field=f"{field}.dtype")
        kwargs = entry.get("kwargs", {})
        problem = _kwargs_problem(kwargs)
        if problem:
            raise BundleError(f"bad kwargs: {problem}", file=mpath, field=f"{field}.kwargs")
        try:
            module = NETWORK_CLASSES[entry["class"]](**kwargs)
        except Exception as e:  # torch refuses odd shapes with various types
            raise BundleError(f"bad kwargs for {entry['class']}: {_first_line(e)}", file=mpath,
                              field=f"{field}.kwargs") from None
        try:
            state = torch.load(p, map_location="cpu", weights_only=True)
            if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
                raise ValueError("not a state_dict (a dict of tensors)")
        except Exception as e:  # a broken or foreign file: say which, in one line
            raise BundleError(f"cannot load weights into {entry['class']}: {_state_dict_problem(e)}",
                              file=p, field=field) from None
        _check_tensors(state, dtype, p, field)
        try:
            module.load_state_dict({k: v.to(torch.float32) for k, v in state.items()}, strict=True)
        except Exception as e:  # missing keys, a shape that is not the manifest's kwargs
            raise BundleError(f"cannot load weights into {entry['class']}: {_state_dict_problem(e)}",
                              file=p, field=field) from None
        nets[net_name] = module.eval()
    _check_wiring(manifest, nets, spec, mpath)
    return Bundle(folder, manifest, nets)


def _check_tensors(state: dict, dtype: str, path: Path, field: str) -> None:
    """Every tensor stored as the manifest's dtype says, and every weight finite (a NaN or an
    inf would only show as a NaN decision, or a crash, on the robot)."""
    for key, v in state.items():
        if v.dtype != DTYPES[dtype]:
            raise BundleError(f"tensor {key} is stored as {str(v.dtype).replace('torch.', '')}, the manifest says "
                              f"{dtype}", file=path, field=f"{field}.dtype")
        bad = int((~torch.isfinite(v)).sum())
        if bad:
            raise BundleError(f"weights not finite: tensor {key} has {bad} NaN or inf value(s)", file=path, field=field)


def _check_wiring(manifest: dict, nets: dict, spec, mpath: Path) -> None:
    """The networks fit together as the agent calls them (policies.agents.learned): the
    encoder reads the spec's visual state; each primitive's standardiser has the encoder's
    latent size; its policy reads that latent (the push-target actor: plus 4 edge distances)
    and gives the primitive's parameters; its Q-network reads the latent and those parameters.
    A mismatch names the network's kwargs (else it is a crash at the first decision)."""
    from policies.primitives import REGISTRY

    def refuse(net_name, problem):
        raise BundleError(problem, file=mpath, field=f"networks.{net_name}.kwargs")

    enc = nets["encoder"]
    if not isinstance(enc, N.Encoder):
        raise BundleError(f"the encoder must be an Encoder, got {type(enc).__name__}", file=mpath,
                          field="networks.encoder.class")
    if enc.feat_side * 16 != spec.pooled_px:
        refuse("encoder", f"image_px {enc.feat_side * 16} is not the visual state's side ({spec.pooled_px} px, "
                          "[features] pooled_px)")
    latent = enc.fc.out_features
    for prim, entry in manifest["primitives"].items():
        dim = len(REGISTRY[prim].params)
        std = nets[entry["latent"]]
        if not isinstance(std, N.Standardizer):
            raise BundleError(f"the latent network must be a Standardizer, got {type(std).__name__}", file=mpath,
                              field=f"primitives.{prim}.latent")
        if std.mean.numel() != latent:
            refuse(entry["latent"], f"dim {std.mean.numel()} is not the encoder's latent_dim {latent}")
        for role, classes in (("policy", POLICY_CLASSES), ("q", Q_CLASSES)):
            if entry[role] is None:
                continue
            net = nets[entry[role]]
            cls = type(net).__name__
            if cls not in classes:
                raise BundleError(f"a {role} network must be one of {', '.join(classes)}, got {cls}", file=mpath,
                                  field=f"primitives.{prim}.{role}")
            _, kw = network_config(net)
            n_in = kw.get("n_in", kw.get("latent_dim"))
            want_in = latent + 4 if cls == "Actor" else latent
            n_out = {"Actor": kw.get("n_out"), "ObstacleRegressor": 1}.get(cls, kw.get("action_dim"))
            if n_in != want_in:
                refuse(entry[role], f"{prim}'s {role} reads {n_in} inputs; the encoder's latent makes {want_in}")
            if n_out != dim:
                refuse(entry[role], f"{prim} has {dim} parameter(s) but its {role} network's action has {n_out}")


def _kwargs_problem(kwargs) -> str:
    """Why a network's kwargs are refused before any module is built ("" if fine): an object
    of whole numbers (or lists of them) in [1, _MAX_WIDTH] (an action_dim may be 0: slide)."""
    if not isinstance(kwargs, dict):
        return f"must be an object, got {type(kwargs).__name__}"
    for k, v in kwargs.items():
        values = v if isinstance(v, list) else [v]
        if not values or not all(isinstance(x, int) and not isinstance(x, bool) for x in values):
            return f"{k} must be a whole number or a list of them, got {v!r}"
        low = 0 if k == "action_dim" else 1
        if any(not low <= x <= _MAX_WIDTH for x in values):
            return f"{k} must be between {low} and {_MAX_WIDTH}, got {v!r}"
    return ""


def _state_dict_problem(e: Exception) -> str:
    """One line from torch's load errors, which put the detail on later lines."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    if not lines:
        return type(e).__name__
    detail = next((ln for ln in lines[1:] if ln), "")
    head = lines[0].rstrip(":")
    text = f"{head}: {detail}" if detail and head.startswith("Error(s) in loading") else " ".join(lines)
    return f"{type(e).__name__}: {text}"[:300]


# A bundle's agent options (manifest "agent_options"): name -> (types, largest value or None).
AGENT_OPTIONS = {"mask_unchanged_push_obstacle": (bool, None), "fall_guard_margin": (float, 0.1),
                 "fallback_when_unusable": (bool, None), "roll_guard_per_radius": ((int, float), 100.0),
                 "push_target_q_bonus": ((int, float), 1.0), "fall_guard_chain": (bool, None),
                 "turn_after_blocked_push": (bool, None)}


def agent_options_problem(opts) -> str | None:
    """Why ``opts`` are not valid agent options (None if they are): an object of known names,
    booleans true/false, numbers finite and from 0 to their largest value (a bool is no number)."""
    ok = isinstance(opts, dict) and all(
        k in AGENT_OPTIONS and isinstance(v, AGENT_OPTIONS[k][0])
        and (AGENT_OPTIONS[k][1] is None or (not isinstance(v, bool) and math.isfinite(v) and 0.0 <= v <= AGENT_OPTIONS[k][1]))
        for k, v in opts.items())
    if ok:
        return None
    return (f"agent_options must be an object with mask_unchanged_push_obstacle (true/false), "
            f"fallback_when_unusable (true/false), fall_guard_margin (m, 0 to 0.1), fall_guard_chain (true/false), "
            f"turn_after_blocked_push (true/false), "
            f"roll_guard_per_radius (0 to 100) and push_target_q_bonus (0 to 1), got {opts!r}")


def load_agent(folder, spec, overrides: dict | None = None, overrides_from: str = "agent options"):
    """The modular agent of a bundle (policies.agents.learned.LearnedAgent); raises BundleError.
    ``overrides``: agent options over the manifest's own (checked alike; a bad one is named
    as ``overrides_from``)."""
    from policies.agents.learned import LearnedAgent, PrimitiveNets

    b = load_bundle(folder, spec)
    opts = b.manifest.get("agent_options", {}) or {}
    problem = agent_options_problem(opts)
    if problem:
        raise BundleError(problem, file=b.path / MANIFEST, field="agent_options")
    if overrides:
        problem = agent_options_problem(overrides)
        if problem:
            raise BundleError(problem, field=overrides_from)
        opts = {**opts, **overrides}
    margin, roll = opts.get("fall_guard_margin", 0.0), opts.get("roll_guard_per_radius", 0.0)
    prims = {k: PrimitiveNets(v["latent"], v["policy"], v["q"]) for k, v in b.manifest["primitives"].items()}
    return LearnedAgent(spec, b.nets, prims, name=b.name,
                        mask_unchanged_push_obstacle=bool(opts.get("mask_unchanged_push_obstacle", False)),
                        fall_guard=float(margin),
                        fallback=bool(opts.get("fallback_when_unusable", False)),
                        roll_per_radius=float(roll),
                        push_target_bonus=float(opts.get("push_target_q_bonus", 0.0)),
                        fall_guard_chain=bool(opts.get("fall_guard_chain", False)),
                        turn_after_blocked=bool(opts.get("turn_after_blocked_push", False)))
