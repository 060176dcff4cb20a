"""The printed chessboard of the virtual rig's calibration sessions: its layout
(:class:`BoardSpec`), one view's pose (:class:`BoardView`) and its albedo integrated over
a footprint (:func:`board_albedo`: a box filter of the square wave, so the corners carry
no aliasing bias). Black squares 0.1, white 0.9.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.calibrate.camera import board_points

_BLACK_ALBEDO = 0.1
_WHITE_ALBEDO = 0.9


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

    kind: str  # "free" or "table"
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)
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
    black = 0.5 * (
        _box_mean(x, hx, x0, x1, None) * _box_mean(y, hy, y0, y1, None)
        + _box_mean(x, hx, x0, x1, s) * _box_mean(y, hy, y0, y1, s)
    )
    return (_WHITE_ALBEDO - (_WHITE_ALBEDO - _BLACK_ALBEDO) * black).astype(np.float32)


def card_corners(board: BoardSpec) -> np.ndarray:
    """The card's four corners in the board frame, (4, 3) mm."""
    x0, x1, y0, y1 = board.card
    return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)
