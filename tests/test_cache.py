"""Digests and atomic writes."""

from pathlib import Path

import numpy as np
import pytest

from pipeline.cache import atomic_path, canonical_json, digest_file, load_npz, write_npz_atomic


def test_canonical_json_ignores_key_order():
    assert canonical_json({"b": 1, "a": [1.5, 2]}) == canonical_json({"a": [1.5, 2], "b": 1})


def test_digest_is_content_not_name(tmp_path: Path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"same")
    b.write_bytes(b"same")
    assert digest_file(a) == digest_file(b)
    b.write_bytes(b"diff")
    assert digest_file(a) != digest_file(b)


def test_failed_atomic_write_leaves_old_content_and_no_temporary(tmp_path: Path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_npz_round_trip_without_pickle(tmp_path: Path):
    write_npz_atomic(tmp_path / "a.npz", x=np.arange(4.0), n=np.int32(3))
    back = load_npz(tmp_path / "a.npz")
    assert np.array_equal(back["x"], np.arange(4.0)) and int(back["n"]) == 3
    with pytest.raises(TypeError):
        write_npz_atomic(tmp_path / "b.npz", x=np.array([{"a": 1}], dtype=object))
