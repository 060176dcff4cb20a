"""The 42 ``gray-colrow-inv`` images of one calibration-board view (:func:`render_board_view`),
with the scan renderer's physics (``capture.sim.render``: sub-sampled rays through the Brown
model, projector boxes blurred by defocus, black level, ambient, vignetting, PSF, noise). The
scene is two planes (the board and the table-top disc), so the rays are intersected
analytically.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capture.sim.board import BoardSpec, BoardView, board_albedo, card_corners
from capture.sim.params import SimRigParams
from capture.sim.render import PatternTable, _defocus_sigma, _focus_mm, _sensor, _subsample_offsets, build_pattern_table
from capture.sim.rig import DISC_RADIUS_MM
from pipeline.calibrate.colrow import N_BITS as GRAY_BITS
from pipeline.calibrate.colrow import N_IMAGES
from pipeline.geometry import project, undistort_normalized
from pipeline.session import Calibration

_SUBSAMPLES_PER_BAND = 1 << 18  # sub-samples per row band: bounds the working memory (~0.2 GB)


@dataclass
class PatternTables:
    col: PatternTable  # values[..., 0] field of columns, [..., 2 + b] Gray bit b (MSB first)
    row: PatternTable


def pattern_tables(calib: Calibration, params: SimRigParams, sigma_max: float) -> PatternTables:
    # Pure patterns (no black level): the black leak is mixed in per pattern below.
    s0 = params.projector_blur_sigma_px
    return PatternTables(
        col=build_pattern_table(calib.projector.width, s0, sigma_max, 0.0),
        row=build_pattern_table(calib.projector.height, s0, sigma_max, 0.0),
    )


def _pattern_light(tables: PatternTables, u: np.ndarray, v: np.ndarray, sigma: np.ndarray, black: float) -> np.ndarray:
    """Light of the 42 ``gray-colrow-inv`` patterns at projector (u, v) with blur sigma: (n, 42)."""
    lc = tables.col.lookup(u, sigma)  # (n, 20): 0 field of columns, 2..11 column Gray bits
    lr = tables.row.lookup(v, sigma)
    wc, wr = lc[:, 0:1], lr[:, 0:1]
    field = wc * wr
    col = lc[:, 2 : 2 + GRAY_BITS] * wr
    row = wc * lr[:, 2 : 2 + GRAY_BITS]
    b = np.float32(black)
    lit = [field, b * field, col, field - col, row, field - row]
    out = np.concatenate(lit, axis=1)
    out[:, 2:] = b * field + (1 - b) * out[:, 2:]
    return out


def pixel_grid(calib: Calibration):
    """Normalised coordinates of every pixel centre (H, W) and their pixel derivatives (4, H, W)."""
    cam = calib.camera
    j, i = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    xn, yn = undistort_normalized(i, j, cam.K_array, cam.dist_array)
    jac = np.stack([np.gradient(xn, axis=1), np.gradient(xn, axis=0), np.gradient(yn, axis=1), np.gradient(yn, axis=0)])
    return xn, yn, jac


def _plane_hit(d: np.ndarray, normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Ray length λ (camera centre at 0, directions d (n, 3)) to the plane; inf when parallel/behind."""
    den = d @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(np.abs(den) > 1e-12, (point @ normal) / den, np.inf)
    return np.where(lam > 0, lam, np.inf)


def render_board_view(
    calib: Calibration,
    params: SimRigParams,
    board: BoardSpec,
    view: BoardView,
    tables: PatternTables,
    grid,
    rng: np.random.Generator,
) -> np.ndarray:
    """The 42 images of one view: (42, H, W) uint8."""
    cam = calib.camera
    H, W = cam.height, cam.width
    xn_all, yn_all, jac_all = grid
    s = params.supersample
    off = _subsample_offsets(s).astype(np.float64)
    R_pc, t_pc = calib.projector_from_camera.R_array, calib.projector_from_camera.t_array
    proj_c = -R_pc.T @ t_pc
    focus = _focus_mm(calib, params)
    n_b = view.R[:, 2]  # board normal (into the card), camera frame
    x0, x1, y0, y1 = board.card
    table = view.kind == "table"
    tt = calib.turntable
    rows = max(1, _SUBSAMPLES_PER_BAND // (W * s * s))
    signal = np.empty((N_IMAGES, H, W), np.float32)
    ambient = np.empty((H, W), np.float32)
    for j0 in range(0, H, rows):
        j1 = min(H, j0 + rows)
        xn, yn, jac = xn_all[j0:j1, :, None, None], yn_all[j0:j1, :, None, None], jac_all[:, j0:j1, :, None, None]
        oy, ox = off[:, None], off[None, :]
        x = (xn + jac[0] * ox + jac[1] * oy).reshape(-1)
        y = (yn + jac[2] * ox + jac[3] * oy).reshape(-1)
        d = np.stack([x, y, np.ones_like(x)], axis=1)
        n = len(d)
        lam_b = _plane_hit(d, n_b, view.t)
        X = d * np.where(np.isfinite(lam_b), lam_b, 0.0)[:, None]
        local = (X - view.t) @ view.R  # board coordinates, mm
        on_card = (
            np.isfinite(lam_b) & (local[:, 0] >= x0) & (local[:, 0] <= x1) & (local[:, 1] >= y0) & (local[:, 1] <= y1)
        )
        albedo = np.zeros(n, np.float32)
        # Footprint of a sub-sample on the card: board-coordinate change per pixel (a symmetric box, so
        # no bias at the corners) divided by s; taken from the pixel's own Jacobian.
        pix = np.repeat(np.arange((j1 - j0) * W), s * s)
        if on_card.any():
            lam_pix = lam_b.reshape(-1, s * s).mean(axis=1)
            e1, e2 = view.R[:, 0], view.R[:, 1]
            J = jac.reshape(4, -1)
            dc = np.stack([xn.reshape(-1), yn.reshape(-1), np.ones(len(lam_pix))], axis=1)
            nd = dc @ n_b

            def along(
                dd: np.ndarray, lam_pix=lam_pix, dc=dc, nd=nd
            ) -> np.ndarray:  # d(λ d)/d(pixel) on the plane n·X = n·t
                return lam_pix[:, None] * (dd - dc * ((dd @ n_b) / nd)[:, None])

            zero = np.zeros_like(J[0])
            dxi = along(np.stack([J[0], J[2], zero], axis=1))
            dxj = along(np.stack([J[1], J[3], zero], axis=1))
            hx = 0.5 / s * (np.abs(dxi @ e1) + np.abs(dxj @ e1))
            hy = 0.5 / s * (np.abs(dxi @ e2) + np.abs(dxj @ e2))
            hx = np.maximum(hx[pix], 1e-6)
            hy = np.maximum(hy[pix], 1e-6)
            k = np.nonzero(on_card)[0]
            albedo[k] = board_albedo(local[k, 0], local[k, 1], hx[k], hy[k], board)
        normal = np.broadcast_to(-n_b, (n, 3))  # printed side faces the camera
        hit = on_card.copy()
        if table:
            assert tt is not None  # a board on the table needs the rig's turntable
            lam_t = _plane_hit(d, tt.axis_array, tt.origin_array)
            Xt = d * np.where(np.isfinite(lam_t), lam_t, 0.0)[:, None]
            r = Xt - tt.origin_array
            r -= np.outer(r @ tt.axis_array, tt.axis_array)
            on_disc = (
                np.isfinite(lam_t) & (np.einsum("ij,ij->i", r, r) <= DISC_RADIUS_MM**2) & (~on_card | (lam_t < lam_b))
            )
            k = np.nonzero(on_disc)[0]
            X[k] = Xt[k]
            albedo[k] = params.disc_albedo
            normal = np.where(on_disc[:, None], tt.axis_array, normal)
            hit |= on_disc
        to_light = proj_c - X
        dist2 = np.einsum("ij,ij->i", to_light, to_light)
        to_light /= np.sqrt(dist2)[:, None]
        cos_i = np.einsum("ij,ij->i", normal, to_light)
        lit = hit & (cos_i > 0)
        if table:
            # Shadow of the card on the disc: the segment to the projector crosses the card.
            k = np.nonzero(lit & on_disc)[0]
            if k.size:
                den = to_light[k] @ n_b
                with np.errstate(divide="ignore", invalid="ignore"):
                    mu = ((view.t - X[k]) @ n_b) / den
                P = X[k] + mu[:, None] * to_light[k]
                loc = (P - view.t) @ view.R
                blocked = (
                    (mu > 0)
                    & (mu**2 < dist2[k])
                    & (loc[:, 0] >= x0)
                    & (loc[:, 0] <= x1)
                    & (loc[:, 1] >= y0)
                    & (loc[:, 1] <= y1)
                )
                lit[k[blocked]] = False
        projected = np.zeros((n, N_IMAGES), np.float32)
        k = np.nonzero(lit)[0]
        if k.size:
            Xp = X[k] @ R_pc.T + t_pc
            uv = project(Xp, calib.projector.K_array, calib.projector.dist_array)
            sigma = _defocus_sigma(Xp[:, 2], focus, params).astype(np.float32)
            gain = ((params.exposure * focus * focus) * albedo[k] * cos_i[k] / dist2[k]).astype(np.float32)
            light = _pattern_light(
                tables, uv[:, 0].astype(np.float32), uv[:, 1].astype(np.float32), sigma, params.projector_black_level
            )
            projected[k] = light * gain[:, None]
        amb = np.where(hit, params.ambient_level * albedo, 0.0).astype(np.float32)
        signal[:, j0:j1] = projected.reshape(-1, s * s, N_IMAGES).mean(axis=1).T.reshape(N_IMAGES, j1 - j0, W)
        ambient[j0:j1] = amb.reshape(-1, s * s).mean(axis=1).reshape(j1 - j0, W)
    vig = (1.0 / (1.0 + xn_all**2 + yn_all**2)) ** 2 if params.camera_vignetting else np.ones((H, W))
    vig = vig.astype(np.float32)
    images = np.empty((N_IMAGES, H, W), np.uint8)
    for i in range(N_IMAGES):
        img = (signal[i] + ambient) * vig
        if params.camera_psf_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), params.camera_psf_sigma_px, borderType=cv2.BORDER_REFLECT)
        images[i] = _sensor(img, params, rng)
    return images


def sigma_max(calib: Calibration, params: SimRigParams, board: BoardSpec, views: list[BoardView]) -> float:
    focus = _focus_mm(calib, params)
    zs = []
    for v in views:
        pts = card_corners(board) @ v.R.T + v.t
        zs.append((pts @ calib.projector_from_camera.R_array.T + calib.projector_from_camera.t_array)[:, 2])
    z = np.concatenate(zs)
    return float(_defocus_sigma(np.array([z.min() * 0.9, z.max() * 1.1]), focus, params).max()) + 0.1
