"""The README's "Measured" table, made from the benches' results files.

    .venv/bin/python -m bench.readme_table            # rewrite the table from bench/results/*.json
    .venv/bin/python -m bench.readme_table --update   # first copy build/bench/results/*.json over them
    .venv/bin/python -m bench.readme_table --check    # exit 1 when README.md and the results disagree

Each row of :data:`ROWS` is a template whose fields name a bench's figure
(``{run[median_um_worst]:.1f}`` is ``bench/results/run.json``'s figure ``median_um_worst``);
the table goes between :data:`START` and :data:`END` in README.md. A figure missing from
its results file is an error naming both.
"""

from __future__ import annotations

import argparse
import json
import shutil
import string
import sys
from pathlib import Path

from bench.results import CHECKED_IN, FRESH, ROOT

README = ROOT / "README.md"
START = "<!-- measured-table: made by `python -m bench.readme_table` from bench/results/*.json; do not edit -->"
END = "<!-- /measured-table -->"

#: (what, measured, target): each a template over the results files' figures.
ROWS: list[tuple[str, str, str]] = [
    (
        "cloud distance to the true surface, median / RMS, worst of 8 views",
        "{run[median_um_worst]:.1f} / {run[rms_um_worst]:.1f} µm",
        "≤ 15 / ≤ 30 µm",
    ),
    ("points farther than 0.5 mm", "{run[beyond_pct_worst]:.3g} %", "≤ 0.1 %"),
    (
        "completeness of the lit, visible surface (of the part within 75° of both devices); the most a perfect "
        "decoder of this pattern set reaches (lines one projector column apart)",
        "{run[completeness_pct_min]:.1f}–{run[completeness_pct_max]:.1f} % ({run[completeness_facing_pct_min]:.1f}–"
        "{run[completeness_facing_pct_max]:.1f} %); {run[completeness_line_bound_pct_min]:.1f}–"
        "{run[completeness_line_bound_pct_max]:.1f} %",
        "≥ 99 %",
    ),
    (
        "decode + cloud of one view, reading its PNGs included (outputs in memory); with its two outputs written",
        "{run[speed_ratio_min]:.2f}–{run[speed_ratio_max]:.2f} × the read time, best of 9 on each of the "
        "{run[speed_views]} views (medians {run[speed_ratio_median_min]:.2f}–{run[speed_ratio_median_max]:.2f} ×; "
        "e.g. {run[speed_example_ms]:.0f} vs {run[speed_example_read_ms]:.0f} ms); "
        "{run[speed_with_writes_ratio_min]:.2f}–{run[speed_with_writes_ratio_max]:.2f} × with the writes; "
        "{run[peak_rss_mb]:.0f} MB peak",
        "≤ 1.5 ×; ≤ 1.5 GB",
    ),
    (
        "registration, worst of 8 views (rotation / translation; reported angles "
        "{run[reported_off_deg_min]:.2g}–{run[reported_off_deg_max]:.2g}° off)",
        "{run[rotation_deg_worst]:.4f}° / {run[translation_um_worst]:.1f} µm",
        "≤ 0.01° / ≤ 10 µm",
    ),
    (
        "two 240k-point views refined, ours vs Open3D point-to-plane, to the same residual",
        "{register_vs_open3d[ours_s]:.2f} s vs {register_vs_open3d[open3d_s]:.2f} s "
        "({register_vs_open3d[ours_rotation_deg]:.4f}° vs {register_vs_open3d[open3d_rotation_deg]:.4f}° from the truth)",
        "no slower",
    ),
    (
        "Stanford bunny from bun.conf ± 5° / 5 mm: spread over starts; distance to bun.conf",
        "{bunny[spread_deg]:.5f}°; {bunny[conf_rotation_deg]:.2f}° / {bunny[conf_translation_mm]:.2f} mm (Open3D's own "
        "registration lands {bunny[open3d_from_ours_deg]:.2f}° from ours and {bunny[open3d_from_conf_deg]:.2f}° from "
        "bun.conf; both fit the scans better than bun.conf)",
        "0.1° / 0.2 mm",
    ),
    (
        "fusion in the overlaps: RMS to the truth, best single view → fused; layer thickness; 10 mm patches worse "
        "than the locally best view beyond the measure's noise",
        "{fuse_simplify[rms_best_view_um]:.1f} → {fuse_simplify[rms_fused_um]:.1f} µm; "
        "{fuse_simplify[thickness_before_um]:.1f} → {fuse_simplify[thickness_after_um]:.1f} µm; "
        "{fuse_simplify[patch_worse_beyond_noise_pct]:.0f} % ({fuse_simplify[absorb_worse_beyond_noise_pct_min]:.0f}–"
        "{fuse_simplify[absorb_worse_beyond_noise_pct_max]:.0f} % with `fuse.absorb`)",
        "nowhere worse; seams gone",
    ),
    (
        "register + fuse + simplify",
        "{fuse_simplify[total_best_s]:.2f} s best, {fuse_simplify[total_median_s]:.2f} s median of "
        "{fuse_simplify[repeat]}",
        "≤ 10 s",
    ),
    (
        "PCA simplification against a voxel grid at 10 / 25 / 50 %, curved regions: RMS; gap to the nearest point",
        "{simplify_detail[pca_rms_um_10]:.1f} vs {simplify_detail[voxel_rms_um_10]:.1f} / "
        "{simplify_detail[pca_rms_um_25]:.1f} vs {simplify_detail[voxel_rms_um_25]:.1f} / "
        "{simplify_detail[pca_rms_um_50]:.1f} vs {simplify_detail[voxel_rms_um_50]:.1f} µm; "
        "{simplify_detail[pca_gap_um_10]:.0f} vs {simplify_detail[voxel_gap_um_10]:.0f} / "
        "{simplify_detail[pca_gap_um_25]:.0f} vs {simplify_detail[voxel_gap_um_25]:.0f} / "
        "{simplify_detail[pca_gap_um_50]:.0f} vs {simplify_detail[voxel_gap_um_50]:.0f} µm",
        "PCA measurably better",
    ),
    (
        "mesh, default (screened Poisson) at {mesh[points_k]:.0f}k points: RMS to the truth of the surface backed by "
        "data (`trimmed.ply`); covered; the watertight `mesh.ply`",
        "{mesh[trimmed_rms_um]:.1f} µm; {mesh[covered_pct]:.1f} %; {mesh[checks]}; {mesh[stage_s]:.1f} s, "
        "{mesh[peak_mb]:.0f} MB",
        "≤ 40 µm; ≥ 98 %; ≤ 30 s",
    ),
    (
        "export of a 2 M-point cloud and a 1 M-face mesh, every format read back by another reader",
        "{export[read_back]}, ≤ {export[max_error_um_bound]:g} µm off; {export[fastest_s]:.2f} s "
        "({export[fastest_format]}) … {export[slowest_s]:.1f} s ({export[slowest_format]}, {export[slowest_mb]:.0f} "
        "MB) a file",
        "no truncation",
    ),
    ("render: 18 previews + contact sheet of a 1 M-face mesh and 1 M points", "{render[total_s]:.1f} s", "—"),
    (
        "calibration (11 × 8 board, 25 poses): camera / projector reprojection RMS; turntable axis / origin",
        "{calibration[camera_rms]:.3f} / {calibration[projector_rms]:.3f} px; "
        "{calibration[axis_deg]:.3f}° / {calibration[origin_mm]:.3f} mm",
        "≤ 0.1 / 0.15 px; 0.05° / 0.1 mm",
    ),
    (
        "fused clouds (object frame) with the recovered calibration vs the true one; camera-frame clouds (after a "
        "rigid fit)",
        "{calibration[fused_um]:.1f} µm RMS ({calibration[truth_true_cal_um]:.1f} / "
        "{calibration[truth_recovered_cal_um]:.1f} µm from the true surface); "
        "{calibration[cloud_um]:.0f} µm ({calibration[cloud_rigid_um]:.1f} µm)",
        "≤ 20 µm",
    ),
    (
        "pattern set phase-gray (N = 8 steps, period 8, projector gamma 2.2), one 2048×1536 view: median / RMS "
        "distance to the true surface, completeness, decode + cloud against reading the images",
        "{patterns[phase_gray_median_um]:.1f} / {patterns[phase_gray_rms_um]:.1f} µm; "
        "{patterns[phase_gray_completeness_pct]:.2f} %; {patterns[phase_gray_speed_ratio]:.2f} ×",
        "≤ 8 / ≤ 16 µm; ≥ 99.5 %; ≤ 1.5 ×",
    ),
    (
        "real kamino410 board: plane RMS, integer → sub-pixel codes",
        "{kamino410[integer_plane_rms]:.2f} → {kamino410[edges_plane_rms]:.2f} units (the rest is the reference "
        "projector calibration's bow: its own fitted corners triangulate {kamino410[corners_out_of_plane]:.2f} units "
        "out of plane)",
        "≤ 1 unit",
    ),
    (
        "real SLStudio skull (Gray, 2x3): median distance from the authors' points to ours; noise × theirs; "
        "coverage within 0.5 mm; Gray vs 2x3 per ray; p3d calibrate on its 6 poses: camera / projector / stereo RMS",
        "{real[gray_nn_median_mm]:.3f}, {real[phase2x3_nn_median_mm]:.3f} mm; {real[gray_noise_ratio]:.2f}, "
        "{real[phase2x3_noise_ratio]:.2f} ×; {real[gray_coverage]:.1%}, {real[phase2x3_coverage]:.1%}; "
        "{real[gray_vs_2x3_median_mm]:.3f} mm; {real[calib_camera_rms_px]:.3f} / {real[calib_projector_rms_px]:.3f} / "
        "{real[calib_stereo_rms_px]:.3f} px (authors' 0.282 / 0.463 / 0.422)",
        "≤ 0.08 mm; ≤ 0.5 ×; ≥ 99 %; ≤ 0.10 mm; no worse",
    ),
    (
        "capture: last full-resolution view → registered cloud, processing while capturing / after",
        "{capture_overlap[overlap_s]:.1f} s / {capture_overlap[after_s]:.1f} s",
        "seconds",
    ),
    (
        "report of the 8-view session: size; open to first frame in headless Chromium",
        "{report[size_mb]:.1f} MB through simplify ({report[size_with_mesh_mb]:.1f} MB with a "
        "{report[mesh_faces_k]:.0f}k-face mesh); {report[open_s]:.1f} s ({report[open_with_mesh_s]:.1f} s)",
        "< 30 MB; < 5 s",
    ),
    (
        "VDI/VDE 2634-2 acceptance test on the virtual rig, one 2048×1536 view per placement (3 spheres, 7 ball "
        "bars, 6 plates), worst placement: PS / PF / SD / F; the same with `--profile precise`",
        "{verify[default_PS_um]:+.1f} / {verify[default_PF_um]:.1f} / {verify[default_SD_um]:+.1f} / "
        "{verify[default_F_um]:.1f} µm; {verify[precise_PS_um]:+.1f} / {verify[precise_PF_um]:.1f} / "
        "{verify[precise_SD_um]:+.1f} / {verify[precise_F_um]:.1f} µm",
        "\\|PS\\| ≤ 10, PF ≤ 60, \\|SD\\| ≤ 20, F ≤ 60 µm",
    ),
    (
        "p3d merge of two passes (the bust upright and on its side, 8 views each, 1024×768) with no prior pose: "
        "the second pass against the truth; random starting orientations that failed; the whole outer surface "
        "covered, one pass → merge; fused cloud and trimmed mesh RMS to the truth; align / whole merge time",
        "{whole[pass_rotation_deg]:.4f}° / {whole[pass_translation_um]:.1f} µm; {whole[starts_failed]} of "
        "{whole[starts]}; {whole[coverage_whole_one_pct]:.1f} → {whole[coverage_whole_merge_pct]:.1f} % "
        "(lit and visible: {whole[coverage_lit_pct]:.1f} %); {whole[fused_rms_um]:.1f} µm, {whole[mesh_rms_um]:.1f} µm; "
        "{whole[align_s]:.1f} s / {whole[merge_s]:.0f} s",
        "≤ 0.01° / ≤ 10 µm; 0; — (≥ 99 % lit); ≤ 15, ≤ 30 µm; ≤ 10 s / ≤ 90 s",
    ),
    (
        "start-up, best of 9 fresh interpreters: `p3d --help`; `p3d status` of the sample session (8 views)",
        "{startup[help_s]:.2f} s, {startup[help_mb]:.0f} MB; {startup[status_sample_s]:.2f} s",
        "≤ 0.3 s, ≤ 80 MB; ≤ 0.3 s",
    ),
    (
        "p3d batch, 8 copies of the sample session (512×384, decode → register): 2 single-thread worker processes "
        "against 1; the default layout against `p3d run` on each session one after another",
        "{batch[speedup_2_workers]:.2f} × ({batch[sessions_per_min_1_worker]:.1f} → "
        "{batch[sessions_per_min_2_workers]:.1f} sessions/min); {batch[overhead_pct]:+.1f} % "
        "({batch[seconds_p3d_batch_default]:.1f} vs {batch[seconds_p3d_run_sequential]:.1f} s)",
        "≥ 1.7 ×; ≤ +5 %",
    ),
    (
        "colour, virtual rig {colour[resolution]}, 8 views: per-point albedo against the truth, ΔE00 median / 95th "
        "percentile; between neighbouring points of different views, median; time added to the stages it touches",
        "{colour[albedo_de_median]:.2f} / {colour[albedo_de_p95]:.2f}; {colour[seam_de_median]:.2f}; "
        "{colour[added_time_pct]:.1f} %",
        "≤ 2 / ≤ 5; ≤ 1.5; ≤ 15 %",
    ),
    (
        "textured mesh of that colour session: mm per texel / per camera pixel on the surface; the texture at the "
        "fused points against their colour, ΔE00 median; seconds it adds",
        "{colour[texel_mm]:.3f} / {colour[camera_pixel_mm]:.3f} mm; {colour[texture_de_median]:.2f}; "
        "{colour[texture_seconds]:.1f} s",
        "texel ≤ pixel; ≤ 2; —",
    ),
]


def benches() -> list[str]:
    """The benches the rows read, in order of first use."""
    out: list[str] = []
    for row in ROWS:
        for cell in row:
            for _, field, _, _ in string.Formatter().parse(cell):
                if field and field.split("[")[0] not in out:
                    out.append(field.split("[")[0])
    return out


def read_results(folder: Path = CHECKED_IN) -> dict[str, dict]:
    """{bench: figures} of every bench the rows read; a missing file is an error naming it."""
    out = {}
    for bench in benches():
        path = folder / f"{bench}.json"
        if not path.is_file():
            raise SystemExit(f"error: {path}: no results file (the README table reads bench {bench!r})")
        out[bench] = json.loads(path.read_text(encoding="utf-8"))["figures"]
    return out


def render(results: dict[str, dict]) -> str:
    """The table (markdown, with its header) from ``{bench: figures}``."""
    lines = ["| what | measured | target |", "|---|---|---|"]
    for row in ROWS:
        try:
            lines.append("| " + " | ".join(cell.format(**results) for cell in row) + " |")
        except KeyError as e:
            raise SystemExit(
                f"error: a README row needs figure {e.args[0]!r}, missing from its results file ({row[0][:50]}…)"
            ) from None
    return "\n".join(lines)


def replace_table(readme: str, table: str) -> str:
    """README text with the table between the markers replaced (markers required, once each)."""
    if readme.count(START) != 1 or readme.count(END) != 1:
        raise SystemExit(f"error: {README}: the markers of the measured table must each appear once")
    head, rest = readme.split(START)
    _, tail = rest.split(END)
    return f"{head}{START}\n{table}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--update",
        action="store_true",
        help=f"copy {FRESH.relative_to(ROOT)}/*.json into {CHECKED_IN.relative_to(ROOT)}/ first",
    )
    ap.add_argument(
        "--check", action="store_true", help="only compare: exit 1 when README.md is not what the results make"
    )
    args = ap.parse_args(argv)
    if args.update:
        for path in sorted(FRESH.glob("*.json")):
            shutil.copyfile(path, CHECKED_IN / path.name)
            print(f"updated {CHECKED_IN.relative_to(ROOT) / path.name}")
    text = README.read_text(encoding="utf-8")
    new = replace_table(text, render(read_results()))
    if args.check:
        if new != text:
            print(
                f"{README}: the measured table differs from bench/results/ (run python -m bench.readme_table)",
                file=sys.stderr,
            )
            return 1
        return 0
    if new != text:
        tmp = README.with_name(".README.md.tmp")
        tmp.write_text(new, encoding="utf-8")
        tmp.replace(README)
        print(f"wrote the measured table into {README}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
