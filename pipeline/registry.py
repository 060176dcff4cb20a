"""Every stage, declared as data, in pipeline order: the one place a stage is added.

A :class:`StageSpec` says what a stage reads and writes and its parameter
model. Its parameter model, work and preflight are named by dotted path
(:class:`~pipeline.lazy.Ref`) and imported on use: the work only when the stage runs, the
model when the config is built. So listing the stages (``p3d --help``) loads neither
pydantic nor numpy, and checking freshness (``p3d status``) no numerics. ``pipeline.stages`` runs
them; ``pipeline/<stage>/stage.py`` holds each one's work function.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from pipeline.export.outputs import OUTPUTS as EXPORT_OUTPUTS
from pipeline.export.outputs import active_outputs as export_outputs
from pipeline.export.outputs import session_outputs as export_session_outputs
from pipeline.lazy import Ref
from pipeline.render.outputs import OUTPUTS as RENDER_OUTPUTS
from pipeline.render.outputs import active_outputs as render_outputs

if TYPE_CHECKING:
    from pydantic import BaseModel

    from pipeline.config import PipelineConfig
    from pipeline.mesh.params import MeshParams
    from pipeline.session import Session
    from pipeline.stages import StageContext


@lru_cache(maxsize=1)
def _registry_digest() -> str:
    """sha256 of this file's bytes (read once per process)."""
    import hashlib

    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


def _no_raw_inputs(session: Session, view: int | None) -> list[Path]:
    return []


@dataclass(frozen=True)
class StageSpec:
    """A stage declared as data.

    name : also the config section and the folder under ``work/``.
    per_view : one unit of work per view (decode, cloud) or one for the session.
    needs : upstream stages whose outputs it reads.
    outputs : output name → path template under ``work/<name>/`` (``{view}`` is the view folder
        name, ``{session}`` the session folder's name).
    work : the function that computes a unit (``StageContext → metrics`` for the stamp).
    params : the stage's parameter model (a pydantic model, by dotted path): its section of the
        config (``PipelineConfig.<name>``).
    raw_inputs : files it reads from the captured session, per unit (relative digests go in the key).
    uses_calibration : whether calibration.json is part of the key.
    preflight : cheap checks of every unit's inputs, run before any stage computes
        anything, so bad input is reported without writing a single output.
    active_outputs : for a stage whose outputs depend on its parameters (export: the
        chosen formats), the names of ``outputs`` it writes under those parameters.
    output_root : the folder its outputs go to when not ``work/<name>/`` (export:
        ``exports/``); stamps stay under ``work/<name>/`` either way.
    session_outputs : for a stage whose outputs also depend on the session (export: the
        textured mesh only for a colour session), ``(names, session) → names`` kept.
    """

    name: str
    per_view: bool
    needs: tuple[str, ...]
    outputs: dict[str, str]
    work: Callable[[StageContext[Any]], dict[str, Any]]
    params: Ref = Ref("pydantic:BaseModel")
    raw_inputs: Callable[[Session, int | None], list[Path]] = _no_raw_inputs
    uses_calibration: bool = False
    description: str = ""
    preflight: Callable[[Session, list[int]], None] | None = None
    active_outputs: Callable[[Any], tuple[str, ...]] | None = None
    output_root: Callable[[Session], Path] | None = None
    session_outputs: Callable[[tuple[str, ...], Any], tuple[str, ...]] | None = None

    @property
    def params_model(self) -> type[BaseModel]:
        """The parameter model itself (imported on first use)."""
        model: type[BaseModel] = self.params.resolve()
        return model

    def code_modules(self) -> tuple[str, ...]:
        """The modules whose code (with all they import) computes this stage's units.

        The modules of its functions (a :class:`~pipeline.lazy.Ref` answers its target's) and
        the runner. This registry itself is not followed: it names every stage's modules, so
        following it would tie each stage to all the others' code; its own text is covered
        by :meth:`code_digest` instead.
        """
        functions = (
            self.work,
            self.params,
            self.raw_inputs,
            self.preflight,
            self.active_outputs,
            self.output_root,
            self.session_outputs,
        )
        modules = {f.__module__ for f in functions if f is not None} | {"pipeline.stages"}
        return tuple(sorted(modules - {__name__}))

    def code_digest(self) -> str:
        """Digest of this stage's code, this registry's text and the p3d version (static, once per process)."""
        from pipeline.cache import digest_json
        from pipeline.code_digest import code_digest

        return digest_json([code_digest(self.code_modules()), _registry_digest()])

    def output_names(self, params: BaseModel, session: Any = None) -> tuple[str, ...]:
        """The outputs this stage writes under ``params`` (for ``session``, when given)."""
        names = tuple(self.active_outputs(params)) if self.active_outputs else tuple(self.outputs)
        if self.session_outputs is not None and session is not None:
            names = self.session_outputs(names, session)
        return names

    def output_path(self, session: Session, name: str, view: int | None) -> Path:
        from pipeline.session import view_name  # session.py loads numpy and pydantic models: on use

        template = self.outputs[name]
        root = self.output_root(session) if self.output_root else session.stage_dir(self.name)
        return root / template.format(view=view_name(view) if view is not None else "", session=session.name)

    def stamp_path(self, session: Session, view: int | None) -> Path:
        from pipeline.session import view_name

        stem = f"view-{view_name(view)}" if view is not None else "stage"
        return session.stage_dir(self.name) / f"{stem}.stamp.json"

    def params_for(self, config: PipelineConfig) -> BaseModel:
        section: BaseModel = getattr(config, self.name)
        return section


# -- what each stage reads from the captured session ----------------------------------------


def _view_files(session: Session, view: int | None) -> list[Path]:
    """decode: the view's manifest and its pattern images."""
    assert view is not None
    return [session.view_manifest_path(view), *session.image_paths(view)]


def _every_view_manifest(session: Session, view: int | None) -> list[Path]:
    """register: every view.json (a corrected angle must recompute the poses)."""
    return [session.view_manifest_path(v) for v in session.view_indices()]


def _mesh_outputs(params: MeshParams) -> tuple[str, ...]:
    return ("mesh", "trimmed") if params.method == "poisson" else ("mesh",)


def _texture_inputs(session: Session, view: int | None) -> list[Path]:
    """export: what the textured mesh reads from a colour session's views (every view's colour
    image and its grey white and black images, 00 and 01); nothing for a grey session or a merge."""
    manifest = getattr(session, "manifest", None)
    if getattr(manifest, "colour", None) is None:
        return []
    files: list[Path] = []
    for v in session.view_indices():
        colour = session.colour_image_path(v)
        assert colour is not None
        files += [colour, session.image_path(v, 0), session.image_path(v, 1)]
    return files


def _exports_dir(session: Session) -> Path:
    return session.exports_dir


# -- the stages, in pipeline order ----------------------------------------------------------


def _in_order(specs: list[StageSpec]) -> dict[str, StageSpec]:
    """Name → spec; every stage's needs must come before it."""
    stages: dict[str, StageSpec] = {}
    for spec in specs:
        for need in spec.needs:
            if need not in stages:
                raise RuntimeError(f"stage {spec.name} needs {need}, which is not declared before it")
        stages[spec.name] = spec
    return stages


#: Registry of stages, in pipeline order.
STAGES: dict[str, StageSpec] = _in_order(
    [
        StageSpec(
            name="decode",
            per_view=True,
            needs=(),
            params=Ref("pipeline.decode.params:DecodeParams"),
            outputs={"observations": "view-{view}.npz"},
            work=Ref("pipeline.decode.stage:work"),
            preflight=Ref("pipeline.decode.stage:preflight"),
            raw_inputs=_view_files,
            description="Decode each view's pattern images (the session's pattern set) into sub-pixel observations.",
        ),
        StageSpec(
            name="cloud",
            per_view=True,
            needs=("decode",),
            params=Ref("pipeline.cloud.params:CloudParams"),
            outputs={"cloud": "view-{view}.ply"},
            work=Ref("pipeline.cloud.stage:work"),
            uses_calibration=True,
            # With colour (session.json names it): the colour white image and the grey white and black.
            raw_inputs=Ref("pipeline.colour.images:raw_inputs"),
            preflight=Ref("pipeline.colour.images:preflight"),
            description="Triangulate each view's observations into a point cloud in the camera frame.",
        ),
        StageSpec(
            name="register",
            per_view=False,
            needs=("cloud",),
            params=Ref("pipeline.register.params:RegisterParams"),
            outputs={"poses": "poses.json"},
            work=Ref("pipeline.register.stage:work"),
            preflight=Ref("pipeline.register.stage:preflight"),
            raw_inputs=_every_view_manifest,
            uses_calibration=True,
            description="Refine every view's pose by ICP so that all the clouds meet in one object frame.",
        ),
        StageSpec(
            name="fuse",
            per_view=False,
            needs=("cloud", "register"),
            params=Ref("pipeline.fuse.params:FuseParams"),
            outputs={"fused": "fused.ply"},
            work=Ref("pipeline.fuse.stage:work"),
            description="Fuse the registered views' clouds into one, overlaps averaged onto a single layer.",
        ),
        StageSpec(
            name="simplify",
            per_view=False,
            needs=("fuse",),
            params=Ref("pipeline.simplify.params:SimplifyParams"),
            outputs={"simplified": "simplified.ply"},
            work=Ref("pipeline.simplify.stage:work"),
            description="Thin the fused cloud: PCA clusters sized by the surface's curvature (or a voxel grid).",
        ),
        StageSpec(
            name="mesh",
            per_view=False,
            needs=("simplify",),
            params=Ref("pipeline.mesh.params:MeshParams"),
            outputs={"mesh": "mesh.ply", "trimmed": "trimmed.ply"},
            work=Ref("pipeline.mesh.stage:work"),
            active_outputs=_mesh_outputs,
            description="Mesh the simplified cloud: screened Poisson (watertight, plus a copy trimmed to the data), "
            "Crust, Cocone or ball pivoting.",
        ),
        StageSpec(
            name="export",
            per_view=False,
            needs=("fuse", "simplify", "mesh"),
            params=Ref("pipeline.export.params:ExportParams"),
            outputs=EXPORT_OUTPUTS,
            active_outputs=export_outputs,
            session_outputs=export_session_outputs,
            raw_inputs=_texture_inputs,
            output_root=_exports_dir,
            work=Ref("pipeline.export.stage:work"),
            preflight=Ref("pipeline.export.stage:preflight"),
            description="Write the cloud and the mesh to exports/ as DXF, STL, IGES, OBJ, 3DS, XYZ and PLY, and a colour "
            "session's textured mesh (OBJ + MTL + PNG, glb); E57, glTF, 3MF on request.",
        ),
        StageSpec(
            name="render",
            per_view=False,
            needs=("fuse", "simplify", "mesh"),
            params=Ref("pipeline.render.params:RenderParams"),
            outputs=RENDER_OUTPUTS,
            active_outputs=render_outputs,
            work=Ref("pipeline.render.stage:work"),
            description="Draw PNG previews of the cloud and the mesh (points, wireframe, surface) from several "
            "viewpoints, and a contact sheet of them all.",
        ),
    ]
)


def stage_order() -> list[str]:
    return list(STAGES)
