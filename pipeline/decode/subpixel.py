"""Sub-pixel centre of a bright line from the samples around its integer peak.

Every estimator works on many peaks at once. Its input is a window of samples
``f(x - R) … f(x + R)`` along a camera row around an integer local maximum ``x``,
where ``f`` is the line image minus the black image (grey levels, any float or int
dtype). Its output is the offset ``delta`` of the line centre from ``x`` in camera
pixels, so the centre is at ``x + delta`` (pixel centres at integers). For a
well-formed peak ``delta`` lies in (-0.5, 0.5); estimators return NaN where the
samples admit no answer (a flat top, no zero crossing) and callers decide what to
do with values beyond half a pixel.

Estimators (``SubpixelMethod`` names):

- ``br4``: the original 2010 device's formula. ``g(x) = f(x-1) - f(x+1)``; the
  zero crossing of ``g`` next to ``x`` by linear interpolation. 5 samples.
- ``blais_rioux4``: Blais & Rioux (1986), the 4-tap derivative
  ``g(x) = f(x-2) + f(x-1) - f(x+1) - f(x+2)``, zero crossing as above. 7 samples.
- ``gaussian3``: a Gaussian through the three samples around the peak (a parabola
  through ``log f``). 3 samples.
- ``parabolic``: a parabola through the three samples. 3 samples.
- ``centre_of_mass``: the intensity centroid of 5 samples (negative samples count 0).
- ``adaptive`` (the default): the zero crossing of a box derivative
  ``g(x) = sum_{j=1..s} f(x-j) - f(x+j)`` whose half-span ``s`` (1 … 4) follows the
  width of the lines measured in the view (:func:`adaptive_offsets`): ``br4`` is s = 1,
  ``blais_rioux4`` s = 2; a wider line takes a longer filter, which averages more noise
  while its response stays odd about the centre. Up to 11 samples, of which 5 must be valid.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from pipeline.decode.params import SubpixelMethod as SubpixelMethod  # defined with the params, named here too
from pipeline.jit import kernel


def zero_crossing(g_left: np.ndarray, g_mid: np.ndarray, g_right: np.ndarray, dtype=np.float32) -> np.ndarray:
    """Offset of the zero of a derivative-like signal ``g`` sampled at x-1, x, x+1.

    g_left, g_mid, g_right : (n,) signed integer or float, same dtype; integer inputs
        must leave room for one more subtraction without overflow.

    ``g`` rises through zero at a line centre (negative to its left). If ``g(x) < 0``
    the zero lies between x and x+1, if ``g(x) > 0`` between x-1 and x; linear
    interpolation there. ``g(x) == 0`` gives 0. Returns (n,) ``dtype``, NaN where the
    bracketing pair does not change sign through a non-zero step.
    """
    g_left, g_mid, g_right = np.broadcast_arrays(g_left, g_mid, g_right)
    delta = np.empty(g_mid.shape, dtype)
    _zero_crossing(g_left.ravel(), g_mid.ravel(), g_right.ravel(), delta.reshape(-1))
    return delta


@kernel
def _zero_crossing(g_left, g_mid, g_right, out):  # pragma: no cover - compiled
    # One loop instead of a dozen whole-array passes (the default estimator's cost).
    for i in range(out.shape[0]):
        mid = g_mid[i]
        if mid == 0:
            out[i] = 0.0
        elif mid < 0:  # the zero lies between x and x + 1
            out[i] = mid / (mid - g_right[i])
        else:  # between x - 1 and x (NaN samples end here too)
            left = g_left[i]
            out[i] = left / (left - mid) - 1.0


def br4(fm2: np.ndarray, fm1: np.ndarray, f0: np.ndarray, fp1: np.ndarray, fp2: np.ndarray) -> np.ndarray:
    """The original device's estimator.

    With ``g(x) = f(x-1) - f(x+1)``: ``delta = g(x) / (g(x) - g(x+1))`` when ``g(x) < 0``,
    ``delta = g(x-1) / (g(x-1) - g(x)) - 1`` when ``g(x) > 0``, and 0 when ``g(x) == 0``.

    fm2 … fp2 : (n,) samples f(x-2) … f(x+2), black already subtracted.
    Returns (n,) float offsets in camera pixels.
    """
    fm2, fm1, f0, fp1, fp2 = _as_signed(fm2, fm1, f0, fp1, fp2)
    return zero_crossing(fm2 - f0, fm1 - fp1, f0 - fp2, _float_type(f0))


def blais_rioux4(
    fm3: np.ndarray,
    fm2: np.ndarray,
    fm1: np.ndarray,
    f0: np.ndarray,
    fp1: np.ndarray,
    fp2: np.ndarray,
    fp3: np.ndarray,
) -> np.ndarray:
    """Blais & Rioux (1986) 4th-order detector.

    ``g(x) = f(x-2) + f(x-1) - f(x+1) - f(x+2)``; zero crossing next to x by linear
    interpolation, as :func:`br4`.

    fm3 … fp3 : (n,) samples f(x-3) … f(x+3). Returns (n,) float offsets in pixels.
    """
    fm3, fm2, fm1, f0, fp1, fp2, fp3 = _as_signed(fm3, fm2, fm1, f0, fp1, fp2, fp3)
    g_left = fm3 + fm2 - f0 - fp1
    g_mid = fm2 + fm1 - fp1 - fp2
    g_right = fm1 + f0 - fp2 - fp3
    return zero_crossing(g_left, g_mid, g_right, _float_type(f0))


def parabolic(fm1: np.ndarray, f0: np.ndarray, fp1: np.ndarray) -> np.ndarray:
    """Vertex of the parabola through (x-1, f(x-1)), (x, f(x)), (x+1, f(x+1)).

    fm1, f0, fp1 : (n,) samples. Returns (n,) float offsets in pixels; NaN where the
    three samples are collinear.
    """
    fm1, f0, fp1 = _as_float(fm1, f0, fp1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (fm1 - fp1) / (2.0 * (fm1 - 2.0 * f0 + fp1))


def gaussian3(fm1: np.ndarray, f0: np.ndarray, fp1: np.ndarray) -> np.ndarray:
    """Centre of the Gaussian through the three samples (a parabola through log f).

    Samples are floored at 1 % of the peak sample before the logarithm: a flank at or
    below the black level (a very narrow line, or noise) has no logarithm, and the
    floor keeps the answer finite and on the right side.

    fm1, f0, fp1 : (n,) samples. Returns (n,) float offsets in pixels.
    """
    fm1, f0, fp1 = _as_float(fm1, f0, fp1)
    floor = np.maximum(0.01 * f0, np.finfo(f0.dtype).tiny)
    lm1 = np.log(np.maximum(fm1, floor))
    l0 = np.log(np.maximum(f0, floor))
    lp1 = np.log(np.maximum(fp1, floor))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (lm1 - lp1) / (2.0 * (lm1 - 2.0 * l0 + lp1))


def centre_of_mass(window: np.ndarray) -> np.ndarray:
    """Intensity centroid of a centred window; negative samples weigh nothing.

    window : (n, 2R+1) samples f(x-R) … f(x+R), usually R = 2 (5 samples) or 1.
    Returns (n,) float offsets in pixels; NaN where all weights are zero.
    """
    w = np.maximum(_as_float(np.asarray(window))[0], 0.0)
    r = (w.shape[1] - 1) // 2
    offsets = np.arange(-r, r + 1, dtype=w.dtype)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (w @ offsets) / w.sum(axis=1)


def _float_type(a: np.ndarray) -> type:
    """float64 for float64 samples, float32 for everything else."""
    return np.float64 if a.dtype == np.float64 else np.float32


def _as_signed(*arrays: np.ndarray) -> list[np.ndarray]:
    """Integer samples as int32 (differences of uint8/uint16 must not wrap); floats unchanged."""
    as_arrays = [np.asarray(a) for a in arrays]
    if all(np.issubdtype(a.dtype, np.floating) for a in as_arrays):
        return as_arrays
    dtype = np.result_type(*as_arrays, np.int32)
    return [a.astype(dtype, copy=False) for a in as_arrays]


def _as_float(*arrays: np.ndarray) -> list[np.ndarray]:
    """Arrays as float32 (integers and float32) or float64 (float64 stays)."""
    dtype = np.result_type(*[np.asarray(a).dtype for a in arrays], np.float32)
    if not np.issubdtype(dtype, np.floating):
        dtype = np.dtype(np.float32)
    return [np.asarray(a, dtype=dtype) for a in arrays]


#: Samples each side of the peak that an estimator reads.
RADIUS: dict[str, int] = {
    "adaptive": 11,
    "br4": 2,
    "blais_rioux4": 3,
    "gaussian3": 1,
    "parabolic": 1,
    "centre_of_mass": 2,
}
#: Samples each side that must be valid for the estimator to run (the rest may be NaN).
REQUIRED: dict[str, int] = {**RADIUS, "adaptive": 2}

#: Side of the square tiles (camera px) over which ``adaptive`` measures the line width.
WIDTH_TILE_PX = 32
#: Half-span s of the adaptive box derivative per unit of the measured line sigma (camera px).
SPAN_PER_SIGMA = 1.5
MAX_SPAN = 8


def line_sigma(window: np.ndarray) -> np.ndarray:
    """Gaussian sigma (camera px) of each peak's normalised profile, from f(0) and f(±2).

    window : (n, 2R+1), R ≥ 2. A Gaussian gives f(±2)/f(0) = exp(-2/sigma²). Returns (n,)
    float32, NaN where the samples give no width (noise, a flank at or below zero).
    """
    c = window.shape[1] // 2
    f0 = window[:, c].astype(np.float32)
    side = 0.5 * (window[:, c - 2] + window[:, c + 2]).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = side / f0
        sigma = np.sqrt(-2.0 / np.log(np.clip(ratio, 1e-3, 0.999)))
    return np.where((f0 > 0) & np.isfinite(ratio), sigma, np.nan).astype(np.float32)


def tile_mean_sigma(sigma: np.ndarray, x: np.ndarray, row: np.ndarray, tile: int | None = None) -> np.ndarray:
    """Each peak's line sigma averaged over its ``tile`` × ``tile`` px tile.

    sigma : (n,) float32 from :func:`line_sigma`; x, row : (n,) int peak pixel. One peak's
    width is noisy; the lines' width changes slowly across the image. Returns (n,) float64,
    1 px where the tile has no width at all.
    """
    tile = WIDTH_TILE_PX if tile is None else tile
    if len(sigma) == 0:
        return np.zeros(0)
    tx = np.asarray(x, np.int64) // tile
    ty = np.asarray(row, np.int64) // tile
    ty -= ty.min()
    key = ty * (int(tx.max()) + 1) + tx
    ok = np.isfinite(sigma)
    s = np.clip(np.where(ok, sigma, 0.0), 0.0, 8.0)
    total = np.bincount(key, weights=s, minlength=int(key.max()) + 1)
    count = np.bincount(key, weights=ok.astype(np.float64), minlength=int(key.max()) + 1)
    return np.where(count > 0, total / np.maximum(count, 1), 1.0)[key]


def spans_for_sigma(mean_sigma: np.ndarray, per_sigma: float | None = None, max_span: int | None = None) -> np.ndarray:
    """Half-span of the box derivative for a tile's mean line sigma: (n,) int32 in 1 … max_span."""
    per_sigma = SPAN_PER_SIGMA if per_sigma is None else per_sigma
    max_span = MAX_SPAN if max_span is None else max_span
    return np.clip(np.rint(per_sigma * np.asarray(mean_sigma)), 1, max_span).astype(np.int32)


def tile_spans(
    sigma: np.ndarray,
    x: np.ndarray,
    row: np.ndarray,
    tile: int | None = None,
    per_sigma: float | None = None,
    max_span: int | None = None,
) -> np.ndarray:
    """Half-span of the box derivative per peak, from the mean line sigma of its tile.

    sigma : (n,) float32 from :func:`line_sigma`; x, row : (n,) int peak pixel.
    Returns (n,) int32 in 1 … max_span (:func:`tile_mean_sigma`, :func:`spans_for_sigma`).
    """
    return spans_for_sigma(tile_mean_sigma(sigma, x, row, tile), per_sigma, max_span)


def box_derivative_offsets(window: np.ndarray, span: np.ndarray) -> np.ndarray:
    """Zero crossing of ``g(x) = sum_{j=1..s} f(x-j) - f(x+j)`` next to each peak.

    window : (n, 2R+1) float samples, NaN where unusable (then s shrinks to what is
    there); span : (n,) int half-spans s ≥ 1 (at most R - 1). Returns (n,) float32 offsets.
    """
    return box_derivative_offsets_and_spans(window, span)[0]


def box_derivative_offsets_and_spans(window: np.ndarray, span: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`box_derivative_offsets` and the half-span each peak actually used: (n,) int32
    (smaller than asked where the window ran out of valid samples)."""
    window = np.ascontiguousarray(window, dtype=np.float32)
    out = np.empty(window.shape[0], np.float32)
    used = np.array(span, dtype=np.int32, copy=True)
    _box_derivative(window, used, out)
    return out, used


#: Pixels the adaptive estimator walks from the integer peak to find its zero crossing: on a
#: wide line (sigma of 2 px and more) with noise the brightest pixel is often more than one
#: pixel from the centre the long derivative sees; within one pixel only, a fifth of such
#: peaks were rejected (bad_profile) on the family's steep and blurred rigs.
MAX_WALK_PX = 2
#: Largest offset the adaptive estimator can return (the walk, then one interpolation step).
ADAPTIVE_MAX_OFFSET = MAX_WALK_PX + 1.0


@kernel(inline="always")
def _box_g(window, i, c, s, k):  # pragma: no cover - compiled
    """g(x + k) = sum_{j=1..s} f(x + k - j) - f(x + k + j) of window row i; NaN where a
    sample is missing or outside the window."""
    if c + k - s < 0 or c + k + s > 2 * c:
        return np.nan
    g = 0.0
    for j in range(1, s + 1):
        g += window[i, c + k - j] - window[i, c + k + j]
    return g


@kernel
def _box_derivative(window, span, out):  # pragma: no cover - compiled
    c = window.shape[1] // 2
    for i in range(window.shape[0]):
        s = min(span[i], c - 1)
        # Shrink s until every sample it needs is there: c - s - 1 … c + s + 1.
        while s > 1 and not (np.isfinite(window[i, c - s - 1]) and np.isfinite(window[i, c + s + 1])):
            s -= 1
        span[i] = s
        gm = _box_g(window, i, c, s, 0)
        if gm == 0:
            out[i] = 0.0
        elif gm < 0:  # the zero lies to the right: walk to the first pair that brackets it
            k = 0
            gr = _box_g(window, i, c, s, 1)
            while gr < 0 and k < MAX_WALK_PX:
                k += 1
                gm = gr
                gr = _box_g(window, i, c, s, k + 1)
            out[i] = k + gm / (gm - gr) if gr >= 0 else np.nan
        else:  # to the left (NaN samples end here too)
            k = 0
            gl = _box_g(window, i, c, s, -1)
            while gl > 0 and k < MAX_WALK_PX:
                k += 1
                gm = gl
                gl = _box_g(window, i, c, s, -k - 1)
            out[i] = gl / (gl - gm) - 1.0 - k if gl <= 0 else np.nan


def adaptive_offsets(window: np.ndarray, x: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``adaptive`` estimator: line widths measured per tile, then the box derivative.

    window : (n, 2R+1) normalised samples (NaN where unusable); x, row : (n,) peak pixels.
    Returns the offsets (n,) float32 in camera pixels, the half-span each used (n,) int32 and
    its tile's mean line sigma (n,) float64, camera px (what the warp correction needs).
    """
    mean_sigma = tile_mean_sigma(line_sigma(window), x, row)
    delta, used = box_derivative_offsets_and_spans(window, spans_for_sigma(mean_sigma))
    return delta, used, mean_sigma


_FROM_WINDOW: dict[str, Callable[[np.ndarray, int], np.ndarray]] = {
    "br4": lambda w, c: br4(*(w[:, c + j] for j in range(-2, 3))),
    "blais_rioux4": lambda w, c: blais_rioux4(*(w[:, c + j] for j in range(-3, 4))),
    "gaussian3": lambda w, c: gaussian3(w[:, c - 1], w[:, c], w[:, c + 1]),
    "parabolic": lambda w, c: parabolic(w[:, c - 1], w[:, c], w[:, c + 1]),
    "centre_of_mass": lambda w, c: centre_of_mass(w[:, c - 2 : c + 3]),
    "adaptive": lambda w, c: box_derivative_offsets(
        w[:, c - 11 : c + 12],
        tile_spans(
            line_sigma(w[:, c - 11 : c + 12]), np.zeros(len(w), np.int64), np.zeros(len(w), np.int64), tile=1 << 30
        ),
    ),
}


def window_radius(method: str) -> int:
    """How many samples each side of the peak ``method`` reads."""
    try:
        return RADIUS[method]
    except KeyError:
        raise ValueError(f"unknown sub-pixel method {method!r}; known: {', '.join(RADIUS)}") from None


def required_radius(method: str) -> int:
    """How many samples each side of the peak must be valid for ``method`` to run."""
    window_radius(method)
    return REQUIRED[method]


def subpixel_offsets(window: np.ndarray, method: str = "br4") -> np.ndarray:
    """Offsets of many line centres from their integer peaks.

    window : (n, 2R+1) samples f(x-R) … f(x+R) centred on each peak, black subtracted;
        R must be at least ``window_radius(method)`` (wider windows are cut down).
    method : one of ``SubpixelMethod`` (``adaptive`` needs the peaks' pixels: use
        :func:`adaptive_offsets`; here it measures the width over all the peaks at once).
    Returns (n,) float32 (float64 for float64 input) offsets in camera pixels.
    """
    window = np.asarray(window)
    if window.ndim != 2 or window.shape[1] % 2 == 0:
        raise ValueError(f"window must be (n, 2R+1), got shape {window.shape}")
    need = window_radius(method)
    centre = window.shape[1] // 2
    if centre < need:
        raise ValueError(f"method {method!r} needs {2 * need + 1} samples, window has {window.shape[1]}")
    return _FROM_WINDOW[method](window, centre)
