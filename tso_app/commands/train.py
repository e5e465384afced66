"""``tso-app train``: train the modular agent on the twin (fingertip mode).

    tso-app train STAGE [--episodes N] [--out DIR] [--resume] [--seed S] [--symmetric]

Stages (paper, Section III and Appendix A), each resumable from its own folder under --out:

- ``data``           random push-target episodes: V of both primitives, full state, rewards
- ``ae``             the autoencoder (runs ``data`` first if it is not complete)
- ``push-target``    DDPG with the asymmetric critic (``--symmetric``: the no-asymmetry ablation,
                     its critic on the latent, in its own folder; ``--fine-tune --from-bundle B``:
                     B's actor fine-tuned, a fresh critic first, in push_target_ft; export it with
                     ``export --fine-tune --from-bundle B --bundle NEW``)
- ``push-obstacle``  regression of the scripted push-obstacle angle from the latent
- ``high-level``     SplitDQN over the trained primitives (slide too in a walled cell, e.g. on
                     Env-1's primitives with ``--env env3 --from-bundle policies/exported/tso-env1``)
- ``sdqn``           the discrete baseline: SplitDQN over 16 push directions per primitive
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

``--randomize train`` (or eval) trains on the randomised twin: every episode drawn from the
profile, observed through the rendered overhead camera with the D415 noise model; each stage
records the ranges it trained on, and export puts them in the bundle's manifest
(``training.randomize``, per stage).

--episodes overrides the stage's episode count (data: collection episodes; ae: training
epochs; push-obstacle: training epochs). A line is printed every --log-every episodes; learning
curves go to CSV and PNG in the stage's folder. The learning code lives in policies.training;
this command only builds the FeatureSpec and the twin from the config.

``--backend ray`` runs the data stage's shards as Ray tasks (tso_app.evaluation.ray_backend), each on a
twin of its own; every shard is seeded by itself, so the files are the same bytes as a local
collection's. The RL stages (DDPG, SplitDQN) learn online, one episode after another, and run
here whatever the backend.
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

from tso_app.commands import number, positive, seed
from tso_app.errors import BadInput

if TYPE_CHECKING:
    from tso_app.config import AppConfig

STAGES = ("data", "ae", "push-target", "push-obstacle", "high-level", "sdqn", "export", "evaluate", "all")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("stage", choices=STAGES, help="what to train")
    parser.add_argument("--episodes", type=positive, default=None, metavar="N", help="episodes (or epochs) of the stage")
    parser.add_argument("--out", default="train_work", metavar="DIR", help="work folder (checkpoints, logs, data)")
    parser.add_argument("--resume", action="store_true", help="continue from the stage's last checkpoint")
    parser.add_argument("--seed", type=seed, default=0, help="training seed (scene seeds do not overlap eval seeds)")
    parser.add_argument("--env", choices=("env1", "env2", "env3"), default=None,
                        help="scene generator (default: the config's episode.env)")
    parser.add_argument("--symmetric", action="store_true", help="push-target: critic on the latent (ablation)")
    parser.add_argument("--push-target-only", action="store_true", help="export: no high level (ablation bundle)")
    parser.add_argument("--sdqn", action="store_true", help="export: the SDQN bundle (after the sdqn stage)")
    parser.add_argument("--bundle", default=None, metavar="DIR", help="export: bundle folder "
                        "(default policies/exported/tso-<env>)")
    parser.add_argument("--from-bundle", default=None, metavar="DIR",
                        help="high-level / export: train the high level on this bundle's primitives (e.g. the Env-1 "
                        "bundle in Env-3's walled cell, with slide as a third head)")
    parser.add_argument("--name", default=None, help="export: the bundle's name (default from the env and kind)")
    parser.add_argument("--policy", default=None, metavar="DIR", help="evaluate: bundle folder")
    parser.add_argument("--baseline", default=None, metavar="NAME", help="evaluate: a baseline agent instead")
    parser.add_argument("--record", action="store_true", help="evaluate: write the result into the bundle's manifest")
    parser.add_argument("--log-every", type=positive, default=50, metavar="N", help="print a line every N episodes")
    parser.add_argument("--max-minutes", type=number(0.0, 1e6, low_open=True), default=None, metavar="M",
                        help="RL stages: stop (checkpointed, finalised) after the episode that passes M minutes")
    # The defaults are the shipped bundles' settings, so `train all` gives their chain.
    parser.add_argument("--gamma", type=number(0.0, 1.0), default=0.9,
                        help="high-level: discount (default 0.9, the shipped bundles'; the paper's 0.99)")
    parser.add_argument("--tau", type=number(0.0, 1.0, low_open=True), default=0.01,
                        help="high-level: soft target update rate (default 0.01)")
    parser.add_argument("--fine-tune", action="store_true",
                        help="with --from-bundle: high-level starts from the bundle's Q-networks, epsilon from 0.2, "
                        "instead of learning the high level afresh; push-target fine-tunes the bundle's actor (a "
                        "fresh critic first, --critic-warmup); export --fine-tune writes the bundle with the "
                        "fine-tuned actor (e.g. with --randomize train)")
    parser.add_argument("--critic-warmup", type=positive, default=None, metavar="N",
                        help="push-target --fine-tune: episodes in which only the fresh critic learns, the bundle's "
                        "actor frozen (default 150)")
    parser.add_argument("--bc-weight", type=number(0.0, 100.0), default=0.0, metavar="W",
                        help="push-target --fine-tune: the actor loss adds W * |a - a_start|^2, holding the policy "
                        "near the bundle's while the young critic learns (default 0 = plain DDPG)")
    parser.add_argument("--mode", choices=("fingertip", "arm"), default="fingertip",
                        help="push-target --fine-tune: where its episodes run: the floating finger (default), or the "
                        "UR5e twin's arm with its wrist camera, as eval --mode arm runs them (about 6 times slower "
                        "per episode)")
    parser.add_argument("--double-dqn", action=argparse.BooleanOptionalAction, default=True,
                        help="high-level: Double-DQN bootstrap target (default on)")
    parser.add_argument("--fall-guard", type=number(0.0, 0.1), default=0.04, metavar="M",
                        help="high-level / all: train with the agent's fall guard (m; a push-target that would leave "
                        "the target within M of a table edge is shortened; default 0.04, 0 = off); export gives the bundle the same margin")
    parser.add_argument("--mask-unchanged-push-obstacle", action=argparse.BooleanOptionalAction, default=True,
                        help="export / all: the agent masks a push-obstacle right after one that changed nothing "
                        "(default on)")
    parser.add_argument("--roll-guard", type=number(0.0, 100.0), default=0.0, metavar="K",
                        help="export / all: the agent's roll guard (policies.rolling): a target that looks like a lying "
                        "cylinder is taken to roll on K radii across its axis after a push-target, and the fall guard "
                        "checks where it stops (default 0 = off; tso-env1 ships with 25, see docs/results.md)")
    parser.add_argument("--push-target-q-bonus", type=number(0.0, 1.0), default=0.0, metavar="B",
                        help="export / all: the agent's push-target Q bonus (agent option push_target_q_bonus): the "
                        "high level takes another primitive only when its Q-value beats push-target's by more than B "
                        "(default 0 = off)")
    parser.add_argument("--fall-guard-chain", action="store_true",
                        help="export / all: the fall guard's chain rule (agent option fall_guard_chain): it counts the "
                        "obstacles the finger shoves into the target, and refuses a push it cannot make safe by "
                        "shortening (default off; tso-env1, tso-env2 and tso-walls-3 ship with it, see docs/results.md)")
    parser.add_argument("--threads", type=positive, default=1, help="torch CPU threads")
    from tso_app.commands.run import add_randomize

    add_randomize(parser)
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="the data stage's shards (also when ae or all collect first): local, one after "
                        "another (default), or on Ray (RAY_ADDRESS, else a local Ray; the same files)")
    parser.add_argument("--workers", type=positive, default=None,
                        help="with --backend ray: shards in flight (default: the cluster's CPUs)")


def export_agent_options(args: argparse.Namespace) -> dict:
    """The agent options export and all give the bundle (manifest "agent_options", besides the
    fall guard's margin, which the high level's settings carry)."""
    options = {"mask_unchanged_push_obstacle": True} if args.mask_unchanged_push_obstacle else {}
    if args.roll_guard > 0:
        options["roll_guard_per_radius"] = float(args.roll_guard)
    if args.push_target_q_bonus > 0:
        options["push_target_q_bonus"] = float(args.push_target_q_bonus)
    if args.fall_guard_chain:
        options["fall_guard_chain"] = True
    return options


def run(args: argparse.Namespace, cfg: "AppConfig") -> int:
    import torch

    from policies.training import pipeline
    from tso_app.cell import episode_settings, feature_spec, make_twin

    torch.set_num_threads(args.threads)
    map_shards = _shard_map(args)
    env = args.env or cfg.episode.env
    from tso_app.runtime.outputs import check_output

    work = check_output(args.out, "--out", folder=True)  # an existing work folder is resumed from
    if args.bundle is not None and args.stage in ("export", "all"):
        check_output(args.bundle, "--bundle", folder=True)
    if args.stage == "export" or args.resume:
        if not work.is_dir() or not any(work.iterdir()):
            what = "export" if args.stage == "export" else "--resume"
            raise BadInput(f"{what} needs a work folder with trained stages, and this one is empty or missing "
                           "(train first, e.g. tso-app train all)", field=f"--out {work}")
    stage = args.stage.replace("-", "_")
    from_bundle = None
    if args.from_bundle:
        from_bundle = Path(args.from_bundle)
        if not (from_bundle / "manifest.json").is_file():
            raise BadInput("no policy bundle here (manifest.json missing)", file=from_bundle, field="--from-bundle")
        if stage not in ("high_level", "sdqn", "export", "push_target"):
            raise BadInput("is for the high-level and sdqn stages and their export, and push-target with --fine-tune",
                           field="--from-bundle")
        if stage == "push_target" and not args.fine_tune:
            raise BadInput("push-target takes a bundle only to fine-tune its actor (add --fine-tune)",
                           field="--from-bundle")
    if args.fine_tune and (stage not in ("high_level", "push_target", "export") or from_bundle is None):
        raise BadInput("is for the high-level and push-target stages and export, with --from-bundle DIR",
                       field="--fine-tune")
    if args.critic_warmup is not None and not (stage == "push_target" and args.fine_tune):
        raise BadInput("is for push-target --fine-tune", field="--critic-warmup")
    if args.bc_weight > 0 and not (stage == "push_target" and args.fine_tune):
        raise BadInput("is for push-target --fine-tune", field="--bc-weight")
    if args.mode == "arm" and not (stage == "push_target" and args.fine_tune):
        raise BadInput("is for push-target --fine-tune (the other stages train in fingertip mode)", field="--mode")
    spec = feature_spec(cfg)
    episode = episode_settings(cfg, env, args.randomize)
    session = make_env_with = None
    if args.mode == "arm":
        from tso_app.cell.training import arm_env, arm_session

        session = arm_session(cfg, env, args.randomize)
        twin = session.twin
        make_env_with = partial(arm_env, session, spec, episode)
    else:
        twin = make_twin(cfg, "fingertip", env, args.randomize)
    ctx = pipeline.Context(spec=spec, twin=twin, episode=episode, work=work, seed=args.seed,
                           resume=args.resume, log_every=args.log_every,
                           max_seconds=None if args.max_minutes is None else 60.0 * args.max_minutes,
                           map_shards=map_shards, make_env_with=make_env_with, mode=args.mode)
    try:
        return _run_stage(args, ctx, stage, env, work, spec, from_bundle)
    finally:
        if session is not None:
            session.close()


def _run_stage(args: argparse.Namespace, ctx, stage: str, env: str, work: Path, spec, from_bundle) -> int:
    from policies.bundle import BundleError
    from policies.training import pipeline

    options = export_agent_options(args)
    if stage == "export":
        bundle = Path(args.bundle or f"policies/exported/tso-{env}")
        try:
            if args.fine_tune:
                if args.bundle is None:
                    raise BadInput("export --fine-tune needs --bundle DIR (a new folder for the fine-tuned bundle)",
                                   field="--bundle")
                pipeline.export_fine_tuned(ctx, bundle, from_bundle, name=args.name)
            elif args.sdqn:
                from policies.training import sdqn

                sdqn.export(ctx, Path(args.bundle or f"policies/exported/sdqn-{env}"), from_bundle=from_bundle)
            else:
                pipeline.export(ctx, bundle, push_target_only=args.push_target_only, symmetric=args.symmetric,
                                agent_options=options, from_bundle=from_bundle, name=args.name)
        except FileNotFoundError as e:
            raise BadInput(f"export: {e}", field=f"--out {work}") from None
        except FileExistsError as e:
            raise BadInput(f"export: {e}", file=bundle, field="--bundle") from None
        except BundleError as e:
            raise BadInput(str(e), file=e.file or from_bundle, field=e.field) from None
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
        try:
            pipeline.evaluate_bundle(ctx, Path(args.policy), args.episodes or 100, record=args.record)
        except BundleError as e:
            raise BadInput(str(e), file=e.file or args.policy, field=e.field) from None
        return 0
    from policies.training.high_level import SplitDQNSettings

    hl = SplitDQNSettings(gamma=args.gamma, double=args.double_dqn, tau=args.tau, fall_guard=args.fall_guard)
    if stage == "all":
        pipeline.run_all(ctx, Path(args.bundle or f"policies/exported/tso-{env}"), high_level_settings=hl,
                         agent_options=options)
        return 0
    if stage == "push_target" and args.fine_tune:
        from policies.training.context import FINE_TUNE_EPISODES

        episodes = args.episodes or FINE_TUNE_EPISODES
        if args.critic_warmup is not None and args.critic_warmup > episodes:
            raise BadInput(f"is more than the {episodes} episodes", field="--critic-warmup")
    try:
        pipeline.run_stage(ctx, stage, episodes=args.episodes, symmetric=args.symmetric, high_level_settings=hl,
                           from_bundle=from_bundle, fine_tune=args.fine_tune, critic_warmup=args.critic_warmup,
                           bc_weight=args.bc_weight)
    except BundleError as e:
        raise BadInput(str(e), file=e.file or from_bundle, field=e.field) from None
    return 0


def _shard_map(args: argparse.Namespace):
    """The data stage's ShardMap for --backend (None: local), checked before any work."""
    if args.backend == "local":
        if args.workers is not None:
            raise BadInput("needs --backend ray (the local data stage runs one shard after another)",
                           field="--workers")
        return None
    import functools

    from tso_app.evaluation.ray_backend import map_tasks, require_ray, warn_stderr

    require_ray()
    return functools.partial(map_tasks, workers=args.workers, warn=warn_stderr)
