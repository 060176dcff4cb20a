"""Time and peak memory of decode + cloud for one view, in a fresh process.

``python -m bench.one_view SESSION VIEW`` prints one JSON line: the time of only
reading the 20 PNGs; decode + cloud, reading included, outputs in memory (what the
issue's 1.5x target is about); writing the two outputs (observations and cloud); the
two together; each the best of ``--repeat`` runs (medians of the first two too), and
the process's peak RSS. Reading and the rest alternate, so both see the same load.

The read time is OpenCV's (``cv2.imread``, libpng), the reference; the decoder itself reads
plain grey PNGs with ``pipeline.decode.png_fast`` in about 0.4 of that time, and that read is
timed too (``read_p3d_s``): against it the ratio is higher, and both are printed.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from pipeline.cloud.build import build_cloud
from pipeline.config import resolve_config
from pipeline.formats.ply import write_ply
from pipeline.session import Session
from pipeline.stages import peak_rss_mb


def read_only(paths: list[Path]) -> float:
    t = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:
        images = list(pool.map(lambda p: cv2.imread(str(p), cv2.IMREAD_UNCHANGED), paths))
    assert all(im is not None for im in images)
    return time.perf_counter() - t


def read_p3d(paths: list[Path], width: int, height: int) -> float:
    """Seconds to read the images with the decoder's own reader (2 threads, as above)."""
    from pipeline.decode.images import read_image

    t = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(lambda p: read_image(p, width, height), paths))
    return time.perf_counter() - t


def decode_and_cloud(session: Session, view: int, out: Path) -> tuple[float, float, int]:
    """Seconds of decode + cloud (reading the PNGs included, outputs in memory), seconds
    of writing the two outputs (observations .npz and cloud .ply), and the points."""
    config = resolve_config(None, session.config_path)
    m = session.manifest
    t = time.perf_counter()
    obs = session.codec.decode_files(session.image_paths(view), m.camera.width, m.camera.height, config.decode)
    t_decode = time.perf_counter() - t
    t = time.perf_counter()
    obs.save(out / "obs.npz")
    t_write = time.perf_counter() - t
    t = time.perf_counter()
    cloud = build_cloud(
        obs.x,
        obs.y,
        obs.column,
        obs.quality,
        obs.white,
        session.calibration,
        config.cloud,
        grid_column=obs.grid_column(),
    )
    t_cloud = time.perf_counter() - t
    t = time.perf_counter()
    write_ply(out / "cloud.ply", cloud.points, normals=cloud.normals, grey=cloud.grey)
    t_write += time.perf_counter() - t
    return t_decode + t_cloud, t_write, len(cloud.points)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("session", type=Path)
    ap.add_argument("view", type=int)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    session = Session(args.session)
    paths = session.image_paths(args.view)
    reads, reads_p3d, whole, writes, with_writes = [], [], [], [], []
    n = 0
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):  # interleaved so both see the same page cache and load
            reads.append(read_only(paths))
            reads_p3d.append(read_p3d(paths, session.manifest.camera.width, session.manifest.camera.height))
            # A fresh folder each time: a view is computed once in a scan, so its outputs are
            # new files (replacing an old 10 MB file costs another ~12 ms here).
            out = Path(tmp) / str(rep)
            out.mkdir()
            compute, write, n = decode_and_cloud(session, args.view, out)
            whole.append(compute)
            writes.append(write)
            with_writes.append(compute + write)
    print(
        json.dumps(
            {
                "read_s": min(reads),
                "read_p3d_s": min(reads_p3d),
                "decode_cloud_s": min(whole),
                "write_s": min(writes),
                "with_writes_s": min(with_writes),
                "read_median_s": float(np.median(reads)),
                "decode_cloud_median_s": float(np.median(whole)),
                "points": n,
                "peak_rss_mb": peak_rss_mb(),
            }
        )
    )


if __name__ == "__main__":
    main()
