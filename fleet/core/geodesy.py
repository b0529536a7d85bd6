"""Geodetic positions and headings in fleet's planar frame: east-north-up around a shared origin.

A MAVLink autopilot reports where it is as latitude, longitude and altitude (WGS-84) and which way it points as
a yaw in its NED frame (clockwise from north). fleet works in a planar frame whose x axis points east and y
north, with headings counterclockwise from east. Every MAVLink vehicle of a run is placed in that frame around
one origin, so that their poses are comparable (each autopilot's own local frame starts at its own EKF origin).

The conversion goes through Earth-centred coordinates (exact on the ellipsoid, not a flat-earth approximation).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

WGS84_A = 6378137.0  # m, semi-major axis
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared


def check_origin(origin: tuple[float, float, float]) -> tuple[float, float, float]:
    """Return `origin` ``(lat deg, lon deg, alt m)`` if it is a place on Earth, else raise ValueError."""
    lat, lon, alt = (float(value) for value in origin)
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)):
        raise ValueError(f"origin must be finite, got {origin}")
    if not -90.0 < lat < 90.0 or not -180.0 <= lon <= 180.0:
        raise ValueError(f"origin latitude must be within (-90, 90) and longitude within [-180, 180] degrees, got {lat}, {lon}")
    return lat, lon, alt


def _ecef(lat_deg: Array | np.float64, lon_deg: Array | np.float64, alt_m: Array | np.float64) -> Array:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    radius = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.stack([(radius + alt_m) * np.cos(lat) * np.cos(lon), (radius + alt_m) * np.cos(lat) * np.sin(lon),
                     (radius * (1.0 - WGS84_E2) + alt_m) * np.sin(lat)], axis=-1)


def _rotation(origin: tuple[float, float, float]) -> Array:
    """Rows: the east, north and up unit vectors at `origin`, in Earth-centred axes, shape (3, 3)."""
    lat, lon = math.radians(origin[0]), math.radians(origin[1])
    return np.array([[-math.sin(lon), math.cos(lon), 0.0],
                     [-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)],
                     [math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)]])


def enu_from_geodetic(lat_deg: float | Array, lon_deg: float | Array, alt_m: float | Array,
                      origin: tuple[float, float, float]) -> Array:
    """East, north and up of geodetic positions around `origin`.

    Parameters
    ----------
    lat_deg, lon_deg, alt_m : float or array, shape (n,)
        WGS-84 latitude and longitude (degrees) and height (m).
    origin : tuple of float
        ``(lat deg, lon deg, alt m)`` of the frame's origin.

    Returns
    -------
    ndarray, shape (3,) or (n, 3)
        ``(east, north, up)``, m.
    """
    origin = check_origin(origin)
    points = _ecef(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float), np.asarray(alt_m, dtype=float))
    centre = _ecef(np.float64(origin[0]), np.float64(origin[1]), np.float64(origin[2]))
    return np.asarray((points - centre) @ _rotation(origin).T)


def geodetic_from_enu(east: float, north: float, up: float, origin: tuple[float, float, float]) -> tuple[float, float, float]:
    """The geodetic position ``(lat deg, lon deg, alt m)`` at ``(east, north, up)`` m around `origin` (the inverse
    of :func:`enu_from_geodetic`, to well under a millimetre within tens of kilometres)."""
    origin = check_origin(origin)
    centre = _ecef(np.float64(origin[0]), np.float64(origin[1]), np.float64(origin[2]))
    x, y, z = centre + np.array([east, north, up], dtype=float) @ _rotation(origin)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    lat = math.atan2(z, p * (1.0 - WGS84_E2))
    for _ in range(8):  # fixed point on the latitude: converges to 1e-12 rad in a few rounds near the surface
        radius = WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
        alt = p / math.cos(lat) - radius
        lat = math.atan2(z, p * (1.0 - WGS84_E2 * radius / (radius + alt)))
    radius = WGS84_A / math.sqrt(1.0 - WGS84_E2 * math.sin(lat) ** 2)
    return math.degrees(lat), math.degrees(lon), p / math.cos(lat) - radius


def heading_from_yaw(yaw_ned: float) -> float:
    """fleet's heading (rad, counterclockwise from east, in (-pi, pi]) of a NED yaw (rad, clockwise from north)."""
    heading = math.pi / 2.0 - yaw_ned
    return math.atan2(math.sin(heading), math.cos(heading))


def yaw_from_heading(heading: float) -> float:
    """The NED yaw (rad, clockwise from north, in (-pi, pi]) of fleet's heading (rad, counterclockwise from east)."""
    return heading_from_yaw(heading)  # the map is its own inverse
