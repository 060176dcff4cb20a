"""Whole objects from several passes: ``p3d merge OUT SESSION_A SESSION_B …``.

Each pass is a session of the same object in another pose (turned over between passes),
processed through ``register`` on its own. The merge places every pass in the first one's object
frame with no prior (features, RANSAC, robust ICP, then one joint refinement of every view) and
fuses, simplifies, meshes and exports the whole, with the stage runner's cache (``docs/merge.md``).

Modules: ``session`` (``merge.json`` and the session-like folder the runner takes), ``registry``
(the merge's stages), ``params`` (the ``align`` section), ``passes`` (a pass as arrays),
``features`` (voxel thinning, FPFH), ``coarse`` (feature matches, RANSAC), ``refine`` (robust
point-to-plane ICP of a rigid body), ``align`` (the whole method), ``stage`` (the align and fuse
work functions), ``run`` (the plain functions behind the command).
"""
