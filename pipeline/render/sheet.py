"""Captions on the previews and the contact sheet (modes × viewpoints in one labelled PNG)."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX
TEXT = (235, 235, 235)  # BGR
SHEET_BACKGROUND = (24, 24, 28)


def caption(image: np.ndarray, text: str) -> np.ndarray:
    """``image`` (H, W, 3) uint8 BGR with ``text`` in its bottom-left corner, on a dark band (a new array)."""
    out = image.copy()
    h, w = out.shape[:2]
    scale = max(0.35, min(0.6, w / 1400))
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    pad = max(3, th // 2)
    y0 = h - th - base - 2 * pad
    band = out[max(y0, 0) :, : min(w, tw + 2 * pad)]
    band[:] = (band.astype(np.float32) * 0.35).astype(np.uint8)
    cv2.putText(out, text, (pad, h - base - pad), FONT, scale, TEXT, 1, cv2.LINE_AA)
    return out


def contact_sheet(
    tiles: dict[tuple[str, str], np.ndarray],
    modes: list[str],
    views: list[str],
    tile_width: int,
    title: str,
    notes: Sequence[str] = (),
) -> np.ndarray:
    """One picture: a row per mode, a column per viewpoint, labelled, with a title and notes.

    tiles : (mode, view) → (H, W, 3) uint8 BGR picture, every one the same size.
    tile_width : width of a tile on the sheet, px (the pictures are scaled down to it).
    notes : lines printed under the title (what the pictures show, what was thinned).
    Returns (height, width, 3) uint8 BGR.
    """
    first = next(iter(tiles.values()))
    h, w = first.shape[:2]
    tile_h = max(1, round(h * tile_width / w))
    label_w = 130
    gap = 6
    line_h = 22
    head_h = 34 + line_h * len(notes) + 26
    width = label_w + len(views) * (tile_width + gap) + gap
    height = head_h + len(modes) * (tile_h + gap) + gap
    sheet = np.empty((height, width, 3), np.uint8)
    sheet[:] = SHEET_BACKGROUND
    cv2.putText(sheet, title, (gap + 4, 26), FONT, 0.7, TEXT, 1, cv2.LINE_AA)
    for k, note in enumerate(notes):
        cv2.putText(sheet, note, (gap + 4, 26 + line_h * (k + 1)), FONT, 0.5, (190, 190, 190), 1, cv2.LINE_AA)
    for c, view in enumerate(views):
        x = label_w + gap + c * (tile_width + gap)
        cv2.putText(sheet, view, (x + 4, head_h - 8), FONT, 0.55, TEXT, 1, cv2.LINE_AA)
    for r, mode in enumerate(modes):
        y = head_h + gap + r * (tile_h + gap)
        cv2.putText(sheet, mode, (gap + 4, y + tile_h // 2 + 6), FONT, 0.6, TEXT, 1, cv2.LINE_AA)
        for c, view in enumerate(views):
            x = label_w + gap + c * (tile_width + gap)
            sheet[y : y + tile_h, x : x + tile_width] = cv2.resize(
                tiles[(mode, view)], (tile_width, tile_h), interpolation=cv2.INTER_AREA
            )
    return sheet


def encode_png(image: np.ndarray, path_for_errors: str = "") -> bytes:
    """PNG bytes of a uint8 BGR (or grey) image."""
    ok, data = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - cv2 fails only on impossible input
        raise ValueError(f"{path_for_errors}: PNG encoding failed")
    return data.tobytes()
