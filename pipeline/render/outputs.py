"""The pictures the render stage can write: one per display mode and viewpoint, and a contact sheet.

Plain data, no pydantic: the stage registry reads it when ``p3d`` starts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal, get_args

if TYPE_CHECKING:
    from pipeline.render.params import RenderParams

Mode = Literal["points", "wireframe", "surface"]
View = Literal["front", "left", "back", "right", "top", "three-quarter"]
ALL_MODES: tuple[Mode, ...] = get_args(Mode)
ALL_VIEWS: tuple[View, ...] = get_args(View)

#: Output name → file name: one picture per mode and viewpoint, and the contact sheet.
OUTPUTS: dict[str, str] = {f"{m}-{v}": f"{m}-{v}.png" for m in ALL_MODES for v in ALL_VIEWS}
OUTPUTS["contact_sheet"] = "contact-sheet.png"


def active_outputs(params: RenderParams) -> tuple[str, ...]:
    """The pictures the parameters ask for, and the contact sheet."""
    return tuple(f"{m}-{v}" for m in params.modes for v in params.views) + ("contact_sheet",)
