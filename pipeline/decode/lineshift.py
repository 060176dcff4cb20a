"""Decoding a view of pattern set ``gray10-lineshift8`` into line observations.

The finest Gray-code stripes blur in the camera, so the Gray code alone gives each
pixel its projector column only to about a column. Eight more images each light
every eighth projector column as a one-pixel line (shift ``k`` lights columns
``c % 8 == k``). Along every camera row each such line is a narrow peak whose centre
is found to a fraction of a pixel; the Gray code only has to say *which* of the
lines ``k, k + 8, k + 16, …`` a peak is, so an error of a column or two near its
stripe edges does no harm.

Work is split so that most of it runs while the images are still being read
(:class:`ViewDecoder`): per image, a few OpenCV passes over 8/16-bit data in strips
of rows that stay in cache (no float frames); once the line images are in, compiled
loops over the peaks only (``pipeline.decode.peaks``: at most about one pixel in
three), in bands of rows on parallel threads. ``docs/decode.md`` describes the method.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from pipeline.decode.along import smooth_along_lines
from pipeline.decode.graycode import N_BITS, gray_threshold, gray_to_binary
from pipeline.decode.images import iter_view_images
from pipeline.decode.noise import contrast_threshold, measure_noise
from pipeline.decode.observations import Observations
from pipeline.decode.params import DecodeParams
from pipeline.decode.peaks import (
    COLUMN_TESTS,
    band_peaks,
    column_pitch_px,
    dominance_for_pitch,
    observation_arrays,
    peak_columns,
)
from pipeline.decode.subpixel import (
    ADAPTIVE_MAX_OFFSET,
    adaptive_offsets,
    required_radius,
    subpixel_offsets,
    window_radius,
)
from pipeline.decode.warp import correct_warp_bias
from pipeline.decode.workspace import (  # noqa: F401  (release_workspaces, STRIP_ROWS: public here too)
    STRIP_ROWS,
    Workspace,
    opencv_single_threaded,
    release_workspaces,
    row_bands,
    strip_rois,
)
from pipeline.parallel import run_parallel

PATTERN_SET = "gray10-lineshift8"
N_IMAGES = 20
WHITE, BLACK = 0, 1
FIRST_BIT = 2  # images 2 … 11: Gray bits 9 … 0
FIRST_LINE = 12  # images 12 … 19: line shifts 0 … 7
N_SHIFTS = 8

#: Reasons a line peak is rejected, in the order they are tested (a peak counts once,
#: under the first reason it fails).
REJECT_REASONS = (
    "not_dominant",  # another shift image is as bright at the peak, or nearly
    "near_invalid",  # estimator window leaves the image, touches a low-contrast pixel or crosses a contrast edge
    "saturated",  # the peak sample reaches the saturation level
    "code_offset",  # line column and Gray column disagree by more than max_code_offset
    "column_range",  # column outside 0 … projector width - 1
    "bad_profile",  # estimator found no centre within a pixel of the peak
    "duplicate",  # the same (row, column) found more than once: all copies dropped, or all but the best of close ones
)

#: Order in which decode_view_files reads a view: white, black, lines, Gray bits.
READ_ORDER = (WHITE, BLACK, *range(FIRST_LINE, N_IMAGES), *range(FIRST_BIT, FIRST_LINE))

#: Gray code word → column, for every 10-bit word.
_GRAY_LUT = gray_to_binary(np.arange(1 << N_BITS, dtype=np.int32))

#: Largest sub-pixel offset kept: further means the samples are not one line's peak (the
#: adaptive estimator walks to its zero crossing: up to ``ADAPTIVE_MAX_OFFSET``).
MAX_SUBPIXEL_OFFSET = 1.0

#: Copies of one (row, column) whose peak pixels lie at most this many pixels apart are
#: one wide line whose noisy top has several local maxima: the best copy is kept.
MAX_DUPLICATE_SPREAD_PX = 5


class ViewDecoder:
    """Incremental decoder of one view: ``add`` the 20 images in any order, then ``finish``.

    shape : (H, W) of the camera images.
    params : DecodeParams.
    projector_width : projector columns (valid columns are 0 … width - 1).
    preview_step : subsampling of ``Observations.column_preview``.
    threads : threads for the per-peak work in ``finish`` (does not change the result).

    Working memory is about 25 bytes a pixel (77 MB at 2048×1536, 8-bit), a third of
    it copies of the eight line images for the estimator, held in a workspace that the
    next decoder reuses (see ``Workspace``; ``release_workspaces`` frees it). Of the
    images only white and black are kept.
    """

    def __init__(
        self,
        shape: tuple[int, int],
        params: DecodeParams,
        projector_width: int = 800,
        preview_step: int = 8,
        threads: int = 2,
    ):
        self.shape = (int(shape[0]), int(shape[1]))
        self.threads = max(1, int(threads))
        self.params = params
        self.projector_width = int(projector_width)
        self.preview_step = int(preview_step)
        self._radius = window_radius(params.subpixel)  # samples read each side of a peak
        self._required = required_radius(params.subpixel)  # … of which must be valid
        self._seen: set[int] = set()
        self._pending: list[tuple[int, np.ndarray]] = []
        self._white: np.ndarray | None = None
        self._black: np.ndarray | None = None
        self._dtype: np.dtype | None = None
        self._started = False
        self._closed = False
        self._ws: Workspace | None = None

    # -- feeding -----------------------------------------------------------------

    def add(self, index: int, image: np.ndarray) -> None:
        """Take image ``index`` (0 … 19) of the view: (H, W) uint8 or uint16."""
        if self._closed:
            raise ValueError("decoder already finished or closed")
        image = np.ascontiguousarray(image)  # OpenCV needs unit element steps
        self._check(index, image)
        self._seen.add(index)
        if index == WHITE:
            self._white = image
        elif index == BLACK:
            self._black = image
        elif self._started:
            self._process(index, image)
        else:
            self._pending.append((index, image))
        if not self._started and self._white is not None and self._black is not None:
            self._start()
            for pending in self._pending:
                self._process(*pending)
            self._pending.clear()

    def _check(self, index: int, image: np.ndarray) -> None:
        if not 0 <= index < N_IMAGES:
            raise ValueError(f"image index {index} outside 0 … {N_IMAGES - 1}")
        if index in self._seen:
            raise ValueError(f"image {index} given twice")
        if image.shape != self.shape:
            raise ValueError(f"image {index} has shape {image.shape}, expected {self.shape}")
        if image.dtype not in (np.uint8, np.uint16):
            raise ValueError(f"image {index} has dtype {image.dtype}, expected uint8 or uint16")
        if self._dtype is None:
            self._dtype = image.dtype
        elif image.dtype != self._dtype:
            raise ValueError(f"image {index} is {image.dtype}, earlier images {self._dtype}")

    def _start(self) -> None:
        """Per-pixel maps that need only white and black."""
        p, white, black = self.params, self._white, self._black
        h, w = self.shape
        dtype = self._dtype
        assert white is not None and black is not None and dtype is not None  # _start runs once both are in
        signed = np.int16 if dtype == np.uint8 else np.int32
        self._ws = ws = Workspace.acquire()
        self._contrast = cv2.subtract(white, black, dst=ws.get("contrast", (h, w), dtype))
        self._valid = cv2.compare(  # type: ignore[call-overload]  # a scalar operand: OpenCV takes it, its stubs do not
            self._contrast, p.min_contrast * p.scale(dtype), cv2.CMP_GE, dst=ws.get("valid", (h, w), np.uint8)
        )
        self._noise = measure_noise(white, black, self._valid)
        # The contrast threshold follows the measured noise (never above min_contrast).
        self.min_contrast = contrast_threshold(self._noise, black, self._valid, p, dtype)
        if self.min_contrast < p.min_contrast * p.scale(dtype):
            cv2.compare(self._contrast, self.min_contrast, cv2.CMP_GE, dst=self._valid)  # type: ignore[call-overload]  # a scalar operand: OpenCV takes it, its stubs do not
        # An estimator window (2R + 1 samples along the row) must lie on valid pixels.
        kernel = np.ones((1, 2 * self._required + 1), np.uint8)
        self._window_valid = cv2.erode(
            self._valid,
            kernel,
            dst=ws.get("window_valid", (h, w), np.uint8),
            borderType=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        # The profile is divided by the contrast, which is only right where the contrast
        # is smooth across the window: not at the projector field's edge or a shadow border.
        low = cv2.erode(self._contrast, kernel, dst=ws.get("contrast_low", (h, w), dtype))
        high = cv2.dilate(self._contrast, kernel, dst=ws.get("contrast_high", (h, w), dtype))
        smooth = cv2.compare(
            low, cv2.multiply(high, MIN_CONTRAST_RATIO, dst=high), cv2.CMP_GE, dst=ws.get("mask_b", (h, w), np.uint8)
        )
        cv2.bitwise_and(self._window_valid, smooth, dst=self._window_valid)
        self._threshold = gray_threshold(white, black, dst=ws.get("threshold", (h, w), dtype))
        # Strong peak: f >= round(s * contrast), i.e. I > round(B + s C - 1), and at least
        # I > B. Invalid pixels get the full-scale value, which no sample exceeds.
        strong = ws.get("strong", (h, w), dtype)
        cv2.addWeighted(black, 1.0, self._contrast, p.min_line_strength, -1.0, dst=strong)
        cv2.max(strong, black, dst=strong)
        invalid = cv2.bitwise_not(self._valid, dst=ws.get("mask_a", (h, w), np.uint8))
        if dtype != np.uint8:
            invalid = invalid.astype(dtype) * np.uint16(257)
        self._strong = cv2.max(strong, invalid, dst=strong)

        self._code = ws.zeros("code", (h, w), np.uint16)  # Gray code word, bit order as projected
        self._label = ws.zeros("label", (h, w), np.uint8)  # 1 + shift of the kept peak, 0 = none
        self._peak_value = ws.zeros("peak_value", (h, w), dtype)  # image value of the kept peak
        self._first = ws.zeros("first", (h, w), dtype)  # brightest of the shift images
        # Sum of the eight line images, black subtracted: every column is lit once, so it is
        # the contrast again, from images far below saturation (used where white clips).
        self._line_sum = ws.zeros("line_sum", (h, w), signed)
        self._second = ws.zeros("second", (h, w), dtype)  # second brightest
        # The line images' samples that the estimator reads at the end, one plane per
        # shift. Only read inside the strips' regions, so never initialised elsewhere.
        self._planes = ws.get("lines", (N_SHIFTS, h, w), dtype)
        self._rois = strip_rois(self._valid, STRIP_ROWS, margin=self._required + 1)
        # Scratch for one strip: whole-frame passes would stream every intermediate
        # through memory; a strip's stay in cache.
        size = min(STRIP_ROWS, h) * w
        self._scratch = {
            name: ws.get("scratch_" + name, (size,), t)
            for name, t in (("f", signed), ("left", np.uint8), ("right", np.uint8), ("tmp", np.uint8), ("img", dtype))
        }
        self._candidates = 0
        self._lines_done = 0
        self._peaks: list[_Band] | None = None  # set once all line images are in
        self._lost = 0
        self._started = True

    def _buffer(self, name: str, shape: tuple[int, int]) -> np.ndarray:
        """Contiguous (rows, cols) view of scratch buffer ``name``."""
        return self._scratch[name][: shape[0] * shape[1]].reshape(shape)

    def _process(self, index: int, image: np.ndarray) -> None:
        if index >= FIRST_LINE:
            self._add_line(index - FIRST_LINE, image)
            return
        weight = 1 << (N_BITS - 1 - (index - FIRST_BIT))
        for rows, cols in self._rois:
            part = image[rows, cols]
            lit = cv2.compare(part, self._threshold[rows, cols], cv2.CMP_GT, dst=self._buffer("tmp", part.shape))
            code = self._code[rows, cols]
            cv2.add(code, weight, dst=code, mask=lit)

    def _add_line(self, k: int, image: np.ndarray) -> None:
        """Find the strong local maxima of line image k and keep the brightest per pixel."""
        for rows, cols in self._rois:
            self._add_line_part(k, image, rows, cols)
        self._lines_done += 1
        if self._lines_done == N_SHIFTS:
            # Threads even while readers are busy: the Gray-code images now decode in a third of
            # the time this takes, so one thread left the readers' cores idle once they were done.
            self._peaks = self._find_peaks(self.threads)

    def _add_line_part(self, k: int, image: np.ndarray, rows: slice, cols: slice) -> None:
        """The work of :meth:`_add_line` on one region of interest (a strip's valid span)."""
        part = image[rows, cols]
        f = self._buffer("f", part.shape)
        signed = cv2.CV_16S if f.dtype == np.int16 else cv2.CV_32S
        assert self._black is not None  # lines are added after _start
        cv2.subtract(part, self._black[rows, cols], dst=f, dtype=signed)
        # The samples for the estimator, which normalises them only at the peaks.
        np.copyto(self._planes[k, rows, cols], part)
        total = self._line_sum[rows, cols]
        cv2.add(total, f, dst=total)
        # Peaks are looked for one column in from the region's edges (which are invalid).
        inner = slice(cols.start + 1, cols.stop - 1)
        shape = (part.shape[0], part.shape[1] - 2)
        image = image[rows, inner]
        # Local maximum along the row: f(x) > f(x-1) and f(x) >= f(x+1), and strong.
        mask = cv2.compare(f[:, 1:-1], f[:, :-2], cv2.CMP_GT, dst=self._buffer("left", shape))
        right = cv2.compare(f[:, 1:-1], f[:, 2:], cv2.CMP_GE, dst=self._buffer("right", shape))
        cv2.bitwise_and(mask, right, dst=mask)
        tmp = cv2.compare(image, self._strong[rows, inner], cv2.CMP_GT, dst=self._buffer("tmp", shape))
        cv2.bitwise_and(mask, tmp, dst=mask)
        self._candidates += cv2.countNonZero(mask)
        # Where an earlier shift image also had a peak, keep the brighter one; the
        # dominance test at the end rejects the kept one if the other was close.
        peak_value = self._peak_value[rows, inner]
        cv2.compare(image, peak_value, cv2.CMP_GT, dst=tmp)
        cv2.bitwise_and(mask, tmp, dst=mask)
        cv2.copyTo(image, mask, peak_value)
        label = self._label[rows, inner]
        cv2.bitwise_and(label, 0, dst=label, mask=mask)  # type: ignore[call-overload]  # a scalar operand: OpenCV takes it, its stubs do not
        cv2.bitwise_or(label, k + 1, dst=label, mask=mask)  # type: ignore[call-overload]  # a scalar operand: OpenCV takes it, its stubs do not
        # Brightest and second brightest shift image per pixel, for the dominance test.
        first, second = self._first[rows, inner], self._second[rows, inner]
        smaller = cv2.min(first, image, dst=self._buffer("img", shape))
        cv2.max(second, smaller, dst=second)
        cv2.max(first, image, dst=first)

    # -- results -----------------------------------------------------------------

    def _require(self, indices: range) -> None:
        if self._closed:
            raise ValueError("decoder already finished or closed")
        missing = sorted(set(indices) - self._seen)
        if missing:
            raise ValueError(f"images {missing} not added yet")

    def close(self) -> None:
        """Give the working arrays back for the next view; the decoder is done."""
        if self._ws is not None and not self._closed:
            self._ws.release()
        self._closed = True
        self._ws = None

    def column_map(self) -> tuple[np.ndarray, np.ndarray]:
        """Gray column of every pixel once white, black and the 10 bit images are in.

        Returns new arrays: column (H, W) int16, -1 where invalid, and valid (H, W) bool.
        """
        self._require(range(FIRST_LINE))
        valid = self._valid != 0
        column = _GRAY_LUT.take(self._code).astype(np.int16)
        column[~valid] = -1
        return column, valid

    def _preview(self) -> np.ndarray:
        s = self.preview_step
        column = _GRAY_LUT.take(self._code[::s, ::s]).astype(np.int16)
        column[self._valid[::s, ::s] == 0] = -1
        return column

    def finish(self) -> Observations:
        """Observations of the view once all 20 images are in; closes the decoder."""
        self._require(range(N_IMAGES))
        try:
            return self._observations()
        finally:
            self.close()

    def _observations(self) -> Observations:
        parts = self._peaks if self._peaks is not None else self._find_peaks(self.threads)
        run_parallel(self._assign_columns, parts, self.threads, "p3d-decode")
        rejected = dict.fromkeys(REJECT_REASONS, 0)
        rejected["not_dominant"] = self._lost
        for part in parts:
            for reason, count in part.rejected.items():
                rejected[reason] += count
        if len(parts) == 1:
            joined = {name: getattr(parts[0], name) for name in _Band.ARRAYS}
        else:
            joined = {name: np.concatenate([getattr(part, name) for part in parts]) for name in _Band.ARRAYS}
        if parts and all(part.span is not None for part in parts) and len(joined["x"]):
            # Before the fit along the line: the bias is a property of each row's estimate.
            span = np.concatenate([part.span for part in parts])
            sigma = np.concatenate([part.sigma for part in parts])
            joined["x"], _ = correct_warp_bias(
                joined["x"], joined["y"], joined["column"], span, sigma, self.shape[0], self.threads
            )
        if self.params.along_line_rows > 0 and len(joined["x"]):
            # One line is a curve across rows: its centres are fitted along its course.
            joined["x"], _, _ = smooth_along_lines(
                joined["x"],
                joined["y"],
                joined["column"],
                self.shape[0],
                radius=self.params.along_line_rows,
                threads=self.threads,
            )
        return Observations(
            **joined,
            image_shape=self.shape,
            rejected=rejected,
            valid_pixels=int(cv2.countNonZero(self._valid)),
            column_preview=self._preview(),
            preview_step=self.preview_step,
        )

    def _find_peaks(self, threads: int) -> list["_Band"]:
        """Peaks that pass the tests needing only the line images, by bands of rows.

        Runs as soon as the last line image is in (often while the Gray-code images
        are still being read); :meth:`_assign_columns` does the rest.
        """
        assert self._ws is not None  # acquired in _start
        kept = cv2.compare(self._label, 0, cv2.CMP_GT, dst=self._ws.get("kept", self.shape, np.uint8))  # type: ignore[call-overload]  # a scalar operand: OpenCV takes it, its stubs do not
        # Lines narrower than two camera pixels apart need a clearer dominance.
        self.column_pitch_px = column_pitch_px(self._label)
        self.min_dominance = dominance_for_pitch(self.column_pitch_px, self.params.min_dominance)
        # Peaks lost to a brighter shift image at the same pixel.
        self._lost = self._candidates - cv2.countNonZero(kept)
        parts = [_Band(*rows) for rows in row_bands(kept, threads)]
        run_parallel(lambda part: self._band_peaks(kept, part), parts, threads, "p3d-decode")
        return parts

    def _band_peaks(self, kept: np.ndarray, band: "_Band") -> None:
        """The tests and the per-peak work that need no Gray code, for one band."""
        rows = slice(band.row_start, band.row_stop)
        # Peaks lie inside the strips' regions of interest only.
        spans = [c for r, c in self._rois if band.row_start <= r.start < band.row_stop]
        cols = slice(min(c.start for c in spans), max(c.stop for c in spans)) if spans else slice(0, 0)
        p = self.params
        assert self._black is not None and self._dtype is not None  # peaks are found after _start
        found = band_peaks(
            rows,
            cols,
            label=self._label,
            peak_value=self._peak_value,
            first=self._first,
            second=self._second,
            black=self._black,
            contrast=self._contrast,
            window_valid=self._window_valid,
            lines=self._planes,
            min_dominance=self.min_dominance,
            saturation=p.saturation_level * p.scale(self._dtype),
            radius=self._radius,
            capacity=cv2.countNonZero(kept[rows, cols]) if cols.stop > cols.start else 0,
            valid=self._valid,
            required=self._required,
            min_ratio=MIN_CONTRAST_RATIO,
            noise_gain=self._noise.gain,
            noise_floor=self._noise.floor,
            k_noise=p.dominance_noise_sigmas if np.isfinite(self._noise.gain) else 0.0,
            k_floor=p.min_margin_sigmas if np.isfinite(self._noise.gain) else 0.0,
            white=self._white,
            line_sum=self._line_sum,
        )
        for reason, count in found.rejected.items():
            band.rejected[reason] = band.rejected.get(reason, 0) + count
        band.x, band.row, band.idx, band.label, band.quality = found.x, found.row, found.idx, found.label, found.quality
        if p.subpixel == "adaptive":
            band.delta, used, mean_sigma = adaptive_offsets(found.window, found.x, found.row)
            if p.warp_correction:
                band.span, band.sigma = used, mean_sigma.astype(np.float32)
        else:
            band.delta = subpixel_offsets(found.window, p.subpixel)

    def _assign_columns(self, band: "_Band") -> None:
        """Columns from the Gray code, the remaining tests, order and outputs of a band."""
        p = self.params
        assert band.idx is not None and band.label is not None and band.row is not None  # set by _band_peaks
        assert band.delta is not None and band.x is not None and band.quality is not None and self._white is not None
        column, key, reason = peak_columns(
            band.idx,
            band.label,
            band.row,
            band.delta,
            self._code,
            _GRAY_LUT,
            self.projector_width,
            p.max_code_offset,
            ADAPTIVE_MAX_OFFSET if p.subpixel == "adaptive" else MAX_SUBPIXEL_OFFSET,
        )
        keep = None  # all, in order
        if reason.any():  # rare
            counts = np.bincount(reason, minlength=len(COLUMN_TESTS) + 1)
            for name, count in zip(COLUMN_TESTS, counts[1:]):
                band.rejected[name] = band.rejected.get(name, 0) + int(count)
            keep = np.flatnonzero(reason == 0)
            key = key[keep]
        # Order by (row, column), dropping repeated pairs; usually already so.
        if key.size > 1 and not np.all(key[1:] > key[:-1]):
            order, duplicates = _sort_unique(key, band.x, band.quality, keep)
            band.rejected["duplicate"] = band.rejected.get("duplicate", 0) + duplicates
            keep = order if keep is None else keep[order]
        if keep is None:
            keep = np.arange(len(key))
        outputs = observation_arrays(keep, band.x, band.row, column, band.delta, band.quality, band.idx, self._white)
        for name, values in outputs.items():
            setattr(band, name, values)
        if band.span is not None and band.sigma is not None:
            band.span, band.sigma = band.span[keep], band.sigma[keep]
        band.idx = band.row = band.label = band.delta = None


#: Least ratio of the lowest to the highest contrast inside an estimator window.
MIN_CONTRAST_RATIO = 0.6


class _Band:
    """Peaks, then observations, of a band of rows, and its rejection counts."""

    ARRAYS = ("x", "y", "column", "quality", "white")

    def __init__(self, row_start: int, row_stop: int) -> None:
        self.row_start, self.row_stop = row_start, row_stop
        self.rejected: dict[str, int] = {}
        # Per peak: flat pixel index, x and row (int32), shift + 1, offset, quality / 255.
        self.idx: np.ndarray | None = None
        self.x: np.ndarray | None = None
        self.row: np.ndarray | None = None
        self.label: np.ndarray | None = None
        self.delta: np.ndarray | None = None
        self.quality: np.ndarray | None = None
        # Per observation, for the warp correction (pipeline.decode.warp): the adaptive
        # estimator's half-span and its tile's line sigma.
        self.span: np.ndarray | None = None
        self.sigma: np.ndarray | None = None


def _sort_unique(
    key: np.ndarray, x: np.ndarray, quality: np.ndarray, keep: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """Indices that sort ``key`` with one entry per key, and how many entries were dropped.

    key : (n,) int; x : peak pixel column and quality : quality of the band's peaks,
    entry i of ``key`` being peak ``keep[i]`` (peak i if keep is None). A key that occurs
    more than once keeps its highest-quality copy where all its copies' peaks lie within
    ``MAX_DUPLICATE_SPREAD_PX`` (one wide line split by noise), and no copy otherwise
    (the codes are then ambiguous).

    Input comes row-major and columns mostly follow x, so the stable sort (timsort)
    sees long runs and is fast.
    """
    order = np.argsort(key, kind="stable")
    key = key[order]
    same = key[1:] == key[:-1]
    duplicate = np.zeros(key.size, bool)
    duplicate[1:] |= same
    duplicate[:-1] |= same
    copies = np.flatnonzero(duplicate)  # sorted positions, groups of one key contiguous
    if copies.size:
        starts = np.flatnonzero(np.r_[True, key[copies[1:]] != key[copies[:-1]]])
        peak = order[copies] if keep is None else keep[order[copies]]
        px = x[peak]
        spread = np.maximum.reduceat(px, starts) - np.minimum.reduceat(px, starts)
        group = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, copies.size]))
        best = np.lexsort((-quality[peak].astype(np.int32), group))[starts]  # first of equals
        duplicate[copies[best[spread <= MAX_DUPLICATE_SPREAD_PX]]] = False
    return order[~duplicate], int(np.count_nonzero(duplicate))


def decode_view(
    images: np.ndarray, params: DecodeParams | None = None, projector_width: int = 800, threads: int = 2
) -> Observations:
    """Line observations of one view from its 20 images in memory.

    images : (20, H, W) uint8 or uint16, in pattern-set order (white, black, Gray bits
        9 … 0, line shifts 0 … 7).
    params : DecodeParams (defaults if None).
    projector_width : projector columns.
    threads : threads for the per-peak work (does not change the result).
    """
    images = np.asarray(images)
    if images.ndim != 3 or images.shape[0] != N_IMAGES:
        raise ValueError(f"expected ({N_IMAGES}, H, W) images, got shape {images.shape}")
    decoder = ViewDecoder(images.shape[1:], params or DecodeParams(), projector_width, threads=threads)
    try:
        for index, image in enumerate(images):
            decoder.add(index, image)
        return decoder.finish()
    finally:
        decoder.close()


def decode_view_files(
    paths: Sequence[Path | str],
    width: int,
    height: int,
    params: DecodeParams | None = None,
    projector_width: int = 800,
    threads: int = 2,
) -> Observations:
    """Read and decode one view, decoding each image as soon as it has been read.

    paths : the 20 image files in pattern-set order.
    width, height : camera size from session.json (images of another size are an error).
    threads : reader threads, and threads for the per-peak work (does not change the result).
    Raises SessionError naming the file for a missing, corrupt, wrongly sized or
    differently deep image.
    """
    if len(paths) != N_IMAGES:
        raise ValueError(f"pattern set {PATTERN_SET} has {N_IMAGES} images, got {len(paths)} paths")
    params = params or DecodeParams()
    decoder = ViewDecoder((height, width), params, projector_width, threads=threads)
    # Read the line images right after white and black: they cost the most to
    # process, so they should not be the ones left over when reading ends.
    order = READ_ORDER
    try:
        with opencv_single_threaded():
            reordered = [paths[i] for i in order]
            for position, image in iter_view_images(reordered, width, height, params.channel, threads):
                decoder.add(order[position], image)
            return decoder.finish()
    finally:
        decoder.close()


def gray_column_map(images: np.ndarray, params: DecodeParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Full-resolution Gray column map of a view, for inspection and reports.

    images : (20, H, W) or at least the first 12 images (white, black, 10 bits).
    Returns column (H, W) int16 with -1 where invalid, and valid (H, W) bool.
    """
    params = params or DecodeParams()
    decoder = ViewDecoder(images.shape[1:], params)
    try:
        for index in range(FIRST_LINE):
            decoder.add(index, images[index])
        return decoder.column_map()
    finally:
        decoder.close()
