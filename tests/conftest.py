"""Shared fixtures: copies of the checked-in sample session, raw and processed; two passes of the bust and their merge."""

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


@pytest.fixture(scope="session")
def whole_passes(processed_sample, tmp_path_factory) -> tuple[Path, Path]:
    """(upright, upside-down) passes of the bust, each processed through register (read-only): the
    upright one is the sample, the flipped one rendered here at the same size (512 × 384, 8 views)."""
    from capture.sim import capture_sim_session
    from capture.sim.params import SimRigParams

    root = tmp_path_factory.mktemp("whole")
    upright = copy_session(processed_sample, root / "upright", with_work=True, with_truth=True)
    flipped = root / "flipped"
    capture_sim_session(
        flipped, SimRigParams(camera_width=512, camera_height=384, views=8, seed=8, object_pose="upside-down")
    )
    for s in (upright, flipped):
        actions.run(s, ["decode", "cloud", "register"])
    return upright, flipped


@pytest.fixture(scope="session")
def whole_merge(whole_passes, tmp_path_factory) -> tuple[Path, list]:
    """The two passes merged through export into a folder named ``whole`` (read-only), and the runner's results."""
    from pipeline.merge.run import merge

    out = tmp_path_factory.mktemp("whole-merge") / "whole"
    return out, merge(out, list(whole_passes), stop="export")
