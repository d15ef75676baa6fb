"""Input validation shared by all packages (one place, no ``assert`` on user input)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from prediction.errors import InputError, ParameterError


def as_float_array(name: str, value: object) -> np.ndarray:
    """Convert ``value`` to a float64 array, with a clear error if that is impossible."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric, got {type(value).__name__}: {exc}") from None


def check_shape(name: str, value: object, shape: Sequence[int | None]) -> np.ndarray:
    """Return ``value`` as a float array of the given shape (``None`` = any size on that axis).

    Raises
    ------
    InputError
        If the shape differs; the message names the argument, the expected and the actual shape.
    """
    arr = as_float_array(name, value)
    expected = tuple(shape)
    ok = arr.ndim == len(expected) and all(
        e is None or e == s for e, s in zip(expected, arr.shape, strict=True)
    )
    if not ok:
        pretty = "(" + ", ".join("N" if e is None else str(e) for e in expected) + ")"
        raise InputError(f"{name} must have shape {pretty}, got {arr.shape}")
    return arr


def check_finite(name: str, value: object) -> np.ndarray:
    """Return ``value`` as a float array, raising if it contains NaN or inf."""
    arr = as_float_array(name, value)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        raise InputError(f"{name} contains non-finite values (NaN or inf) at index {tuple(bad[0])}: {arr}")
    return arr


def check_state(name: str, value: object, dim: int = 4) -> np.ndarray:
    """Validate one state vector: shape ``(dim,)`` and finite."""
    return check_finite(name, check_shape(name, value, (dim,)))


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    """Check a scalar parameter is finite and positive (or non-negative)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{name} must be finite and {rel}, got {value!r}")
    return x


def check_probability(name: str, value: float) -> float:
    """Check ``0 < value < 1``."""
    x = float(value)
    if not (0.0 < x < 1.0):
        raise ParameterError(f"{name} must lie strictly between 0 and 1, got {value!r}")
    return x


def check_psd(name: str, M: np.ndarray, *, strict: bool = False) -> np.ndarray:
    """Check a square matrix is symmetric positive semi-definite (definite if ``strict``)."""
    M = check_finite(name, M)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ParameterError(f"{name} must be a square matrix, got shape {M.shape}")
    if not np.allclose(M, M.T, atol=1e-12, rtol=1e-9):
        raise ParameterError(f"{name} must be symmetric")
    eig = np.linalg.eigvalsh(M)
    if (strict and eig.min() <= 0) or eig.min() < -1e-12 * max(1.0, abs(eig.max())):
        kind = "positive definite" if strict else "positive semi-definite"
        raise ParameterError(f"{name} must be {kind}; smallest eigenvalue {eig.min():.3g}")
    return M
