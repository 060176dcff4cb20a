"""File formats: one module per format: ``ply`` (the pipeline's own clouds and meshes, and an
export), and the export formats ``dxf``, ``stl``, ``iges``, ``obj``, ``tds`` (3DS) and ``xyz``.

Each module writes through :func:`pipeline.cache.atomic_path` (a file is either whole
or absent), checks its input first with a clear ``ValueError`` naming the file, keeps
coordinates in mm, and where it reads raises an error that names the file. The text
formats build their lines with numpy through ``text`` (numbers to ASCII in blocks);
``_common`` holds the shared input checks and normals.
"""
