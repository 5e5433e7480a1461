"""The 3D scene's image-based lighting: which HDRI environment map, if any, a page is told to use.

The hulls are toon-shaded (:data:`viewer.scene.HULL_MATERIAL`), which an environment map does not
light. A page without a GPU (software WebGL, SwiftShader) spends 5-7 s of its first frame
prefiltering the map, and takes no click until that frame is done; so the viewer asks its pages
for none unless told otherwise. Importable without viser (argument parsing only).
"""

from __future__ import annotations

import argparse

__all__ = ["ENVIRONMENTS", "configure_environment", "add_environment_arg"]

#: "none" (the default lights only, the default), then viser's HDRI presets
ENVIRONMENTS = ("none", "apartment", "city", "dawn", "forest", "lobby", "night", "park", "studio", "sunset",
                "warehouse")


def configure_environment(server, *, environment: str = "none") -> None:
    """Tell the pages of ``server`` (a ``viser.ViserServer``: those connected now and later)
    which environment map lights the scene: ``"none"`` or a preset of :data:`ENVIRONMENTS`.
    ValueError for any other name (nothing is sent then)."""
    if environment not in ENVIRONMENTS:
        raise ValueError(f"environment must be one of {', '.join(ENVIRONMENTS)}, not {environment!r}")
    server.scene.configure_environment_map(hdri=None if environment == "none" else environment)


def add_environment_arg(p: argparse.ArgumentParser) -> None:
    """Add ``--environment NAME`` (default ``none``; choices :data:`ENVIRONMENTS`) to ``p``."""
    p.add_argument("--environment", default="none", choices=ENVIRONMENTS, metavar="NAME",
                   help="HDRI environment lighting of the 3D scene: none (default: the default lights only; "
                        "a page without a GPU then takes its first click 5-7 s sooner) or one of viser's "
                        "presets: " + ", ".join(ENVIRONMENTS[1:]))
