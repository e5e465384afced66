"""The training stages in order, each in its own folder under the work directory.

``Context`` carries what every stage needs (the FeatureSpec, the Twin, episode settings, the
work folder, the seed). Scene seeds of training never overlap the evaluation seeds (0, 1, ...):
stage k of training seed s uses scene seeds from ``1_000_000 * (1 + s) + 100_000 * k``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from policies.training.env import SingulationEnv

# Default sizes, chosen to fit a few CPU-hours (the paper used ~10k episodes per RL stage).
DATA_EPISODES = 600
DATA_STEPS_PER_EPISODE = 6
AE_EPOCHS = 12
PUSH_TARGET_EPISODES = 3000
PUSH_OBSTACLE_EPOCHS = 40
HIGH_LEVEL_EPISODES = 1000

SEED_OFFSETS = {"data": 0, "push_target": 1, "push_target_sym": 2, "high_level": 3}


def log(msg: str) -> None:
    print(msg, flush=True)


@dataclass
class Context:
    spec: object
    twin: object
    env: str = "env1"
    work: Path = Path("train_work")
    seed: int = 0
    resume: bool = False
    max_steps: int = 15
    settle_time: float = 0.5
    push_speed: float = 0.1
    force_limit: float = 12.0
    log_every: int = 50
    max_seconds: float | None = None  # RL stages stop after the episode that passes this

    def scene_seed_base(self, stage: str) -> int:
        return 1_000_000 * (1 + self.seed) + 100_000 * SEED_OFFSETS[stage]

    def make_env(self) -> SingulationEnv:
        return SingulationEnv(self.twin, self.spec, self.env, self.max_steps, self.settle_time,
                              self.push_speed, self.force_limit)

    def dir(self, stage: str) -> Path:
        d = Path(self.work) / stage
        d.mkdir(parents=True, exist_ok=True)
        return d


def stage_data(ctx: Context, episodes: int | None = None) -> list[Path]:
    from policies.training.data import collect

    n = episodes or DATA_EPISODES
    log(f"data: {n} random push-target episodes (<= {DATA_STEPS_PER_EPISODE} steps) into {ctx.dir('data')}")
    return collect(ctx.make_env(), ctx.dir("data"), n, seed_base=ctx.scene_seed_base("data"),
                   steps_per_episode=DATA_STEPS_PER_EPISODE, rng_seed=ctx.seed, log=log)


def run_stage(ctx: Context, stage: str, episodes: int | None = None, symmetric: bool = False,
              high_level_settings=None) -> None:
    if stage == "data":
        stage_data(ctx, episodes)
    elif stage == "ae":
        from policies.training import ae

        stage_data(ctx, None)
        ae.stage(ctx, epochs=episodes or AE_EPOCHS)
    elif stage == "push_target":
        from policies.training import push_target

        push_target.stage(ctx, episodes or PUSH_TARGET_EPISODES, symmetric=symmetric)
    elif stage == "push_obstacle":
        from policies.training import push_obstacle

        push_obstacle.stage(ctx, epochs=episodes or PUSH_OBSTACLE_EPOCHS)
    elif stage == "high_level":
        from policies.training import high_level

        high_level.stage(ctx, episodes or HIGH_LEVEL_EPISODES, settings=high_level_settings)
    else:
        raise ValueError(f"unknown stage {stage!r}")


def run_all(ctx: Context, bundle: Path, high_level_settings=None, agent_options: dict | None = None) -> None:
    for stage in ("ae", "push_target", "push_obstacle", "high_level"):
        ctx.resume = True  # every stage skips what is already done
        run_stage(ctx, stage, high_level_settings=high_level_settings)
    export(ctx, bundle, agent_options=agent_options)


def export(ctx: Context, bundle: Path, push_target_only: bool = False, symmetric: bool = False,
           agent_options: dict | None = None) -> Path:
    from policies.training.export import export_from_work

    return export_from_work(ctx, bundle, push_target_only=push_target_only, symmetric=symmetric,
                            agent_options=agent_options)


def evaluate_bundle(ctx: Context, bundle: Path, episodes: int, record: bool = False) -> dict:
    """Evaluate on scene seeds 0..episodes-1; with ``record`` the result goes into the bundle's
    manifest under metrics["eval_training_loop"]["<env>_seeds_0-<n-1>"] (weights untouched)."""
    import json

    from policies.bundle import load_agent, record_metrics
    from policies.training.evaluate import evaluate

    agent = load_agent(bundle, ctx.spec)
    res = evaluate(ctx.make_env(), agent, episodes, log=log, log_every=ctx.log_every)
    res["command"] = f"tso-app train evaluate --policy {bundle} --episodes {episodes}"
    print(json.dumps(res), file=sys.stdout, flush=True)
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
    print(json.dumps(res), file=sys.stdout, flush=True)
    return res
