"""The optional lanelet2 dependency, imported only when a function needs it."""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

from prediction.errors import MapError

LANELET2_HINT = "lanelet2 import needs the optional extra: pip install 'pedmpc[maps]'"


class MissingExtraError(MapError, ImportError):
    """An optional dependency is not installed (both a :class:`MapError` and an
    :class:`ImportError`)."""


def lanelet2_available() -> bool:
    """True if the ``lanelet2`` package can be imported (checked without importing it)."""
    try:
        return importlib.util.find_spec("lanelet2") is not None
    except (ImportError, ValueError):
        return False


def require_lanelet2() -> ModuleType:
    """Import and return ``lanelet2`` (with its ``io``, ``projection``, ``geometry`` and
    ``core`` submodules loaded).

    Raises
    ------
    MissingExtraError
        When lanelet2 is not installed or fails to load.
    """
    try:
        lanelet2 = importlib.import_module("lanelet2")
        for sub in ("core", "io", "projection", "geometry", "traffic_rules"):
            importlib.import_module(f"lanelet2.{sub}")
    except ImportError as exc:
        raise MissingExtraError(f"{LANELET2_HINT} (import failed: {exc})") from None
    return lanelet2
