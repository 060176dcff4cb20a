"""File formats: one module per format (``ply``; later ``dxf``, ``stl``, ``iges``, ``obj``,
``3ds``, ``xyz``).

Each module writes through :func:`pipeline.cache.atomic_path` (a file is either whole
or absent), checks its input first with a clear ``ValueError`` naming the file, keeps
coordinates in mm, and where it reads raises an error that names the file.
"""
