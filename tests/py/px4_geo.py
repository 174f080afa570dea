"""Lat/lon ↔ local ENU as the vehicle converts them: PX4's azimuthal-equidistant projection of
a 6 371 000 m sphere about the origin (src/geo.rs), here through PROJ (pyproj, in the test venv),
an implementation independent of the one under test. Shared by the pymavlink and MAVSDK scripts.
"""
from pyproj import Proj

EARTH_RADIUS = 6371000.0
# MAVLink's degE7 integers put a point within this of where it was (src/geo.rs e7_error_bound:
# half a 1e-7° step in latitude and in longitude; at most 7.9 mm).
E7_ERROR_M = 0.008

_PROJ = {}


def _proj(origin):
    key = (origin[0], origin[1])
    if key not in _PROJ:
        _PROJ[key] = Proj(proj="aeqd", lat_0=origin[0], lon_0=origin[1], R=EARTH_RADIUS,
                          units="m")
    return _PROJ[key]


def enu_to_global(origin, e, n):
    """(lat, lon) in degrees of the local point (east, north) in metres about `origin`
    (lat, lon[, alt])."""
    lon, lat = _proj(origin)(e, n, inverse=True)
    return lat, lon


def global_to_enu(origin, lat, lon):
    """(east, north) in metres of (lat, lon) about `origin` (lat, lon[, alt])."""
    return _proj(origin)(lon, lat)
