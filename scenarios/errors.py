"""Exception types of the scenarios package (subclassing built-ins, see prediction.errors)."""

from __future__ import annotations

from prediction.errors import PedmpcError


class ScenarioError(PedmpcError, ValueError):
    """A scenario file or specification is invalid (what, expected, got, hint)."""
