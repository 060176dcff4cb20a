"""The session folder: its manifest models and the only code that builds its paths.

Layout (``docs/session-format.md`` describes it in full)::

    <session>/session.json        SessionManifest
    <session>/calibration.json    Calibration (or given with --calibration)
    <session>/views/NNN/view.json ViewManifest
    <session>/views/NNN/KK.png    pattern images, in pattern-set order
    <session>/work/<stage>/...    everything the pipeline writes
    <session>/exports/...         user-facing files

``views/`` is never written by the pipeline.
"""

from __future__ import annotations

import math
import os
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

from pipeline import patterns as pattern_registry
from pipeline.errors import CalibrationError, SessionError, validation_problem
from pipeline.textfiles import read_small_text

if TYPE_CHECKING:
    import numpy as np

SESSION_FORMAT: Final = "p3d-session/1"
CALIBRATION_FORMAT: Final = "p3d-calibration/1"

#: The known pattern sets (``pipeline.patterns``: each declares its images and decoder).
PATTERN_SETS: tuple[str, ...] = pattern_registry.NAMES


#: Largest camera or projector side accepted, pixels (today's largest sensors have ~15 000).
MAX_SIDE_PX = 100_000
#: Largest |angle_deg| of a view: ten full turns of the table. A capture records the table's
#: angle from its start, so a few turns are possible; more is a unit or a typing error.
MAX_ANGLE_DEG = 3600.0
#: Focal lengths accepted, as multiples of the image's longer side: 0.1 is a field of view
#: of 157°, 100 one of 0.57°; anything outside is a unit mix-up, not a lens.
FOCAL_RANGE = (0.1, 100.0)
#: How far from orthonormal a rotation may be: |RᵀR − I| (a rounded 9-digit matrix is ~1e-9 off).
ROTATION_TOLERANCE = 1e-6


class _Manifest(BaseModel):
    """Manifests keep unknown keys (other tools may add some) and ignore them; no NaN or
    infinity in any number."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)


class Size(_Manifest):
    width: int = Field(gt=0, le=MAX_SIDE_PX)
    height: int = Field(gt=0, le=MAX_SIDE_PX)


class Board(_Manifest):
    type: Literal["chessboard"]
    inner_corners: tuple[int, int]
    square_mm: float = Field(gt=0)

    @field_validator("inner_corners")
    @classmethod
    def _at_least_two(cls, value: tuple[int, int]) -> tuple[int, int]:
        if min(value) < 2 or max(value) > 1000:
            raise ValueError(f"a chessboard has 2 … 1000 inner corners each way, got {list(value)}")
        return value


class ColourImages(_Manifest):
    """``session.json``'s optional ``colour``: each view also holds a colour white image.

    white : its file name inside every view folder (default ``white-rgb.png``): PNG, 8- or
    16-bit, 3-channel (RGB), the camera's size; the white pattern as a colour camera saw it.
    """

    white: str = "white-rgb.png"

    @field_validator("white")
    @classmethod
    def _plain_png_name(cls, value: str) -> str:
        stem = value[:-4] if value.lower().endswith(".png") else ""
        if not stem or "/" in value or "\\" in value or value.startswith(".") or stem.isdigit():
            raise ValueError(
                f"must be a plain .png file name inside the view folder, not a pattern image's NN.png, got {value!r}"
            )
        return value


class SessionManifest(_Manifest):
    """``session.json``."""

    format: Literal["p3d-session/1"]
    kind: Literal["scan", "calibration"]
    pattern_set: str
    pattern: dict[str, Any] | None = None
    camera: Size
    projector: Size
    created: str | None = None
    rig: dict[str, Any] = Field(default_factory=dict)
    board: Board | None = None
    colour: ColourImages | None = None

    @field_validator("pattern_set")
    @classmethod
    def _known_pattern_set(cls, value: str) -> str:
        if value not in PATTERN_SETS:
            raise ValueError(f"unknown pattern set {value!r}; known: {', '.join(PATTERN_SETS)}")
        return value

    def codec(self) -> "pattern_registry.PatternSet":
        """The pattern set with its ``pattern`` parameters for this projector
        (``pipeline.patterns``); raises PatternParamsError naming the key."""
        return pattern_registry.build(self.pattern_set, self.pattern, self.projector.width, self.projector.height)

    @property
    def image_count(self) -> int:
        return self.codec().image_count


class ViewManifest(_Manifest):
    """``views/NNN/view.json``. ``angle_deg`` : the table's angle, degrees, |angle| ≤ MAX_ANGLE_DEG."""

    index: int = Field(ge=0, le=999)
    angle_deg: float | None = None
    captured_at: str | None = None
    complete: bool

    @field_validator("angle_deg")
    @classmethod
    def _sane_angle(cls, value: float | None) -> float | None:
        if value is not None and not (math.isfinite(value) and abs(value) <= MAX_ANGLE_DEG):
            raise ValueError(
                f"angle_deg must be a finite angle within ±{MAX_ANGLE_DEG:g}° (ten turns of the table), got {value:.6g}"
            )
        return value


def _flat(values: Any) -> list[float]:
    """Every number of a (nested) list, as floats."""
    if isinstance(values, (list, tuple)):
        return [x for v in values for x in _flat(v)]
    return [float(values)]


def _finite(values: Any, what: str) -> Any:
    if not all(math.isfinite(x) for x in _flat(values)):
        raise ValueError(f"{what} holds a non-finite number")
    return values


# The manifest checks use plain floats, not numpy: validating a session is on the path of
# ``p3d status``, which must not pay for importing numpy.
Matrix3 = list[list[float]]


def _matrix_3x3(value: Matrix3, what: str) -> Matrix3:
    if len(value) != 3 or any(len(row) != 3 for row in value):
        raise ValueError(f"{what} must be a 3x3 matrix (three rows of three numbers)")
    m = [[float(x) for x in row] for row in value]
    _finite(m, what)
    return m


def _det3(m: Matrix3) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


def _orthonormality_error(r: Matrix3) -> float:
    """max |RᵀR − I| (inf or nan for entries so large that the products overflow)."""
    worst = 0.0
    for i in range(3):
        for j in range(3):
            dot = sum(r[k][i] * r[k][j] for k in range(3))
            err = abs(dot - (1.0 if i == j else 0.0))
            if not err <= worst:  # a nan propagates, as numpy's max does
                worst = err
    return worst


class Intrinsics(_Manifest):
    """Pinhole + Brown distortion, OpenCV conventions (pixel centres at integers).

    K : (3, 3) pixels; dist : (5,) k1, k2, p1, p2, k3. The focal lengths must lie within
    :data:`FOCAL_RANGE` × the image's longer side and the principal point within one image
    size of the image (a projector's is often at or beyond its edge: offset projection).
    """

    width: int = Field(gt=0, le=MAX_SIDE_PX)
    height: int = Field(gt=0, le=MAX_SIDE_PX)
    K: list[list[float]]
    dist: list[float] = Field(default_factory=lambda: [0.0] * 5)

    @field_validator("K")
    @classmethod
    def _check_K(cls, value: list[list[float]], info: ValidationInfo) -> list[list[float]]:
        k = _matrix_3x3(value, "K")
        if abs(k[2][2] - 1) > 1e-9 or k[2][0] != 0 or k[2][1] != 0 or k[1][0] != 0:
            raise ValueError("K must be [[fx,s,cx],[0,fy,cy],[0,0,1]]")
        width, height = info.data.get("width"), info.data.get("height")
        if width is None or height is None:
            return value  # their own errors are reported
        side = max(width, height)
        low, high = FOCAL_RANGE[0] * side, FOCAL_RANGE[1] * side
        for name, f in (("fx", k[0][0]), ("fy", k[1][1])):
            if not low <= f <= high:
                raise ValueError(
                    f"{name} = {f:.6g} px is not a physical focal length for a {width}x{height} "
                    f"image (expected {low:g} … {high:g} px)"
                )
        for name, c, n in (("cx", k[0][2], width), ("cy", k[1][2], height)):
            if not -n <= c <= 2 * n:
                raise ValueError(
                    f"{name} = {c:.6g} px puts the principal point far outside the image "
                    f"(expected {-n} … {2 * n} px for a {width}x{height} image)"
                )
        if abs(k[0][1]) > k[0][0]:
            raise ValueError(f"skew K[0][1] = {k[0][1]:.6g} is larger than fx")
        return value

    @field_validator("dist")
    @classmethod
    def _check_dist(cls, value: list[float]) -> list[float]:
        _finite(value, "dist")
        if len(value) not in (4, 5, 8):
            raise ValueError(f"dist must hold 4, 5 or 8 coefficients, got {len(value)}")
        return value

    @property
    def K_array(self) -> np.ndarray:
        """(3, 3) float64, pixels."""
        import numpy as np

        return np.asarray(self.K, dtype=np.float64)

    @property
    def dist_array(self) -> np.ndarray:
        """(5,) float64: k1, k2, p1, p2, k3 (padded with zeros)."""
        import numpy as np

        d = np.zeros(5)
        d[: min(5, len(self.dist))] = self.dist[:5]
        return d


class RigidPose(_Manifest):
    """``X_p = R X_c + t``; R (3, 3) a rotation (orthonormal, det +1), t (3,) mm."""

    R: list[list[float]]
    t: list[float]

    @field_validator("R")
    @classmethod
    def _check_R(cls, value: list[list[float]]) -> list[list[float]]:
        r = _matrix_3x3(value, "R")
        err, det = _orthonormality_error(r), _det3(r)  # a huge entry: inf or nan, rejected below
        if not (err <= ROTATION_TOLERANCE and det > 0):
            raise ValueError(
                f"R is not a rotation matrix (orthonormal, det +1): |RᵀR − I| = {err:.2g}, det = {det:.6g}"
            )
        return value

    @field_validator("t")
    @classmethod
    def _check_t(cls, value: list[float]) -> list[float]:
        if len(value) != 3:
            raise ValueError(f"t must hold 3 numbers, got {len(value)}")
        return value

    @property
    def R_array(self) -> np.ndarray:
        import numpy as np

        return np.asarray(self.R, dtype=np.float64)

    @property
    def t_array(self) -> np.ndarray:
        import numpy as np

        return np.asarray(self.t, dtype=np.float64)


class Turntable(_Manifest):
    """Axis through ``origin`` (mm, camera frame) along unit ``axis``, pointing up."""

    origin: list[float]
    axis: list[float]

    @field_validator("origin", "axis")
    @classmethod
    def _three(cls, value: list[float], info: ValidationInfo) -> list[float]:
        if len(value) != 3:
            raise ValueError(f"{info.field_name} must hold 3 numbers, got {len(value)}")
        return value

    @field_validator("axis")
    @classmethod
    def _unit(cls, value: list[float]) -> list[float]:
        n = math.sqrt(sum(float(x) * float(x) for x in value))  # inf when the squares overflow
        if not abs(n - 1.0) <= 1e-3:
            raise ValueError(f"axis must be a unit vector, its length is {n:.6g}")
        return value

    @property
    def origin_array(self) -> np.ndarray:
        import numpy as np

        return np.asarray(self.origin, dtype=np.float64)

    @property
    def axis_array(self) -> np.ndarray:
        import numpy as np

        a = np.asarray(self.axis, dtype=np.float64)
        return a / np.linalg.norm(a)


class Calibration(_Manifest):
    """``calibration.json``: camera, projector, their relative pose, the turntable."""

    format: Literal["p3d-calibration/1"]
    units: Literal["mm"] = "mm"
    camera: Intrinsics
    projector: Intrinsics
    projector_from_camera: RigidPose
    turntable: Turntable | None = None


#: Largest manifest read (session.json, view.json, calibration.json); they hold a few KB.
MAX_MANIFEST_BYTES = 16 << 20


def load_json_model(
    path: Path, model: type[BaseModel], error: type[SessionError] | type[CalibrationError] = SessionError
):
    """Read ``path`` as JSON and validate it as ``model``, strictly.

    Strict JSON typing: no ``"3"`` or ``true`` for an integer, no ``"yes"`` for a bool, no
    NaN or Infinity for a number (an integer is a valid float). Raises ``error`` naming the
    file and the first offending key, in one line, for a missing file, a folder in its
    place, more than :data:`MAX_MANIFEST_BYTES`, text that is not UTF-8 or not JSON
    (nesting deeper than 200 included), and every validation problem.
    """
    text = read_manifest_text(path, error)
    try:
        return model.model_validate_json(text, strict=True)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        if exc.errors()[0]["type"] == "json_invalid":
            raise error(f"not valid JSON ({msg.removeprefix('Invalid JSON: ')})", path) from None
        raise error(msg, path, key) from None


def read_manifest_text(path: Path, error: type[SessionError] | type[CalibrationError] = SessionError) -> str:
    """The UTF-8 text of a small manifest file; ``error`` naming it for anything else."""
    return read_small_text(path, MAX_MANIFEST_BYTES, error, "a manifest")


def check_pattern(manifest: SessionManifest, path: Path) -> "pattern_registry.PatternSet":
    """The manifest's pattern set with its parameters; SessionError naming ``path`` and the key
    (``pattern.steps``) when they are missing, out of range or do not suit the projector."""
    try:
        return manifest.codec()
    except pattern_registry.PatternParamsError as exc:
        raise SessionError(exc.message, path, exc.key) from None


def view_name(index: int) -> str:
    """Folder name of a view: ``000``, ``001``, …"""
    return f"{index:03d}"


class WorkFolder:
    """A folder the stage runner works in (a session, a merge of sessions): the paths every such
    folder has are built here, nowhere else. ``root`` is set by the subclass."""

    root: Path

    @property
    def config_path(self) -> Path:
        """The folder's own config overrides (optional)."""
        return self.root / "config.yaml"

    @property
    def work_dir(self) -> Path:
        return self.root / "work"

    def stage_dir(self, stage: str) -> Path:
        return self.work_dir / stage

    @property
    def exports_dir(self) -> Path:
        return self.root / "exports"

    @property
    def name(self) -> str:
        """The folder's own name (exports are named after it)."""
        return self.root.resolve().name


class Session(WorkFolder):
    """A session folder. All session paths are built here, nowhere else.

    Parameters
    ----------
    root : the session folder.
    calibration_path : a calibration.json to use instead of the session's own.
    """

    def __init__(self, root: Path | str, calibration_path: Path | str | None = None):
        self.root = Path(root)
        self._calibration_path = Path(calibration_path) if calibration_path else None
        if not self.root.is_dir():
            what = "is a file, not a session folder" if self.root.exists() else "session folder does not exist"
            raise SessionError(what, self.root)

    # -- paths -----------------------------------------------------------------
    @property
    def manifest_path(self) -> Path:
        return self.root / "session.json"

    @property
    def calibration_path(self) -> Path:
        return self._calibration_path or self.root / "calibration.json"

    @property
    def views_dir(self) -> Path:
        return self.root / "views"

    def view_dir(self, index: int) -> Path:
        return self.views_dir / view_name(index)

    def view_manifest_path(self, index: int) -> Path:
        return self.view_dir(index) / "view.json"

    def image_path(self, index: int, pattern: int) -> Path:
        return self.view_dir(index) / f"{pattern:02d}.png"

    def image_paths(self, index: int) -> list[Path]:
        return [self.image_path(index, k) for k in range(self.manifest.image_count)]

    def colour_image_path(self, index: int) -> Path | None:
        """The view's colour white image when session.json names colour (``colour.white``), else None."""
        colour = self.manifest.colour
        return None if colour is None else self.view_dir(index) / colour.white

    def relative(self, path: Path) -> str:
        """``path`` relative to the session folder, POSIX style (for stamps and keys).

        Symbolic links are not followed (a ``views/`` linked from elsewhere still counts as
        inside); a path that leaves the folder is a SessionError.
        """
        rel = Path(os.path.relpath(os.path.abspath(path), os.path.abspath(self.root)))
        if rel.parts and rel.parts[0] == "..":
            raise SessionError("path is outside the session folder", path)
        return rel.as_posix()

    # -- manifests -------------------------------------------------------------
    @cached_property
    def manifest(self) -> SessionManifest:
        manifest = load_json_model(self.manifest_path, SessionManifest)
        check_pattern(manifest, self.manifest_path)  # a bad ``pattern`` is an error on first read
        return manifest

    @cached_property
    def codec(self) -> "pattern_registry.PatternSet":
        """The session's pattern set with its parameters (``pipeline.patterns``)."""
        return check_pattern(self.manifest, self.manifest_path)

    @cached_property
    def calibration(self) -> Calibration:
        cal = load_json_model(self.calibration_path, Calibration, CalibrationError)
        m = self.manifest
        for dev, size in (("camera", m.camera), ("projector", m.projector)):
            c = getattr(cal, dev)
            if (c.width, c.height) != (size.width, size.height):
                raise CalibrationError(
                    f"{dev} size {c.width}x{c.height} does not match session.json's {size.width}x{size.height}",
                    self.calibration_path,
                    f"{dev}.width",
                )
        return cal

    def view_indices(self) -> list[int]:
        """Indices of the complete views, in order.

        A folder under ``views/`` that is not a three-digit number is ignored (a
        capture in progress writes under a temporary name). A numbered view that
        is incomplete or inconsistent is an error: it should not exist.
        """
        if not self.views_dir.is_dir():
            raise SessionError("has no views/ folder", self.root)
        indices = []
        for child in sorted(self.views_dir.iterdir()):
            if child.is_dir() and len(child.name) == 3 and child.name.isdigit():
                indices.append(int(child.name))
        if not indices:
            raise SessionError("holds no views", self.views_dir)
        for i in indices:
            self.view_manifest(i)
        return indices

    def view_manifest(self, index: int) -> ViewManifest:
        path = self.view_manifest_path(index)
        vm = load_json_model(path, ViewManifest)
        if vm.index != index:
            raise SessionError(f"index is {vm.index} but the folder is {view_name(index)}", path, "index")
        if not vm.complete:
            raise SessionError("view is marked incomplete (complete: false)", path, "complete")
        for p in self.image_paths(index):
            if not p.is_file():
                raise SessionError(
                    f"view is incomplete: image missing (pattern set {self.manifest.pattern_set} needs "
                    f"{self.manifest.image_count} images)",
                    p,
                )
        colour = self.colour_image_path(index)
        if colour is not None and not colour.is_file():
            raise SessionError(
                f"colour image missing: session.json names colour ({colour.name!r}), so every view must hold it", colour
            )
        extra = self.image_path(index, self.manifest.image_count)
        if extra.is_file():
            # More images than the parameters say: the parameters do not describe this capture.
            raise SessionError(
                f"{self.codec.describe()}, but view {view_name(index)} holds more ({extra.name} exists)",
                self.manifest_path,
                "pattern" if self.manifest.pattern else "pattern_set",
            )
        return vm
