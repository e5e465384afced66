"""The training stages in order, each in its own folder under the work directory.

What every stage needs (the FeatureSpec, the twin, episode settings, the work folder, the
seed) is the ``Context`` of ``policies.training.context``; the stages import that module,
never this one, so the arrows point one way: pipeline -> stages -> context.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from policies.training.context import (
    AE_EPOCHS,
    DATA_EPISODES,
    DATA_STEPS_PER_EPISODE,
    HIGH_LEVEL_EPISODES,
    PUSH_OBSTACLE_EPOCHS,
    FINE_TUNE_EPISODES,
    PUSH_TARGET_EPISODES,
    SDQN_EPISODES,
    Context,
    log,
)

__all__ = ["Context", "log", "run_stage", "run_all", "export", "export_fine_tuned", "evaluate_bundle", "evaluate_agent"]

def stage_data(ctx: Context, episodes: int | None = None) -> list[Path]:
    from policies.training.data import collect

    import json

    n = episodes or DATA_EPISODES
    log(f"data: {n} random push-target episodes (<= {DATA_STEPS_PER_EPISODE} steps) into {ctx.dir('data')}")
    record = ctx.dir("data") / "randomize.json"  # what the first shards were collected on
    if not record.exists():
        record.write_text(json.dumps(ctx.randomize, allow_nan=False))
    return collect(ctx.make_env(), ctx.dir("data"), n, seed_base=ctx.scene_seed_base("data"),
                   steps_per_episode=DATA_STEPS_PER_EPISODE, rng_seed=ctx.seed, log=log, map_shards=ctx.map_shards)


def run_stage(ctx: Context, stage: str, episodes: int | None = None, symmetric: bool = False,
              high_level_settings=None, from_bundle: Path | None = None, fine_tune: bool = False,
              critic_warmup: int | None = None, bc_weight: float = 0.0) -> None:
    if stage == "data":
        stage_data(ctx, episodes)
    elif stage == "ae":
        from policies.training import ae

        stage_data(ctx, None)
        ae.stage(ctx, epochs=episodes or AE_EPOCHS)
    elif stage == "push_target":
        from policies.training import push_target

        if fine_tune:
            if from_bundle is None:
                raise ValueError("fine-tuning push-target needs a bundle (from_bundle)")
            n = episodes or FINE_TUNE_EPISODES
            warm = push_target.FINE_TUNE_WARMUP if critic_warmup is None else critic_warmup
            settings = dataclasses.replace(push_target.FINE_TUNE, bc_weight=bc_weight)
            push_target.fine_tune_stage(ctx, n, from_bundle, critic_warmup=min(warm, n), settings=settings)
        else:
            push_target.stage(ctx, episodes or PUSH_TARGET_EPISODES, symmetric=symmetric)
    elif stage == "push_obstacle":
        from policies.training import push_obstacle

        push_obstacle.stage(ctx, epochs=episodes or PUSH_OBSTACLE_EPOCHS)
    elif stage == "sdqn":
        from policies.training import sdqn

        sdqn.stage(ctx, episodes or SDQN_EPISODES, from_bundle=from_bundle)
    elif stage == "high_level":
        from policies.training import high_level

        high_level.stage(ctx, episodes or HIGH_LEVEL_EPISODES, settings=high_level_settings, from_bundle=from_bundle,
                         fine_tune=fine_tune)
    else:
        raise ValueError(f"unknown stage {stage!r}")


def run_all(ctx: Context, bundle: Path, high_level_settings=None, agent_options: dict | None = None) -> None:
    for stage in ("ae", "push_target", "push_obstacle", "high_level"):
        ctx.resume = True  # every stage skips what is already done
        run_stage(ctx, stage, high_level_settings=high_level_settings)
    export(ctx, bundle, agent_options=agent_options)


def export(ctx: Context, bundle: Path, push_target_only: bool = False, symmetric: bool = False,
           agent_options: dict | None = None, from_bundle: Path | None = None, name: str | None = None) -> Path:
    from policies.training.export import export_from_work

    return export_from_work(ctx, bundle, push_target_only=push_target_only, symmetric=symmetric,
                            agent_options=agent_options, from_bundle=from_bundle, name=name)


def export_fine_tuned(ctx: Context, bundle: Path, from_bundle: Path, name: str | None = None) -> Path:
    from policies.training.export import export_fine_tuned_push_target

    return export_fine_tuned_push_target(ctx, bundle, from_bundle, name=name)


def evaluate_bundle(ctx: Context, bundle: Path, episodes: int, record: bool = False) -> dict:
    """Evaluate on scene seeds 0..episodes-1; with ``record`` the result goes into the bundle's
    manifest under metrics["eval_training_loop"]["<env>_seeds_0-<n-1>"] (weights untouched)."""
    import json

    from policies.bundle import load_agent, record_metrics
    from policies.training.evaluate import evaluate

    agent = load_agent(bundle, ctx.spec)
    res = evaluate(ctx.make_env(), agent, episodes, log=log, log_every=ctx.log_every)
    res["command"] = f"tso-app train evaluate --policy {bundle} --episodes {episodes}"
    print(json.dumps(res, allow_nan=False), file=sys.stdout, flush=True)
    if record:
        import json as _json

        m = _json.loads((Path(bundle) / "manifest.json").read_text()).get("metrics", {})
        runs = dict(m.get("eval_training_loop", {}))
        runs[f"{ctx.env}_seeds_0-{episodes - 1}"] = res
        record_metrics(bundle, "eval_training_loop", runs)
    return res


def evaluate_agent(ctx: Context, agent, episodes: int) -> dict:
    """Evaluate any agent (a baseline) on scene seeds 0..episodes-1 and print the JSON result."""
    import json

    from policies.training.evaluate import evaluate

    res = evaluate(ctx.make_env(), agent, episodes, log=log, log_every=ctx.log_every)
    print(json.dumps(res, allow_nan=False), file=sys.stdout, flush=True)
    return res
