"""Offscreen previews of the result in the original's three display modes."""
