"""The projector as a full-screen SDL2 window (pygame) on a chosen display.

For a projector attached to a desktop (X11, Wayland, KMS/DRM through SDL). Each pattern is
blitted and flipped; the flow's ``settle_s`` then covers the display refresh and the
projector's own latency. The window is a true full-screen mode of the projector's native
size (no SCALED flag: a scaled window would resample the one-pixel lines). Esc or closing the window stops a capture
with a ProjectorError. Tests run it with ``SDL_VIDEODRIVER=dummy``.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from capture.devices.protocols import ProjectorError


class SDLProjector:
    """The :class:`~capture.devices.protocols.Projector` protocol over a pygame window.

    width, height : the projector's native size (the session's projector size).
    display : which display (0 = the first); the projector is usually 1.
    """

    def __init__(self, width: int, height: int, display: int = 0):
        self.width, self.height, self.display = width, height, display
        self._pg: Any = None  # the pygame module, once open
        self._screen: Any = None  # its full-screen surface

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def open(self) -> None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        try:
            import pygame
        except ImportError as exc:
            raise ProjectorError("the sdl projector backend needs pygame: pip install 'p3d[projector]'") from exc
        try:
            pygame.display.init()
            n = pygame.display.get_num_displays()
            if self.display >= n:
                raise ProjectorError(
                    f"display {self.display} does not exist ({n} found); is the projector connected and switched on?"
                )
            screen = pygame.display.set_mode(self.size, pygame.FULLSCREEN | pygame.NOFRAME, display=self.display)
            pygame.mouse.set_visible(False)
        except pygame.error as exc:
            pygame.display.quit()
            raise ProjectorError(f"could not open a full-screen window on display {self.display}: {exc}") from exc
        got = screen.get_size()
        if got != self.size:
            pygame.display.quit()
            raise ProjectorError(
                f"display {self.display} gave a {got[0]}x{got[1]} full-screen window, not the "
                f"projector's {self.width}x{self.height}; set that display to its native mode"
            )
        self._pg, self._screen = pygame, screen

    def close(self) -> None:
        if self._pg is not None:
            self._pg.display.quit()
            self._pg = self._screen = None

    def show(self, image: np.ndarray) -> None:
        pg = self._pg
        if pg is None:
            raise ProjectorError("projector is not open")
        if image.shape != (self.height, self.width) or image.dtype != np.uint8:
            raise ValueError(
                f"projector images are ({self.height}, {self.width}) uint8, got {image.shape} {image.dtype}"
            )
        try:
            for event in pg.event.get():
                if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
                    raise ProjectorError("the projector window was closed (Esc)")
            rgb = np.repeat(image[:, :, None], 3, axis=2)
            surface = pg.image.frombuffer(rgb.tobytes(), self.size, "RGB")
            self._screen.blit(surface, (0, 0))
            pg.display.flip()
        except pg.error as exc:
            raise ProjectorError(f"the projector window on display {self.display} failed: {exc}") from exc

    def shown(self) -> np.ndarray:
        """What the window holds now, (height, width, 3) uint8 (for checks and tests)."""
        return np.ascontiguousarray(self._pg.surfarray.array3d(self._screen).transpose(1, 0, 2))
