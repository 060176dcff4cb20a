"""Pattern sets as codecs: one module each, found here by name (imported on first use).

A pattern set (``docs/pattern-sets.md``) says what the projector is sent and how the
camera's images of it become observations. Each module defines one :class:`PatternSet`
subclass named ``CODEC`` that declares

- ``name`` (session.json's ``pattern_set``), the session ``kinds`` it serves and its
  ``Params`` (a pydantic model of session.json's ``pattern`` object; none for sets
  without parameters);
- the images it projects for any projector size (:meth:`PatternSet.profiles`: every
  image is one row or one column of 8-bit values repeated across the projector) and how
  many (:attr:`PatternSet.image_count`);
- its decoder (:meth:`PatternSet.decode_files`, :meth:`PatternSet.decode`): a view's
  camera images to :class:`pipeline.decode.Observations`, with quality and counts of
  what was rejected and why.

The capture tool, the virtual rig, the decode stage, ``p3d status``, the report and the
docs take pattern sets from here; adding one is one module, listed in :data:`MODULES`.
This package imports nothing heavy: a module's decoder imports its own dependencies.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal, Sequence

from pydantic import BaseModel, ConfigDict, ValidationError

if TYPE_CHECKING:
    import numpy as np

#: Pattern set name → the module that defines it.
MODULES: dict[str, str] = {
    "gray10-lineshift8": "pipeline.patterns.gray10_lineshift8",
    "phase-gray": "pipeline.patterns.phase_gray",
    "gray-colrow-inv": "pipeline.patterns.gray_colrow_inv",
    "gray-noinv": "pipeline.patterns.gray_noinv",
    "fringe-cue": "pipeline.patterns.fringe_cue",
    "fringe-single": "pipeline.patterns.fringe_single",
    "fringe-cue-colrow": "pipeline.patterns.fringe_cue_colrow",
}
NAMES: tuple[str, ...] = tuple(MODULES)
DEFAULT = "gray10-lineshift8"

Axis = Literal["columns", "rows"]


class PatternParamsError(ValueError):
    """A pattern set's parameters are missing, out of range or inconsistent.

    key : the dotted key in session.json (``pattern.steps``); message : what is wrong.
    """

    def __init__(self, key: str, message: str):
        self.key, self.message = key, message
        super().__init__(f"{key}: {message}")


class NoParams(BaseModel):
    """Parameters of a pattern set that has none (its ``pattern`` object must be empty)."""

    model_config = ConfigDict(extra="forbid")


@dataclass(frozen=True)
class Profile:
    """One projected image: ``values`` along ``axis`` repeated across the other axis.

    axis : "columns" (values[c] is sent to every pixel of projector column c) or "rows".
    values : (projector width,) or (projector height,) uint8, the 8-bit values sent.
    """

    axis: Axis
    values: np.ndarray


class PatternSet:
    """One pattern set with its parameters, for one projector size (subclass per module).

    params : a validated ``Params``; projector_width, projector_height : pixels.
    """

    name: ClassVar[str]
    kinds: ClassVar[tuple[str, ...]] = ("scan",)
    Params: ClassVar[type[BaseModel]] = NoParams
    #: "line": sub-pixel camera x on an integer camera row, projector column given (line
    #: centres, stripe edges); "pixel": an integer camera pixel with a sub-pixel column.
    observation_kind: ClassVar[Literal["line", "pixel"]] = "line"
    summary: ClassVar[str] = ""
    #: Parameters a capture uses when none are given (``p3d capture --pattern-set NAME``).
    default_pattern: ClassVar[dict | None] = None

    def __init__(self, params: BaseModel, projector_width: int, projector_height: int):
        self.params = params
        self.projector_width = int(projector_width)
        self.projector_height = int(projector_height)
        self.check()

    # -- what is projected ---------------------------------------------------------
    def check(self) -> None:
        """Raise :class:`PatternParamsError` where the parameters do not suit the projector."""

    def profiles(self) -> list[Profile]:
        """Every image, in file order."""
        raise NotImplementedError

    @property
    def image_count(self) -> int:
        return len(self.profiles())

    def images(self) -> list[np.ndarray]:
        """The images sent to the projector, in file order: (height, width) uint8 each."""
        import numpy as np

        h, w = self.projector_height, self.projector_width
        out = []
        for p in self.profiles():
            grid = p.values[None, :] if p.axis == "columns" else p.values[:, None]
            out.append(np.ascontiguousarray(np.broadcast_to(grid, (h, w))))
        return out

    def describe(self) -> str:
        """One line for ``p3d status`` and the report: name, parameters, image count."""
        values = self.params.model_dump()
        args = ", ".join(f"{k} {v}" for k, v in values.items())
        return f"{self.name}" + (f" ({args})" if args else "") + f": {self.image_count} images"

    # -- decoding -------------------------------------------------------------------
    def decode_files(self, paths: Sequence, width: int, height: int, params: Any = None, threads: int = 2):
        """Read and decode one view's images (file order) → ``pipeline.decode.Observations``."""
        raise NotImplementedError

    def decode(self, images: np.ndarray, params: Any = None, threads: int = 2):
        """Decode a view held in memory: (image_count, H, W) uint8/uint16 → Observations."""
        raise NotImplementedError


def module(name: str):
    """The module of pattern set ``name`` (ValueError naming the known ones if unknown)."""
    if name not in MODULES:
        raise ValueError(f"unknown pattern set {name!r}; known: {', '.join(NAMES)}")
    return importlib.import_module(MODULES[name])


def codec_class(name: str) -> type[PatternSet]:
    return module(name).CODEC


def build(name: str, pattern: dict | None, projector_width: int, projector_height: int) -> PatternSet:
    """The pattern set ``name`` with session.json's ``pattern`` object, for a projector.

    Raises :class:`PatternParamsError` (key ``pattern.<name>``) for a missing, unknown,
    mistyped or out-of-range parameter, or one the projector size does not allow.
    """
    cls = codec_class(name)
    try:
        params = cls.Params.model_validate(pattern or {})
    except ValidationError as exc:
        first = exc.errors()[0]
        key = ".".join(["pattern", *(str(p) for p in first["loc"])])
        kind = first["type"]
        message = {"missing": "missing required key", "extra_forbidden": "unknown key"}.get(kind, first["msg"])
        raise PatternParamsError(key, f"{message} (pattern set {name})") from None
    return cls(params, projector_width, projector_height)


def bits_for(n: int) -> int:
    """ceil(log2(n)), at least 1: Gray-code bits that give each of ``n`` columns (rows) a code."""
    return max(1, math.ceil(math.log2(max(n, 2))))


def gray_bit_planes(n: int, bits: int, lowest: int = 0) -> list[np.ndarray]:
    """(n,) bool per bit of the Gray code of 0 … n-1, bit ``bits - 1`` first down to ``lowest``:
    lit where that bit of ``c ^ (c >> 1)`` is 1."""
    import numpy as np

    c = np.arange(n)
    gray = c ^ (c >> 1)
    return [((gray >> b) & 1).astype(bool) for b in range(bits - 1, lowest - 1, -1)]


def on_off(lit: np.ndarray) -> np.ndarray:
    """bool → uint8 255 / 0."""
    import numpy as np

    return np.where(lit, np.uint8(255), np.uint8(0))
