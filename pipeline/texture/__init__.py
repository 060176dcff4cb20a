"""Textured meshes: a UV atlas of the mesh and a texture of its albedo baked from the views.

A colour session's mesh gets a UV atlas (``atlas``: xatlas, the mesh cut into pieces it
charts quickly), a texel size no coarser than the camera's sampling on the surface
(``resolution``), and a texture: each texel's surface point is found by rasterising the
atlas (``raster``), every view that sees it gives its albedo through the same correction as
the cloud's points (``bake``, :mod:`pipeline.colour.albedo`), the views are blended, and the
charts are padded so that filtered lookups never reach the background (``fill``).
``textured`` ties them together for the export stage. ``docs/colour.md``.
"""
