"""The contract for the twin's JSON (issue 31): ``sim --out``'s scene.json and a scene's
to_json hold finite numbers only. A number that is not finite is an error naming its key, and
no file with NaN / Infinity in it is written; no obstacle on the table is a distance null."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from hardware.sim.ground_truth import GroundTruth
from hardware.sim.scene import ObjectSpec, SceneSpec
from hardware.sim.strict_json import NotFiniteValue, finite_dumps
from tso_app import cli


@pytest.mark.parametrize("bad, where", [
    (math.nan, "a.b[1].c = nan"),
    (-math.inf, "a.b[1].c = -inf"),
    (np.float32("nan"), "a.b[1].c = nan"),
    (np.array([1.0, np.inf]), "a.b[1].c[1] = inf"),
])
def test_finite_dumps_names_the_key_of_a_number_that_is_not_finite(bad, where):
    with pytest.raises(NotFiniteValue, match=rf"^x\.json: {re.escape(where)} is not a finite number"):
        finite_dumps({"a": {"b": [1.0, {"c": bad}]}, "z": 2.0}, "x.json")


def test_finite_dumps_writes_what_json_writes():
    obj = {"a": [1.5, -2, {"b": None, "c": "s"}], "d": (0.25, True)}
    assert finite_dumps(obj, "x.json", indent=2) == json.dumps(obj, indent=2)


def test_a_scene_with_a_position_not_finite_is_refused_naming_it():
    scene = SceneSpec("env1", 3, [ObjectSpec("target", (0.02, 0.02, 0.01), (0.0, math.nan, 0.01), (1, 0, 0, 0), True)])
    with pytest.raises(NotFiniteValue, match=r"^scene env1 seed 3: objects\[0\]\.pos\[1\] = nan is not a finite"):
        scene.to_json()


def _sim(out) -> int:
    return cli.main(["sim", "--env", "env1", "--seed", "2", "--mode", "fingertip", "--out", str(out)])


def test_sim_out_refuses_a_value_not_finite_and_writes_no_scene_json(tmp_path, capsys, monkeypatch):
    import hardware.sim.export as export

    record = export.scene_record

    def spoiled(twin, d_sing):
        rec = record(twin, d_sing)
        rec["objects"][1]["yaw"] = math.nan
        return rec

    monkeypatch.setattr(export, "scene_record", spoiled)
    out = tmp_path / "s"
    assert _sim(out) == 1
    err = capsys.readouterr().err
    assert f"NotFiniteValue: {out / 'scene.json'}: objects[1].yaw = nan is not a finite number" in err
    assert not (out / "scene.json").exists()


def test_sim_out_writes_no_obstacle_as_null_not_infinity(tmp_path, monkeypatch):
    monkeypatch.setattr(GroundTruth, "nearest_obstacle_distance", property(lambda self: math.inf))
    out = tmp_path / "s"
    assert _sim(out) == 0
    text = (out / "scene.json").read_text()
    assert "Infinity" not in text and json.loads(text)["ground_truth"]["nearest_obstacle_distance"] is None


def test_sim_out_writes_the_nearest_obstacle_it_measures(tmp_path):
    out = tmp_path / "s"
    assert _sim(out) == 0
    d = json.loads((out / "scene.json").read_text())["ground_truth"]["nearest_obstacle_distance"]
    assert isinstance(d, float) and 0.0 <= d < 0.5
