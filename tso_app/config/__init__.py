"""The app's configuration wing: ``schema`` (the pydantic models, one per ``[section]`` of
``config.toml``), ``load`` (the file and ``--set`` overrides), ``messages`` (errors as one line).
Only ``tso_app.cell`` and the commands read it: nothing below the cell sees the schema."""

from tso_app.config.schema import *  # noqa: F401,F403
from tso_app.config.schema import AgentOptionsConfig, RANDOMIZE_KEYS  # noqa: F401
from tso_app.config.load import apply_overrides, default_config_path, load_config, parse_override, validate_config  # noqa: F401
from tso_app.config.messages import validation_error_to_bad_input  # noqa: F401

__all__ = [
    "AppConfig",
    "RobotConfig",
    "CameraConfig",
    "TableConfig",
    "CalibrationConfig",
    "FeaturesConfig",
    "PolicyConfig",
    "EpisodeConfig",
    "SafetyConfig",
    "MotionConfig",
    "SimConfig",
    "RandomizeConfig",
    "RunConfig",
    "default_config_path",
    "load_config",
    "apply_overrides",
    "parse_override",
    "validation_error_to_bad_input",
]
