"""Line observations of one view: where in the camera image each projector column was seen.

One observation is a sub-pixel point ``(x, y)`` on camera row ``y`` where the centre of
projector column ``column`` lies. Together with the calibration each one gives a 3-D
point (the camera ray through ``(x, y)`` meets the projector's plane of ``column``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.cache import load_npz, require_arrays, write_npz_atomic
from pipeline.errors import StageError

FORMAT = "p3d-observations/1"
#: What :meth:`Observations.save` stores: name → (dtype kinds, ndim), checked on load.
_SCHEMA = {"x": ("f", 1), "y": ("f", 1), "column": ("iu", 1), "quality": ("f", 1), "white": ("f", 1),
           "image_shape": ("iu", 1), "rejected_reasons": ("U", 1), "rejected_counts": ("iu", 1),
           "valid_pixels": ("iu", 0), "column_preview": ("iu", 2), "preview_step": ("iu", 0)}


@dataclass
class Observations:
    """Line observations of one view, sorted by (y, column).

    x : (n,) float64, camera column of the line centre, sub-pixel (pixel centres at integers).
    y : (n,) float64, camera row (an integer value: lines are located along rows).
    column : (n,) int32, projector column 0 … projector width - 1.
    quality : (n,) float32 in [0, 1], in steps of 1/255: how far the line's peak rises
        above the brightest other shift image at that pixel, over the pixel's contrast
        (white - black); 1 for a sharp line on a bright surface.
    white : (n,) float32, white image at the peak pixel (the pixel nearest x), in the
        images' grey levels (0 … 255 or 0 … 65535): the grey value for the cloud.
    image_shape : (H, W) of the camera image.
    rejected : line peaks rejected, by reason (see ``docs/decode.md``).
    valid_pixels : number of pixels with enough contrast to be decoded.
    column_preview : (h, w) int16 Gray column map subsampled every ``preview_step``
        pixels, -1 where invalid; for reports (``graycode.false_colour``).
    """

    x: np.ndarray
    y: np.ndarray
    column: np.ndarray
    quality: np.ndarray
    white: np.ndarray
    image_shape: tuple[int, int]
    rejected: dict[str, int] = field(default_factory=dict)
    valid_pixels: int = 0
    column_preview: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int16))
    preview_step: int = 8

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def save(self, path: Path | str) -> None:
        """Write an uncompressed .npz atomically (loads without pickle)."""
        reasons = sorted(self.rejected)
        write_npz_atomic(
            Path(path),
            format=np.array(FORMAT),
            x=self.x.astype(np.float64, copy=False),
            y=self.y.astype(np.float64, copy=False),
            column=self.column.astype(np.int32, copy=False),
            quality=self.quality.astype(np.float32, copy=False),
            white=self.white.astype(np.float32, copy=False),
            image_shape=np.array(self.image_shape, np.int64),
            rejected_reasons=np.array(reasons, dtype=np.str_).reshape(len(reasons)),
            rejected_counts=np.array([self.rejected[r] for r in reasons], np.int64),
            valid_pixels=np.array(self.valid_pixels, np.int64),
            column_preview=self.column_preview.astype(np.int16, copy=False),
            preview_step=np.array(self.preview_step, np.int64),
        )

    @classmethod
    def load(cls, path: Path | str) -> "Observations":
        """Read a file written by :meth:`save`; raises StageError if it is not one."""
        path = Path(path)
        data = load_npz(path)  # StageError naming the file for a damaged archive
        if "format" not in data or data["format"].shape != () or data["format"].item() != FORMAT:
            raise StageError(f"not a {FORMAT} file", path)
        require_arrays(data, _SCHEMA, path, same_length=("x", "y", "column", "quality", "white"),
                       finite=("x", "y", "quality", "white"))
        if len(data["rejected_reasons"]) != len(data["rejected_counts"]) or data["image_shape"].shape != (2,) \
                or np.any(data["image_shape"] <= 0) or int(data["preview_step"]) <= 0:
            raise StageError("holds inconsistent metadata (image shape, preview step or rejection counts)", path)
        reasons = [str(r) for r in data["rejected_reasons"]]
        return cls(
            x=data["x"],
            y=data["y"],
            column=data["column"],
            quality=data["quality"],
            white=data["white"],
            image_shape=(int(data["image_shape"][0]), int(data["image_shape"][1])),
            rejected={r: int(c) for r, c in zip(reasons, data["rejected_counts"])},
            valid_pixels=int(data["valid_pixels"]),
            column_preview=data["column_preview"],
            preview_step=int(data["preview_step"]),
        )
