"""The artefact a session measured, as named in its ``session.json`` (``docs/session-format.md``).

::

    "artefact": {"type": "sphere", "diameter_mm": 25.0}
    "artefact": {"type": "ball_bar", "diameters_mm": [25.0, 25.0], "centre_distance_mm": 110.0}
    "artefact": {"type": "plane", "length_mm": 150.0, "width_mm": 40.0}

The sizes are the calibrated (certified) values of the artefact, mm.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from pipeline.errors import SessionError, validation_problem

ARTEFACT_TYPES = ("sphere", "ball_bar", "plane")


class _Artefact(BaseModel):
    model_config = ConfigDict(extra="allow")


class SphereArtefact(_Artefact):
    type: Literal["sphere"]
    diameter_mm: float = Field(gt=0, description="Calibrated diameter of the sphere, mm.")


class BallBarArtefact(_Artefact):
    type: Literal["ball_bar"]
    diameters_mm: tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]] = Field(
        description="Calibrated diameters of the two spheres, mm."
    )
    centre_distance_mm: float = Field(gt=0, description="Calibrated distance between the spheres' centres, mm.")


class PlaneArtefact(_Artefact):
    type: Literal["plane"]
    length_mm: float = Field(gt=0, description="Length of the flat face, mm.")
    width_mm: float = Field(gt=0, description="Width of the flat face, mm.")


Artefact = Annotated[SphereArtefact | BallBarArtefact | PlaneArtefact, Field(discriminator="type")]
_ADAPTER: TypeAdapter = TypeAdapter(Artefact)


def parse_artefact(data: Any, path) -> SphereArtefact | BallBarArtefact | PlaneArtefact:
    """The ``artefact`` value of session.json at ``path`` as a typed model.

    Raises SessionError naming the file and the key: no artefact, an unknown type, a
    missing or non-positive size.
    """
    if data is None:
        raise SessionError(
            'names no artefact (add "artefact": {"type": "sphere", "diameter_mm": …}; '
            f"types: {', '.join(ARTEFACT_TYPES)})",
            path,
            "artefact",
        )
    if not isinstance(data, dict):
        raise SessionError("must be an object with a type and its sizes", path, "artefact")
    kind = data.get("type")
    if kind not in ARTEFACT_TYPES:
        raise SessionError(
            f"unknown artefact type {kind!r}; known types: {', '.join(ARTEFACT_TYPES)}", path, "artefact.type"
        )
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError as exc:
        key, msg = validation_problem(exc)
        key = ".".join(part for part in (key or "").split(".") if part not in ARTEFACT_TYPES)
        raise SessionError(msg, path, f"artefact.{key}" if key else "artefact") from exc
