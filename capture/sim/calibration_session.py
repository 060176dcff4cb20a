"""Render a calibration session with the virtual rig: a printed chessboard in many poses.

The board is a flat card (white margin around 12 × 9 squares, 11 × 8 inner corners) with
albedo 0.1 on the black squares and 0.9 on the white. Two kinds of view:

- **free** poses: the board held in front of the rig at 430–650 mm, tilted up to 40°,
  placed over the whole camera field (``view.json`` has no ``angle_deg``);
- **table** poses: the board standing upright on the turntable, fixed the same way in each
  view, the table turned to a few angles (``angle_deg`` = the reported angle); the table-top
  disc is drawn and lit, and the board's shadow falls on it.

Each view holds the 42 images of pattern set ``gray-colrow-inv`` (white, black, 10 column
Gray code bits, the same inverted, 10 row bits, inverted), rendered with the physics of the
scan renderer (``capture.sim.render``): ``supersample``² rays per pixel through the Brown
model, projector pixels as boxes blurred by depth-dependent defocus, the DLP's black level,
ambient light, cos⁴ vignetting, the camera PSF, shot and read noise, 8 bits. The scene is two
planes, so the rays are intersected analytically (no Embree). The chessboard's albedo is
integrated over each sub-sample's footprint exactly (a box filter of the square wave), so the
corners carry no aliasing bias.

Truth goes beside the session (``<session>.truth/truth.json``): the true calibration, the
board, and each view's true ``camera_from_board`` pose and true angle.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from capture.session_writer import SessionWriter, has_views
from capture.sim.params import SimRigParams
from capture.sim.render import PatternTable, _defocus_sigma, _focus_mm, _sensor, _subsample_offsets, build_pattern_table
from capture.sim.rig import DISC_RADIUS_MM, default_rig_calibration
from capture.sim.truth import truth_dir
from pipeline.cache import write_json_atomic
from pipeline.calibrate.camera import board_points
from pipeline.calibrate.colrow import N_BITS as GRAY_BITS
from pipeline.calibrate.colrow import N_IMAGES, PATTERN_SET
from pipeline.errors import SessionError
from pipeline.geometry import object_from_camera, project, undistort_normalized
from pipeline.session import Calibration

TRUTH_FORMAT = "p3d-sim-calibration-truth/1"
RIG_NAME = "p3d virtual rig (capture.sim), calibration session with a printed chessboard"

_BLACK_ALBEDO = 0.1
_WHITE_ALBEDO = 0.9
_SUBSAMPLES_PER_BAND = 1 << 18  # sub-samples per row band: bounds the working memory (~0.2 GB)


@dataclass(frozen=True)
class BoardSpec:
    """The printed chessboard: ``inner`` corners (columns, rows), square and margin in mm.

    Board frame: origin at the first inner corner, x along a row of ``inner[0]`` corners,
    y along the ``inner[1]`` rows, z = x × y (into the card, away from the printed side).
    The square diagonally outside corner 0 is black.
    """

    # 11 × 8 inner corners of 15 mm fill the rig's field at 430–650 mm about as far as the
    # projector allows: measured on noisy synthetic corners of the same poses, the camera's
    # principal point comes out 0.42 px RMS off against 0.71 px with a 9 × 6 board.
    inner: tuple[int, int] = (11, 8)
    square_mm: float = 15.0
    margin_mm: float = 12.0

    def object_points(self) -> np.ndarray:
        """(n, 3) float64 mm: inner corners row by row (x fastest), board frame, z = 0."""
        return board_points(self.inner, self.square_mm)

    @property
    def printed(self) -> tuple[float, float, float, float]:
        """x0, x1, y0, y1 of the printed squares (mm, board frame)."""
        s = self.square_mm
        return -s, self.inner[0] * s, -s, self.inner[1] * s

    @property
    def card(self) -> tuple[float, float, float, float]:
        """x0, x1, y0, y1 of the card including its white margin (mm, board frame)."""
        x0, x1, y0, y1 = self.printed
        m = self.margin_mm
        return x0 - m, x1 + m, y0 - m, y1 + m

    @property
    def centre(self) -> np.ndarray:
        """(3,) the centre of the inner-corner grid, board frame, mm."""
        return np.array([(self.inner[0] - 1) / 2, (self.inner[1] - 1) / 2, 0.0]) * self.square_mm

    def manifest(self) -> dict:
        """The ``board`` entry of ``session.json``."""
        return {"type": "chessboard", "inner_corners": list(self.inner), "square_mm": self.square_mm}


@dataclass
class BoardView:
    """One view's true geometry: ``X_c = R X_b + t`` (mm); angles only for table views (degrees)."""

    kind: str                 # "free" or "table"
    R: np.ndarray             # (3, 3)
    t: np.ndarray             # (3,)
    true_angle_deg: float | None = None
    reported_angle_deg: float | None = None


# --- albedo --------------------------------------------------------------------------------
def _square_wave_integral(x: np.ndarray, s: float) -> np.ndarray:
    """∫₀ˣ S, S = +1 where floor(x / s) is even, else −1: a triangle wave of period 2 s."""
    m = np.mod(x, 2.0 * s)
    return np.where(m < s, m, 2.0 * s - m)


def _box_mean(x: np.ndarray, h: np.ndarray, lo: float, hi: float, s: float | None) -> np.ndarray:
    """Mean over [x − h, x + h] of the indicator of [lo, hi], times S(x) when ``s`` is given."""
    a = np.clip(x - h, lo, hi)
    b = np.clip(x + h, lo, hi)
    if s is None:
        return (b - a) / (2.0 * h)
    return (_square_wave_integral(b, s) - _square_wave_integral(a, s)) / (2.0 * h)


def board_albedo(x: np.ndarray, y: np.ndarray, hx: np.ndarray, hy: np.ndarray, board: BoardSpec) -> np.ndarray:
    """Mean albedo of the card over the box [x ± hx] × [y ± hy] (board frame, mm), (n,) float32.

    Black indicator = ½ (Ix Iy + (Sx Ix)(Sy Iy)), I the printed area's indicator, S the square
    waves: separable terms, so its box mean is exact term by term.
    """
    x0, x1, y0, y1 = board.printed
    s = board.square_mm
    black = 0.5 * (_box_mean(x, hx, x0, x1, None) * _box_mean(y, hy, y0, y1, None)
                   + _box_mean(x, hx, x0, x1, s) * _box_mean(y, hy, y0, y1, s))
    return (_WHITE_ALBEDO - (_WHITE_ALBEDO - _BLACK_ALBEDO) * black).astype(np.float32)


# --- poses ---------------------------------------------------------------------------------
def _rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * angle_rad)[0]


def _inside(uv: np.ndarray, size: tuple[int, int], margin: float) -> bool:
    w, h = size
    return bool(np.all(np.isfinite(uv)) and np.all(uv[:, 0] > margin) and np.all(uv[:, 0] < w - 1 - margin)
                and np.all(uv[:, 1] > margin) and np.all(uv[:, 1] < h - 1 - margin))


def _card_corners(board: BoardSpec) -> np.ndarray:
    x0, x1, y0, y1 = board.card
    return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)


def _visible(calib: Calibration, board: BoardSpec, R: np.ndarray, t: np.ndarray, margin_frac: float,
             max_depth_mm: float = np.inf) -> bool:
    """Whether the whole card is inside the camera image and the projector field, and no
    part of it farther than ``max_depth_mm`` from the camera."""
    pts = _card_corners(board) @ R.T + t
    if np.any(pts[:, 2] > max_depth_mm):  # a far, tilted corner is too dim to decode its black squares
        return False
    cam, prj = calib.camera, calib.projector
    if not _inside(project(pts, cam.K_array, cam.dist_array), (cam.width, cam.height), margin_frac * cam.width):
        return False
    pp = pts @ calib.projector_from_camera.R_array.T + calib.projector_from_camera.t_array
    if not _inside(project(pp, prj.K_array, prj.dist_array), (prj.width, prj.height), margin_frac * prj.width):
        return False
    # Both devices must see the printed side within 55° of its normal (else it is too dark to decode).
    centre = pts.mean(axis=0)
    proj_c = -calib.projector_from_camera.R_array.T @ calib.projector_from_camera.t_array
    facing = -R[:, 2]
    cos_min = np.cos(np.deg2rad(55.0))
    return all((c - centre) @ facing / np.linalg.norm(c - centre) > cos_min for c in (np.zeros(3), proj_c))


#: How far beyond the farthest centre depth a tilted card's far corner may reach, mm.
FAR_CORNER_MARGIN_MM = 30.0


def free_poses(calib: Calibration, board: BoardSpec, n: int, rng: np.random.Generator,
               max_tilt_deg: float = 40.0, depth_mm: tuple[float, float] = (430.0, 650.0)) -> list[BoardView]:
    """``n`` board poses in front of the rig, spread over the camera field, tilts up to ``max_tilt_deg``.

    The board centre aims at points on a grid over the image (so the corners reach the lens
    edges); a pose is redrawn until the card lies inside both the camera and the projector.
    """
    cam = calib.camera
    K, dist = cam.K_array, cam.dist_array
    grid = [(fx, fy) for fy in (0.3, 0.5, 0.7) for fx in (0.3, 0.5, 0.7)]
    views: list[BoardView] = []
    k = 0
    while len(views) < n:
        k += 1
        # Per view: near the image corners a large card fits both fields in ~1 draw of 200.
        if k > 5000:
            raise RuntimeError("could not place the board; the rig's field is too small for it")
        fx, fy = grid[len(views) % len(grid)]
        target = np.array([fx * cam.width, fy * cam.height]) + rng.normal(0, 0.05, 2) * cam.width
        xn, yn = undistort_normalized(np.array([target[0]]), np.array([target[1]]), K, dist)
        depth = rng.uniform(*depth_mm)
        centre_c = np.array([xn[0], yn[0], 1.0]) * depth
        # Tilt: the board faces the camera (its z away from it), turned about a random in-plane axis.
        tilt = np.deg2rad(rng.uniform(0.25, 1.0) * max_tilt_deg) if len(views) % 4 else np.deg2rad(rng.uniform(0, 12))
        phi = rng.uniform(0, 2 * np.pi)
        roll = np.deg2rad(rng.uniform(-20, 20))
        R = _rotation([np.cos(phi), np.sin(phi), 0.0], tilt) @ _rotation([0, 0, 1.0], roll)
        t = centre_c - R @ board.centre
        if _visible(calib, board, R, t, 0.015, depth_mm[1] + FAR_CORNER_MARGIN_MM):
            views.append(BoardView("free", R, t))
            k = 0
    return views


#: Gap between the table top and the lower edge of a card standing on the turntable, mm.
TABLE_CLEARANCE_MM = 13.5


def table_board_pose(board: BoardSpec) -> np.ndarray:
    """4×4 object-frame pose of the board standing on the turntable (X_obj = B X_b).

    Upright, printed side toward +x (the camera at 0°), its rows horizontal, the
    inner-corner centre 12 mm in front of the axis and 6 mm to the side, high enough that
    the card's lower edge stays 13.5 mm above the table top (78 mm up for the 9 × 6 board of
    15 mm squares), so the disc is seen below it.
    """
    B = np.eye(4)
    # Board x → object +y, board y → object -z (downward), board z = x × y → object -x.
    B[:3, :3] = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    height = TABLE_CLEARANCE_MM + board.card[3] - board.centre[1]
    B[:3, 3] = np.array([12.0, 6.0, height]) - B[:3, :3] @ board.centre
    return B


def table_poses(calib: Calibration, board: BoardSpec, nominal_deg: list[float], rng: np.random.Generator,
                jitter_deg: float = 0.6, reported_step_deg: float = 1.0) -> list[BoardView]:
    """Board-on-turntable views at ``nominal_deg`` plus a jitter; reported angles rounded."""
    tt = calib.turntable
    B = table_board_pose(board)
    views = []
    for a in nominal_deg:
        true = float(a + rng.uniform(-jitter_deg, jitter_deg))
        T_cam_obj = np.linalg.inv(object_from_camera(tt.origin_array, tt.axis_array, true))
        T = T_cam_obj @ B
        reported = float(np.round(true / reported_step_deg) * reported_step_deg) + 0.0
        views.append(BoardView("table", T[:3, :3], T[:3, 3], true, reported))
    return views


# --- rendering -----------------------------------------------------------------------------
@dataclass
class _Tables:
    col: PatternTable   # values[..., 0] field of columns, [..., 2 + b] Gray bit b (MSB first)
    row: PatternTable


def _tables(calib: Calibration, params: SimRigParams, sigma_max: float) -> _Tables:
    # Pure patterns (no black level): the black leak is mixed in per pattern below.
    s0 = params.projector_blur_sigma_px
    return _Tables(col=build_pattern_table(calib.projector.width, s0, sigma_max, 0.0),
                   row=build_pattern_table(calib.projector.height, s0, sigma_max, 0.0))


def _pattern_light(tables: _Tables, u: np.ndarray, v: np.ndarray, sigma: np.ndarray, black: float) -> np.ndarray:
    """Light of the 42 ``gray-colrow-inv`` patterns at projector (u, v) with blur sigma: (n, 42)."""
    lc = tables.col.lookup(u, sigma)  # (n, 20): 0 field of columns, 2..11 column Gray bits
    lr = tables.row.lookup(v, sigma)
    wc, wr = lc[:, 0:1], lr[:, 0:1]
    field = wc * wr
    col = lc[:, 2:2 + GRAY_BITS] * wr
    row = wc * lr[:, 2:2 + GRAY_BITS]
    b = np.float32(black)
    lit = [field, b * field, col, field - col, row, field - row]
    out = np.concatenate(lit, axis=1)
    out[:, 2:] = b * field + (1 - b) * out[:, 2:]
    return out


def _pixel_grid(calib: Calibration):
    """Normalised coordinates of every pixel centre (H, W) and their pixel derivatives (4, H, W)."""
    cam = calib.camera
    j, i = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    xn, yn = undistort_normalized(i, j, cam.K_array, cam.dist_array)
    jac = np.stack([np.gradient(xn, axis=1), np.gradient(xn, axis=0),
                    np.gradient(yn, axis=1), np.gradient(yn, axis=0)])
    return xn, yn, jac


def _plane_hit(d: np.ndarray, normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Ray length λ (camera centre at 0, directions d (n, 3)) to the plane; inf when parallel/behind."""
    den = d @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(np.abs(den) > 1e-12, (point @ normal) / den, np.inf)
    return np.where(lam > 0, lam, np.inf)


def render_board_view(calib: Calibration, params: SimRigParams, board: BoardSpec, view: BoardView,
                      tables: _Tables, grid, rng: np.random.Generator) -> np.ndarray:
    """The 42 images of one view: (42, H, W) uint8."""
    cam = calib.camera
    H, W = cam.height, cam.width
    xn_all, yn_all, jac_all = grid
    s = params.supersample
    off = _subsample_offsets(s).astype(np.float64)
    R_pc, t_pc = calib.projector_from_camera.R_array, calib.projector_from_camera.t_array
    proj_c = -R_pc.T @ t_pc
    focus = _focus_mm(calib, params)
    n_b = view.R[:, 2]                       # board normal (into the card), camera frame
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
        local = (X - view.t) @ view.R            # board coordinates, mm
        on_card = np.isfinite(lam_b) & (local[:, 0] >= x0) & (local[:, 0] <= x1) & (local[:, 1] >= y0) & (local[:, 1] <= y1)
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

            def along(dd: np.ndarray) -> np.ndarray:  # d(λ d)/d(pixel) on the plane n·X = n·t
                return lam_pix[:, None] * (dd - dc * ((dd @ n_b) / nd)[:, None])  # noqa: B023 - called in this iteration only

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
            lam_t = _plane_hit(d, tt.axis_array, tt.origin_array)
            Xt = d * np.where(np.isfinite(lam_t), lam_t, 0.0)[:, None]
            r = Xt - tt.origin_array
            r -= np.outer(r @ tt.axis_array, tt.axis_array)
            on_disc = np.isfinite(lam_t) & (np.einsum("ij,ij->i", r, r) <= DISC_RADIUS_MM ** 2) & (~on_card | (lam_t < lam_b))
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
                blocked = (mu > 0) & (mu ** 2 < dist2[k]) & (loc[:, 0] >= x0) & (loc[:, 0] <= x1) & (loc[:, 1] >= y0) & (loc[:, 1] <= y1)
                lit[k[blocked]] = False
        projected = np.zeros((n, N_IMAGES), np.float32)
        k = np.nonzero(lit)[0]
        if k.size:
            Xp = X[k] @ R_pc.T + t_pc
            uv = project(Xp, calib.projector.K_array, calib.projector.dist_array)
            sigma = _defocus_sigma(Xp[:, 2], focus, params).astype(np.float32)
            gain = ((params.exposure * focus * focus) * albedo[k] * cos_i[k] / dist2[k]).astype(np.float32)
            light = _pattern_light(tables, uv[:, 0].astype(np.float32), uv[:, 1].astype(np.float32), sigma,
                                   params.projector_black_level)
            projected[k] = light * gain[:, None]
        amb = np.where(hit, params.ambient_level * albedo, 0.0).astype(np.float32)
        signal[:, j0:j1] = projected.reshape(-1, s * s, N_IMAGES).mean(axis=1).T.reshape(N_IMAGES, j1 - j0, W)
        ambient[j0:j1] = amb.reshape(-1, s * s).mean(axis=1).reshape(j1 - j0, W)
    vig = (1.0 / (1.0 + xn_all ** 2 + yn_all ** 2)) ** 2 if params.camera_vignetting else np.ones((H, W))
    vig = vig.astype(np.float32)
    images = np.empty((N_IMAGES, H, W), np.uint8)
    for k in range(N_IMAGES):
        img = (signal[k] + ambient) * vig
        if params.camera_psf_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), params.camera_psf_sigma_px, borderType=cv2.BORDER_REFLECT)
        images[k] = _sensor(img, params, rng)
    return images


def _sigma_max(calib: Calibration, params: SimRigParams, board: BoardSpec, views: list[BoardView]) -> float:
    focus = _focus_mm(calib, params)
    z = []
    for v in views:
        pts = _card_corners(board) @ v.R.T + v.t
        z.append((pts @ calib.projector_from_camera.R_array.T + calib.projector_from_camera.t_array)[:, 2])
    z = np.concatenate(z)
    return float(_defocus_sigma(np.array([z.min() * 0.9, z.max() * 1.1]), focus, params).max()) + 0.1


# --- session -------------------------------------------------------------------------------
def capture_calibration_session(session_path: Path, params: SimRigParams | None = None, board: BoardSpec = BoardSpec(),
                                free_views: int = 14, table_angles_deg: tuple[float, ...] = (-40, -20, 0, 20, 40),
                                progress: Callable[[int, int], None] | None = None,
                                views: list[BoardView] | None = None, max_tilt_deg: float = 40.0,
                                pose_stream: int = 11, first_noise_index: int = 0) -> Path:
    """Render and write a calibration session and its truth in ``<session>.truth/truth.json``.

    params : the rig (sizes, optics, noise, seed); board : the chessboard; free_views : number
    of hand-held poses; table_angles_deg : nominal turntable angles of the board-on-table views
    (views 000… are the free ones, then the table ones). views : explicit poses instead (tests
    use this to make bad sessions). max_tilt_deg : largest tilt of the free poses.
    pose_stream, first_noise_index : random streams of the poses and of view i's sensor noise
    (``first_noise_index + i``), so that views rendered apart can be merged into one session
    exactly as if rendered together. Returns the session folder.
    """
    params = params or SimRigParams(camera_width=512, camera_height=384)
    session_path = Path(session_path)
    if has_views(session_path):
        raise SessionError("already holds views; capture into a new session folder", session_path / "views")
    calib = default_rig_calibration(params.camera_size, params.projector_size)
    rng = np.random.default_rng([params.seed, pose_stream])
    if views is None:
        views = free_poses(calib, board, free_views, rng, max_tilt_deg) + table_poses(
            calib, board, list(table_angles_deg), rng, params.angle_jitter_deg, params.reported_angle_step_deg)
    writer = SessionWriter(session_path, calib, RIG_NAME, pattern_set=PATTERN_SET, kind="calibration",
                           rig_extra={"simulated": True, "supersample": params.supersample},
                           manifest_extra={"board": board.manifest()}).create()
    write_json_atomic(truth_dir(session_path) / "truth.json", {
        "format": TRUTH_FORMAT,
        "params": params.model_dump(mode="json"),
        "calibration": calib.model_dump(mode="json"),
        "board": {"inner_corners": list(board.inner), "square_mm": board.square_mm, "margin_mm": board.margin_mm},
        "views": [{"kind": v.kind, "R": v.R.tolist(), "t": v.t.tolist(), "true_angle_deg": v.true_angle_deg,
                   "reported_angle_deg": v.reported_angle_deg} for v in views],
    })
    tables = _tables(calib, params, _sigma_max(calib, params, board, views))
    grid = _pixel_grid(calib)
    for i, v in enumerate(views):
        images = render_board_view(calib, params, board, v, tables, grid, np.random.default_rng([params.seed, 12, first_noise_index + i]))
        writer.write_view(i, images, v.reported_angle_deg)
        if progress is not None:
            progress(i, len(views))
    return session_path


@dataclass
class CalibrationTruth:
    """What :func:`load_calibration_truth` returns."""

    calibration: Calibration
    board: BoardSpec
    views: list[BoardView]
    params: SimRigParams


def load_calibration_truth(session_path: Path | str) -> CalibrationTruth:
    """Read ``<session>.truth/truth.json`` of a rendered calibration session."""
    path = truth_dir(session_path) / "truth.json"
    if not path.is_file():
        raise SessionError("truth.json is missing (not a simulated calibration session?)", path)
    data = json.loads(path.read_text(encoding="utf-8"))
    if data.get("format") != TRUTH_FORMAT:
        raise SessionError(f"format is {data.get('format')!r}, expected {TRUTH_FORMAT!r}", path, "format")
    b = data["board"]
    return CalibrationTruth(
        calibration=Calibration.model_validate(data["calibration"]),
        board=BoardSpec(tuple(b["inner_corners"]), b["square_mm"], b["margin_mm"]),
        views=[BoardView(v["kind"], np.asarray(v["R"]), np.asarray(v["t"]), v["true_angle_deg"], v["reported_angle_deg"])
               for v in data["views"]],
        params=SimRigParams.model_validate(data["params"]))


def merge_sessions(session_path: Path | str, other: Path | str) -> Path:
    """Move the views of calibration session ``other`` (same rig) to the end of ``session_path``.

    Views are renumbered after the last one; each is renamed into place whole, its view.json
    index rewritten first. The truth's views are appended likewise; ``other`` and its truth are
    removed. Render ``other`` with ``first_noise_index`` = the view count of ``session_path``
    to get what one render of all the views would give.
    """
    import os
    import shutil

    from pipeline.session import Session

    session_path, other = Path(session_path), Path(other)
    a, b = load_calibration_truth(session_path), load_calibration_truth(other)
    if a.calibration != b.calibration or a.board != b.board:
        raise SessionError("was rendered with another rig or board", other)
    start = len(Session(session_path).view_indices())
    moved = Session(other).view_indices()
    for k in moved:
        src = Session(other).view_dir(k)
        vj = json.loads((src / "view.json").read_text(encoding="utf-8"))
        vj["index"] = start + k
        write_json_atomic(src / "view.json", vj)
        os.rename(src, Session(session_path).view_dir(start + k))
    data = json.loads((truth_dir(session_path) / "truth.json").read_text(encoding="utf-8"))
    extra = json.loads((truth_dir(other) / "truth.json").read_text(encoding="utf-8"))["views"]
    data["views"] += [extra[k] for k in moved]
    write_json_atomic(truth_dir(session_path) / "truth.json", data)
    shutil.rmtree(other)
    shutil.rmtree(truth_dir(other))
    return session_path
