"""No value a person can type may switch a safety check off, crash the app or hang it: each
case of issue 5/9 section 3 ends in exit 2 with one line naming where the problem is."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from tso_app.cli import main

# --set cases that used to pass, crash or hang (every one must be refused at load, exit 2).
BAD_SETTINGS = {
    "workspace_min_nan": ("safety.workspace_min=[nan,nan,nan]", "[safety] workspace_min"),
    "workspace_max_nan": ("safety.workspace_max=[nan,0.3,0.8]", "[safety] workspace_max"),
    "table_y_nan": ("table.y=nan", "[table] y"),
    "force_limit_inf": ("safety.contact_force_limit=inf", "[safety] contact_force_limit"),
    "joint_acc_inf": ("safety.max_joint_acc_deg_s2=inf", "[safety] max_joint_acc_deg_s2"),
    "joint_speed_nan": ("safety.max_joint_speed_deg_s=nan", "[safety] max_joint_speed_deg_s"),
    "clearance_nan": ("safety.table_clearance=nan", "[safety] table_clearance"),
    "pixel_size_tiny": ("features.pixel_size=0.00001", "[features] pixel_size"),
    "min_target_pixels_huge": ("features.min_target_pixels=1000000000", "[features] min_target_pixels"),
    "camera_fy_huge": ("camera.fy=100000", "[camera] fy"),
    "push_speed_tiny": ("motion.push_speed=0.000001", "[motion] push_speed"),
    "table_out_of_reach": ("table.x=0.84", "the UR5e reaches"),
    "workspace_below_table": ("safety.workspace_min=[-0.3,-0.3,-0.5]", "[safety] workspace_min"),
    "timestep_huge": ("sim.timestep=0.05", "[sim] timestep"),
    "scene_timestep_huge": ("sim.scene_timestep=0.05", "[sim] scene_timestep"),
    "table_too_big_to_reach": ("table.size_x=1.5", "a table corner is 1.27 m from the robot base"),
    "crop_larger_than_the_heightmap": ("features.pixel_size=0.01", "larger than the heightmap"),
}


@pytest.mark.parametrize("case", list(BAD_SETTINGS))
def test_a_value_that_would_switch_safety_off_or_hang_is_refused(case, tmp_path, capsys, monkeypatch):
    setting, where = BAD_SETTINGS[case]
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its MUJOCO_LOG.TXT into the working folder
    rc = main(["run", "--fake", "--mode", "fingertip", "--episodes", "1", "--dry-run", "--baseline", "heuristic",
               "--out", str(tmp_path / "r"), "--set", setting])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert where in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "r").exists()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_every_float_in_the_config_is_refused_when_not_finite(cfg):
    """Walk the packaged config: each float key (and each float in an array) set to nan, inf
    and -inf is refused."""
    from tso_app.config import apply_overrides
    from tso_app.errors import BadInput

    data = cfg.model_dump()
    checked = 0
    for section, keys in data.items():
        for key, value in keys.items():
            for bad in (float("nan"), float("inf"), float("-inf")):
                if isinstance(value, float):
                    new = bad
                elif isinstance(value, tuple) and value and isinstance(value[0], float):
                    new = (bad,) + tuple(value[1:])
                else:
                    continue
                with pytest.raises(BadInput, match="finite"):
                    apply_overrides(cfg, f"{section}.{key}", new)
                checked += 1
    assert checked > 3 * 40  # every float key of every section


def test_an_older_config_gets_one_line_listing_the_keys_it_lacks(config_file):
    from tso_app.config import load_config
    from tso_app.errors import BadInput

    path = config_file("walls = false\n", "")
    text = path.read_text().replace("start_tolerance_deg = 1.0\n", "")
    path.write_text(text)
    with pytest.raises(BadInput) as e:
        load_config(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(path))
    assert "missing 2 keys" in msg and "[table] walls = false" in msg and "[robot] start_tolerance_deg = 1.0" in msg


# ---- the config file itself --------------------------------------------------------------------
def test_a_fifo_as_config_is_refused_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "cfg.fifo"
    os.mkfifo(fifo)
    assert main(["check", "--config", str(fifo)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"{fifo}: is not a regular file (a pipe or a device?); expected a TOML config file"


def test_dev_zero_as_config_is_refused(capsys):
    assert main(["check", "--config", "/dev/zero"]) == 2
    assert "not a regular file" in capsys.readouterr().err


def test_a_deeply_nested_array_is_refused(tmp_path, capsys):
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert main(["check", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "Traceback" not in err[0]


# ---- the policy bundle -------------------------------------------------------------------------
def test_a_missing_policy_dir_is_exit_2_not_a_silent_heuristic(tmp_path, capsys):
    rc = main(["run", "--fake", "--mode", "fingertip", "--dry-run", "--out", str(tmp_path / "r"),
               "--set", 'policy.dir="no/such/bundle"'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no policy bundle here" in err[0] and "[policy] dir" in err[0]


def test_a_copied_config_resolves_the_policy_next_to_the_copy(tmp_path, capsys):
    from tests.conftest import DEFAULT_CONFIG

    copy = tmp_path / "mine.toml"
    shutil.copy(DEFAULT_CONFIG, copy)  # policy.dir is relative: it resolves next to the copy
    rc = main(["run", "--fake", "--mode", "fingertip", "--dry-run", "--config", str(copy), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert str(tmp_path / "policies" / "exported" / "tso-env1") in err[0]
    # With a baseline asked for, the missing bundle does not matter.
    assert main(["run", "--fake", "--mode", "fingertip", "--dry-run", "--config", str(copy), "--baseline", "heuristic",
                 "--out", str(tmp_path / "r2")]) == 0


@pytest.fixture
def bundle_copy(tmp_path):
    from tests.conftest import REPO_ROOT

    d = tmp_path / "bundle"
    shutil.copytree(REPO_ROOT / "policies" / "exported" / "tso-env1", d)
    return d


def _edit_manifest(d: Path, fn) -> None:
    m = json.loads((d / "manifest.json").read_text())
    fn(m)
    (d / "manifest.json").write_text(json.dumps(m))


def _run_with(bundle: Path, tmp_path: Path, capsys) -> tuple[int, list[str]]:
    rc = main(["run", "--fake", "--mode", "fingertip", "--dry-run", "--policy", str(bundle),
               "--out", str(tmp_path / f"r{len(list(tmp_path.iterdir()))}")])
    return rc, capsys.readouterr().err.strip().splitlines()


def test_bundle_networks_as_a_list(bundle_copy, tmp_path, capsys):
    _edit_manifest(bundle_copy, lambda m: m.update(networks=list(m["networks"].values())))
    rc, err = _run_with(bundle_copy, tmp_path, capsys)
    assert rc == 2 and len(err) == 1 and "networks: must be an object" in err[0] and "Traceback" not in err[0]


def test_bundle_negative_kwargs(bundle_copy, tmp_path, capsys):
    _edit_manifest(bundle_copy, lambda m: m["networks"]["actor"]["kwargs"].update(n_in=-260))
    rc, err = _run_with(bundle_copy, tmp_path, capsys)
    assert rc == 2 and len(err) == 1 and "networks.actor.kwargs" in err[0] and "between 1 and" in err[0]


def test_bundle_weight_file_that_cannot_be_read(bundle_copy, tmp_path, capsys):
    (bundle_copy / "actor.pt").unlink()
    (bundle_copy / "actor.pt").mkdir()  # there, but not a readable file
    rc, err = _run_with(bundle_copy, tmp_path, capsys)
    assert rc == 2 and len(err) == 1 and "actor.pt" in err[0] and "Traceback" not in err[0]


def test_bundle_shape_mismatch_says_which_tensor(bundle_copy, tmp_path, capsys):
    import hashlib

    import torch

    from policies.networks import Actor

    data = bundle_copy / "actor.pt"
    wrong = {k: v.half() for k, v in Actor(200, (400, 300), 2).state_dict().items()}  # stored as the manifest says
    torch.save(wrong, data)  # 200 inputs where 260 are expected
    digest = hashlib.sha256(data.read_bytes()).hexdigest()
    _edit_manifest(bundle_copy, lambda m: [f.update(sha256=digest) for f in m["files"] if f["path"] == "actor.pt"])
    rc, err = _run_with(bundle_copy, tmp_path, capsys)
    assert rc == 2 and len(err) == 1
    assert "size mismatch for net.0.weight" in err[0] and "torch.Size([400, 200])" in err[0]


def test_bundle_of_an_older_format_says_how_to_fix_it(bundle_copy, tmp_path, capsys):
    _edit_manifest(bundle_copy, lambda m: m.update(format_version=1))
    rc, err = _run_with(bundle_copy, tmp_path, capsys)
    assert rc == 2 and "format_version 1 is not supported" in err[0] and "re-export" in err[0]


def test_bundle_primitive_the_app_does_not_know(bundle_copy, tmp_path, capsys):
    _edit_manifest(bundle_copy, lambda m: m["primitives"].update(grasp={"latent": "std_push_target", "policy": None,
                                                                       "q": "q_push_target"}))
    rc, err = _run_with(bundle_copy, tmp_path, capsys)
    assert rc == 2 and "unknown primitive 'grasp'" in err[0]


# ---- output folders ----------------------------------------------------------------------------
def _bad_out_paths(tmp_path: Path, read_only: Path) -> dict[str, Path]:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    loop = tmp_path / "loop"
    os.symlink(loop, loop)
    return {
        "a file": a_file,
        "/dev/null": Path("/dev/null"),
        "under a file": a_file / "sub",
        "symlink loop": loop,
        "over-long name": tmp_path / ("x" * 300),
        "not writable": Path("/proc/tso-app-cannot-write-here"),
        "read-only folder": read_only / "rec",  # a read-only mount as root (conftest.read_only_dir)
    }


@pytest.mark.parametrize("command", ["run", "eval", "sim"])
def test_a_bad_out_is_exit_2_for_every_command(command, tmp_path, read_only_dir, capsys):
    base = {"run": ["run", "--fake", "--mode", "fingertip", "--dry-run", "--baseline", "heuristic"],
            "eval": ["eval", "--episodes", "1", "--workers", "1", "--baseline", "heuristic"],
            "sim": ["sim", "--mode", "fingertip"]}[command]
    for what, path in _bad_out_paths(tmp_path, read_only_dir).items():
        rc = main(base + ["--out", str(path)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2, (what, err)
        assert len(err) == 1 and "Traceback" not in err[0], (what, err)
        assert err[0].startswith(f"{str(path)[:60]}") and ": --out: " in err[0], (what, err)
    assert list(read_only_dir.iterdir()) == [] and (tmp_path / "a_file").read_text() == "x"


def test_a_bad_data_dir_is_exit_2(tmp_path, capsys):
    a_file = tmp_path / "f"
    a_file.write_text("x")
    rc = main(["run", "--fake", "--mode", "fingertip", "--dry-run", "--baseline", "heuristic",
               "--set", f'run.data_dir="{a_file}"'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "not a folder" in err[0]


def test_sim_refuses_a_folder_that_holds_any_file(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "rgb.png").write_bytes(b"mine")
    assert main(["sim", "--mode", "fingertip", "--out", str(out)]) == 2
    assert (out / "rgb.png").read_bytes() == b"mine" and sorted(p.name for p in out.iterdir()) == ["rgb.png"]
    assert "not empty" in capsys.readouterr().err


# ---- fault drills where they cannot be injected -----------------------------------------------
@pytest.mark.parametrize("argv, why", [
    (["--fault", "protective_stop", "--mode", "fingertip"], "fingertip mode"),
    (["--fault", "camera_timeout", "--mode", "fingertip"], "fingertip mode"),
    (["--fault", "protective_stop", "--dry-run"], "--dry-run never moves"),
    (["--fault", "camera_timeout", "--dry-run"], "--dry-run never moves"),
    (["--fault", "disconnect", "--dry-run"], "--dry-run never moves"),
])
def test_a_fault_drill_that_cannot_be_injected_is_refused(argv, why, tmp_path, capsys):
    rc = main(["run", "--fake", "--baseline", "heuristic", "--out", str(tmp_path / "r"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and why in err[0] and "--fault" in err[0]
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("fault, code, expect", [("depth_holes", 3, "depth image is missing"),
                                                 ("target_hidden", 4, "target not visible"),
                                                 ("ik_refusal", 4, "not reachable")])
def test_drills_at_the_first_observation_or_plan_work_in_a_dry_run(fault, code, expect, tmp_path, capsys):
    rc = main(["run", "--fake", "--baseline", "heuristic", "--fault", fault, "--dry-run", "--out", str(tmp_path / "r")])
    assert rc == code and expect in capsys.readouterr().err


# ---- train --------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv", [["export"], ["push-target", "--resume"], ["high-level", "--resume"]])
def test_train_needs_a_work_folder_for_export_and_resume(argv, tmp_path, capsys):
    empty = tmp_path / "work"
    empty.mkdir()
    for work in (empty, tmp_path / "missing"):
        rc = main(["train", *argv, "--out", str(work)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "empty or missing" in err[0]


@pytest.mark.parametrize("argv", [["--log-every", "0"], ["--episodes", "0"], ["--gamma", "nan"], ["--max-minutes", "-1"],
                                  ["--threads", "0"]])
def test_train_refuses_numbers_that_make_no_progress(argv, tmp_path, capsys):
    rc = main(["train", "data", "--out", str(tmp_path / "w"), *argv])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2 and err[0].startswith(f"tso-app train: argument {argv[0]}: ") and err[1:] == ["see: tso-app train --help"]
    assert not (tmp_path / "w").exists()


# ---- eval workers ---------------------------------------------------------------------------------
def test_eval_workers_are_capped_at_the_cores(tmp_path, capsys, monkeypatch):
    from tso_app.commands import eval as eval_command

    monkeypatch.setattr(eval_command, "available_cores", lambda: 1)
    rc = main(["eval", "--episodes", "1", "--workers", "64", "--baseline", "heuristic"])
    err = capsys.readouterr()
    assert rc == 0
    assert "--workers 64 capped at this machine's 1 cores" in err.err
    assert "with 1 worker(s)" in err.out
