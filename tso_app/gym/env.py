"""The twin in fingertip mode as a Gymnasium environment: a thin adapter over the training
environment ``policies.training.env.SingulationEnv``, so the scenes, the top view, the
finger, the rewards and the episode's end (the one outcome rule, ``policies.outcome``) are
exactly what ``tso-app train`` sees.

Observation, a ``Dict``:

- ``V_<primitive>`` for each registered primitive: the visual state its networks see
  (``Primitive.visual_state``; P x P float32 in [0, 1], P = [features] pooled_px);
- ``full_state``: the twin's exact state for an asymmetric critic
  (``policies.full_state``, FULL_STATE_DIM float32; unbounded: distances are scaled, not
  clipped);
- ``valid``: which primitives can change the scene (MultiBinary, registry order).

Action: ``tso_app.gym.actions`` (the primitive's index in registry order and its
parameters in [-1, 1], padded). An invalid primitive, or an action its primitive refuses (no
free start behind the target), moves nothing: it counts as an action, the reward is the
paper's -0.25 and ``info["invalid"]`` is True.

``terminated``: singulated, or a failure (fell, lost, a collision at the push start, refused
by the workspace check); ``truncated``: [episode] max_steps actions (the outcome rule's
timeout). After a failure there is no new observation: the last one is returned again (a
copy) with ``info["stale_observation"]`` True; it is never bootstrapped from.

``reset(seed=s)`` loads twin scene s (the scene ``tso-app eval --seed s`` starts with);
``reset()`` draws the next scene seed from ``np_random``; a scene whose target is hidden is
passed over for the next draw. ``info["scene_seed"]`` says which scene it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import gymnasium
import numpy as np
from gymnasium import spaces

from policies.full_state import FULL_STATE_DIM
from policies.mask import TargetNotVisible
from policies.primitives import REGISTRY
from policies.push import Invalid
from policies.training.env import SingulationEnv
from tso_app.gym.actions import ActionCodec

MAX_SCENE_DRAWS = 100  # scenes with a hidden target passed over before reset gives up
SEED_HIGH = 2**31 - 1


def load_app_config(config=None, overrides: Sequence[str] = ()):
    """The app config: an AppConfig as it is, else a config file (None: the packaged one),
    with ``overrides`` as ``--set`` takes them ("episode.max_steps=5")."""
    from tso_app.config import AppConfig, apply_overrides, load_config, parse_override

    cfg = config if isinstance(config, AppConfig) else load_config(None if config is None else Path(config))
    for text in overrides:
        cfg = apply_overrides(cfg, *parse_override(text))
    return cfg


class SingulationGymEnv(gymnasium.Env):
    """``gymnasium.make("tso/Env1-v0")`` (Env2, Env3 likewise): see the module docstring.

    ``config``: an AppConfig or a config file path (default: the packaged config.toml);
    ``overrides``: ``--set`` strings; ``render_mode``: None or "rgb_array" (the heightmap seen
    from above with the last push drawn on it)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, env: str = "env1", config=None, overrides: Sequence[str] = (),
                 render_mode: str | None = None) -> None:
        from tso_app.cell import episode_settings, feature_spec, make_twin

        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r}: choose None or one of {self.metadata['render_modes']}")
        cfg = load_app_config(config, overrides)
        self.feature_spec = feature_spec(cfg)
        self.core = SingulationEnv(make_twin(cfg, "fingertip", env), self.feature_spec, episode_settings(cfg, env))
        self.codec = ActionCodec(self.feature_spec)
        self.action_space = self.codec.space
        p = self.feature_spec.pooled_px
        visual = {f"V_{n}": spaces.Box(0.0, 1.0, (p, p), np.float32) for n in REGISTRY}
        self.observation_space = spaces.Dict(visual | {
            "full_state": spaces.Box(-np.inf, np.inf, (FULL_STATE_DIM,), np.float32),
            "valid": spaces.MultiBinary(len(REGISTRY)),
        })
        self.render_mode = render_mode
        self.scene_seed: int | None = None
        self._obs = None  # policies.features.Observation now
        self._full_state: np.ndarray | None = None
        self._push = None

    # ---- Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        scene = seed
        for _ in range(MAX_SCENE_DRAWS):
            if scene is None:
                scene = int(self.np_random.integers(0, SEED_HIGH))
            try:
                obs, fs = self.core.reset(scene)
                break
            except TargetNotVisible:
                scene = None
        else:
            raise RuntimeError(f"{MAX_SCENE_DRAWS} scenes in a row had the target hidden; check [features] "
                               "min_target_pixels and the scene generator")
        self.scene_seed, self._obs, self._full_state, self._push = scene, obs, fs, None
        return self._observation(), {"scene_seed": scene, "steps": 0}

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("step() before reset(): call reset() first")
        name, params = self.codec.decode(action)
        prim = REGISTRY[name]
        ok, why = prim.valid(self._obs, self.feature_spec)
        push = prim.push(self._obs, params, self.feature_spec) if ok else Invalid(name, why)
        r = self.core.step(push)
        stale = r.obs is None
        if not stale:
            self._obs, self._full_state = r.obs, r.full_state
        self._push = None if isinstance(push, Invalid) else push
        info = {
            "scene_seed": self.scene_seed, "steps": self.core.steps, "primitive": name, "params": params,
            "invalid": isinstance(push, Invalid), "invalid_reason": push.reason if isinstance(push, Invalid) else "",
            "outcome": r.info["outcome"] or "", "singulated": r.info["singulated"], "fell": r.info["fell"],
            "collision": r.info["collision"], "refused": r.info["refused"], "stale_observation": stale,
        }
        return self._observation(), float(r.reward), bool(r.terminal), bool(r.done and not r.terminal), info

    def render(self):
        if self.render_mode != "rgb_array" or self._obs is None:
            return None
        from tso_app.runtime.visualize import push_image

        return push_image(self._obs, self._push, f"scene {self.scene_seed} step {self.core.steps}")

    @property
    def observation(self):
        """The current ``policies.features.Observation`` (what the app's agents decide on)."""
        return self._obs

    # ---- helpers -------------------------------------------------------------------------
    def _observation(self) -> dict:
        """Fresh arrays every call (the caller keeps them)."""
        obs, spec = self._obs, self.feature_spec
        out = {f"V_{n}": np.array(p.visual_state(obs), dtype=np.float32) for n, p in REGISTRY.items()}
        out["full_state"] = np.array(self._full_state, dtype=np.float32)
        out["valid"] = np.array([bool(p.valid(obs, spec)[0]) for p in REGISTRY.values()], dtype=np.int8)
        return out
