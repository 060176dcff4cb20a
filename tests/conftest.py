"""Shared fixtures: copies of the checked-in sample session, raw and processed."""

from __future__ import annotations

from pathlib import Path

import pytest
from support import EXTERNAL, SAMPLE, copy_session, require_external

from pipeline import actions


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
    dst = copy_session(simplified_sample, tmp_path_factory.mktemp("meshed") / "bust", with_work=True, with_truth=True)
    actions.run(dst, ["mesh"])
    return dst
