"""tso-app: total singulation by pushing (modular RL) on a UR5e + RealSense D415, and its
MuJoCo twin. The CLI is ``tso-app`` (:mod:`tso_app.cli`); the config schema is
:mod:`tso_app.config`. With gymnasium installed, the twin is ``gymnasium.make("tso/Env1-v0")``
(Env2, Env3; :mod:`tso_app.gym`), registered when gymnasium is imported."""

__version__ = "0.1.0"


def _register_gym_envs() -> None:
    import tso_app.gym  # noqa: F401  (registers on import)


def _hook() -> None:
    from tso_app._lazy import after_import

    after_import("gymnasium", _register_gym_envs)


_hook()
