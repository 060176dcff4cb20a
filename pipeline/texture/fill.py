"""Padding the charts: texels outside every chart get colours from the charts near them.

A bilinear lookup on a chart's border reads texels beyond it, and a mip level averages
charts with the background between them; both must find the charts' own colours there, not
black. :func:`dilate` grows every chart by whole rings (each new texel the mean of its
filled neighbours), :func:`pull_push` fills whatever is left with a smooth blend of the
nearest charts (a pyramid of weighted means, read back from coarse to fine).
"""

from __future__ import annotations

import cv2
import numpy as np


def dilate(image: np.ndarray, filled: np.ndarray, rings: int) -> tuple[np.ndarray, np.ndarray]:
    """Grow the filled region of ``image`` (H, W, C) float32 by ``rings`` texels.

    filled : (H, W) bool. Returns the new image and mask (copies).
    """
    image = image.copy()
    filled = filled.copy()
    for _ in range(rings):
        w = filled.astype(np.float32)
        total = cv2.boxFilter(image * w[..., None], -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
        count = cv2.boxFilter(w, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
        grow = ~filled & (count > 0)
        if not grow.any():
            break
        image[grow] = total[grow] / count[grow][:, None]
        filled = filled | grow
    return image, filled


def pull_push(image: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """``image`` (H, W, C) float32 with every unfilled texel set from the filled ones around it
    (filled texels are kept exactly)."""
    levels = [(image * filled[..., None], filled.astype(np.float32))]
    while max(levels[-1][1].shape) > 1:
        colour, weight = levels[-1]
        h, w = weight.shape
        ph, pw = h % 2, w % 2  # pad to even with empty texels
        colour = np.pad(colour, ((0, ph), (0, pw), (0, 0)))
        weight = np.pad(weight, ((0, ph), (0, pw)))
        colour = colour.reshape(colour.shape[0] // 2, 2, colour.shape[1] // 2, 2, -1).sum(axis=(1, 3))
        weight = weight.reshape(weight.shape[0] // 2, 2, weight.shape[1] // 2, 2).sum(axis=(1, 3))
        levels.append((colour, weight))
    colour, weight = levels[-1]
    mean = colour / np.maximum(weight, 1e-12)[..., None]
    for colour, weight in reversed(levels[:-1]):
        h, w = weight.shape
        up = cv2.resize(mean, (mean.shape[1] * 2, mean.shape[0] * 2), interpolation=cv2.INTER_LINEAR)[:h, :w]
        if up.ndim == 2:
            up = up[..., None]
        # Where this level has weight, its own mean (texels at level 0: exact); else the coarser one.
        mean = np.where(weight[..., None] > 0, colour / np.maximum(weight, 1e-12)[..., None], up)
        mean = mean.astype(np.float32)
    return np.where(filled[..., None], image, mean).astype(np.float32)
