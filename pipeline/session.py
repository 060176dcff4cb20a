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

import json
import math
import os
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pipeline import patterns as pattern_registry
from pipeline.errors import CalibrationError, SessionError, validation_problem

SESSION_FORMAT = "p3d-session/1"
CALIBRATION_FORMAT = "p3d-calibration/1"

#: The known pattern sets (``pipeline.patterns``: each declares its images and decoder).
PATTERN_SETS: tuple[str, ...] = pattern_registry.NAMES


class _Manifest(BaseModel):
    """Manifests keep unknown keys (other tools may add some) and ignore them."""

    model_config = ConfigDict(extra="allow")


class Size(_Manifest):
    width: int = Field(gt=0)
    height: int = Field(gt=0)


class Board(_Manifest):
    type: Literal["chessboard"]
    inner_corners: tuple[int, int]
    square_mm: float = Field(gt=0)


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
    """``views/NNN/view.json``."""

    index: int = Field(ge=0)
    angle_deg: float | None = None
    captured_at: str | None = None
    complete: bool

    @field_validator("angle_deg")
    @classmethod
    def _finite_angle(cls, value: float | None) -> float | None:
        if value is not None and not math.isfinite(value):
            raise ValueError("angle_deg must be a finite number")
        return value


def _finite(values: Any, what: str) -> Any:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} holds a non-finite number")
    return values


class Intrinsics(_Manifest):
    """Pinhole + Brown distortion, OpenCV conventions (pixel centres at integers).

    K : (3, 3) pixels; dist : (5,) k1, k2, p1, p2, k3.
    """

    width: int = Field(gt=0)
    height: int = Field(gt=0)
    K: list[list[float]]
    dist: list[float] = Field(default_factory=lambda: [0.0] * 5)

    @field_validator("K")
    @classmethod
    def _check_K(cls, value: list[list[float]]) -> list[list[float]]:
        _finite(value, "K")
        k = np.asarray(value, dtype=float)
        if k.shape != (3, 3):
            raise ValueError(f"K must be 3x3, got shape {k.shape}")
        if k[0, 0] <= 0 or k[1, 1] <= 0 or abs(k[2, 2] - 1) > 1e-9 or np.any(k[2, :2] != 0) or k[1, 0] != 0:
            raise ValueError("K must be [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0")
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
        return np.asarray(self.K, dtype=np.float64)

    @property
    def dist_array(self) -> np.ndarray:
        """(5,) float64: k1, k2, p1, p2, k3 (padded with zeros)."""
        d = np.zeros(5)
        d[: min(5, len(self.dist))] = self.dist[:5]
        return d


class RigidPose(_Manifest):
    """``X_p = R X_c + t``; R (3, 3), t (3,) mm."""

    R: list[list[float]]
    t: list[float]

    @model_validator(mode="after")
    def _check(self) -> "RigidPose":
        _finite(self.R, "R")
        _finite(self.t, "t")
        r = np.asarray(self.R, dtype=float)
        if r.shape != (3, 3) or len(self.t) != 3:
            raise ValueError("R must be 3x3 and t must hold 3 numbers")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError("R is not a rotation matrix (orthonormal, det +1)")
        return self

    @property
    def R_array(self) -> np.ndarray:
        return np.asarray(self.R, dtype=np.float64)

    @property
    def t_array(self) -> np.ndarray:
        return np.asarray(self.t, dtype=np.float64)


class Turntable(_Manifest):
    """Axis through ``origin`` (mm, camera frame) along unit ``axis``, pointing up."""

    origin: list[float]
    axis: list[float]

    @model_validator(mode="after")
    def _check(self) -> "Turntable":
        _finite(self.origin, "origin")
        _finite(self.axis, "axis")
        if len(self.origin) != 3 or len(self.axis) != 3:
            raise ValueError("origin and axis must hold 3 numbers each")
        n = float(np.linalg.norm(self.axis))
        if abs(n - 1.0) > 1e-3:
            raise ValueError(f"axis must be a unit vector, its length is {n:.6g}")
        return self

    @property
    def origin_array(self) -> np.ndarray:
        return np.asarray(self.origin, dtype=np.float64)

    @property
    def axis_array(self) -> np.ndarray:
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


def load_json_model(path: Path, model: type[BaseModel], error: type[SessionError] | type[CalibrationError] = SessionError):
    """Read ``path`` as JSON and validate it as ``model``.

    Raises ``error`` naming the file and the first offending key.
    """
    if not path.is_file():
        raise error("file is missing", path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"not valid JSON ({exc})", path) from exc
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        raise error(msg, path, key) from exc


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


class Session:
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
            raise SessionError("session folder does not exist", self.root)

    # -- paths -----------------------------------------------------------------
    @property
    def manifest_path(self) -> Path:
        return self.root / "session.json"

    @property
    def calibration_path(self) -> Path:
        return self._calibration_path or self.root / "calibration.json"

    @property
    def config_path(self) -> Path:
        """The session's own config overrides (optional)."""
        return self.root / "config.yaml"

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
        """The session folder's own name (exports are named after it)."""
        return self.root.resolve().name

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
                    self.calibration_path, f"{dev}.width")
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
                    f"{self.manifest.image_count} images)", p)
        extra = self.image_path(index, self.manifest.image_count)
        if extra.is_file():
            # More images than the parameters say: the parameters do not describe this capture.
            raise SessionError(
                f"{self.codec.describe()}, but view {view_name(index)} holds more ({extra.name} exists)",
                self.manifest_path, "pattern" if self.manifest.pattern else "pattern_set")
        return vm
