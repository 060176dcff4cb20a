"""Imports every stage module in pipeline order, so the registry is complete."""

from pipeline.decode import stage as _decode  # noqa: F401
from pipeline.cloud import stage as _cloud  # noqa: F401
from pipeline.register import stage as _register  # noqa: F401
from pipeline.fuse import stage as _fuse  # noqa: F401
from pipeline.simplify import stage as _simplify  # noqa: F401
from pipeline.mesh import stage as _mesh  # noqa: F401
from pipeline.export import stage as _export  # noqa: F401
from pipeline.render import stage as _render  # noqa: F401
from pipeline.stages import STAGES

__all__ = ["STAGES"]
