"""Export the trained stages of a work folder as a policy bundle (policies.bundle)."""

from __future__ import annotations

from pathlib import Path

from policies.bundle import save_bundle
from policies.networks import QNet
from policies.training.checkpoint import load_checkpoint


def export_from_work(ctx, bundle: Path, push_target_only: bool = False, symmetric: bool = False,
                     dtype: str = "float16", agent_options: dict | None = None) -> Path:
    from policies.training.high_level import load_primitives
    from policies.training.context import log

    prims = load_primitives(ctx, symmetric=symmetric)
    nets = {"encoder": prims.enc, "std_push_target": prims.std_t, "actor": prims.actor}
    if not push_target_only:
        nets |= {"std_push_obstacle": prims.std_o, "regressor": prims.reg}
    from policies.training.data import load_shards, shard_paths

    shards = shard_paths(ctx.dir("data"))
    data = load_shards(shards)
    stages = {"data": {"shards": len(shards), "observations": int(len(data["Vt"])),
                       "transitions": int(len(data["reward"])), "policy": "uniform random push-target"}}
    for stage in ("ae", "push_target_sym" if symmetric else "push_target", "push_obstacle"):
        ck = load_checkpoint(ctx.dir(stage) / ("ae_final.pt" if stage == "ae" else "final.pt"))
        stages[stage] = ck.get("metrics", {})
    kind = "push_target_only" if push_target_only else "tso"
    if not push_target_only:
        hl = load_checkpoint(ctx.dir("high_level") / "final.pt")
        if hl is None:
            raise RuntimeError("the high_level stage has not finished")
        for p, adim in (("push_target", 2), ("push_obstacle", 1)):
            q = QNet(prims.enc.fc.out_features, adim, tuple(hl["hidden"]))
            q.load_state_dict(hl[f"q_{p}"])
            nets[f"q_{p}"] = q
        stages["high_level"] = hl.get("metrics", {})
    training = {"env": ctx.env, "seed": ctx.seed, "mode": "fingertip",
                "timestep": float(ctx.twin.settings.timestep), "settle_time": ctx.settle_time,
                "max_steps": ctx.max_steps, "critic": "symmetric (latent)" if symmetric else "asymmetric (full state)",
                "stages": stages}
    name = f"tso-{ctx.env}" if not push_target_only else f"push-target-{'sym' if symmetric else 'asym'}-{ctx.env}"
    primitives = {
        "push_target": {"latent": "std_push_target", "policy": "actor",
                        "q": None if push_target_only else "q_push_target"},
    }
    if not push_target_only:
        primitives["push_obstacle"] = {"latent": "std_push_obstacle", "policy": "regressor", "q": "q_push_obstacle"}
    save_bundle(bundle, nets, ctx.spec, name=name, primitives=primitives, kind=kind, training=training, dtype=dtype,
                agent_options=agent_options)
    log(f"export: {kind} bundle -> {bundle}")
    return Path(bundle)
