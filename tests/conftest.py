"""Shared fixtures: copies of the checked-in sample session, raw and processed."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from capture.sim.truth import truth_dir
from pipeline import actions

ROOT = Path(__file__).resolve().parent.parent
SESSIONS = ROOT / "sessions"
SAMPLE = SESSIONS / "sample-bust"
#: Third-party test data, read in place (read-only in CI): ``../shared/data/external``.
EXTERNAL = Path(os.environ.get("P3D_EXTERNAL_DATA", ROOT.parent / "shared" / "data" / "external"))


def copy_session(src: Path, dst: Path, with_work: bool = False, with_truth: bool = False) -> Path:
    """Copy a session (never touching the original); optionally its work/ and its truth."""
    ignore = None if with_work else shutil.ignore_patterns("work", "exports")
    shutil.copytree(src, dst, ignore=ignore)
    if with_truth:
        shutil.copytree(truth_dir(src), truth_dir(dst))
    return dst


def restamp(path: Path) -> Path:
    """Vouch for a stage output a test replaced by hand: the stamp that lists it takes its new
    digest and size, as if its stage had written it (the runner would otherwise find it changed
    on disk since it was written, and recompute it)."""
    import json

    from pipeline.cache import digest_file

    path = Path(path)
    root = next(p for p in path.parents if (p / "session.json").is_file())
    rel = path.relative_to(root).as_posix()
    for stamp_path in (root / "work").glob("*/*.stamp.json"):
        stamp = json.loads(stamp_path.read_text())
        if rel in stamp.get("outputs", {}):
            stamp["outputs"][rel] = digest_file(path)
            stamp["output_sizes"][rel] = path.stat().st_size
            stamp_path.write_text(json.dumps(stamp))
            return path
    raise AssertionError(f"no stamp lists {rel}")


def require_external(*parts: str) -> Path:
    """A folder of the shared third-party data, read in place.

    Absent (a clone outside this workspace): the test is skipped with a message naming the
    folder. Under ``CI=true`` the data is promised beside the clone, so its absence fails.
    """
    folder = EXTERNAL.joinpath(*parts)
    if not folder.is_dir():
        message = (f"third-party test data not found: {folder} "
                   f"(put ../shared beside the clone or set P3D_EXTERNAL_DATA)")
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return folder


@pytest.fixture(scope="session")
def external_data() -> Path:
    """The shared third-party data folder (skipped when absent, failing under CI=true)."""
    require_external()
    if not (EXTERNAL / "README.md").is_file():
        pytest.fail(f"{EXTERNAL} has no README.md: not the shared third-party data folder")
    return EXTERNAL


@pytest.fixture(scope="session")
def processed_sample(tmp_path_factory) -> Path:
    """The sample session with decode and cloud run once (read-only: copy before changing)."""
    dst = copy_session(SAMPLE, tmp_path_factory.mktemp("processed") / "sample-bust", with_truth=True)
    actions.run(dst, ["decode", "cloud"])
    return dst


@pytest.fixture
def raw_session(tmp_path) -> Path:
    """A private copy of the sample session, nothing computed."""
    return copy_session(SAMPLE, tmp_path / "s")


@pytest.fixture
def processed_session(processed_sample, tmp_path) -> Path:
    """A private copy of the processed sample session."""
    return copy_session(processed_sample, tmp_path / "s", with_work=True)


@pytest.fixture(scope="session")
def simplified_sample(tmp_path_factory) -> Path:
    """The sample session run through simplify once (read-only: copy before changing).

    The mesh, export and render tests start from it.
    """
    dst = copy_session(SAMPLE, tmp_path_factory.mktemp("simplified") / "sample-bust", with_truth=True)
    actions.run(dst, ["decode", "cloud", "register", "fuse", "simplify"])
    return dst


@pytest.fixture(scope="session")
def meshed_sample(simplified_sample, tmp_path_factory) -> Path:
    """The sample session meshed with the defaults, in a folder named ``bust`` (exports are
    named after it), its truth beside it (read-only: copy before changing). Poisson runs once
    for the mesh and export tests alike."""
    dst = copy_session(simplified_sample, tmp_path_factory.mktemp("meshed") / "bust", with_work=True,
                       with_truth=True)
    actions.run(dst, ["mesh"])
    return dst
