"""The stage runner: freshness, invalidation, incremental views, atomic commit."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from pipeline import actions
from pipeline.stages import STAGES


def computed(results) -> list[tuple[str, int | None]]:
    return [(r.stage, r.view) for r in results if r.status == "computed"]


PER_VIEW = ("decode", "cloud")


def states(session: Path, **kw) -> dict[tuple[str, int | None], str]:
    """State of each per-view unit (the later, merged stages have tests of their own)."""
    return {(r.stage, r.view): r.state for r in actions.status(session, **kw) if r.stage in PER_VIEW}


def test_status_missing_then_fresh_and_rerun_does_nothing(raw_session):
    assert set(states(raw_session).values()) == {"missing"}
    first = actions.run(raw_session, ["decode", "cloud"])
    assert len(computed(first)) == 16  # 8 views x 2 stages
    assert set(states(raw_session).values()) == {"fresh"}
    assert computed(actions.run(raw_session, ["decode", "cloud"])) == []


def test_resolved_config_is_saved(processed_session):
    saved = json.loads((processed_session / "work" / "config.resolved.json").read_text())
    assert saved["decode"]["subpixel"] == "adaptive"


def test_cloud_parameter_recomputes_cloud_only(processed_session):
    sets = ["cloud.z_min_mm=2.0"]
    st = states(processed_session, sets=sets)
    assert {s for (stage, _), s in st.items() if stage == "decode"} == {"fresh"}
    assert {s for (stage, _), s in st.items() if stage == "cloud"} == {"stale"}
    res = actions.run(processed_session, ["decode", "cloud"], sets=sets)
    assert sorted(computed(res)) == [("cloud", v) for v in range(8)]


def test_decode_parameter_recomputes_decode_and_after(processed_session):
    sets = ["decode.subpixel=parabolic"]
    st = states(processed_session, sets=sets)
    assert set(st.values()) == {"stale"}  # cloud is stale because its upstream is
    res = actions.run(processed_session, ["decode", "cloud"], sets=sets)
    assert len(computed(res)) == 16


def test_parameter_that_cannot_change_results_is_not_in_key():
    # Cache keys leave out fields marked affects_result=False (worker counts, verbosity);
    # every other field counts.
    from pydantic import BaseModel, Field

    from pipeline.config import cache_relevant
    from pipeline.stages import unit_key

    class Params(BaseModel):
        radius_mm: float = 1.0
        workers: int = Field(2, json_schema_extra={"affects_result": False})

    spec = STAGES["cloud"]
    base = unit_key(spec, Params(), {"a": "1"})
    assert cache_relevant(Params()) == {"radius_mm": 1.0}
    assert unit_key(spec, Params(workers=8), {"a": "1"}) == base
    assert unit_key(spec, Params(radius_mm=1.5), {"a": "1"}) != base
    assert unit_key(spec, Params(), {"a": "2"}) != base


def test_added_view_computes_only_itself(processed_session):
    views = processed_session / "views"
    shutil.copytree(views / "007", views / "008")
    vj = views / "008" / "view.json"
    meta = json.loads(vj.read_text())
    meta.update(index=8, angle_deg=359.0)
    vj.write_text(json.dumps(meta))
    res = actions.run(processed_session, ["decode", "cloud"])
    assert sorted(computed(res)) == [("cloud", 8), ("decode", 8)]


def _decode_output_digest(session: Path, view: int) -> str:
    stamp = json.loads((session / "work" / "decode" / f"view-{view:03d}.stamp.json").read_text())
    return stamp["outputs"][f"work/decode/view-{view:03d}.npz"]


def test_changed_image_recomputes_that_view_and_cuts_off_equal_results(processed_session):
    import cv2

    img = processed_session / "views" / "003" / "05.png"
    a = cv2.imread(str(img), cv2.IMREAD_UNCHANGED)
    a[0, 0] ^= 1  # a background pixel: content changed (mtime is irrelevant), result not
    cv2.imwrite(str(img), a)
    before = _decode_output_digest(processed_session, 3)
    res = actions.run(processed_session, ["decode", "cloud"])
    assert computed(res) == [("decode", 3)]
    # Same observations → same cloud key: downstream stays fresh (content-keyed cut-off).
    assert _decode_output_digest(processed_session, 3) == before

    white = processed_session / "views" / "003" / "00.png"
    w = cv2.imread(str(white), cv2.IMREAD_UNCHANGED)
    w[w > 0] = (w[w > 0] * 0.9).astype(w.dtype)  # the white image on the object changes: grey values change
    cv2.imwrite(str(white), w)
    res = actions.run(processed_session, ["decode", "cloud"])
    assert sorted(computed(res)) == [("cloud", 3), ("decode", 3)]


def test_moved_session_stays_fresh(processed_session, tmp_path):
    moved = tmp_path / "elsewhere" / "renamed"
    moved.parent.mkdir()
    shutil.move(processed_session, moved)
    assert set(states(moved).values()) == {"fresh"}


def test_force_recomputes(processed_session):
    assert len(computed(actions.run(processed_session, ["decode"], force=True))) == 8


def test_failed_unit_leaves_previous_outputs_and_stamp(processed_session, monkeypatch):
    spec = STAGES["cloud"]
    cloud_dir = processed_session / "work" / "cloud"
    before = {p.name: p.read_bytes() for p in cloud_dir.iterdir()}

    def dying_work(ctx):
        ctx.output("cloud").write_bytes(b"half a ply")
        raise RuntimeError("killed mid-write")

    monkeypatch.setitem(STAGES, "cloud", type(spec)(**{**spec.__dict__, "work": dying_work}))
    with pytest.raises(RuntimeError):
        actions.run(processed_session, ["cloud"], sets=["cloud.z_min_mm=2.0"])
    after = {p.name: p.read_bytes() for p in cloud_dir.iterdir()}
    assert after == before  # no temporary left, old outputs and stamps untouched


def test_stamp_records_provenance(processed_session):
    stamp = json.loads((processed_session / "work" / "cloud" / "view-002.stamp.json").read_text())
    assert stamp["stage"] == "cloud" and stamp["view"] == 2 and stamp["code"] == STAGES["cloud"].code_digest()
    assert "calibration" in stamp["inputs"] and "work/decode/view-002.npz" in stamp["inputs"]
    assert list(stamp["outputs"]) == ["work/cloud/view-002.ply"]
    assert stamp["metrics"]["points"] > 1000 and stamp["seconds"] > 0
    assert all(not k.startswith("/") for k in stamp["inputs"])  # relative paths only


def test_short_output_is_missing_and_recomputed(processed_session):
    ply = processed_session / "work" / "cloud" / "view-001.ply"
    ply.write_bytes(ply.read_bytes()[:1000])  # as a power cut after the rename could leave it
    st = states(processed_session)
    assert st[("cloud", 1)] == "missing" and st[("cloud", 0)] == "fresh"
    assert computed(actions.run(processed_session, ["cloud"])) == [("cloud", 1)]


def test_outputs_chosen_by_parameters_and_kept_outside_work(raw_session):
    # A stage like export: the parameters choose which files it writes, and they go to exports/.
    from pipeline.config import resolve_config
    from pipeline.errors import StageError
    from pipeline.session import Session
    from pipeline.stages import StageSpec, run_unit

    def work(ctx):
        for name in ctx.spec.output_names(ctx.params):
            ctx.output(name).write_text(f"{name} at width {ctx.params.width}\n")
        return {}

    spec = StageSpec(
        name="render",
        per_view=False,
        needs=(),
        work=work,
        outputs={"a": "a.txt", "b": "b.txt"},
        active_outputs=lambda p: ("a",) if p.width < 1000 else ("a", "b"),
        output_root=lambda s: s.exports_dir,
    )
    session = Session(raw_session)
    views = session.view_indices()
    small, large = resolve_config(sets=["render.width=800"]), resolve_config(sets=["render.width=1200"])
    assert run_unit(spec, session, small, None, views).status == "computed"
    assert sorted(p.name for p in session.exports_dir.iterdir()) == ["a.txt"]
    assert (session.stage_dir("render") / "stage.stamp.json").is_file()
    assert run_unit(spec, session, small, None, views).status == "fresh"
    assert run_unit(spec, session, large, None, views).status == "computed"
    assert sorted(p.name for p in session.exports_dir.iterdir()) == ["a.txt", "b.txt"]
    # exports/ keeps files of earlier choices; under work/ an output no longer chosen is removed,
    # so no later stage can read it as if it were current.
    assert run_unit(spec, session, small, None, views).status == "computed"
    assert (session.exports_dir / "b.txt").is_file()
    in_work = StageSpec(
        name="render", per_view=False, needs=(), work=work, outputs=spec.outputs, active_outputs=spec.active_outputs
    )
    run_unit(in_work, session, large, None, views)
    run_unit(in_work, session, small, None, views)
    assert sorted(p.name for p in session.stage_dir("render").glob("*.txt")) == ["a.txt"]

    lazy = StageSpec(
        name="render",
        per_view=False,
        needs=(),
        work=lambda ctx: {},
        outputs=spec.outputs,
        active_outputs=spec.active_outputs,
        output_root=spec.output_root,
    )
    with pytest.raises(StageError, match="did not write"):
        run_unit(lazy, session, small, None, views)
