from __future__ import annotations

import math
import re
import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from tso_app import cli
from tso_app.config import (
    AppConfig,
    RobotConfig,
    apply_overrides,
    default_config_path,
    load_config,
    parse_override,
    validate_config,
)
from tso_app.config.load import tomllib
from tso_app.errors import BadInput

from conftest import DEFAULT_CONFIG, REPO_ROOT


# ----------------------------------------------------------------------------- the default


def test_default_config_loads(cfg):
    assert isinstance(cfg, AppConfig)
    assert cfg.source == DEFAULT_CONFIG.resolve()
    assert cfg.robot.driver == "twin" and cfg.camera.driver == "realsense"  # --fake uses the twin for both
    assert cfg.episode.env == "env1"


def test_packaged_default_is_the_top_level_file():
    # One source of truth: the packaged default is (a link to / a copy of) config.toml.
    assert default_config_path().read_text() == DEFAULT_CONFIG.read_text()


def test_every_key_of_config_toml_is_in_the_schema_and_back():
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    assert list(data) == list(AppConfig.model_fields)
    for section, keys in data.items():
        model = AppConfig.model_fields[section].annotation
        assert list(keys) == list(model.model_fields), section


def test_radian_and_matrix_properties(cfg):
    assert cfg.robot.home_joints.shape == (6,)
    np.testing.assert_allclose(np.rad2deg(cfg.robot.home_joints), cfg.robot.home_joints_deg)
    assert cfg.safety.max_joint_speed == pytest.approx(math.radians(60.0))
    assert cfg.motion.ik_orientation_tolerance == pytest.approx(math.radians(1.0))
    lo, hi = cfg.safety.workspace_box
    assert np.all(lo < hi)
    K = cfg.camera.config_intrinsics.matrix()
    assert K[0, 0] == cfg.camera.fx and K[1, 2] == cfg.camera.cy

    T = cfg.table.T_base_table
    assert T.shape == (4, 4)
    np.testing.assert_allclose(T[:3, 3], [cfg.table.x, cfg.table.y, cfg.table.z])
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)  # yaw_deg = 0 by default
    turned = apply_overrides(cfg, "table.yaw_deg", 90.0).table.T_base_table
    np.testing.assert_allclose(turned[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(turned[3], [0, 0, 0, 1])


def test_hsv_ranges_for_inrange(cfg):
    (lo, hi), (lo2, hi2) = cfg.features.target_hsv_ranges
    assert lo.dtype == np.uint8 and list(hi2) == [179, 255, 255]


def test_models_are_frozen_and_overrides_validate(cfg):
    with pytest.raises(ValidationError):
        cfg.episode.max_steps = 3
    new = apply_overrides(cfg, *parse_override("episode.max_steps=3"))
    assert new.episode.max_steps == 3 and cfg.episode.max_steps == 15
    assert apply_overrides(cfg, *parse_override("robot.driver=ur5e")).robot.driver == "ur5e"
    joints = apply_overrides(cfg, *parse_override("robot.home_joints_deg=[0, -90, 90, -90, -90, 0]"))
    assert joints.robot.home_joints_deg == (0, -90, 90, -90, -90, 0)
    with pytest.raises(BadInput, match=r"^--set episode.max_steps: \[episode\] max_steps = 0: must be >= 1$"):
        apply_overrides(cfg, "episode.max_steps", 0)
    with pytest.raises(BadInput, match="unknown section 'nope'"):
        apply_overrides(cfg, "nope.x", 1)


def test_to_toml_round_trips(cfg):
    again = validate_config(tomllib.loads(cfg.to_toml()), "dump")
    assert again.model_dump() == cfg.model_dump()
    # Agent options set (an inline table; the options left unset are not written).
    with_options = apply_overrides(cfg, *parse_override("policy.agent_options={roll_guard_per_radius=25.0, "
                                                        "fallback_when_unusable=true}"))
    text = with_options.to_toml()
    assert "agent_options = {fallback_when_unusable = true, roll_guard_per_radius = 25.0}" in text
    assert validate_config(tomllib.loads(text), "dump").model_dump() == with_options.model_dump()


def test_sections_validate_on_their_own():
    with pytest.raises(ValidationError):
        RobotConfig(
            driver="twin", host="", connect_timeout_s=1.0, rtde_frequency_hz=500.0,
            home_joints_deg=(0, 0, 0), tool_rod_length=0.1, fingertip_radius=0.005,
        )


# ----------------------------------------------------------------------------- each error kind

ERROR_CASES = {
    # kind: (old text, new text, the one-line message, as a regex after "FILE")
    "toml_syntax": (
        "max_steps = 15", "max_steps = = 15",
        r":\d+:\d+: TOML syntax error: .+",
    ),
    "unknown_key": (
        "\nwidth = 1280", "\nwidht = 1280",
        r": \[camera\] widht: unknown key; allowed: driver, mount, serial, width, height, .*",
    ),
    "unknown_section": (
        "[sim]", "[simm]",
        r": \[simm\]: unknown section; allowed: robot, camera, .*",
    ),
    "wrong_type": (
        "crop_px = 256", 'crop_px = "256"',
        r': \[features\] crop_px = "256": must be a whole number.*',
    ),
    "wrong_type_bool": (
        "overhead_camera = true", "overhead_camera = 1",
        r": \[sim\] overhead_camera = 1: must be true or false",
    ),
    "out_of_range": (
        "table_clearance = 0.02", "table_clearance = -1",
        r": \[safety\] table_clearance = -1: must be >= 0",
    ),
    "watchdog_below_10_hz": (
        "watchdog_hz = 10.0", "watchdog_hz = 5.0",
        r": \[robot\] watchdog_hz = 5.0: must be >= 10",
    ),
    "watchdog_not_finite": (
        "watchdog_hz = 10.0", "watchdog_hz = nan",
        r": \[robot\] watchdog_hz = nan: .*finite.*",
    ),
    "bad_choice": (
        'env = "env1"', 'env = "env4"',
        r': \[episode\] env = "env4": must be one of "env1", "env2", "env3"',
    ),
    "list_length": (
        # The rest of the default's line becomes a comment, whatever the default joints are.
        "home_joints_deg = [", "home_joints_deg = [0.0, -100.0]  # [",
        r": \[robot\] home_joints_deg = \[0.0, -100.0\]: must have exactly 6 values \(got 2\)",
    ),
    "hsv_range": (
        "target_hsv_low = [0, 120, 70]", "target_hsv_low = [0, 300, 70]",
        r": \[features\] target_hsv_low\[1\] = 300: must be <= 255",
    ),
    "empty_box": (
        "workspace_max = [0.30, 0.30, 0.80]", "workspace_max = [0.30, -0.40, 0.80]",
        r": \[safety\] workspace_max = .*: must be > workspace_min = .* on every axis",
    ),
    "guard_at_the_limit": (
        "push_guard_force = 35.0", "push_guard_force = 50.0",
        r": \[safety\] push_guard_force = 50.0: must be < push_force_limit = 50.0: the guard ends a push before the "
        r"protective stop",
    ),
    "joint_range_reversed": (
        "joint_max_deg = [160.0, 360.0, 360.0, 360.0, 360.0, 90.0]",
        "joint_max_deg = [160.0, 360.0, 360.0, 360.0, 360.0, -280.0]",
        r": \[robot\] joint_max_deg = \[160.0, .*, -280.0\]: wrist_3 must be above joint_min_deg = -270, got -280",
    ),
    "joint_range_without_home": (
        "joint_min_deg = [-120.0,", "joint_min_deg = [10.0,",
        r": \[robot\] joint_min_deg = \[10.0, .*\]: shoulder_pan 10 leaves the home pose outside "
        r"\(home_joints_deg 7.3\)",
    ),
    "joint_range_beyond_the_ur5e": (
        "joint_max_deg = [160.0,", "joint_max_deg = [400.0,",
        r": \[robot\] joint_max_deg\[0\] = 400.0: must be <= 360",
    ),
    "payload_cog_length": (
        "payload_cog_m = [0.0, -0.028, 0.045]", "payload_cog_m = [0.0, 0.045]",
        r": \[robot\] payload_cog_m = \[0.0, 0.045\]: must have exactly 3 values \(got 2\)",
    ),
    "missing_key": (
        "\ntimeout_s = 2.0\n", "\n",
        r": missing 1 key that this version needs \(the packaged config.toml has them\): \[camera\] timeout_s = 2.0",
    ),
}


@pytest.mark.parametrize("kind", list(ERROR_CASES))
def test_each_error_is_one_line_naming_file_and_key(kind, config_file):
    old, new, pattern = ERROR_CASES[kind]
    path = config_file(old, new)
    with pytest.raises(BadInput) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    assert re.fullmatch(re.escape(str(path)) + pattern, message), message


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(BadInput, match=r"nope\.toml: config file not found$"):
        load_config(path)


def test_syntax_error_names_line_and_column(config_file):
    path = config_file('mode = "arm"', 'mode = "arm')
    line = next(i for i, t in enumerate(path.read_text().splitlines(), 1) if t.startswith('mode = "arm'))
    with pytest.raises(BadInput, match=rf"^{re.escape(str(path))}:{line}:\d+: TOML syntax error: "):
        load_config(path)


def test_several_problems_report_the_first_and_a_count(config_file, tmp_path):
    path = config_file("max_steps = 15", "max_steps = 0\nbogus = 1")
    with pytest.raises(BadInput, match=r"\[episode\] bogus: unknown key; .* \(and 1 more problem\)$"):
        load_config(path)


# ----------------------------------------------------------------------------- through the CLI

CLI_CASES = [
    ("max_steps = 15", "max_steps = = 15", "TOML syntax error"),
    ("\nwidth = 1280", "\nwidht = 1280", "[camera] widht: unknown key"),
    ("crop_px = 256", "crop_px = 256.5", "[features] crop_px = 256.5: must be a whole number"),
    ("table_clearance = 0.02", "table_clearance = -1", "[safety] table_clearance = -1: must be >= 0"),
    (None, None, "config file not found"),
]


@pytest.mark.parametrize("old,new,expected", CLI_CASES)
def test_cli_bad_config_exits_2_with_one_line(old, new, expected, config_file, tmp_path, capsys):
    path = config_file(old, new) if old else tmp_path / "missing.toml"
    rc = cli.main(["check", "--config", str(path)])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(str(path)) and expected in lines[0]
    assert "Traceback" not in captured.err + captured.out


def test_python_m_tso_app_bad_config(config_file):
    path = config_file("table_clearance = 0.02", "table_clearance = -1")
    proc = subprocess.run(
        [sys.executable, "-m", "tso_app", "sim", "--config", str(path)],
        capture_output=True, text=True, cwd=REPO_ROOT, timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"{path}: [safety] table_clearance = -1: must be >= 0"]
    assert "Traceback" not in proc.stderr


def test_config_paths_resolve_from_the_config_file_not_the_working_directory(tmp_path, monkeypatch):
    from pathlib import Path

    from tso_app.config import load_config

    repo_root = Path(__file__).resolve().parents[1]
    cfg = load_config(None)
    monkeypatch.chdir(tmp_path)
    # The packaged default names policies/exported/... relative to the installation root.
    p = cfg.resolve_path(cfg.policy.path)
    assert p == repo_root / "policies" / "exported" / "tso-env1"
    mine = tmp_path / "cell" / "my.toml"
    mine.parent.mkdir()
    mine.write_text(Path(cfg.source).read_text())
    assert load_config(mine).resolve_path(Path("cal.json")) == mine.parent.resolve() / "cal.json"
    assert cfg.resolve_path(Path("/abs/x")) == Path("/abs/x")


def test_the_configs_agent_options_are_the_bundles():
    """[policy] agent_options and a manifest's agent_options are two schemas of one set of
    options (policies.bundle.AGENT_OPTIONS): the same names, and the same largest values."""
    from policies.bundle import AGENT_OPTIONS
    from tso_app.config import AgentOptionsConfig

    fields = AgentOptionsConfig.model_fields
    assert set(fields) == set(AGENT_OPTIONS)
    for name, (_, top) in AGENT_OPTIONS.items():
        le = [m.le for m in fields[name].metadata if getattr(m, "le", None) is not None]
        assert le == ([] if top is None else [top]), name


def test_a_bad_joint_range_from_the_command_line_is_exit_2_naming_the_key(capsys, tmp_path):
    from tso_app.cli import main

    rc = main(["run", "--fake", "--episodes", "1", "--out", str(tmp_path / "r"),
               "--set", "robot.joint_max_deg=[160, 360, 360, 360, 360, -280]"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and not (tmp_path / "r").exists()
    assert err[0] == ("--set robot.joint_max_deg: [robot] joint_max_deg = [160, 360, 360, 360, 360, -280]: "
                      "wrist_3 must be above joint_min_deg = -270, got -280")
