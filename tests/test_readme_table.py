"""The README's measured table is made from the checked-in bench results, and the benches'
results files say what was measured and whether the targets were met."""

from __future__ import annotations

import copy
import json

import pytest

from bench import readme_table
from bench.results import CHECKED_IN, Results, Target


def test_the_readme_table_is_what_the_checked_in_results_make():
    readme = readme_table.README.read_text(encoding="utf-8")
    made = readme_table.replace_table(readme, readme_table.render(readme_table.read_results()))
    assert made == readme, "README.md's measured table differs from bench/results/: run python -m bench.readme_table"


def test_a_changed_figure_changes_the_table():
    results = readme_table.read_results()
    changed = copy.deepcopy(results)
    rms = results["run"]["rms_um_worst"]
    changed["run"]["median_um_worst"] = results["run"]["median_um_worst"] + 1.0
    old, new = readme_table.render(results), readme_table.render(changed)
    was, now = (f"{r['run']['median_um_worst']:.1f} / {rms:.1f} µm" for r in (results, changed))
    assert old != new and now in new and was in old and now not in old
    del changed["mesh"]["covered_pct"]
    with pytest.raises(SystemExit, match="covered_pct"):
        readme_table.render(changed)


def test_every_results_file_names_its_bench_and_its_carried_figures():
    used = readme_table.benches()
    files = sorted(CHECKED_IN.glob("*.json"))
    assert sorted(p.stem for p in files) == sorted(used)  # none missing, none unused
    for path in files:
        data = json.loads(path.read_text(encoding="utf-8"))
        assert data["bench"] == path.stem and data["command"] and data["source"]
        assert set(data["carried"]) <= set(data["figures"]), path
        assert set(data["measured"]) <= set(data["figures"]), path


def test_results_keep_carried_figures_overwrite_measured_ones_and_fail_on_a_missed_target(tmp_path):
    checked_in, fresh = tmp_path / "in", tmp_path / "out"
    checked_in.mkdir()
    (checked_in / "b.json").write_text(
        json.dumps({"bench": "b", "figures": {"a": 1.0, "kept": 5.0, "stale": 2.0}, "carried": {"kept": "another run"}})
    )
    r = Results("b", "make b", [Target("a", "<=", 2.0), Target("stale", ">=", 1.0)], fresh=fresh, checked_in=checked_in)
    r.figure("a", 1.5)
    r.figure("stale", 3)
    r.table("t", ["x"], [[1]])
    assert r.finish() == 0
    out = json.loads((fresh / "b.json").read_text())
    assert out["figures"] == {"a": 1.5, "kept": 5.0, "stale": 3}
    assert out["measured"] == ["a", "stale"] and out["carried"] == {"kept": "another run"}
    assert all(t["met"] for t in out["targets"]) and out["tables"] == [{"title": "t", "header": ["x"], "rows": [["1"]]}]
    assert not list(fresh.glob(".*tmp"))
    # A figure beyond its target, or a target whose figure was not measured, fails the run.
    r = Results("b", "make b", [Target("a", "<=", 1.0), Target("never", "<=", 1.0)], fresh=fresh, checked_in=checked_in)
    r.figure("a", 1.5)
    assert r.finish() == 1
    out = json.loads((fresh / "b.json").read_text())
    assert [t["met"] for t in out["targets"]] == [False, False]
