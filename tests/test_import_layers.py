"""Issue 35: tso_app/ in wings, the arrows one way (scripts/import_layers.py)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _layers():
    spec = importlib.util.spec_from_file_location("import_layers", REPO / "scripts" / "import_layers.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["import_layers"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_no_import_cycle_and_no_wing_imports_a_wing_above_it():
    r = _layers().report()
    assert r["wing_cycles"] == [] and r["module_cycles"] == []
    assert r["upward"] == [] and r["unplaced"] == []
    # The runtime runs built objects: it sees neither the schema nor the assemblers.
    assert not {"config", "cell"} & set(r["arrows"]["runtime"])
    assert not {"config", "cell"} & set(r["arrows"].get("motion", []))


def test_the_checks_find_what_they_look_for():
    m = _layers()
    assert m.cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert m.cycles({"a": {"b"}, "b": set()}) == []
    assert m.upward({"runtime": {"cell"}, "cell": {"runtime"}}) == [("runtime", "cell")]
    assert m.upward({"evaluation": {"gym"}}) == [("evaluation", "gym")]  # one line: independent
    assert m.upward({"newwing": {"errors"}}) == [("newwing", "errors")]  # a wing WINGS does not place


def test_the_lazy_imports_count_too(tmp_path):
    m = _layers()
    found = m.imports_of(REPO / "tso_app" / "evaluation" / "evaluate.py")
    assert "tso_app.evaluation.ray_episodes" in found  # imported inside evaluate(), for --backend ray


def test_tso_app_has_a_few_wings_at_its_top():
    entries = sorted(p.name for p in (REPO / "tso_app").iterdir() if p.name != "__pycache__")
    assert len(entries) <= 16, entries
