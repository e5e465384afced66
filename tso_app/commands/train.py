"""``tso-app train``: train the modular agent on the twin (fingertip mode).

    tso-app train STAGE [--episodes N] [--out DIR] [--resume] [--seed S] [--symmetric]

Stages (paper, Section III and Appendix A), each resumable from its own folder under --out:

- ``data``           random push-target episodes: V of both primitives, full state, rewards
- ``ae``             the autoencoder (runs ``data`` first if it is not complete)
- ``push-target``    DDPG with the asymmetric critic (``--symmetric``: the no-asymmetry ablation,
                     its critic on the latent, in its own folder)
- ``push-obstacle``  regression of the scripted push-obstacle angle from the latent
- ``high-level``     SplitDQN over the two trained primitives
- ``export``         write the policy bundle (``--bundle DIR``; ``--push-target-only`` for the
                     ablation bundles)
- ``evaluate``       success rate of a bundle on seeds 0..N-1 (the training package's own loop)
- ``all``            data, ae, push-target, push-obstacle, high-level, export

The shipped policies/exported/tso-env1 came from (stage by stage, the work folder kept)::

    tso-app train ae --episodes 12                      # data: 600 random episodes first
    tso-app train push-target --episodes 3000           # (ran as 1500, then --resume to 3000)
    tso-app train push-obstacle --episodes 40
    tso-app train high-level --episodes 1000 --gamma 0.9 --tau 0.01 --double-dqn
    tso-app train export --mask-unchanged-push-obstacle

--episodes overrides the stage's episode count (data: collection episodes; ae: training
epochs; push-obstacle: training epochs). A line is printed every --log-every episodes; learning
curves go to CSV and PNG in the stage's folder. The learning code lives in policies.training;
this command only builds the FeatureSpec and the twin from the config.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from tso_app.errors import BadInput

if TYPE_CHECKING:
    from tso_app.config import AppConfig

STAGES = ("data", "ae", "push-target", "push-obstacle", "high-level", "export", "evaluate", "all")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("stage", choices=STAGES, help="what to train")
    parser.add_argument("--episodes", type=int, default=None, metavar="N", help="episodes (or epochs) of the stage")
    parser.add_argument("--out", default="train_work", metavar="DIR", help="work folder (checkpoints, logs, data)")
    parser.add_argument("--resume", action="store_true", help="continue from the stage's last checkpoint")
    parser.add_argument("--seed", type=int, default=0, help="training seed (scene seeds do not overlap eval seeds)")
    parser.add_argument("--env", default=None, help="scene generator (default: the config's episode.env)")
    parser.add_argument("--symmetric", action="store_true", help="push-target: critic on the latent (ablation)")
    parser.add_argument("--push-target-only", action="store_true", help="export: no high level (ablation bundle)")
    parser.add_argument("--bundle", default=None, metavar="DIR", help="export: bundle folder "
                        "(default policies/exported/tso-<env>)")
    parser.add_argument("--policy", default=None, metavar="DIR", help="evaluate: bundle folder")
    parser.add_argument("--baseline", default=None, metavar="NAME", help="evaluate: a baseline agent instead")
    parser.add_argument("--record", action="store_true", help="evaluate: write the result into the bundle's manifest")
    parser.add_argument("--log-every", type=int, default=50, metavar="N", help="print a line every N episodes")
    parser.add_argument("--max-minutes", type=float, default=None, metavar="M",
                        help="RL stages: stop (checkpointed, finalised) after the episode that passes M minutes")
    parser.add_argument("--gamma", type=float, default=0.99, help="high-level: discount (paper 0.99)")
    parser.add_argument("--tau", type=float, default=0.005, help="high-level: soft target update rate")
    parser.add_argument("--double-dqn", action="store_true", help="high-level: Double-DQN bootstrap target")
    parser.add_argument("--mask-unchanged-push-obstacle", action="store_true",
                        help="export / all: the agent masks a push-obstacle right after one that changed nothing")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")


def run(args: argparse.Namespace, cfg: "AppConfig") -> int:
    import torch

    from policies.training import pipeline
    from tso_app.cell import feature_spec, make_twin

    torch.set_num_threads(max(1, args.threads))
    env = args.env or cfg.episode.env
    if env not in ("env1", "env2", "env3"):
        raise BadInput(f"unknown env {env!r}; choose env1, env2 or env3", field="--env")
    if args.episodes is not None and args.episodes < 1:
        raise BadInput("must be >= 1", field="--episodes", value=args.episodes)
    spec = feature_spec(cfg, env)
    twin = make_twin(cfg, "fingertip")
    ctx = pipeline.Context(
        spec=spec, twin=twin, env=env, work=Path(args.out), seed=args.seed, resume=args.resume,
        max_steps=cfg.episode.max_steps, settle_time=cfg.sim.settle_time,
        push_speed=cfg.motion.push_speed, force_limit=cfg.safety.contact_force_limit,
        log_every=args.log_every,
        max_seconds=None if args.max_minutes is None else 60.0 * args.max_minutes,
    )
    stage = args.stage.replace("-", "_")
    options = {"mask_unchanged_push_obstacle": True} if args.mask_unchanged_push_obstacle else {}
    if stage == "export":
        bundle = Path(args.bundle or f"policies/exported/tso-{env}")
        pipeline.export(ctx, bundle, push_target_only=args.push_target_only, symmetric=args.symmetric,
                        agent_options=options)
        return 0
    if stage == "evaluate" and args.baseline:
        from policies.agents import BASELINES

        if args.baseline not in BASELINES:
            raise BadInput(f"unknown baseline {args.baseline!r}; choose one of {', '.join(BASELINES)}",
                           field="--baseline")
        pipeline.evaluate_agent(ctx, BASELINES[args.baseline](spec, args.seed), args.episodes or 100)
        return 0
    if stage == "evaluate":
        if not args.policy:
            raise BadInput("evaluate needs --policy DIR (or --baseline NAME)", field="--policy")
        from policies.bundle import BundleError

        try:
            pipeline.evaluate_bundle(ctx, Path(args.policy), args.episodes or 100, record=args.record)
        except BundleError as e:
            raise BadInput(str(e), file=e.file or args.policy, field=e.field) from None
        return 0
    from policies.training.high_level import SplitDQNSettings

    hl = SplitDQNSettings(gamma=args.gamma, double=args.double_dqn, tau=args.tau)
    if stage == "all":
        pipeline.run_all(ctx, Path(args.bundle or f"policies/exported/tso-{env}"), high_level_settings=hl,
                         agent_options=options)
        return 0
    pipeline.run_stage(ctx, stage, episodes=args.episodes, symmetric=args.symmetric, high_level_settings=hl)
    return 0
