"""Time and peak memory of decode + cloud for one view, in a fresh process.

``python -m bench.one_view SESSION VIEW`` prints one JSON line:
read-only time of the 20 PNGs, then the whole decode + cloud (reading and
writing included), each the best of ``--repeat`` runs, and the process's peak RSS.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2

from pipeline.cloud.build import build_cloud
from pipeline.config import resolve_config
from pipeline.decode import decode_view_files
from pipeline.formats.ply import write_ply
from pipeline.session import Session
from pipeline.stages import peak_rss_mb


def read_only(paths: list[Path]) -> float:
    t = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:
        images = list(pool.map(lambda p: cv2.imread(str(p), cv2.IMREAD_UNCHANGED), paths))
    assert all(im is not None for im in images)
    return time.perf_counter() - t


def decode_and_cloud(session: Session, view: int, out: Path) -> tuple[float, int]:
    config = resolve_config(None, session.config_path)
    m = session.manifest
    t = time.perf_counter()
    obs = decode_view_files(session.image_paths(view), m.camera.width, m.camera.height, config.decode,
                            projector_width=m.projector.width)
    obs.save(out / "obs.npz")
    cloud = build_cloud(obs.x, obs.y, obs.column, obs.quality, obs.white, session.calibration, config.cloud)
    write_ply(out / "cloud.ply", cloud.points, normals=cloud.normals, grey=cloud.grey)
    return time.perf_counter() - t, len(cloud.points)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("session", type=Path)
    ap.add_argument("view", type=int)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    session = Session(args.session)
    paths = session.image_paths(args.view)
    reads, whole = [], []
    n = 0
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):  # interleaved so both see the same page cache and load
            reads.append(read_only(paths))
            # A fresh folder each time: a view is computed once in a scan, so its outputs are
            # new files (replacing an old 10 MB file costs another ~12 ms here).
            out = Path(tmp) / str(rep)
            out.mkdir()
            s, n = decode_and_cloud(session, args.view, out)
            whole.append(s)
    print(json.dumps({"read_s": min(reads), "decode_cloud_s": min(whole), "points": n,
                      "peak_rss_mb": peak_rss_mb()}))


if __name__ == "__main__":
    main()
