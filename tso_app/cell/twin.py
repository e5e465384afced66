"""The twin from the config: its settings (plain or randomised), the training episode's
settings, a scene setting that refuses every scene turned into BadInput, and ``make_twin``.
"""

from __future__ import annotations

import numpy as np

from tso_app.config import AppConfig
from tso_app.errors import BadInput
from tso_app.cell.basics import overhead_calibration, true_arm_spec, true_cell_spec, twin_camera_settings

__all__ = [
    "RANDOMIZE", "randomization", "twin_settings", "GENERATOR_KEYS", "scene_generation_input",
    "episode_settings", "make_twin"
]


# --randomize: the plain twin, or one of the config's randomisation profiles.
RANDOMIZE = ("none", "train", "eval")


def randomization(cfg: AppConfig, profile="none"):
    """[randomize_<profile>] as hardware.sim.randomize.RandomizationRanges (SI units, radians),
    or None for "none" (the plain twin). A RandomizationRanges is taken as it is (a sweep's
    point, tso_app.evaluation.sweep)."""
    from hardware.sim.randomize import RandomizationRanges
    from tso_app.config import RANDOMIZE_KEYS

    if isinstance(profile, RandomizationRanges):
        return profile
    if profile not in RANDOMIZE:
        raise ValueError(f"unknown randomisation {profile!r}; choose one of {', '.join(RANDOMIZE)}")
    if profile == "none":
        return None
    section = getattr(cfg, f"randomize_{profile}")
    ranges = {field: tuple(float(v) * unit for v in getattr(section, key)) for key, (field, unit) in RANDOMIZE_KEYS.items()}
    return RandomizationRanges(name=profile, shapes=tuple(section.shapes), **ranges)


def twin_settings(cfg: AppConfig, mode: str | None = None, env: str | None = None, randomize="none"):
    """The twin for ``env``'s scenes in ``mode``; ``randomize``: "none" (the plain twin) or the
    profile each episode draws from ("train", "eval", or ranges: ``randomization``)."""
    from hardware.sim.scenes import GeneratorSettings
    from hardware.sim.twin import TwinSettings

    mode = mode or cfg.sim.mode
    return TwinSettings(
        cell=true_cell_spec(cfg, env=env),  # the twin is the truth: nominal unless [sim] sets offsets
        mode=mode,
        # Fingertip mode has its own step; scenes are generated at [sim] scene_timestep in either
        # mode, so a seed gives the same scene to both.
        timestep=cfg.sim.fingertip_timestep if mode == "fingertip" else cfg.sim.timestep,
        fingertip_radius=cfg.robot.fingertip_radius,
        arm_spec=true_arm_spec(cfg) if mode == "arm" else None,
        home_joints=cfg.robot.home_joints,
        overhead_camera=cfg.sim.overhead_camera,
        offscreen_size=(max(cfg.camera.width, 960), max(cfg.camera.height, 720)),
        generator=GeneratorSettings(
            timestep=cfg.sim.scene_timestep,
            hug_probability=cfg.sim.hug_probability,
            min_target_pixels=cfg.features.min_target_pixels,
            finger_radius=cfg.robot.fingertip_radius,
            d_sing=cfg.episode.d_sing,
        ),
        randomization=randomization(cfg, randomize),
    )


# The config key behind each GeneratorSettings field that can refuse a scene (twin_settings
# above sets them), and what a refusal by it means: a setting that refuses every scene is the
# person's input, not a bug.
GENERATOR_KEYS = {"min_target_pixels": ("features", "min_target_pixels", "the target never shows that many pixels"),
                  "d_sing": ("episode", "d_sing", "the target is already singulated at that distance")}


def scene_generation_input(cfg: AppConfig, error) -> BadInput | None:
    """The one-line BadInput (exit 2) for a hardware.sim.scenes.SceneGenerationError whose
    refusals point at a config setting, naming it; None when the draws' physics refused them."""
    if error.setting not in GENERATOR_KEYS:
        return None
    section, name, why = GENERATOR_KEYS[error.setting]
    value = getattr(getattr(cfg, section), name)
    return BadInput(f"no {error.env} scene can be drawn for seed {error.seed} with it ({why}: {error.refused} of "
                    f"{len(error.reasons)} attempts refused, the last: {error.reasons[-1]}); choose a value the "
                    f"twin's scenes can meet", file=cfg.origin(section, name), field=f"[{section}] {name}",
                    value=f"{value:g}" if isinstance(value, float) else str(value))


def episode_settings(cfg: AppConfig, env: str | None = None, randomize="none"):
    """A training episode (policies.training.env.EpisodeSettings) as the app's config has it.
    A randomised twin is observed through the paper's overhead camera (rendered, with the D415
    noise), as fingertip-mode evaluation observes it; the plain twin through its exact top view."""
    from policies.training.env import EpisodeSettings

    camera = pose = None
    if randomization(cfg, randomize) is not None:
        c = overhead_calibration(cfg)
        camera = twin_camera_settings(cfg, "overhead")
        pose = tuple(float(v) for v in (np.linalg.inv(c.T_base_table) @ c.T_base_camera).ravel())
    return EpisodeSettings(env=env or cfg.episode.env, max_steps=cfg.episode.max_steps,
                           settle_time=cfg.sim.settle_time, push_speed=cfg.motion.push_speed,
                           force_limit=cfg.safety.contact_force_limit, workspace_min=cfg.safety.workspace_min,
                           workspace_max=cfg.safety.workspace_max, camera=camera, camera_pose=pose)


def make_twin(cfg: AppConfig, mode: str | None = None, env: str | None = None, randomize="none"):
    """The twin cell for ``env``'s scenes (walled for Env-3) in ``mode``, plain or randomised.
    Its arm is moved by the twin driver, which has no controller whose kinematics the app
    could fit: [sim] dh_delta_* (an arm calibration) need the UR controller emulator (--rtde)."""
    from hardware.sim.twin import Twin
    if (mode or cfg.sim.mode) == "arm" and not cfg.sim.dh_deltas.is_zero:
        raise BadInput("the twin driver moves the nominal arm only: an arm calibration ([sim] dh_delta_*) needs the "
                       "UR controller emulator (run --fake --rtde), whose forward kinematics the app fits at connect; "
                       "set them to zeros here", file=cfg.origin("sim", "dh_delta_a_m"), field="[sim] dh_delta_*")
    return Twin(twin_settings(cfg, mode, env, randomize))
