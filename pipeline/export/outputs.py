"""The files the export stage writes: one or two per format, named after the session.

Plain data, no pydantic: the stage registry reads it when ``p3d`` starts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal, get_args

if TYPE_CHECKING:
    from pipeline.export.params import ExportParams

ExportFormat = Literal["dxf", "stl", "iges", "obj", "3ds", "xyz", "ply", "e57", "glb", "3mf", "texture"]
#: Every format, in the order the exports are written.
ALL_FORMATS: tuple[ExportFormat, ...] = get_args(ExportFormat)
#: Written unless export.formats says otherwise (the exchange formats e57, glb, 3mf on request;
#: ``texture``, the textured mesh, for colour sessions only: :func:`session_outputs`).
DEFAULT_FORMATS: tuple[ExportFormat, ...] = ("dxf", "stl", "iges", "obj", "3ds", "xyz", "ply", "texture")

#: Output name → file name template ({session}: the session folder's name).
OUTPUTS = {
    "dxf_cloud": "{session}-cloud.dxf",
    "dxf_mesh": "{session}-mesh.dxf",
    "stl": "{session}-mesh.stl",
    "iges": "{session}-cloud.igs",
    "obj": "{session}-mesh.obj",
    "3ds": "{session}-mesh.3ds",
    "xyz": "{session}-cloud.xyz",
    "ply_cloud": "{session}-cloud.ply",
    "ply_mesh": "{session}-mesh.ply",
    "e57": "{session}-cloud.e57",
    "glb": "{session}-mesh.glb",
    "3mf": "{session}-mesh.3mf",
    "texture_obj": "{session}-textured.obj",
    "texture_mtl": "{session}-textured.mtl",
    "texture_png": "{session}-textured.png",
    "texture_glb": "{session}-textured.glb",
}
#: Format → the outputs it writes.
FORMAT_OUTPUTS = {
    "dxf": ("dxf_cloud", "dxf_mesh"),
    "stl": ("stl",),
    "iges": ("iges",),
    "obj": ("obj",),
    "3ds": ("3ds",),
    "xyz": ("xyz",),
    "ply": ("ply_cloud", "ply_mesh"),
    "e57": ("e57",),
    "glb": ("glb",),
    "3mf": ("3mf",),
    "texture": ("texture_obj", "texture_mtl", "texture_png", "texture_glb"),
}
assert set(FORMAT_OUTPUTS) == set(ALL_FORMATS) and {o for v in FORMAT_OUTPUTS.values() for o in v} == set(OUTPUTS)


def active_outputs(params: ExportParams) -> tuple[str, ...]:
    """The outputs written for ``params.formats``, in format order, each once."""
    return tuple(dict.fromkeys(o for f in params.formats for o in FORMAT_OUTPUTS[f]))


def session_outputs(names: tuple[str, ...], session) -> tuple[str, ...]:
    """``names`` less the textured mesh's files where ``session`` has no colour to bake (a grey
    session, or a merge of passes): the ``texture`` format writes nothing there."""
    manifest = getattr(session, "manifest", None)
    if getattr(manifest, "colour", None) is not None:
        return names
    return tuple(n for n in names if n not in FORMAT_OUTPUTS["texture"])
