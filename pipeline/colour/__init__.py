"""Colour: the object's own colour (linear RGB albedo) per point, carried through the stages.

A session that names colour (session.json ``colour``, ``docs/session-format.md``) holds a
colour white image per view. The cloud stage turns it into each point's albedo, corrected
for the known light (:mod:`pipeline.colour.albedo`); fuse, simplify and mesh carry it as a
weighted mean (:mod:`pipeline.colour.carry`); the exports write it as 8-bit sRGB.

Modules: ``photometry`` (calibration.json's optional ``colour``: the projector's white
level and the camera's vignetting), ``images`` (the colour image: checks, reading, the
cloud stage's pre-flight and raw inputs), ``albedo`` (per point), ``carry`` (the per-point
colour arrays, PLY properties, blending), ``space`` (sRGB, CIELAB, ΔE00). ``docs/colour.md``.
"""
