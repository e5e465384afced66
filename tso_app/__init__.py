"""tso-app: total singulation by pushing (modular RL) on a UR5e + RealSense D415, and its
MuJoCo twin. The CLI is ``tso-app`` (:mod:`tso_app.cli`); the config schema is
:mod:`tso_app.config`."""

__version__ = "0.1.0"
