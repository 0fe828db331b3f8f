"""Where the package's data (built-in cases, rivet curves) lives."""

from __future__ import annotations

from pathlib import Path


def asset_dir() -> Path:
    """assets/ of the source tree (editable install) or plfsep_mb/_assets in a built wheel."""
    here = Path(__file__).resolve().parent.parent   # the package folder
    for candidate in (here / "_assets", here.parent / "assets"):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError("plfsep_mb assets not found (expected assets/ beside the package)")
