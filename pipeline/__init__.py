"""p3d: a structured-light turntable 3D profiler.

Stages transform a session folder step by step; see ``pipeline.stages`` for the
order and ``pipeline.session`` for the folder layout.
"""

__version__ = "0.1.0"
