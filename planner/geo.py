"""Geodesy of a roadmap: WGS84 latitude/longitude <-> the roadmap's local ENU frame.

The roadmap frame is the local east-north-up tangent frame at the roadmap origin
``(lat0, lon0, alt0)`` (alt0 metres AMSL, used as the WGS84 ellipsoidal height; both the origin
and the nodes use the same datum, so the offset cancels). Node altitudes ``alt`` are metres above
the origin, i.e. a node is at geodetic height ``alt0 + alt``. East and north are the pymap3d
ENU coordinates of that point; *up* is taken to be ``alt`` itself (the roadmap's flat-earth
convention: edge lengths and stage spacing are measured in ``(east, north, alt)``).

All functions are vectorized over numpy arrays (pymap3d under the hood).
"""

from __future__ import annotations

import numpy as np

from ._lazy import LazyModule

#: imported at the first conversion (~40 ms of start-up that a plan in ENU metres may not need)
pymap3d = LazyModule("pymap3d")

__all__ = ["geodetic_to_local", "local_to_geodetic", "radii_of_curvature"]

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


def radii_of_curvature(lat0: float) -> tuple[float, float]:
    """Meridional (M) and prime-vertical (N) radii of curvature of WGS84 at ``lat0`` degrees.

    Parameters
    ----------
    lat0 : float
        Geodetic latitude in degrees.

    Returns
    -------
    (M, N) : tuple of float
        Metres; the surface drops below the tangent plane by ``north^2/(2M) + east^2/(2N)``.
    """
    s2 = np.sin(np.radians(lat0)) ** 2
    w = 1.0 - _WGS84_E2 * s2
    return float(_WGS84_A * (1.0 - _WGS84_E2) / w**1.5), float(_WGS84_A / np.sqrt(w))


def geodetic_to_local(lat, lon, alt, origin) -> tuple[np.ndarray, np.ndarray]:
    """East/north metres of points given by latitude, longitude and altitude above the origin.

    Parameters
    ----------
    lat, lon : array_like
        WGS84 degrees.
    alt : array_like
        Metres above the origin altitude.
    origin : (lat0, lon0, alt0)
        Roadmap origin, degrees and metres AMSL.

    Returns
    -------
    east, north : ndarray
        Local ENU coordinates in metres (pymap3d ``geodetic2enu``).
    """
    lat0, lon0, alt0 = (float(v) for v in origin)
    h = np.asarray(alt, dtype=float) + alt0
    e, n, _ = pymap3d.geodetic2enu(np.asarray(lat, float), np.asarray(lon, float), h, lat0, lon0, alt0)
    return np.asarray(e, float), np.asarray(n, float)


def local_to_geodetic(east, north, alt, origin) -> tuple[np.ndarray, np.ndarray]:
    """Latitude/longitude of points given by local east/north metres and altitude above the origin.

    The point returned is at geodetic height ``alt0 + alt`` and maps back to ``(east, north)``
    under :func:`geodetic_to_local` (to millimetres at 50 km from the origin): the ENU up
    coordinate used for the conversion is lowered by the earth's curvature drop
    ``north^2 / (2 (M + alt0)) + east^2 / (2 (N + alt0))`` (radii of curvature at the origin).

    Parameters
    ----------
    east, north : array_like
        Local ENU metres.
    alt : array_like
        Metres above the origin altitude.
    origin : (lat0, lon0, alt0)
        Roadmap origin, degrees and metres AMSL.

    Returns
    -------
    lat, lon : ndarray
        WGS84 degrees (pymap3d ``enu2geodetic``).
    """
    lat0, lon0, alt0 = (float(v) for v in origin)
    e = np.asarray(east, dtype=float)
    n = np.asarray(north, dtype=float)
    m_rad, n_rad = radii_of_curvature(lat0)
    u = np.asarray(alt, dtype=float) - (n * n / (2.0 * (m_rad + alt0)) + e * e / (2.0 * (n_rad + alt0)))
    lat, lon, _ = pymap3d.enu2geodetic(e, n, u, lat0, lon0, alt0)
    return np.asarray(lat, float), np.asarray(lon, float)
