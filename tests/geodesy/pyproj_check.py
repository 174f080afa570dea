"""PROJ's azimuthal equidistant projection on PX4's sphere, the independent check of src/geo.rs.

Run by tests/geodesy.rs (`pyproj_agrees_to_a_millimetre`). Each input line is
`lat0 lon0 east north lat lon`: an origin, a local point (m) and a geodetic point (deg). Each output
line is `lat lon east north`: PROJ's inverse of the local point and its forward of the geodetic
one, printed with repr so the floats reach Rust exactly.
"""
import sys

from pyproj import Proj

projections = {}
for line in sys.stdin:
    if not line.strip():
        continue
    lat0, lon0, east, north, lat, lon = map(float, line.split())
    key = (lat0, lon0)
    if key not in projections:
        projections[key] = Proj(
            f"+proj=aeqd +lat_0={lat0!r} +lon_0={lon0!r} +R=6371000 +units=m +no_defs"
        )
    p = projections[key]
    lon_i, lat_i = p(east, north, inverse=True)
    east_f, north_f = p(lon, lat)
    print(repr(lat_i), repr(lon_i), repr(east_f), repr(north_f))
