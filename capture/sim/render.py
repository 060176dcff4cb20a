"""Render one view of the virtual rig: its pattern images and the truth samples.

Image model (``docs/virtual-rig.md`` explains it at length), per camera pixel:

1. ``supersample``² rays through sub-sample positions spread evenly over the pixel's
   area (distorted pixel → ray through the Brown model), cast with Embree against the
   bust and the turntable disc, both turned by the view's true angle;
2. at each hit: Lambertian reflection of the projector's light (cosine of incidence,
   1/d² falloff, a shadow ray toward the projector centre), plus uniform ambient light,
   both times the surface's albedo;
3. the projector's light at the hit comes from its continuous coordinate (u, v):
   each projector pixel is a box of one pixel convolved with a Gaussian defocus whose
   sigma grows with the distance from focus, the black pattern leaks a fraction of white;
   a pixel sent the 8-bit value ``v`` gives the light ``(v / 255) ** projector_gamma``
   (the projector's response; 0 and 255 are unaffected, so binary sets render as before);
4. the sub-samples are averaged (pixel-area integration), the camera's cos⁴ vignetting
   and Gaussian PSF are applied, then Poisson shot noise on electrons, Gaussian read
   noise and 8-bit quantisation.

Truth: one ray through every pixel centre, in float64: the first hit on the bust that the
projector lights (``TruthSamples``).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np
import trimesh
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh
from scipy.special import ndtr

from capture.devices.patterns import N_PATTERNS, lit_columns
from capture.sim.params import SimRigParams
from capture.sim.rig import projector_aim_distance, rig_geometry
from pipeline import patterns as pattern_registry
from pipeline.geometry import object_from_camera, project, undistort_normalized
from pipeline.session import Calibration

_LUT_STEPS_PER_PX = 32  # pattern look-up table: 1/32 projector px, linearly interpolated
_LUT_SIGMA_STEP = 0.05  # defocus sigma levels (projector px), nearest level used
_SAMPLES_PER_BAND = 1 << 20  # sub-samples per row band: bounds the working memory
_THREADS = 2  # Embree queries are split over this many threads (it releases the GIL)
_SHADOW_EPS_ALONG = 5e-3  # mm: shadow-ray start, along the light direction …
_SHADOW_EPS_NORMAL = 1e-3  # … and off the triangle's plane, well above float32 error (~1e-5 mm)


# --- patterns ----------------------------------------------------------------------------
def pattern_columns(pattern_index: int, projector_width: int) -> np.ndarray:
    """(projector_width,) bool: the columns pattern ``pattern_index`` lights — the very images a
    real projector is sent (:func:`capture.devices.patterns.lit_columns`)."""
    return lit_columns(pattern_index, projector_width)


@dataclass
class PatternTable:
    """Projected light of every pattern as a function of (defocus sigma, projector u).

    values : (n_sigma, n_u, n_patterns) float32, fraction of full white, black level included.
    ``u = u_min + i / steps`` for index i; sigma level s is ``sigma_min + s * sigma_step``.
    """

    values: np.ndarray
    u_min: float
    steps: int
    sigma_min: float
    sigma_step: float

    def lookup(self, u: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Light of the patterns at projector column coordinate ``u`` with blur ``sigma``.

        u, sigma : (n,) float32 projector px. Returns (n, n_patterns) float32 (0 outside the field).
        """
        n_sigma, n_u, n_patterns = self.values.shape
        s = np.clip(np.rint((sigma - self.sigma_min) / self.sigma_step), 0, n_sigma - 1).astype(np.int64)
        f = (u - self.u_min) * self.steps
        i = np.clip(np.floor(f), 0, n_u - 2).astype(np.int64)
        frac = np.clip(f - i, 0.0, 1.0).astype(np.float32)[:, None]
        flat = self.values.reshape(-1, n_patterns)
        k = s * n_u + i
        lo = flat[k]
        return lo + frac * (flat[k + 1] - lo)


def build_pattern_table(
    projector_width: int, sigma_min: float, sigma_max: float, black_level: float, light: np.ndarray | None = None
) -> PatternTable:
    """Tabulate patterns: each column's light as a unit box convolved with a Gaussian.

    light : (n_patterns, projector_width) light of each column as a fraction of white
        (row 0 must be white); default the 20 lit-column patterns of gray10-lineshift8.
    The light of pattern ``lit`` at u is ``sum_c lit[c] B(u - c)`` with the exact
    box-Gaussian kernel ``B(x) = Phi((x + 1/2)/sigma) - Phi((x - 1/2)/sigma)`` (column c spans
    [c - 1/2, c + 1/2]). Black leaks: pattern k gives ``b * white + (1 - b) * k``.
    """
    steps = _LUT_STEPS_PER_PX
    n_sigma = int(np.ceil((sigma_max - sigma_min) / _LUT_SIGMA_STEP)) + 1
    sigmas = sigma_min + _LUT_SIGMA_STEP * np.arange(n_sigma)
    half = int(np.ceil(0.5 + 6.0 * sigmas[-1]))  # kernel support, projector px
    if light is None:
        light = np.stack([pattern_columns(k, projector_width) for k in range(N_PATTERNS)])
    lit = _mix_black(np.asarray(light, dtype=np.float64), black_level)
    n_patterns = len(lit)
    pad = 2 * half + 2
    lit_pad = np.pad(lit, ((0, 0), (pad, pad)))
    m = np.arange(-(half + 1), projector_width + half + 1)  # integer part of u
    windows = np.lib.stride_tricks.sliding_window_view(lit_pad, 2 * half + 1, axis=1)
    windows = windows[:, m - half + pad, :]  # window w of row m holds lit[m - half + w]
    phase = np.arange(steps) / steps
    x = half - np.arange(2 * half + 1)[None, None, :] + phase[None, :, None]  # (1, steps, taps)
    s = sigmas[:, None, None]
    kernel = ndtr((x + 0.5) / s) - ndtr((x - 0.5) / s)  # (n_sigma, steps, taps)
    # values[s, m, p, k] = sum_w windows[k, m, w] kernel[s, p, w]
    vals = np.einsum("kmw,spw->smpk", windows, kernel, optimize=True)
    values = vals.reshape(n_sigma, m.size * steps, n_patterns).astype(np.float32)
    return PatternTable(
        values=np.ascontiguousarray(values),
        u_min=float(m[0]),
        steps=steps,
        sigma_min=float(sigma_min),
        sigma_step=_LUT_SIGMA_STEP,
    )


def _mix_black(lit: np.ndarray, black_level: float) -> np.ndarray:
    """Mix the DLP's black-level leak into lit-column patterns: (n, W) → (n, W).

    Row 0 must be the white pattern; the projector's field is where white is lit.
    """
    return black_level * lit[0:1] + (1.0 - black_level) * lit


# --- scene -------------------------------------------------------------------------------
@dataclass
class SimScene:
    """The bust and the turntable disc, object frame (mm), ready for Embree ray casts.

    Faces ``0 … n_object_faces - 1`` are the bust, the rest the disc.
    corner_normals : (n_faces, 3, 3) float32, unit normals at each face's corners (smooth
    vertex normals on the bust, the flat face normal on the disc);
    corner_albedo : (n_faces, 3) float32; face_normals : (n_faces, 3) float64.
    """

    vertices: np.ndarray
    faces: np.ndarray
    n_object_faces: int
    face_normals: np.ndarray
    corner_normals: np.ndarray
    corner_albedo: np.ndarray
    embree: rtcore_scene.EmbreeScene
    #: (n_faces, 3, 3) float32 linear RGB albedo at each face's corners, or None (grey only).
    corner_rgb: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    def is_object(self, prim: np.ndarray) -> np.ndarray:
        """(n,) bool: whether face ids ``prim`` (≥ 0) belong to the bust."""
        return prim < self.n_object_faces

    def cast(self, origins: np.ndarray, directions: np.ndarray, **kwargs):
        """Embree query (``EmbreeScene.run``) over (n, 3) float32 rays, split across threads.

        kwargs : ``output=1`` (returns a dict of (n, ...) arrays) or ``query="OCCLUDED"``
        with ``dists`` (returns (n,) int32, 0 where occluded).
        """
        n = len(origins)
        if n < 65536 or _THREADS < 2:
            return self.embree.run(origins, directions, **kwargs)
        cuts = np.linspace(0, n, _THREADS + 1).astype(int)
        parts = [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:])]

        def one(sl: slice):
            kw = dict(kwargs)
            if "dists" in kw:
                kw["dists"] = np.ascontiguousarray(kw["dists"][sl])
            return self.embree.run(np.ascontiguousarray(origins[sl]), np.ascontiguousarray(directions[sl]), **kw)

        with ThreadPoolExecutor(_THREADS) as pool:
            results = list(pool.map(one, parts))
        if isinstance(results[0], dict):
            return {k: np.concatenate([r[k] for r in results]) for k in results[0]}
        return np.concatenate(results)


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, (n_vertices, 3) float64."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |fn| = 2 * area
    vn = np.zeros_like(vertices)
    for corner in range(3):
        for axis in range(3):
            vn[:, axis] += np.bincount(faces[:, corner], weights=fn[:, axis], minlength=len(vertices))
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def build_scene(
    mesh: trimesh.Trimesh,
    disc: trimesh.Trimesh,
    disc_albedo: float,
    albedo_fn: Callable[[np.ndarray], np.ndarray],
    albedo_rgb_fn: Callable[[np.ndarray], np.ndarray] | None = None,
) -> SimScene:
    """Put the bust (``mesh``, albedo ``albedo_fn(points)``) and the disc in one Embree scene.

    albedo_rgb_fn : (n, 3) mm → (n, 3) RGB albedo for the colour white image (None: grey only);
    the disc is grey in every channel."""
    v_obj = np.asarray(mesh.vertices, dtype=np.float64)
    f_obj = np.asarray(mesh.faces, dtype=np.int64)
    v_disc = np.asarray(disc.vertices, dtype=np.float64)
    f_disc = np.asarray(disc.faces, dtype=np.int64) + len(v_obj)
    vertices = np.concatenate([v_obj, v_disc])
    faces = np.concatenate([f_obj, f_disc])
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)

    corner_normals = np.empty((len(faces), 3, 3), np.float32)
    corner_normals[: len(f_obj)] = _vertex_normals(v_obj, f_obj)[f_obj]
    corner_normals[len(f_obj) :] = fn[len(f_obj) :, None, :]
    corner_albedo = np.empty((len(faces), 3), np.float32)
    corner_albedo[: len(f_obj)] = albedo_fn(v_obj)[f_obj]
    corner_albedo[len(f_obj) :] = disc_albedo
    corner_rgb = None
    if albedo_rgb_fn is not None:
        corner_rgb = np.empty((len(faces), 3, 3), np.float32)
        corner_rgb[: len(f_obj)] = np.asarray(albedo_rgb_fn(v_obj), np.float32)[f_obj]
        corner_rgb[len(f_obj) :] = disc_albedo

    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, vertices.astype(np.float32), faces.astype(np.int32))
    # The first query commits the scene (builds the BVH): do it here, on one thread.
    scene.run(np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, 1.0]], np.float32))
    return SimScene(
        vertices=vertices,
        faces=faces,
        n_object_faces=len(f_obj),
        face_normals=fn,
        corner_normals=corner_normals,
        corner_albedo=corner_albedo,
        embree=scene,
        corner_rgb=corner_rgb,
    )


# --- per-view geometry -------------------------------------------------------------------
@dataclass
class _View:
    """Poses of one view in the object frame (mm)."""

    cam_centre: np.ndarray  # (3,) camera centre, object frame
    R_oc: np.ndarray  # (3, 3) camera-frame directions → object frame
    R_po: np.ndarray  # (3, 3) and t_po (3,): X_p = R_po X_obj + t_po
    t_po: np.ndarray
    proj_centre: np.ndarray  # (3,) projector centre, object frame


def _view_geometry(calib: Calibration, angle_deg: float) -> _View:
    tt = calib.turntable
    assert tt is not None  # the virtual rig always has a turntable
    T_oc = object_from_camera(tt.origin_array, tt.axis_array, angle_deg)
    T_co = np.linalg.inv(T_oc)
    R_pc, t_pc = calib.projector_from_camera.R_array, calib.projector_from_camera.t_array
    R_po = R_pc @ T_co[:3, :3]
    t_po = R_pc @ T_co[:3, 3] + t_pc
    return _View(
        cam_centre=T_oc[:3, 3].copy(), R_oc=T_oc[:3, :3].copy(), R_po=R_po, t_po=t_po, proj_centre=-R_po.T @ t_po
    )


@dataclass
class _CameraGrid:
    """Exact normalised coordinates of every pixel centre and their derivatives.

    xn, yn : (H, W) float64; jac : (4, H, W) float32 = d(xn)/di, d(xn)/dj, d(yn)/di, d(yn)/dj;
    vignetting : (H, W) float32, cos⁴ of the ray's angle to the optical axis.
    """

    xn: np.ndarray
    yn: np.ndarray
    jac: np.ndarray
    vignetting: np.ndarray


def _camera_grid(scene: SimScene, calib: Calibration) -> _CameraGrid:
    """Undistort the pixel grid once per camera model (it is the same in every view)."""
    cam = calib.camera
    key = ("camera", cam.width, cam.height, tuple(map(tuple, cam.K)), tuple(cam.dist))
    if key not in scene._cache:
        j, i = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
        xn, yn = undistort_normalized(i, j, cam.K_array, cam.dist_array)
        # Sub-samples lie within half a pixel of the centre, where a first-order expansion of the
        # (smooth, polynomial) lens model errs by < 1e-5 px; their float32 rays carry ~2e-4 px.
        jac = np.stack(
            [np.gradient(xn, axis=1), np.gradient(xn, axis=0), np.gradient(yn, axis=1), np.gradient(yn, axis=0)]
        ).astype(np.float32)
        vig = (1.0 / (1.0 + xn * xn + yn * yn)) ** 2  # cos^4
        scene._cache[key] = _CameraGrid(xn=xn, yn=yn, jac=jac, vignetting=vig.astype(np.float32))
    return scene._cache[key]


def _focus_mm(calib: Calibration, params: SimRigParams) -> float:
    return params.projector_focus_mm or projector_aim_distance(calib, rig_geometry(params).aim_height_mm)


def _defocus_sigma(z_p: np.ndarray, focus: float, params: SimRigParams) -> np.ndarray:
    """Projector blur sigma (px) at projector depth ``z_p`` (mm): thin-lens defocus in quadrature."""
    d = params.projector_defocus_px_per_mm * np.abs(z_p - focus) * (focus / z_p)
    return np.sqrt(params.projector_blur_sigma_px**2 + d * d)


def projector_light(values: np.ndarray, gamma: float) -> np.ndarray:
    """Light (fraction of white) of pixels sent 8-bit ``values``: ``(v / 255) ** gamma``, float64."""
    return (np.asarray(values, dtype=np.float64) / 255.0) ** gamma


@dataclass
class _Patterns:
    """A pattern set's images as the renderer draws them.

    columns : table of the images that vary along projector columns (white first);
    rows : table of those that vary along rows (pure: no black leak, no side edges), or None;
    index : (image_count,) per image its column in the one table it is in;
    is_row : (image_count,) bool, the image varies along rows.
    """

    columns: PatternTable
    rows: PatternTable | None
    index: np.ndarray
    is_row: np.ndarray

    @property
    def count(self) -> int:
        return len(self.index)


def _codec(codec) -> "pattern_registry.PatternSet":
    return codec if codec is not None else pattern_registry.build(pattern_registry.DEFAULT, None, 800, 600)


def _pattern_table(scene: SimScene, calib: Calibration, params: SimRigParams, codec=None) -> _Patterns:
    """The pattern tables of ``codec``'s images covering every depth at which the scene can be (cached)."""
    codec = _codec(codec)
    focus = _focus_mm(calib, params)
    # Depth range: a sphere centred on the turntable axis holding the scene, at any angle.
    view = _view_geometry(calib, 0.0)
    centre = np.array([0.0, 0.0, 0.5 * (scene.vertices[:, 2].min() + scene.vertices[:, 2].max())])
    radius = float(np.linalg.norm(scene.vertices - centre, axis=1).max())
    z_c = float((view.R_po @ centre + view.t_po)[2])
    z = np.array([max(z_c - radius, 0.2 * focus), z_c + radius, focus])
    sig = _defocus_sigma(z, focus, params)
    key = (
        "patterns",
        calib.projector.width,
        calib.projector.height,
        params.projector_blur_sigma_px,
        float(sig.max()),
        params.projector_black_level,
        params.projector_gamma,
        codec.name,
        tuple(sorted(codec.params.model_dump().items())),
    )
    if key not in scene._cache:
        profiles = pattern_registry.build(
            codec.name, codec.params.model_dump(), calib.projector.width, calib.projector.height
        ).profiles()
        is_row = np.array([p.axis == "rows" for p in profiles])
        index = np.zeros(len(profiles), np.int64)
        index[~is_row] = np.arange(np.count_nonzero(~is_row))
        index[is_row] = np.arange(np.count_nonzero(is_row))

        def light(which) -> np.ndarray:
            return np.stack([projector_light(p.values, params.projector_gamma) for p in which])

        cols = build_pattern_table(
            calib.projector.width,
            params.projector_blur_sigma_px,
            float(sig.max()),
            params.projector_black_level,
            light([p for p in profiles if p.axis == "columns"]),
        )
        rows = None
        if is_row.any():
            rows = build_pattern_table(
                calib.projector.height,
                params.projector_blur_sigma_px,
                float(sig.max()),
                0.0,
                light([p for p in profiles if p.axis == "rows"]),
            )
        scene._cache[key] = _Patterns(columns=cols, rows=rows, index=index, is_row=is_row)
    return scene._cache[key]


# --- shading -----------------------------------------------------------------------------
@dataclass
class _Hits:
    """Shading quantities at ray hits (n of them); ``lit`` says the projector reaches them."""

    normal: np.ndarray  # (n, 3) unit, interpolated
    albedo: np.ndarray  # (n,)
    cos_i: np.ndarray  # (n,) cosine of incidence of the projector's light
    dist2: np.ndarray  # (n,) squared distance to the projector centre, mm²
    u: np.ndarray  # (n,) projector column coordinate, px (column c centred on u = c)
    v: np.ndarray  # (n,) projector row coordinate, px
    z_p: np.ndarray  # (n,) depth in the projector frame, mm
    lit: np.ndarray  # (n,) bool: faces the projector, in its (blurred) field, not shadowed


def _shade(
    scene: SimScene,
    calib: Calibration,
    view: _View,
    points: np.ndarray,
    prim: np.ndarray,
    bu: np.ndarray,
    bv: np.ndarray,
    field_margin: float,
    dtype,
) -> _Hits:
    """Projector-side quantities at hit ``points`` (n, 3) object frame, mm, on faces ``prim``.

    bu, bv : Embree's barycentric coordinates. field_margin : projector px beyond the
    field's edge still counted as reachable (the blurred edge). dtype : float32 for the
    image, float64 for the truth.
    """
    w = np.stack([1.0 - bu - bv, bu, bv], axis=1).astype(dtype)
    normal = np.einsum("nc,ncd->nd", w, scene.corner_normals[prim].astype(dtype, copy=False))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    alb = np.einsum("nc,nc->n", w, scene.corner_albedo[prim].astype(dtype, copy=False))
    to_light = view.proj_centre.astype(dtype) - points
    dist2 = np.einsum("nd,nd->n", to_light, to_light)
    dist = np.sqrt(dist2)
    to_light /= dist[:, None]
    cos_i = np.einsum("nd,nd->n", normal, to_light)

    x_p = points.astype(np.float64) @ view.R_po.T + view.t_po
    uv = project(x_p, calib.projector.K_array, calib.projector.dist_array)
    u, v = uv[:, 0].astype(dtype), uv[:, 1].astype(dtype)
    wp, hp = calib.projector.width, calib.projector.height
    m = field_margin
    inside = (u > -0.5 - m) & (u < wp - 0.5 + m) & (v > -0.5 - m) & (v < hp - 0.5 + m) & (x_p[:, 2] > 0)
    lit = inside & (cos_i > 0)
    cand = np.nonzero(lit)[0]
    if cand.size:
        fn = scene.face_normals[prim[cand]].astype(dtype)
        side = np.sign(np.einsum("nd,nd->n", fn, to_light[cand]))[:, None]
        origin = points[cand] + _SHADOW_EPS_ALONG * to_light[cand] + _SHADOW_EPS_NORMAL * side * fn
        occluded = scene.cast(
            origin.astype(np.float32),
            to_light[cand].astype(np.float32),
            dists=(dist[cand] - 2 * _SHADOW_EPS_ALONG).astype(np.float32),
            query="OCCLUDED",
        )
        lit[cand[occluded == 0]] = False  # 0: something lies between the point and the projector
    return _Hits(normal=normal, albedo=alb, cos_i=cos_i, dist2=dist2, u=u, v=v, z_p=x_p[:, 2].astype(dtype), lit=lit)


# --- image -------------------------------------------------------------------------------
def _subsample_offsets(s: int) -> np.ndarray:
    """(s,) offsets (px) of the sub-samples from the pixel centre: the pixel is split evenly."""
    return ((np.arange(s) + 0.5) / s - 0.5).astype(np.float32)


def _band_directions(grid: _CameraGrid, j0: int, j1: int, s: int, R_oc: np.ndarray) -> np.ndarray:
    """Unit ray directions (object frame) of the sub-samples of rows j0…j1-1.

    Ordered pixel-major: (rows, W, s, s) flattened, so a pixel's sub-samples are contiguous.
    Returns (rows * W * s * s, 3) float32.
    """
    off = _subsample_offsets(s)
    oy, ox = off[:, None], off[None, :]  # (s, 1) rows, (1, s) columns
    xn = grid.xn[j0:j1, :, None, None].astype(np.float32)
    yn = grid.yn[j0:j1, :, None, None].astype(np.float32)
    jac = grid.jac[:, j0:j1, :, None, None]
    x = (xn + jac[0] * ox + jac[1] * oy).reshape(-1)
    y = (yn + jac[2] * ox + jac[3] * oy).reshape(-1)
    R = R_oc.astype(np.float32)
    d = x[:, None] * R[:, 0] + y[:, None] * R[:, 1] + R[:, 2]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d


def _field_rows(v: np.ndarray, sigma: np.ndarray, height: int) -> np.ndarray:
    """Blurred top and bottom edges of the projector's field at row coordinate v: (n,) 0…1."""
    return (ndtr((v + 0.5) / sigma) - ndtr((v - (height - 0.5)) / sigma)).astype(np.float32)


def _render_band(
    scene: SimScene,
    calib: Calibration,
    params: SimRigParams,
    view: _View,
    grid: _CameraGrid,
    patterns: _Patterns,
    j0: int,
    j1: int,
    colour: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Mean signal over each pixel of rows j0…j1-1, before vignetting, PSF and noise.

    Returns projected (n_images, rows, W) float32 and ambient (rows, W) float32, fractions of
    full scale, and with ``colour`` the white image in colour (3, rows, W) float32 (ambient in).
    """
    table = patterns.columns
    n_images = patterns.count
    s = params.supersample
    width = calib.camera.width
    n_pix = (j1 - j0) * width
    dirs = _band_directions(grid, j0, j1, s, view.R_oc)
    origins = np.broadcast_to(view.cam_centre.astype(np.float32), dirs.shape).copy()
    res = scene.cast(origins, dirs, output=1)
    idx = np.nonzero(res["primID"] >= 0)[0]
    projected = np.zeros((n_pix * s * s, n_images), np.float32)
    ambient = np.zeros(n_pix * s * s, np.float32)
    rgb = np.zeros((n_pix * s * s, 3), np.float32) if colour else None
    if idx.size:
        prim = res["primID"][idx].astype(np.int64)
        points = origins[idx] + res["tfar"][idx, None] * dirs[idx]
        focus = _focus_mm(calib, params)
        sigma_max = table.sigma_min + table.sigma_step * (table.values.shape[0] - 1)
        hits = _shade(
            scene, calib, view, points, prim, res["u"][idx], res["v"][idx], field_margin=6 * sigma_max, dtype=np.float32
        )
        ambient[idx] = params.ambient_level * hits.albedo
        k = np.nonzero(hits.lit)[0]
        if k.size:
            sigma = _defocus_sigma(hits.z_p[k], focus, params).astype(np.float32)
            gain = (params.exposure * focus * focus) * hits.albedo[k] * hits.cos_i[k] / hits.dist2[k]
            field = _field_rows(hits.v[k], sigma, calib.projector.height)
            columns = table.lookup(hits.u[k], sigma)
            if patterns.rows is None:  # (the same operations as before row patterns existed)
                gain *= field
                projected[idx[k]] = columns * gain[:, None]
            else:
                light = np.empty((k.size, n_images), np.float32)
                light[:, ~patterns.is_row] = columns[:, patterns.index[~patterns.is_row]] * (gain * field)[:, None]
                # A row pattern: the white field across u times its own light along v, black leak mixed in.
                rows = patterns.rows.lookup(hits.v[k], sigma)[:, patterns.index[patterns.is_row]]
                b = np.float32(params.projector_black_level)
                light[:, patterns.is_row] = (columns[:, :1] * gain[:, None]) * (b * field[:, None] + (1 - b) * rows)
                projected[idx[k]] = light
        if rgb is not None and scene.corner_rgb is not None:
            # Light and ambient are both the grey albedo times the shading: the colour white
            # is the grey white scaled by each channel's albedo over the grey one.
            bu, bv = res["u"][idx], res["v"][idx]
            w = np.stack([1.0 - bu - bv, bu, bv], axis=1).astype(np.float32)
            alb_rgb = np.einsum("nc,ncd->nd", w, scene.corner_rgb[prim])
            ratio = alb_rgb / np.maximum(hits.albedo, 1e-6)[:, None]
            rgb[idx] = (projected[idx, 0] + ambient[idx])[:, None] * ratio
    per_pixel = projected.reshape(n_pix, s * s, n_images).mean(axis=1)
    amb = ambient.reshape(n_pix, s * s).mean(axis=1)
    colour_px = None
    if rgb is not None:
        colour_px = rgb.reshape(n_pix, s * s, 3).mean(axis=1).T.reshape(3, j1 - j0, width)
    return per_pixel.T.reshape(n_images, j1 - j0, width), amb.reshape(j1 - j0, width), colour_px


def _sensor(signal: np.ndarray, params: SimRigParams, rng: np.random.Generator) -> np.ndarray:
    """Signal (fraction of full scale, (H, W) float32) → 8-bit image with shot and read noise.

    Shot noise is Poisson on the electron count; above 30 e⁻ it is drawn from its normal
    approximation (the same mean and variance; ~20x faster).
    """
    electrons = np.maximum(signal, 0.0) * np.float32(params.full_well_e)
    if params.noise:
        low = electrons < 30.0
        noisy = electrons + np.sqrt(electrons) * rng.standard_normal(electrons.shape, dtype=np.float32)
        noisy[low] = rng.poisson(electrons[low]).astype(np.float32)
        noisy += np.float32(params.read_noise_e) * rng.standard_normal(electrons.shape, dtype=np.float32)
        electrons = noisy
    dn = electrons * np.float32(255.0 / params.full_well_e)
    return np.clip(np.rint(dn), 0, 255).astype(np.uint8)


# --- truth -------------------------------------------------------------------------------
@dataclass
class TruthSamples:
    """Ground truth of one view, one entry per camera pixel centre that sees lit bust.

    points : (n, 3) float64 mm, object frame; normals : (n, 3) float64 unit, object frame;
    pixels : (n, 2) int32 camera pixel (i, j) = (column, row);
    projector_uv : (n, 2) float64 projector coordinates (u, v) px of the points;
    shadow_pixels : (m, 2) int32 pixels that see the bust where the projector's light is
    blocked by the bust itself (cast shadow), inside its field and facing it.
    """

    points: np.ndarray
    normals: np.ndarray
    pixels: np.ndarray
    projector_uv: np.ndarray
    shadow_pixels: np.ndarray
    #: (n, 3) float64 true linear RGB albedo of the points, or None (a grey-only object).
    albedo_rgb: np.ndarray | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        out = {
            "points": self.points,
            "normals": self.normals,
            "pixels": self.pixels,
            "projector_uv": self.projector_uv,
            "shadow_pixels": self.shadow_pixels,
        }
        if self.albedo_rgb is not None:
            out["albedo_rgb"] = self.albedo_rgb
        return out


def _truth(scene: SimScene, calib: Calibration, view: _View, grid: _CameraGrid) -> TruthSamples:
    """Cast the pixel-centre rays in float64 (hit points refined on the hit triangle's plane)."""
    height, width = grid.xn.shape
    rows = max(1, _SAMPLES_PER_BAND // width)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("points", "normals", "pixels", "uv", "shadow", "rgb")}
    for j0 in range(0, height, rows):
        j1 = min(height, j0 + rows)
        d = np.stack([grid.xn[j0:j1].ravel(), grid.yn[j0:j1].ravel(), np.ones((j1 - j0) * width)], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d = d @ view.R_oc.T
        o = view.cam_centre
        res = scene.cast(np.broadcast_to(o.astype(np.float32), d.shape).copy(), d.astype(np.float32), output=1)
        prim = res["primID"].astype(np.int64)
        idx = np.nonzero((prim >= 0) & scene.is_object(prim))[0]
        if idx.size == 0:
            continue
        prim = prim[idx]
        fn = scene.face_normals[prim]
        v0 = scene.vertices[scene.faces[prim, 0]]
        t = np.einsum("nd,nd->n", fn, v0 - o) / np.einsum("nd,nd->n", fn, d[idx])
        points = o + t[:, None] * d[idx]
        hits = _shade(
            scene,
            calib,
            view,
            points,
            prim,
            res["u"][idx].astype(np.float64),
            res["v"][idx].astype(np.float64),
            field_margin=0.0,
            dtype=np.float64,
        )
        pix = np.stack([idx % width, j0 + idx // width], axis=1).astype(np.int32)
        lit = hits.lit
        parts["points"].append(points[lit])
        parts["normals"].append(hits.normal[lit])
        parts["pixels"].append(pix[lit])
        parts["uv"].append(np.stack([hits.u, hits.v], axis=1)[lit])
        if scene.corner_rgb is not None:
            bu, bv = res["u"][idx].astype(np.float64), res["v"][idx].astype(np.float64)
            w = np.stack([1.0 - bu - bv, bu, bv], axis=1)
            parts["rgb"].append(np.einsum("nc,ncd->nd", w, scene.corner_rgb[prim].astype(np.float64))[lit])
        wp, hp = calib.projector.width, calib.projector.height
        in_field = (hits.u > -0.5) & (hits.u < wp - 0.5) & (hits.v > -0.5) & (hits.v < hp - 0.5)
        parts["shadow"].append(pix[in_field & (hits.cos_i > 0) & ~lit])

    def cat(name: str, cols: int, dtype) -> np.ndarray:
        return np.concatenate(parts[name]).astype(dtype) if parts[name] else np.zeros((0, cols), dtype)

    return TruthSamples(
        points=cat("points", 3, np.float64),
        normals=cat("normals", 3, np.float64),
        pixels=cat("pixels", 2, np.int32),
        projector_uv=cat("uv", 2, np.float64),
        shadow_pixels=cat("shadow", 2, np.int32),
        albedo_rgb=cat("rgb", 3, np.float64) if scene.corner_rgb is not None else None,
    )


# --- entry point -------------------------------------------------------------------------
def render_view(
    scene: SimScene, calib: Calibration, params: SimRigParams, angle_deg: float, rng: np.random.Generator, codec=None
) -> tuple[np.ndarray, TruthSamples]:
    """Render the pattern images of one view with the table at its TRUE angle.

    scene : from :func:`build_scene`; calib : the rig's true calibration (its camera size is
    the image size); angle_deg : true turntable angle, degrees; rng : draws the sensor noise.
    codec : the pattern set (``pipeline.patterns``; default gray10-lineshift8).
    Returns images (image_count, H, W) uint8 in the pattern set's order and the view's truth.
    """
    images, _, truth = _render(scene, calib, params, angle_deg, rng, codec, None)
    return images, truth


def render_view_colour(
    scene: SimScene,
    calib: Calibration,
    params: SimRigParams,
    angle_deg: float,
    rng: np.random.Generator,
    colour_rng: np.random.Generator,
    codec=None,
) -> tuple[np.ndarray, np.ndarray, TruthSamples]:
    """:func:`render_view` plus the colour white image: (H, W, 3) uint8 RGB, the white pattern
    seen through the same optics and sensor model per channel, its noise drawn from
    ``colour_rng`` (the grey images are those :func:`render_view` gives). The scene must
    have ``corner_rgb``; the truth then holds ``albedo_rgb``.
    """
    if scene.corner_rgb is None:
        raise ValueError("the scene has no RGB albedo (build_scene(..., albedo_rgb_fn))")
    images, colour, truth = _render(scene, calib, params, angle_deg, rng, codec, colour_rng)
    assert colour is not None
    return images, colour, truth


def _render(
    scene: SimScene,
    calib: Calibration,
    params: SimRigParams,
    angle_deg: float,
    rng: np.random.Generator,
    codec,
    colour_rng: np.random.Generator | None,
) -> tuple[np.ndarray, np.ndarray | None, TruthSamples]:
    view = _view_geometry(calib, angle_deg)
    grid = _camera_grid(scene, calib)
    table = _pattern_table(scene, calib, params, codec)
    n_images = table.count
    height, width = grid.xn.shape
    s = params.supersample
    rows = max(1, _SAMPLES_PER_BAND // (width * s * s))
    signal = np.empty((n_images, height, width), np.float32)
    ambient = np.empty((height, width), np.float32)
    colour = colour_rng is not None
    rgb = np.empty((3, height, width), np.float32) if colour else None
    for j0 in range(0, height, rows):
        j1 = min(height, j0 + rows)
        signal[:, j0:j1], ambient[j0:j1], band_rgb = _render_band(
            scene, calib, params, view, grid, table, j0, j1, colour
        )
        if rgb is not None:
            rgb[:, j0:j1] = band_rgb
    vig = grid.vignetting if params.camera_vignetting else np.ones_like(ambient)
    images = np.empty((n_images, height, width), np.uint8)
    for k in range(n_images):
        img = (signal[k] + ambient) * vig
        if params.camera_psf_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), params.camera_psf_sigma_px, borderType=cv2.BORDER_REFLECT)
        images[k] = _sensor(img, params, rng)
    colour_image = None
    if rgb is not None:
        assert colour_rng is not None
        colour_image = np.empty((height, width, 3), np.uint8)
        for c in range(3):
            img = rgb[c] * vig
            if params.camera_psf_sigma_px > 0:
                img = cv2.GaussianBlur(img, (0, 0), params.camera_psf_sigma_px, borderType=cv2.BORDER_REFLECT)
            colour_image[:, :, c] = _sensor(img, params, colour_rng)
    return images, colour_image, _truth(scene, calib, view, grid)
