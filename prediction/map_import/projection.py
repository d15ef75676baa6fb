"""Latitude/longitude (WGS84) to a local metric frame.

Two projections:

* :class:`LocalProjection` (plain OpenStreetMap import, no lanelet2 needed): a transverse
  Mercator projection whose central meridian runs through the origin, scale 1 on it. Frame:
  ``x`` east, ``y`` north (true north at the origin), metres, ``(0, 0)`` at the origin.
  Distances are true to better than 1 mm over +-4 km from the origin (the scale error grows
  as ``x**2 / (2 R**2)``: 2e-7 at 4 km east or west); the Krueger series (4th order in the
  third flattening) is accurate to well under 1 mm.
* :func:`utm_projector` (lanelet2 import): lanelet2's ``UtmProjector(Origin(lat, lon))``,
  whose local frame is the UTM grid shifted so the origin is ``(0, 0)``: ``x`` grid east,
  ``y`` grid north, metres. The UTM grid is rotated from true north by the meridian
  convergence (``(lon - lon_cm) * sin(lat)``, -0.44 deg in Karlsruhe) and scaled by about
  0.9996 (lengths 0.04 % short).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from prediction.errors import MapError
from prediction.map_import._optional import require_lanelet2

WGS84_A = 6378137.0  # semi-major axis [m]
WGS84_F = 1.0 / 298.257223563  # flattening
UTM_LAT_RANGE = (-80.0, 84.0)  # [deg] latitudes the UTM grid covers


@dataclass(frozen=True)
class GeoOrigin:
    """A projection origin in degrees (WGS84).

    Attributes
    ----------
    lat, lon : float
        Latitude in [-90, 90] and longitude in [-180, 180] [deg].
    source : str
        Where it came from (``"given"``, ``"bounds"``, ``"first node"``, ...), for messages.
    """

    lat: float
    lon: float
    source: str = "given"


def check_origin(origin: Any, *, where: str = "origin", utm: bool = False) -> GeoOrigin:
    """Validate an origin given as ``GeoOrigin`` or ``(lat, lon)`` [deg].

    Parameters
    ----------
    origin : GeoOrigin or sequence of two floats
    where : str
        Name used in messages (the file, the option).
    utm : bool
        Also require a latitude the UTM grid covers (-80 to 84 deg).

    Raises
    ------
    MapError
        Not two finite numbers, or out of range.
    """
    if isinstance(origin, GeoOrigin):
        lat, lon, source = origin.lat, origin.lon, origin.source
    else:
        try:
            lat, lon = (float(v) for v in origin)
        except (TypeError, ValueError):
            raise MapError(f"{where}: origin must be (lat, lon) in degrees, got {origin!r}") from None
        source = "given"
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise MapError(f"{where}: origin must be finite, got lat={lat}, lon={lon}")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise MapError(
            f"{where}: origin out of range: expected lat in [-90, 90] and lon in "
            f"[-180, 180] deg, got lat={lat}, lon={lon} (swapped?)"
        )
    lo, hi = UTM_LAT_RANGE
    if utm and not lo <= lat <= hi:
        raise MapError(
            f"{where}: origin latitude {lat} deg is outside the UTM grid ({lo} to {hi} deg); "
            "the lanelet2 import projects with lanelet2's UtmProjector"
        )
    return GeoOrigin(lat, lon, source)


def _series(n: float) -> tuple[float, list[float], list[float]]:
    """Rectifying radius factor and the Krueger alpha (forward) and beta (inverse) series."""
    n2, n3, n4 = n * n, n**3, n**4
    a_hat = (1 + n2 / 4 + n4 / 64) / (1 + n)
    alpha = [
        n / 2 - 2 * n2 / 3 + 5 * n3 / 16 + 41 * n4 / 180,
        13 * n2 / 48 - 3 * n3 / 5 + 557 * n4 / 1440,
        61 * n3 / 240 - 103 * n4 / 140,
        49561 * n4 / 161280,
    ]
    beta = [
        n / 2 - 2 * n2 / 3 + 37 * n3 / 96 - n4 / 360,
        n2 / 48 + n3 / 15 - 437 * n4 / 1440,
        17 * n3 / 480 - 37 * n4 / 840,
        4397 * n4 / 161280,
    ]
    return a_hat, alpha, beta


class TransverseMercator:
    """Transverse Mercator projection of the WGS84 ellipsoid (Krueger series).

    Parameters
    ----------
    lon0 : float
        Central meridian [deg].
    k0 : float
        Scale on the central meridian (1 for a local frame, 0.9996 for UTM).
    false_easting, false_northing : float
        Added to ``x`` and ``y`` [m].
    """

    def __init__(
        self, lon0: float, *, k0: float = 1.0, false_easting: float = 0.0, false_northing: float = 0.0
    ) -> None:
        self.lon0, self.k0 = float(lon0), float(k0)
        self.x0, self.y0 = float(false_easting), float(false_northing)
        n = WGS84_F / (2 - WGS84_F)
        self._e = math.sqrt(WGS84_F * (2 - WGS84_F))
        a_hat, self._alpha, self._beta = _series(n)
        self._ka = self.k0 * WGS84_A * a_hat

    def forward(self, lat: Any, lon: Any) -> tuple[np.ndarray, np.ndarray]:
        """Project latitudes and longitudes [deg] to ``(x, y)`` [m] (arrays of their shape)."""
        phi = np.radians(np.asarray(lat, float))
        lam = np.radians(np.asarray(lon, float) - self.lon0)
        s = np.sin(phi)
        t = np.sinh(np.arctanh(s) - self._e * np.arctanh(self._e * s))
        xi_p = np.arctan2(t, np.cos(lam))
        eta_p = np.arctanh(np.sin(lam) / np.sqrt(1 + t * t))
        xi, eta = xi_p.copy(), eta_p.copy()
        for j, a in enumerate(self._alpha, start=1):
            xi += a * np.sin(2 * j * xi_p) * np.cosh(2 * j * eta_p)
            eta += a * np.cos(2 * j * xi_p) * np.sinh(2 * j * eta_p)
        return self.x0 + self._ka * eta, self.y0 + self._ka * xi

    def inverse(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """Latitudes and longitudes [deg] of projected points ``(x, y)`` [m]."""
        xi = (np.asarray(y, float) - self.y0) / self._ka
        eta = (np.asarray(x, float) - self.x0) / self._ka
        xi_p, eta_p = xi.copy(), eta.copy()
        for j, b in enumerate(self._beta, start=1):
            xi_p -= b * np.sin(2 * j * xi) * np.cosh(2 * j * eta)
            eta_p -= b * np.cos(2 * j * xi) * np.sinh(2 * j * eta)
        chi = np.arcsin(np.sin(xi_p) / np.cosh(eta_p))
        lam = np.arctan2(np.sinh(eta_p), np.cos(xi_p))
        return np.degrees(self._latitude(chi)), self.lon0 + np.degrees(lam)

    def _latitude(self, chi: np.ndarray) -> np.ndarray:
        """Geodetic latitude [rad] from conformal latitude ``chi`` [rad] (Newton iteration on
        the isometric latitude, converged to 1e-15 rad)."""
        e, e2 = self._e, self._e**2
        target = np.arctanh(np.clip(np.sin(chi), -1 + 1e-16, 1 - 1e-16))
        phi = chi.copy()
        for _ in range(8):
            s = np.sin(phi)
            psi = np.arctanh(s) - e * np.arctanh(e * s)
            dpsi = (1 - e2) / ((1 - e2 * s * s) * np.maximum(np.cos(phi), 1e-300))
            phi = phi - (psi - target) / dpsi
        return phi


class LocalProjection:
    """Local metric frame around an origin: ``x`` east, ``y`` north [m], ``(0, 0)`` at the
    origin, transverse Mercator with the central meridian through the origin and scale 1.

    Parameters
    ----------
    origin : GeoOrigin or (lat, lon)
        [deg].
    """

    def __init__(self, origin: GeoOrigin | tuple[float, float]) -> None:
        self.origin = check_origin(origin)
        self._tm = TransverseMercator(self.origin.lon)
        self._y0 = float(self._tm.forward(self.origin.lat, self.origin.lon)[1])

    def forward(self, lat: Any, lon: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` [m] of latitudes and longitudes [deg]."""
        x, y = self._tm.forward(lat, lon)
        return x, y - self._y0

    def inverse(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """Latitudes and longitudes [deg] of local points ``(x, y)`` [m]."""
        return self._tm.inverse(x, np.asarray(y, float) + self._y0)


def utm_projector(origin: GeoOrigin | tuple[float, float]) -> Any:
    """lanelet2's ``UtmProjector`` for an origin (validated for the UTM grid).

    Raises
    ------
    MissingExtraError
        lanelet2 is not installed.
    MapError
        Origin out of range.
    """
    o = check_origin(origin, utm=True)
    lanelet2 = require_lanelet2()
    return lanelet2.projection.UtmProjector(lanelet2.io.Origin(o.lat, o.lon))


def parse_proj_string(text: str) -> dict[str, str]:
    """The ``+key=value`` parameters of a PROJ string (``+proj=utm +zone=32`` gives
    ``{"proj": "utm", "zone": "32"}``; flags without a value map to ``""``)."""
    out = {}
    for token in text.split():
        token = token.lstrip("+")
        key, _, value = token.partition("=")
        if key:
            out[key.lower()] = value
    return out
