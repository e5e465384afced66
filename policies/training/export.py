"""Export the trained stages of a work folder as a policy bundle (policies.bundle).

Three kinds: the modular agent (its primitives' networks and the high level's Q-networks);
the push-target-only ablations (``push_target_only``); and a high level trained on top of
another bundle's primitives (``from_bundle``: the walls experiment), whose bundle carries that
bundle's encoder and policies with the new Q-networks.
"""

from __future__ import annotations

import json
from pathlib import Path

from policies.bundle import save_bundle
from policies.networks import QNet
from policies.primitives import REGISTRY
from policies.training.checkpoint import load_checkpoint
from hardware.sim.randomize import PLAIN_FINGER_FRICTION


def export_from_work(ctx, bundle: Path, push_target_only: bool = False, symmetric: bool = False,
                     dtype: str = "float16", agent_options: dict | None = None, from_bundle: Path | None = None,
                     name: str | None = None) -> Path:
    from policies.training.context import log
    from policies.training.high_level import load_primitives, primitives_from_bundle

    hl = None if push_target_only else load_checkpoint(ctx.dir("high_level") / "final.pt")
    if not push_target_only and hl is None:
        raise FileNotFoundError("the high_level stage has not finished")
    prim_names = ("push_target",) if push_target_only else tuple(hl.get("primitives", ("push_target", "push_obstacle")))
    if from_bundle is not None:
        prims = primitives_from_bundle(from_bundle, ctx.spec, prim_names)
        source = json.loads((Path(from_bundle) / "manifest.json").read_text())
        stages = {"primitives_from": {"bundle": str(from_bundle), "name": source.get("name"),
                                      "training": source.get("training", {}).get("stages", {})}}
    else:
        prims = load_primitives(ctx, symmetric=symmetric, prims=prim_names)
        stages = _work_stages(ctx, symmetric)
    # Only the networks the exported primitives use.
    used = {"encoder"} | {w.latent for w in prims.wiring.values()} | {w.policy for w in prims.wiring.values() if w.policy}
    nets = {k: v for k, v in prims.nets.items() if k in used}
    primitives = {}
    for p, w in prims.wiring.items():
        q_name = None
        if hl is not None:
            q = QNet(prims.enc.fc.out_features, len(REGISTRY[p].params), tuple(hl["hidden"]))
            q.load_state_dict(hl[f"q_{p}"])
            q_name = f"q_{p}"
            nets[q_name] = q
        primitives[p] = {"latent": w.latent, "policy": w.policy, "q": q_name}
    if hl is not None:
        stages["high_level"] = hl.get("metrics", {})
    kind = "push_target_only" if push_target_only else "tso"
    guard = float((hl or {}).get("metrics", {}).get("fall_guard", 0.0) or 0.0)
    agent_options = dict(agent_options or {})
    if guard > 0 and "push_target" in primitives:
        # The high level's values are those of the guarded push-target: the agent runs with it.
        agent_options.setdefault("fall_guard_margin", guard)
    training = {"env": ctx.env, "seed": ctx.seed, "mode": "fingertip",
                "timestep": float(ctx.twin.settings.timestep),
                "scene_timestep": float(ctx.twin.settings.generator.timestep), "settle_time": ctx.settle_time,
                "finger_friction": float(PLAIN_FINGER_FRICTION),  # the plain twin's fingertip at export
                "max_steps": ctx.max_steps, "critic": "symmetric (latent)" if symmetric else "asymmetric (full state)",
                "stages": stages, "randomize": trained_randomization(ctx, stages)}
    if name is None:
        name = f"tso-{ctx.env}" if not push_target_only else f"push-target-{'sym' if symmetric else 'asym'}-{ctx.env}"
    save_bundle(bundle, nets, ctx.spec, name=name, primitives=primitives, kind=kind, training=training, dtype=dtype,
                agent_options=agent_options)
    log(f"export: {kind} bundle ({', '.join(primitives)}) -> {bundle}")
    return Path(bundle)


def trained_randomization(ctx, stages: dict) -> dict:
    """The twin randomisation each stage trained on (its ranges, or "none"): the data
    collection's (which the autoencoder and push-obstacle learn from) and each RL stage's, as
    their records say; "unrecorded" for work from before stages recorded it."""
    out = {}
    record = Path(ctx.work) / "data" / "randomize.json"
    if "data" in stages:
        out["data"] = json.loads(record.read_text()) if record.is_file() else "unrecorded"
    for name, metrics in stages.items():
        if isinstance(metrics, dict) and name in ("push_target", "push_target_sym", "high_level", "sdqn"):
            out[name] = metrics.get("randomize", "unrecorded")
    return out


def _work_stages(ctx, symmetric: bool) -> dict:
    from policies.training.data import load_shards, shard_paths

    shards = shard_paths(ctx.dir("data"))
    data = load_shards(shards)
    stages = {"data": {"shards": len(shards), "observations": int(len(data["Vt"])),
                       "transitions": int(len(data["reward"])), "policy": "uniform random push-target"}}
    for stage in ("ae", "push_target_sym" if symmetric else "push_target", "push_obstacle"):
        ck = load_checkpoint(ctx.dir(stage) / ("ae_final.pt" if stage == "ae" else "final.pt"))
        stages[stage] = (ck or {}).get("metrics", {})
    return stages


def export_fine_tuned_push_target(ctx, bundle: Path, from_bundle: Path, name: str | None = None,
                                  dtype: str = "float16") -> Path:
    """A copy of ``from_bundle`` with its push-target actor replaced by the push_target_ft stage's
    (the encoder, standardisers, push-obstacle regressor, Q-networks and agent options are the
    bundle's own). The manifest keeps the bundle's training record and adds the fine-tune's
    (``stages.push_target_fine_tune``, its ranges under ``randomize``); its metrics start empty,
    since none of the bundle's measured figures holds for the new actor. Refuses a folder that
    already holds a bundle."""
    from policies.bundle import MANIFEST, BundleError, load_bundle
    from policies.networks import Actor
    from policies.training.context import log

    bundle = Path(bundle)
    if (bundle / MANIFEST).exists():
        raise FileExistsError(f"{bundle} already holds a bundle; export the fine-tuned one to a new folder")
    ft = load_checkpoint(ctx.dir("push_target_ft") / "final.pt")
    if ft is None:
        raise FileNotFoundError("the push_target_ft stage (push-target --fine-tune) has not finished")
    src = Path(ft["metrics"].get("from_bundle", ""))
    if src.resolve() != Path(from_bundle).resolve():
        raise BundleError(f"the push_target_ft stage fine-tuned {src}, not this bundle", file=from_bundle,
                          field="--from-bundle")
    b = load_bundle(from_bundle, ctx.spec)
    wiring = b.manifest["primitives"]["push_target"]
    actor = Actor(ft["x_dim"], tuple(ft["hidden"]), 2)
    actor.load_state_dict(ft["actor"])
    nets = dict(b.nets)
    nets[wiring["policy"]] = actor
    training = json.loads(json.dumps(b.manifest.get("training", {})))
    training.setdefault("stages", {})["push_target_fine_tune"] = ft["metrics"]
    training.setdefault("randomize", {})["push_target_fine_tune"] = ft["metrics"].get("randomize", "unrecorded")
    training["fine_tuned_from"] = {"bundle": str(from_bundle), "name": b.manifest.get("name"),
                                   "files": b.manifest.get("files", [])}
    save_bundle(bundle, nets, ctx.spec, name=name or f"{b.manifest.get('name', 'bundle')}-pt-ft",
                primitives=b.manifest["primitives"], kind=b.manifest.get("kind", "tso"), training=training,
                dtype=dtype, agent_options=b.manifest.get("agent_options", {}))
    log(f"export: {from_bundle} with the fine-tuned push-target actor -> {bundle}")
    return bundle
