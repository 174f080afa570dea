//! The one geodesy: local ENU metres ↔ WGS84 latitude/longitude/altitude through the mission's
//! [`GeoOrigin`], used by every path that speaks lat/lon — `.plan`/WPL import and export,
//! mission items, HOME_POSITION, GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN and DO_REPOSITION.
//!
//! # Convention: PX4's
//! The azimuthal-equidistant projection of a sphere of radius [`EARTH_RADIUS`] = 6 371 000 m
//! about the origin (PX4 `src/lib/geo/geo.cpp`, `MapProjection::project`/`reproject`,
//! `CONSTANTS_RADIUS_OF_EARTH`); the altitude is `origin.alt + up`, with no curvature term.
//! Why this one: quadpilot is the PX4-like vehicle a GCS talks to, and PX4 vehicles report
//! GLOBAL_POSITION_INT and read mission items through exactly this projection, so the same
//! `.plan` flown on PX4 SITL and on quadpilot lands on the same local points, and the GCS map
//! shows the same thing. (An exact WGS84 ENU through ECEF, what surveying tools use, would put a
//! waypoint at constant AMSL 10 km away 7.8 m below the local horizontal plane: true geometry,
//! but not what a GCS user flying "at 50 m" means, and not what PX4 does.) The projection is
//! tested against PROJ's `+proj=aeqd +R=6371000` (`tests/geodesy.rs`).
//!
//! The formulas are PX4's, written with `atan2`/`hypot` instead of its clamped `acos`/`asin`:
//! the same projection, well-conditioned everywhere. In f64 neither form loses anything that
//! matters — measured over ±10 km up to ±85° latitude (`tests/geodesy.rs`), PX4's round-trips to
//! 1.4e-8 m (its `asin` near the poles), this one to 3.1e-9 m, and the two agree to 1e-8 m; what
//! costs PX4 precision is its f32 x/y (0.5 mm at 10 km), which quadpilot does not use. Longitudes
//! come out in [-180, 180), so an origin next to the antimeridian works on both sides of it.
//! Through MAVLink's degE7 integers a point comes back within [`e7_error_bound`] (at most 7.9 mm).
//! Against an exact WGS84 ENU the sphere's scale differs by up to 0.6 % of the distance (6 cm
//! over a 10 m map): that is the price of showing what PX4 shows.

use nalgebra::Vector3;
use serde::Deserialize;

/// The sphere PX4 projects on (`CONSTANTS_RADIUS_OF_EARTH`), metres.
pub const EARTH_RADIUS: f64 = 6_371_000.0;

/// A geodetic origin for the local ENU frame (for GCSs that plan in lat/lon): degrees, degrees,
/// metres AMSL. Mission files give it as `"origin": {"lat", "lon", "alt"}`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoOrigin {
    pub lat: f64,
    pub lon: f64,
    pub alt: f64,
}

impl Default for GeoOrigin {
    /// Fallback origin when a mission names none: the University of Pennsylvania's Singh Center
    /// (where the course's lab flew), 0 m above the ellipsoid. Documented in README.
    fn default() -> Self {
        GeoOrigin {
            lat: 39.952_02,
            lon: -75.190_41,
            alt: 0.0,
        }
    }
}

/// A geodetic position: degrees, degrees, metres AMSL (MAVLink's `alt`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatLonAlt {
    pub lat: f64,
    pub lon: f64,
    pub alt: f64,
}

impl LatLonAlt {
    /// The position as MAVLink's degE7 integers carry it (latitude and longitude rounded to
    /// 1e-7°; altitude unchanged).
    pub fn through_e7(&self) -> LatLonAlt {
        LatLonAlt {
            lat: from_e7(to_e7(self.lat)),
            lon: from_e7(to_e7(wrap_lon(self.lon))),
            alt: self.alt,
        }
    }
}

/// A longitude in [-180, 180).
pub fn wrap_lon(deg: f64) -> f64 {
    if (-180.0..180.0).contains(&deg) {
        return deg;
    }
    let r = (deg + 180.0).rem_euclid(360.0);
    // rem_euclid of a tiny negative number can round up to 360 itself.
    (if r >= 360.0 { r - 360.0 } else { r }) - 180.0
}

/// ENU metres relative to the origin → geodetic (PX4's `reproject`, `x` north = ENU y).
pub fn enu_to_global(origin: &GeoOrigin, enu: &Vector3<f64>) -> LatLonAlt {
    let (north, east) = (enu.y / EARTH_RADIUS, enu.x / EARTH_RADIUS);
    let alt = origin.alt + enu.z;
    if north == 0.0 && east == 0.0 {
        return LatLonAlt {
            lat: origin.lat,
            lon: wrap_lon(origin.lon),
            alt,
        };
    }
    let c = north.hypot(east); // angular distance from the origin, rad
    let sinc = c.sin() / c;
    let (sin0, cos0) = origin.lat.to_radians().sin_cos();
    // The point's unit vector: along the earth's axis, towards the origin's meridian in the
    // equatorial plane, and east of it.
    let axial = c.cos() * sin0 + north * sinc * cos0;
    let meridian = c.cos() * cos0 - north * sinc * sin0;
    let eastward = east * sinc;
    LatLonAlt {
        lat: axial.atan2(meridian.hypot(eastward)).to_degrees(),
        lon: wrap_lon(origin.lon + eastward.atan2(meridian).to_degrees()),
        alt,
    }
}

/// Geodetic → ENU metres relative to the origin (PX4's `project`).
pub fn global_to_enu(origin: &GeoOrigin, global: &LatLonAlt) -> Vector3<f64> {
    let (sin0, cos0) = origin.lat.to_radians().sin_cos();
    let (sin1, cos1) = global.lat.to_radians().sin_cos();
    let dlon = wrap_lon(global.lon - origin.lon).to_radians();
    let half = (dlon / 2.0).sin();
    // PX4's cos0·sin1 − sin0·cos1·cos(dlon), without the cancellation of two near-equal terms.
    let north = (global.lat - origin.lat).to_radians().sin() + 2.0 * sin0 * cos1 * half * half;
    let east = cos1 * dlon.sin();
    let cos_c = sin0 * sin1 + cos0 * cos1 * dlon.cos();
    let sin_c = north.hypot(east);
    let c = sin_c.atan2(cos_c);
    // c / sin(c), → 1 at the origin.
    let k = if sin_c > 0.0 { c / sin_c } else { 1.0 };
    Vector3::new(
        k * east * EARTH_RADIUS,
        k * north * EARTH_RADIUS,
        global.alt - origin.alt,
    )
}

/// Degrees → MAVLink degE7 (saturating).
pub fn to_e7(deg: f64) -> i32 {
    (deg * 1e7).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// MAVLink degE7 → degrees.
pub fn from_e7(v: i32) -> f64 {
    v as f64 / 1e7
}

/// How far (horizontally, m) rounding to degE7 can move a point at latitude `lat`: half a step
/// of 1e-7° in latitude and in longitude, `R·(π/180)·0.5e-7·√(1 + cos² lat)` — 5.6 mm north-south,
/// 5.6 mm·cos(lat) east-west, 7.9 mm at most (at the equator) — with 1e-5 of it to spare for
/// the projection's own distortion of such a small step (4e-7 of it at 10 km from the origin)
/// and rounding.
pub fn e7_error_bound(lat: f64) -> f64 {
    let half_step = 0.5e-7_f64.to_radians() * EARTH_RADIUS;
    half_step * (1.0 + lat.to_radians().cos().powi(2)).sqrt() * (1.0 + 1e-5)
}
