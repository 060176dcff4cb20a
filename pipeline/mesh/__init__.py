"""Surface reconstruction: the simplified cloud → a triangle mesh (object frame, mm).

``reconstruct`` runs the configured method: ``screened_poisson`` (watertight; ``support`` and
``trim_faces`` tell and cut what lies far from the samples), ``cocone_surface`` and
``crust_surface`` (the Delaunay surfaces over qhull, made manifold by ``extract_manifold``) or
``ball_pivoting``; ``topology`` and ``self_intersections`` check the result, ``compare``
measures it against a true surface. See ``docs/mesh.md``. The stage is ``pipeline.mesh.stage``.
"""
