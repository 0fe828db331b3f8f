"""Where the package's data (built-in cases, rivet curves) and its caches live."""

from __future__ import annotations

import os
from pathlib import Path


def asset_dir() -> Path:
    """assets/ of the source tree (editable install) or plfsep_mb/_assets in a built wheel."""
    here = Path(__file__).resolve().parent.parent   # the package folder
    for candidate in (here / "_assets", here.parent / "assets"):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError("plfsep_mb assets not found (expected assets/ beside the package)")


def cache_dir() -> Path:
    """Cache directory (modal models, pint's parsed unit definitions, to_si's conversions):
    ``$PLFSEP_CACHE`` or ``~/.cache/plfsep_mb``."""
    return Path(os.environ.get("PLFSEP_CACHE", Path.home() / ".cache" / "plfsep_mb"))
