"""A cache that cannot be stale: code digests, damaged outputs, leftovers, the raw-digest index."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline import actions, code_digest
from pipeline.stages import STAGES

ROOT = Path(__file__).resolve().parent.parent
P3D = [sys.executable, "-m", "pipeline.cli"]


def computed(results) -> list[tuple[str, int | None]]:
    return sorted((r.stage, r.view) for r in results if r.status == "computed")


def status_of(session: Path, **kw) -> dict[tuple[str, int | None], tuple[str, str]]:
    return {(r.stage, r.view): (r.state, r.reason) for r in actions.status(session, **kw)}


@pytest.fixture
def source_copy(tmp_path, monkeypatch):
    """A copy of p3d's source tree that the code digests are taken from (edit it freely)."""
    src = tmp_path / "src"
    for package in code_digest.PROJECT_PACKAGES:
        shutil.copytree(code_digest.SOURCE_ROOT / package, src / package, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(code_digest, "SOURCE_ROOT", src)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # its own code index
    code_digest.clear_cache()
    yield src
    code_digest.clear_cache()


# -- the code digest -------------------------------------------------------------------------


def test_code_digest_follows_every_kind_of_import(tmp_path, monkeypatch):
    # A synthetic package: each module is reached by another kind of import, or none.
    pkg = tmp_path / "pipeline"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "",
        "stage.py": "from pipeline.sub import (\n    first,\n    second,\n)\nfrom . import rel\n"
        "def work():\n    import pipeline.lazy as lazy\n    return lazy\n"
        "PLUGIN = 'pipeline.named:run'\n",
        "rel.py": "from .sub.deep import VALUE\n",
        "lazy.py": "X = 1\n",
        "named.py": "def run(): pass\n",
        "unused.py": "X = 2\n",
        "sub/__init__.py": "",
        "sub/first.py": "",
        "sub/second.py": "",
        "sub/deep.py": "VALUE = 4.0\n",
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    monkeypatch.setattr(code_digest, "SOURCE_ROOT", tmp_path)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    code_digest.clear_cache()
    try:
        closure = code_digest.module_closure(["pipeline.stage"])
        assert sorted(closure) == [
            "pipeline",
            "pipeline.lazy",
            "pipeline.named",
            "pipeline.rel",
            "pipeline.stage",
            "pipeline.sub",
            "pipeline.sub.deep",
            "pipeline.sub.first",
            "pipeline.sub.second",
        ]
        before = code_digest.code_digest(("pipeline.stage",))
        (pkg / "unused.py").write_text("X = 3\n")
        code_digest.clear_cache()
        assert code_digest.code_digest(("pipeline.stage",)) == before  # not reachable: not part of it
        (pkg / "sub" / "deep.py").write_text("VALUE = 40.0\n")
        code_digest.clear_cache()
        assert code_digest.code_digest(("pipeline.stage",)) != before
    finally:
        code_digest.clear_cache()


def test_the_code_index_spares_the_parsing_yet_never_hides_a_change(tmp_path, monkeypatch):
    """A later process takes unchanged files' digests and imports from the index (no parsing);
    a file edited since, or too close to the index's writing to tell, is read again."""
    pkg = tmp_path / "pipeline"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "stage.py").write_text("from pipeline import deep\n")
    (pkg / "deep.py").write_text("VALUE = 4.0\n")
    monkeypatch.setattr(code_digest, "SOURCE_ROOT", tmp_path)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    old = time.time() - 10  # the files are older than the index by more than the racy window
    for f in pkg.iterdir():
        os.utime(f, (old, old))
    code_digest.clear_cache()
    try:
        first = code_digest.code_digest(("pipeline.stage",))
        assert code_digest.index_path().is_file()
        code_digest.clear_cache()  # a new process
        real = code_digest._imported_names
        monkeypatch.setattr(code_digest, "_imported_names", lambda *a: pytest.fail("parsed an unchanged file"))
        assert code_digest.code_digest(("pipeline.stage",)) == first
        monkeypatch.setattr(code_digest, "_imported_names", real)
        # An edit gives the file a new modification time: its entry no longer matches.
        (pkg / "deep.py").write_text("VALUE = 5.0\n")
        code_digest.clear_cache()
        assert code_digest.code_digest(("pipeline.stage",)) != first
        # A file whose time is within the racy window of the index's writing is never trusted.
        (pkg / "deep.py").write_text("VALUE = 4.0\n")
        code_digest.clear_cache()
        code_digest.code_digest(("pipeline.stage",))  # index written now, deep.py just modified
        code_digest.clear_cache()
        parsed = []
        monkeypatch.setattr(
            code_digest, "_imported_names", lambda src, name, pkg_: parsed.append(name) or real(src, name, pkg_)
        )
        assert code_digest.code_digest(("pipeline.stage",)) == first
        assert "pipeline.deep" in parsed
    finally:
        code_digest.clear_cache()


def test_a_constant_changed_deep_inside_a_stage_makes_its_units_stale(processed_session, source_copy):
    cloud = STAGES["cloud"]
    assert "pipeline.cloud.normals" in code_digest.module_closure(cloud.code_modules())
    assert {s for (stage, _), (s, _r) in status_of(processed_session).items() if stage == "cloud"} == {"fresh"}

    normals = source_copy / "pipeline" / "cloud" / "normals.py"
    text = normals.read_text()
    assert "l1 > 4.0 * np.maximum" in text
    normals.write_text(text.replace("l1 > 4.0 * np.maximum", "l1 > 40.0 * np.maximum"))
    code_digest.clear_cache()  # as a new process would see it

    rows = status_of(processed_session)
    assert {rows[("cloud", v)] for v in range(8)} == {("stale", "code changed")}
    res = actions.run(processed_session, ["decode", "cloud"])
    assert ("cloud", 3) in computed(res) and len([c for c in computed(res) if c[0] == "cloud"]) == 8
    stamp = json.loads((processed_session / "work" / "cloud" / "view-003.stamp.json").read_text())
    assert stamp["code"] == cloud.code_digest() and "version" not in stamp


def test_stage_specs_have_no_hand_kept_version():
    for spec in STAGES.values():
        assert not hasattr(spec, "version")
        assert spec.code_digest() != STAGES["decode"].code_digest() or spec.name == "decode"


# -- damaged outputs ---------------------------------------------------------------------------


def _flip(path: Path, at: int, n: int = 64) -> bytes:
    data = path.read_bytes()
    damaged = bytearray(data)
    for i in range(at, at + n):
        damaged[i] ^= 0xFF
    path.write_bytes(bytes(damaged))  # same size: the cheap size check cannot see it
    return data


def test_damaged_observations_are_recomputed_not_used(processed_session):
    npz = processed_session / "work" / "decode" / "view-002.npz"
    good = _flip(npz, len(npz.read_bytes()) // 2)
    rows = status_of(processed_session, verify=True)
    assert rows[("decode", 2)] == (
        "stale",
        "work/decode/view-002.npz differs from its stamp (changed on disk after it was written)",
    )
    assert rows[("cloud", 2)][0] == "stale" and rows[("cloud", 1)][0] == "fresh"
    # A cloud parameter makes every cloud unit read its observations: view 2's is found damaged.
    res = actions.run(processed_session, ["cloud"], sets=["cloud.z_min_mm=2.0"])
    assert npz.read_bytes() == good  # recomputed, byte for byte what it was
    view2 = next(r for r in res if r.view == 2)
    assert any(
        "work/decode/view-002.npz had changed on disk" in w and "recomputed decode view 002" in w
        for w in view2.metrics["warnings"]
    )


def test_damaged_cloud_is_recomputed_before_register_reads_it(processed_session):
    ply = processed_session / "work" / "cloud" / "view-003.ply"
    good = _flip(ply, 2000)
    assert status_of(processed_session)[("cloud", 3)][0] == "fresh"  # cheap status: sizes only
    res = actions.run(processed_session, ["register"])
    assert ply.read_bytes() == good
    assert any("work/cloud/view-003.ply" in w for w in res[0].metrics["warnings"])
    assert all(
        state == "fresh"
        for (stage, _), (state, _r) in status_of(processed_session, verify=True).items()
        if stage in ("decode", "cloud", "register")
    )


def test_upstream_file_read_without_the_hashing_reader_is_still_checked(processed_session, monkeypatch):
    # A stage whose reader does not hash (plain open): the runner digests what it asked for.
    from pipeline.decode.observations import Observations

    spec = STAGES["cloud"]

    def plain_work(ctx):
        path = ctx.input("decode", "observations", ctx.view)
        data = path.read_bytes()
        ctx.output("cloud").write_bytes(data[:10])
        return {}

    monkeypatch.setitem(STAGES, "cloud", type(spec)(**{**spec.__dict__, "work": plain_work}))
    npz = processed_session / "work" / "decode" / "view-005.npz"
    good = _flip(npz, 100)
    res = actions.run(processed_session, ["cloud"], sets=["cloud.z_min_mm=2.0"])
    assert npz.read_bytes() == good
    assert Observations.load(npz).x.size > 0
    assert any("view-005.npz" in w for r in res for w in r.metrics.get("warnings", []))


# -- leftovers, config, the raw index --------------------------------------------------------------


def test_leftover_temporaries_of_a_killed_run_are_removed(processed_session):
    work = processed_session / "work"
    leftovers = [
        work / "cloud" / "view-003.tmp-0badf00d.ply",
        work / "decode" / "view-001.tmp-12345678.tmp-9abcdef0.npz",
        work / "cloud" / "view-004.stamp.tmp-deadbeef.json",
        work / "config.resolved.tmp-cafe0123.json",
        work / "raw-digests.tmp-cafe4567.json",
    ]
    for path in leftovers:
        path.write_bytes(b"half")
    keep = work / "cloud" / "notes.txt"
    keep.write_text("mine")
    assert computed(actions.run(processed_session, ["decode", "cloud"])) == []
    assert [p for p in leftovers if p.exists()] == [] and keep.read_text() == "mine"


def test_fresh_run_writes_nothing(processed_session, monkeypatch):
    from pipeline import digest_index

    monkeypatch.setattr(digest_index, "RACY_NS", 0)  # the copy's files are trusted at once
    actions.run(processed_session, ["decode", "cloud"])  # the index settles
    before = {
        p: (p.stat().st_mtime_ns, p.stat().st_size)
        for p in processed_session.rglob("*")
        if p.is_file() and p.name != ".lock"
    }
    assert computed(actions.run(processed_session, ["decode", "cloud"])) == []
    after = {
        p: (p.stat().st_mtime_ns, p.stat().st_size)
        for p in processed_session.rglob("*")
        if p.is_file() and p.name != ".lock"
    }
    assert after == before  # config.resolved.json included: unchanged, so not rewritten


@pytest.fixture
def counted_hashing(monkeypatch):
    """Count the captured files the index reads (and trust entries at once: no racy window)."""
    from pipeline import digest_index

    read: list[str] = []
    real = digest_index.digest_file

    def counting(path):
        read.append(Path(path).name)
        return real(path)

    monkeypatch.setattr(digest_index, "digest_file", counting)
    monkeypatch.setattr(digest_index, "RACY_NS", 0)
    return read


def test_status_rehashes_only_the_captured_files_that_changed(processed_session, counted_hashing):
    actions.status(processed_session)  # the copy has new inodes: hashed once
    counted_hashing.clear()
    rows = status_of(processed_session)
    assert counted_hashing == [] and rows[("decode", 3)] == ("fresh", "")

    image = processed_session / "views" / "003" / "07.png"
    image.write_bytes(image.read_bytes() + b"\0")  # trailing junk: a different file
    rows = status_of(processed_session)
    assert counted_hashing == ["07.png"]
    assert rows[("decode", 3)] == ("stale", "inputs changed: views/003/07.png")
    assert rows[("decode", 2)] == ("fresh", "")

    counted_hashing.clear()
    status_of(processed_session, verify=True)
    assert len(counted_hashing) == 8 * 21  # every view.json and image, trusting nothing


def test_a_file_changed_right_after_hashing_is_not_trusted(tmp_path, monkeypatch):
    # git's racy-entry rule: a file as young as its hashing is hashed again next time.
    from pipeline.digest_index import DigestIndex

    (tmp_path / "work").mkdir()
    f = tmp_path / "a.bin"
    f.write_bytes(b"one")
    index = DigestIndex(tmp_path, tmp_path / "work")
    first = index.digest(f)
    index.save()
    st = f.stat()
    f.write_bytes(b"two")  # same size, within the same clock tick perhaps
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))  # even its mtime put back
    again = DigestIndex(tmp_path, tmp_path / "work")
    assert again.digest(f) != first and again.hashed == 1


def test_unwritable_index_is_no_error(processed_session, counted_hashing):
    index = processed_session / "work" / "raw-digests.json"
    index.unlink()
    index.mkdir()  # cannot be read or replaced, even by root
    assert {s for s, _r in status_of(processed_session).values() if s != "missing"} == {"fresh"}
    assert computed(actions.run(processed_session, ["decode", "cloud"])) == []


def _read_only(session: Path) -> list[str]:
    """A command prefix under which ``session`` is read-only: its modes for a user, a read-only
    bind mount for root (who ignores modes); the test is skipped where neither is possible."""
    for path in [session, *session.rglob("*")]:
        path.chmod(path.stat().st_mode & ~0o222)
    if os.geteuid() != 0:
        return []
    prefix = [
        "unshare",
        "-m",
        "sh",
        "-c",
        f'mount --bind "{session}" "{session}" && mount -o remount,bind,ro "{session}" && exec "$@"',
        "sh",
    ]
    probe = subprocess.run([*prefix, "sh", "-c", f'! touch "{session}/probe" 2>/dev/null'], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("running as root without a way to mount the session read-only (unshare -m)")
    return prefix


def test_read_only_processed_session_can_be_inspected_and_run(processed_session):
    prefix = _read_only(processed_session)
    try:
        status = subprocess.run(
            [*prefix, *P3D, "status", str(processed_session)], capture_output=True, text=True, cwd=ROOT, timeout=300
        )
        assert status.returncode == 0, status.stderr
        assert "decode     view 000  fresh" in status.stdout
        run = subprocess.run(
            [*prefix, *P3D, "run", str(processed_session), "--to", "cloud"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=300,
        )
        assert run.returncode == 0, run.stderr
        assert "cloud      0 computed, 8 fresh" in run.stdout
        # Something to compute on read-only media: one clear line, no traceback.
        stale = subprocess.run(
            [*prefix, *P3D, "cloud", str(processed_session), "--set", "cloud.z_min_mm=2.0"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=300,
        )
        assert stale.returncode != 0 and "Traceback" not in stale.stderr, stale.stderr
    finally:
        for path in [processed_session, *processed_session.rglob("*")]:
            path.chmod(path.stat().st_mode | 0o200)
