"""Exception types of pedmpc.

Every error subclasses a built-in so callers can catch ``ValueError`` without importing these.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from prediction.evaluation.datasets import LoadReport


class PedmpcError(Exception):
    """Base class of all pedmpc errors."""


class MapError(PedmpcError, ValueError):
    """A walk graph or map file is invalid, or a state is not on the map."""


class InputError(PedmpcError, ValueError):
    """An array passed to a public function has the wrong shape or non-finite values."""


class ParameterError(PedmpcError, ValueError):
    """A parameter is out of its admissible range."""


class DataError(PedmpcError, FileNotFoundError):
    """A dataset file is missing or malformed.

    Attributes
    ----------
    report : LoadReport or None
        What a tracks-file loader read and dropped before the error, when it got that far
        (see :func:`~prediction.evaluation.datasets.load_generic_csv_with_report`).
    """

    report: LoadReport | None = None
