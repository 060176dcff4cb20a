"""Write a session folder (``docs/session-format.md``): used by every capture backend.

A view is only ever written whole: its images and ``view.json`` go into a temporary folder
under ``views/`` whose name is not three digits (``.tmp-003-<hex>``, which the pipeline
ignores), then the folder is renamed to ``views/003`` in one step.
"""

from __future__ import annotations

import os
import secrets
import shutil
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from pipeline.cache import write_json_atomic
from pipeline.errors import SessionError
from pipeline.session import (
    SESSION_FORMAT,
    Calibration,
    Session,
    SessionManifest,
    ViewManifest,
    check_pattern,
    view_name,
)


def utc_now() -> str:
    """The current time, ISO 8601 UTC to the second: ``2026-12-13T10:00:00Z``."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


class SessionWriter:
    """Create a session folder and add complete views to it.

    Parameters
    ----------
    root : the session folder (created if missing; it must not hold views yet).
    calibration : the rig calibration, written as ``calibration.json``; its camera and
        projector sizes are the session's.
    rig_name : free-form device description for ``session.json``'s ``rig.name``.
    pattern_set : a known pattern set (``pipeline.patterns``); pattern : its parameters
        (session.json's ``pattern`` object; None for sets without any).
    kind : ``scan`` or ``calibration``.
    rig_extra : more keys for ``session.json``'s ``rig`` object.
    manifest_extra : more top-level keys for ``session.json`` (e.g. ``board``).
    """

    def __init__(
        self,
        root: Path | str,
        calibration: Calibration,
        rig_name: str,
        pattern_set: str = "gray10-lineshift8",
        kind: str = "scan",
        rig_extra: dict[str, Any] | None = None,
        manifest_extra: dict[str, Any] | None = None,
        pattern: dict[str, Any] | None = None,
        calibration_extra: dict[str, Any] | None = None,
    ):
        self.root = Path(root)
        self.calibration = calibration
        self._calibration_extra = dict(calibration_extra or {})
        manifest = {
            "format": SESSION_FORMAT,
            "kind": kind,
            "pattern_set": pattern_set,
            **({"pattern": dict(pattern)} if pattern else {}),
            "camera": {"width": calibration.camera.width, "height": calibration.camera.height},
            "projector": {"width": calibration.projector.width, "height": calibration.projector.height},
            "created": utc_now(),
            "rig": {"name": rig_name, **(rig_extra or {})},
            **(manifest_extra or {}),
        }
        # Validate with the pipeline's own model so a backend cannot write what it cannot read.
        self.manifest = SessionManifest.model_validate(manifest)
        self.codec = check_pattern(self.manifest, Path(root) / "session.json")
        self._manifest_dict = manifest
        self._written: set[int] = set()
        self._session: Session | None = None

    @property
    def session(self) -> Session:
        """The folder's path builder (``pipeline.session.Session``); exists after :meth:`create`."""
        if self._session is None:
            raise RuntimeError("call create() first")
        return self._session

    @property
    def image_count(self) -> int:
        return self.codec.image_count

    def create(self) -> "SessionWriter":
        """Make the folder, ``views/``, ``session.json`` and ``calibration.json``.

        Raises SessionError if ``root`` exists and is not a folder, or already holds views.
        """
        if self.root.exists() and not self.root.is_dir():
            raise SessionError("exists and is not a folder", self.root)
        if has_views(self.root):
            raise SessionError("already holds views; capture into a new session folder", Session(self.root).views_dir)
        self.root.mkdir(parents=True, exist_ok=True)
        self._session = Session(self.root)  # all session paths come from the pipeline's builder
        self._session.views_dir.mkdir(exist_ok=True)
        write_json_atomic(self._session.manifest_path, self._manifest_dict)
        write_json_atomic(
            self._session.calibration_path, {**self.calibration.model_dump(mode="json"), **self._calibration_extra}
        )
        return self

    def write_view(
        self,
        index: int,
        images: Sequence[np.ndarray] | np.ndarray,
        angle_deg: float | None,
        captured_at: str | None = None,
        extra: dict[str, Any] | None = None,
        colour: np.ndarray | None = None,
    ) -> Path:
        """Write view ``index`` whole: PNGs 00…NN and ``view.json``, then rename into place.

        colour : the colour white image, (H, W, 3) uint8 or uint16 RGB; required when
        session.json names colour (``manifest_extra={"colour": {...}}``), refused otherwise.

        images : the pattern set's images in order, each (H, W) or (H, W, 3), uint8 or
            uint16, H × W the camera size. angle_deg : the turntable angle as reported
            (None for views without a turntable). extra : more keys for ``view.json``.
        Returns the view folder. Raises SessionError if it exists or the images are wrong.
        """
        sess = self.session
        final = sess.view_dir(index)
        if final.exists() or index in self._written:
            raise SessionError("view already exists; views are written once", final)
        self._check_images(images, final)
        colour_path = sess.colour_image_path(index)
        if (colour is None) != (colour_path is None):
            raise SessionError("a colour white image is given exactly when session.json names colour", final)
        if colour is not None:
            self._check_images([colour[..., 0]] * self.image_count, final)  # its size and dtype
            if colour.ndim != 3 or colour.shape[2] != 3:
                raise SessionError(f"colour image has shape {colour.shape}; expected (H, W, 3) RGB", final)
        vm = {
            "index": index,
            "angle_deg": None if angle_deg is None else float(angle_deg),
            "captured_at": captured_at or utc_now(),
            "complete": True,
            **(extra or {}),
        }
        ViewManifest.model_validate(vm)
        # Not three digits, so the pipeline ignores it until the rename.
        tmp = sess.views_dir / f".tmp-{view_name(index)}-{secrets.token_hex(4)}"
        tmp.mkdir()
        try:
            for k, img in enumerate(images):
                path = tmp / sess.image_path(index, k).name
                if not cv2.imwrite(str(path), np.ascontiguousarray(img)):
                    raise SessionError("could not write image", path)
            if colour is not None and colour_path is not None:
                path = tmp / colour_path.name
                if not cv2.imwrite(str(path), np.ascontiguousarray(colour[..., ::-1])):  # OpenCV writes BGR
                    raise SessionError("could not write image", path)
            write_json_atomic(tmp / sess.view_manifest_path(index).name, vm)
            os.rename(tmp, final)  # atomic on one file system; fails if ``final`` appeared meanwhile
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._written.add(index)
        return final

    def _check_images(self, images: Sequence[np.ndarray] | np.ndarray, where: Path) -> None:
        n = self.image_count
        if len(images) != n:
            raise SessionError(f"pattern set {self.manifest.pattern_set} needs {n} images, got {len(images)}", where)
        w, h = self.manifest.camera.width, self.manifest.camera.height
        for k, img in enumerate(images):
            img = np.asarray(img)
            if img.dtype not in (np.uint8, np.uint16):
                raise SessionError(f"image {k:02d} has dtype {img.dtype}; PNGs are 8- or 16-bit", where)
            if img.shape[:2] != (h, w) or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
                raise SessionError(
                    f"image {k:02d} has shape {img.shape}; the camera is {w}x{h} (grayscale or 3 channels)", where
                )


def existing_views(root: Path | str) -> list[int]:
    """Indices of the numbered view folders under ``root/views``, sorted, without validating them
    (none if ``root`` is not there)."""
    if not Path(root).is_dir():
        return []
    views = Session(root).views_dir
    if not views.is_dir():
        return []
    return sorted(int(p.name) for p in views.iterdir() if p.is_dir() and len(p.name) == 3 and p.name.isdigit())


def has_views(root: Path | str) -> bool:
    """Whether ``root/views`` holds a view folder (a three-digit name)."""
    return bool(existing_views(root))
