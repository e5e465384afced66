"""Scale-out on Ray (tso_app.evaluation.ray_backend) on a local Ray of 2 CPUs: the same per-episode
results as the local process pool, the same data shards byte for byte, and one line (exit 2)
without ray."""

from __future__ import annotations

import json
import sys

import gymnasium  # the test extras install gymnasium and ray: a missing one fails, never skips
import pytest
import ray

from tso_app.cli import main


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (the backend uses it and leaves it running), shut down after."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING")  # never a Ray found here
    yield ray
    ray.shutdown()


def _episodes(path):
    return sorted((json.loads(x) for x in path.read_text().splitlines()), key=lambda e: e["episode"])


@pytest.mark.slow
def test_eval_on_ray_gives_the_local_pools_episodes(local_ray, tmp_path, capsys):
    """The shipped policy (torch inside the workers), seeds 7..10: every episode the same."""
    args = ["eval", "--env", "env1", "--episodes", "4", "--seed", "7", "--workers", "2", "--json"]
    assert main(args + ["--out", str(tmp_path / "local")]) == 0
    local_row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(args + ["--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    captured = capsys.readouterr()
    ray_row = json.loads(captured.out.strip().splitlines()[-1])
    local, on_ray = _episodes(tmp_path / "local" / "episodes.jsonl"), _episodes(tmp_path / "ray" / "episodes.jsonl")
    assert [e["scene_seed"] for e in on_ray] == [7, 8, 9, 10]
    assert on_ray == local  # actions, outcome, final distance, reason: episode by episode
    assert ray_row == local_row
    assert json.loads((tmp_path / "ray" / "row.json").read_text())["backend"] == "ray"
    assert local_ray.is_initialized()  # a Ray the caller started is left running


@pytest.mark.slow
def test_eval_in_this_process_has_the_workers_episodes(tmp_path, capsys):
    """--workers 1 (this process) and --workers 2 (spawned workers) agree for the learned
    policy too: both run torch on one thread (with two, seed 101's final distance moved)."""
    args = ["eval", "--env", "env1", "--episodes", "3", "--seed", "100", "--json"]
    assert main(args + ["--workers", "1", "--out", str(tmp_path / "one")]) == 0
    assert main(args + ["--workers", "2", "--out", str(tmp_path / "two")]) == 0
    capsys.readouterr()
    assert _episodes(tmp_path / "one" / "episodes.jsonl") == _episodes(tmp_path / "two" / "episodes.jsonl")


def test_run_episodes_serves_several_jobs_in_one_pool(local_ray, cfg):
    """The reusable entry (a results table will call it): two jobs, entries back per job."""
    from tso_app.evaluation.evaluate import EvalJob, run_episode
    from tso_app.evaluation.ray_episodes import run_episodes
    from tso_app.cell.session import build_session
    from policies.agents import BASELINES

    jobs = [EvalJob(cfg, "env1", 3, "fingertip", None, "heuristic", 2),
            EvalJob(cfg, "env2", 20, "fingertip", None, "random", 2)]
    seen = []
    got = run_episodes(jobs, [[1, 0], [2]], workers=2, on_episode=lambda j, e: seen.append((j, e["episode"])))
    assert [[e["episode"] for e in es] for es in got] == [[0, 1], [2]]
    assert sorted(seen) == [(0, 0), (0, 1), (1, 2)]
    job = jobs[1]  # the same episode here, in this process
    session = build_session(cfg, fake=True, mode="fingertip", env="env2")
    here = run_episode(session, BASELINES["random"](session.spec, 20), job, 2)
    strip = lambda e: {k: v for k, v in e.items() if k != "wall_s"}  # noqa: E731
    assert strip(got[1][0]) == strip(here) and here["seed"] == 22


def test_data_shards_on_ray_are_the_same_bytes(local_ray, cfg, tmp_path):
    import functools
    import hashlib
    from dataclasses import replace

    from policies.training.data import collect, load_shards
    from policies.training.env import SingulationEnv
    from tso_app.cell import episode_settings, feature_spec, make_twin
    from tso_app.evaluation.ray_backend import map_tasks

    spec = feature_spec(cfg)
    env = SingulationEnv(make_twin(cfg, "fingertip", "env1"), spec, replace(episode_settings(cfg, "env1"), max_steps=2))
    kw = dict(seed_base=500, steps_per_episode=2, shard_episodes=1, rng_seed=3, log=lambda *_: None)
    here = collect(env, tmp_path / "local", 3, **kw)
    lines = []
    there = collect(env, tmp_path / "ray", 3, **(kw | {"log": lines.append}),
                    map_shards=functools.partial(map_tasks, workers=2))
    digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    assert [p.name for p in there] == ["shard_0000.npz", "shard_0001.npz", "shard_0002.npz"]
    assert [digest(p) for p in there] == [digest(p) for p in here]
    assert len(lines) == 3 and len(load_shards(there)["reward"]) >= 3
    # A resumed collection on Ray collects nothing it already has.
    lines.clear()
    collect(env, tmp_path / "ray", 3, **(kw | {"log": lines.append}), map_shards=functools.partial(map_tasks, workers=2))
    assert lines == []


def test_workers_are_capped_at_the_clusters_cpus_with_a_line():
    from tso_app.evaluation.ray_backend import plan_workers

    said = []
    assert plan_workers(8, 2, 100, said.append) == 2 and "capped at the Ray cluster's 2 CPUs" in said[0]
    assert plan_workers(None, 16, 5) == 5  # never more than the units
    assert plan_workers(3, 16, 100) == 3


@pytest.mark.parametrize("argv", [
    ["eval", "--backend", "ray", "--episodes", "1", "--baseline", "random"],
    ["train", "data", "--backend", "ray", "--episodes", "1"],
])
def test_missing_ray_is_one_line(argv, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    rc = main(argv + (["--out", str(tmp_path / "w")] if argv[0] == "train" else []))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "ray is not installed" in err[0] and "tso-app[ray]" in err[0]
    assert not (tmp_path / "w").exists()


def test_local_data_stage_refuses_workers(tmp_path, capsys):
    rc = main(["train", "data", "--workers", "2", "--episodes", "1", "--out", str(tmp_path / "w")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--workers" in err[0] and "--backend ray" in err[0]



def test_the_gymnasium_registry_works_in_a_ray_worker(local_ray):
    import numpy as np

    import tso_app  # noqa: F401

    def reset_in_a_worker(seed: int):  # local, so pickled by value: the worker imports only what it names
        import gymnasium

        obs, info = gymnasium.make("tso_app.gym:tso/Env1-v0").reset(seed=seed)
        return info["scene_seed"], obs["full_state"], obs["V_push_target"]

    scene, fs, V = local_ray.get(local_ray.remote(reset_in_a_worker).remote(4))
    here, _ = gymnasium.make("tso/Env1-v0").reset(seed=4)
    assert scene == 4 and np.array_equal(fs, here["full_state"]) and np.array_equal(V, here["V_push_target"])


@pytest.mark.slow
def test_a_setting_that_refuses_every_scene_is_its_own_line_on_ray_too(local_ray, capsys):
    # The worker's BadInput comes back inside Ray's error; the CLI prints the worker's line.
    rc = main(["eval", "--env", "env1", "--baseline", "heuristic", "--episodes", "1", "--backend", "ray",
               "--workers", "1", "--set", "features.min_target_pixels=4000"])
    err = capsys.readouterr().err
    assert rc == 2 and "ray::" not in err and "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert "[features] min_target_pixels = 4000: no env1 scene can be drawn for seed 0" in line
