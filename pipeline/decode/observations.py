"""Observations of one view: where in the camera image which projector column was seen.

Two kinds (``Observations.kind``), both triangulated the same way (the camera ray through
``(x, y)`` meets the projector's surface of column coordinate ``column``):

- ``"line"``: a sub-pixel point ``(x, y)`` on camera row ``y`` where projector column
  coordinate ``column`` lies: line centres (gray10-lineshift8, whole columns) and stripe
  edges (gray-colrow-inv, ``c - 0.5``);
- ``"pixel"``: an integer camera pixel ``(x, y)`` and the sub-pixel projector column it sees
  (phase-gray).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.cache import load_npz, require_arrays, write_npz_atomic
from pipeline.errors import StageError

FORMAT = "p3d-observations/1"
KINDS = ("line", "pixel")

#: What :meth:`Observations.save` stores: name → (dtype kinds, ndim), checked on load.
_SCHEMA = {
    "x": ("f", 1),
    "y": ("f", 1),
    "column": ("fiu", 1),
    "quality": ("f", 1),
    "white": ("f", 1),
    "image_shape": ("iu", 1),
    "rejected_reasons": ("U", 1),
    "rejected_counts": ("iu", 1),
    "valid_pixels": ("iu", 0),
    "column_preview": ("iu", 2),
    "preview_step": ("iu", 0),
}


@dataclass
class Observations:
    """Observations of one view, sorted by (y, column) for lines, by (y, x) for pixels.

    x : (n,) float64, camera column, sub-pixel for lines (pixel centres at integers), an
        integer value for pixels.
    y : (n,) float64, camera row (an integer value: lines are located along rows).
    column : (n,) int32 projector column 0 … projector width - 1 (line centres), or float64
        projector column coordinate (stripe edges at ``c - 0.5``, phase: any value).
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
    kind: str = "line"

    def grid_column(self) -> np.ndarray:
        """(n,) int32, the index of each observation along its row in the view's grid of
        observations (what the cloud's grid normals step along): the whole column for lines
        (an edge ``c - 0.5`` counts as ``c``), the camera column for pixels."""
        if self.kind == "pixel":
            return np.rint(self.x).astype(np.int32)
        if np.issubdtype(self.column.dtype, np.integer):
            return self.column.astype(np.int32, copy=False)
        return np.floor(self.column + 0.5).astype(np.int32)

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
            column=(
                self.column.astype(np.int32, copy=False)
                if np.issubdtype(self.column.dtype, np.integer)
                else self.column.astype(np.float64, copy=False)
            ),
            kind=np.array(self.kind),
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
        require_arrays(
            data,
            _SCHEMA,
            path,
            same_length=("x", "y", "column", "quality", "white"),
            finite=("x", "y", "quality", "white"),
        )
        if (
            len(data["rejected_reasons"]) != len(data["rejected_counts"])
            or data["image_shape"].shape != (2,)
            or np.any(data["image_shape"] <= 0)
            or int(data["preview_step"]) <= 0
        ):
            raise StageError("holds inconsistent metadata (image shape, preview step or rejection counts)", path)
        kind = str(data["kind"].item()) if "kind" in data and data["kind"].shape == () else "line"
        if kind not in KINDS:
            raise StageError(f"holds observations of kind {kind!r}; known: {', '.join(KINDS)}", path)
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
            kind=kind,  # files written before kinds hold lines
        )
