"""What every training stage needs, and the stages' log line.

``Context`` carries the FeatureSpec, the twin, the episode settings, the work folder and the
seed. Scene seeds of training never overlap the evaluation seeds (0, 1, ...): stage k of
training seed s uses scene seeds from ``1_000_000 * (1 + s) + 100_000 * k``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from policies.training.env import EpisodeSettings, SingulationEnv

# Default sizes, chosen to fit a few CPU-hours (the paper used ~10k episodes per RL stage): the
# episodes the shipped tso-env1 was trained with (its push-target stage ran to a 52-minute budget).
DATA_EPISODES = 600
DATA_STEPS_PER_EPISODE = 6
AE_EPOCHS = 12
PUSH_TARGET_EPISODES = 5745
PUSH_OBSTACLE_EPOCHS = 40
HIGH_LEVEL_EPISODES = 2500

SEED_OFFSETS = {"data": 0, "push_target": 1, "push_target_sym": 2, "high_level": 3, "sdqn": 4, "push_target_ft": 5}
FINE_TUNE_EPISODES = 1000  # push-target --fine-tune's default
SDQN_EPISODES = 2660  # sdqn-env1's (an 18-minute budget)


def log(msg: str) -> None:
    print(msg, flush=True)


@dataclass(kw_only=True)
class Context:
    spec: object  # policies.features.FeatureSpec
    twin: object  # hardware.sim.twin.Twin in fingertip mode
    episode: EpisodeSettings
    work: Path
    seed: int
    resume: bool = False
    log_every: int = 50
    max_seconds: float | None = None  # RL stages stop after the episode that passes this
    # How the data stage runs its shards elsewhere (policies.training.data.ShardMap; None:
    # here, one after another). The RL stages learn online, so they always run here.
    map_shards: object | None = None
    # Where the RL stages' episodes run, when not the floating finger on ``twin`` (a callable
    # giving a SingulationEnv: tso_app.cell.training's, the UR5e twin's arm and wrist camera).
    make_env_with: object | None = None
    mode: str = "fingertip"  # what the stages record of it ("fingertip" or "arm")

    @property
    def env(self) -> str:
        return self.episode.env

    @property
    def max_steps(self) -> int:
        return self.episode.max_steps

    @property
    def settle_time(self) -> float:
        return self.episode.settle_time

    @property
    def randomize(self):
        """What the stage records of the twin's randomisation: the profile's ranges
        (hardware.sim.randomize.RandomizationRanges.to_dict), or "none"."""
        r = getattr(self.twin.settings, "randomization", None)
        return "none" if r is None else r.to_dict()

    def scene_seed_base(self, stage: str) -> int:
        return 1_000_000 * (1 + self.seed) + 100_000 * SEED_OFFSETS[stage]

    def make_env(self) -> SingulationEnv:
        if self.make_env_with is not None:
            return self.make_env_with()
        return SingulationEnv(self.twin, self.spec, self.episode)

    def dir(self, stage: str) -> Path:
        d = Path(self.work) / stage
        d.mkdir(parents=True, exist_ok=True)
        return d


