"""The objects the virtual rig can put on its turntable, behind one small interface.

A :class:`SimObject` is what the renderer and the truth need of an object:

- ``name`` and ``height_mm`` (top above the table top, at the size asked for);
- ``mesh(spacing_mm)``: a closed, consistently wound triangle mesh in the object frame
  (mm, z up, standing on z = 0, the turntable axis along z), deterministic;
- ``albedo(points)``: diffuse reflectance (n,) in (0, 1) at (n, 3) object-frame points.

``OBJECTS`` maps a name (``SimRigParams.object``) to a factory ``factory(params) ->
SimObject``; another object plugs in by adding one entry (``register_object``).
The factories here scale the shape uniformly to ``object_height_mm`` and paint it with
:func:`paint_albedo` (smooth blotches and an optional fine texture, from the params).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

#: Wave vectors of the fine texture (grain 0.5-3 mm) and their phases: fixed, part of the paint.
_rng = np.random.default_rng(20261222)
_TEX_DIRS = _rng.normal(size=(12, 3))
_TEX_DIRS /= np.linalg.norm(_TEX_DIRS, axis=1, keepdims=True)
_TEX_K = _TEX_DIRS * (2 * np.pi / _rng.uniform(0.5, 3.0, size=12))[:, None]
_TEX_PHASE = _rng.uniform(0.0, 2 * np.pi, size=12)
del _rng


@dataclass(frozen=True)
class SimObject:
    """One object of the virtual rig (module docstring)."""

    name: str
    height_mm: float
    mesh: Callable[[float], trimesh.Trimesh]
    albedo: Callable[[np.ndarray], np.ndarray]
    #: (n, 3) mm → (n, 3) linear RGB reflectance, or None (grey only; ``SimRigParams.colour``).
    albedo_rgb: Callable[[np.ndarray], np.ndarray] | None = None


def paint_albedo(
    points: np.ndarray, mean: float = 0.6, amplitude: float = 0.3, texture: float = 0.0, frame_scale: float = 1.0
) -> np.ndarray:
    """Paint: smooth blotches 10–35 mm across about ``mean`` times a fine texture.

    points : (n, 3) mm object frame; frame_scale : the object's scale (blotches scale with it,
    the texture's grain does not). The blotches are the bust's (``capture.sim.bust.albedo``
    for mean 0.6, amplitude 0.3); the texture multiplies them by ``1 + texture * t``, t in
    (-1, 1). Returns (n,) float64 clipped to [0.02, 0.98].
    """
    from capture.sim.bust import _ALBEDO_K, _ALBEDO_PHASE

    p = np.asarray(points, dtype=np.float64)
    s = np.sin((p / frame_scale) @ _ALBEDO_K.T + _ALBEDO_PHASE).sum(axis=1) / 2.0  # unit variance
    a = mean + amplitude * np.tanh(0.4 * s)
    if texture > 0:
        t = np.sin(p @ _TEX_K.T + _TEX_PHASE).sum(axis=1) / np.sqrt(6.0)  # unit variance
        a = a * (1.0 + texture * np.tanh(t))
    return np.clip(a, 0.02, 0.98)


def _scaled(mesh: trimesh.Trimesh, scale: float) -> trimesh.Trimesh:
    if scale != 1.0:
        mesh.vertices = np.asarray(mesh.vertices) * scale
    return mesh


def _paint(params, scale: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda pts: paint_albedo(pts, params.albedo_mean, params.albedo_amplitude, params.albedo_texture, scale)


def _painted(name: str, params, height: float, scale: float, mesh: Callable[[float], trimesh.Trimesh]) -> SimObject:
    """The object in grey paint, or with ``params.colour`` in colour paint whose green channel
    the grey images see (``capture.sim.paint_rgb``)."""
    grey = _paint(params, scale)
    if not getattr(params, "colour", False):
        return SimObject(name, height, mesh, grey)
    from capture.sim.paint_rgb import paint_rgb

    def rgb(pts: np.ndarray) -> np.ndarray:
        return paint_rgb(pts, grey(pts), height, scale)

    return SimObject(name, height, mesh, lambda pts: rgb(pts)[:, 1], rgb)


def _bust(params) -> SimObject:
    from capture.sim.bust import BUST_HEIGHT_MM, make_bust_mesh

    h = params.object_height_mm or BUST_HEIGHT_MM
    s = h / BUST_HEIGHT_MM
    return _painted("bust", params, h, s, lambda spacing: _scaled(make_bust_mesh(spacing / s), s))


def _vase(params) -> SimObject:
    from capture.sim.vase import VASE_HEIGHT_MM, make_vase_mesh

    h = params.object_height_mm or VASE_HEIGHT_MM
    s = h / VASE_HEIGHT_MM
    return _painted("vase", params, h, s, lambda spacing: _scaled(make_vase_mesh(spacing / s), s))


#: name → factory(SimRigParams) → SimObject.
OBJECTS: dict[str, Callable[..., SimObject]] = {"bust": _bust, "vase": _vase}
_NATURAL_HEIGHT_MM = {"bust": 152.0, "vase": 180.0}


def register_object(name: str, factory: Callable[..., SimObject], natural_height_mm: float) -> None:
    """Add an object: ``factory(params)`` returns its SimObject at ``params.object_height_mm``
    (or ``natural_height_mm`` when that is None)."""
    OBJECTS[name] = factory
    _NATURAL_HEIGHT_MM[name] = float(natural_height_mm)


def make_object(params) -> SimObject:
    """The SimObject that ``params.object`` names, sized and painted as the params say."""
    try:
        factory = OBJECTS[params.object]
    except KeyError:
        raise ValueError(f"unknown object {params.object!r}; known: {', '.join(OBJECTS)}") from None
    return factory(params)


def object_height_mm(params) -> float:
    """Height of the object ``params`` asks for, mm (cheap: builds no mesh)."""
    if params.object_height_mm:
        return float(params.object_height_mm)
    if params.object not in _NATURAL_HEIGHT_MM:
        raise ValueError(f"unknown object {params.object!r}; known: {', '.join(OBJECTS)}")
    return _NATURAL_HEIGHT_MM[params.object]
