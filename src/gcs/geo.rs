//! Local ENU ↔ WGS84 through the mission's [`GeoOrigin`], on a flat-earth tangent plane.
//!
//! Why it exists: GCSs that plan in lat/lon (QGroundControl, MAVSDK missions, GLOBAL_POSITION_INT,
//! HOME_POSITION) need the map's metres as degrees and back. Over a lab-sized map the tangent
//! plane with the WGS84 radii of curvature at the origin is accurate to well under a millimetre
//! (the error grows with the square of the distance: ~1 mm at 1 km). The mapping is linear, so
//! the round trip is exact up to floating point.

use crate::mission::GeoOrigin;
use nalgebra::Vector3;

/// WGS84 semi-major axis, m.
const A: f64 = 6_378_137.0;
/// WGS84 first eccentricity squared.
const E2: f64 = 6.694_379_990_14e-3;

/// A geodetic position: degrees, degrees, metres above the ellipsoid (MSL in MAVLink terms).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatLonAlt {
    pub lat: f64,
    pub lon: f64,
    pub alt: f64,
}

/// Metres per radian of latitude (meridian radius M) and of longitude (N cos φ) at `lat_deg`.
fn radii(lat_deg: f64) -> (f64, f64) {
    let phi = lat_deg.to_radians();
    let s = phi.sin();
    let w = (1.0 - E2 * s * s).sqrt();
    let m = A * (1.0 - E2) / (w * w * w);
    let n = A / w;
    (m, n * phi.cos())
}

/// ENU metres (relative to the origin) → geodetic.
pub fn enu_to_global(origin: &GeoOrigin, p: &Vector3<f64>) -> LatLonAlt {
    let (m, nc) = radii(origin.lat);
    LatLonAlt {
        lat: origin.lat + (p.y / m).to_degrees(),
        lon: origin.lon + (p.x / nc).to_degrees(),
        alt: origin.alt + p.z,
    }
}

/// Geodetic → ENU metres relative to the origin.
pub fn global_to_enu(origin: &GeoOrigin, g: &LatLonAlt) -> Vector3<f64> {
    let (m, nc) = radii(origin.lat);
    Vector3::new(
        (g.lon - origin.lon).to_radians() * nc,
        (g.lat - origin.lat).to_radians() * m,
        g.alt - origin.alt,
    )
}

/// Degrees → MAVLink degE7.
pub fn to_e7(deg: f64) -> i32 {
    (deg * 1e7).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// MAVLink degE7 → degrees.
pub fn from_e7(v: i32) -> f64 {
    v as f64 * 1e-7
}

#[cfg(test)]
mod tests {
    use super::*;

    fn origin() -> GeoOrigin {
        GeoOrigin::default()
    }

    #[test]
    fn origin_maps_to_origin() {
        let o = origin();
        let g = enu_to_global(&o, &Vector3::zeros());
        assert_eq!((g.lat, g.lon, g.alt), (o.lat, o.lon, o.alt));
    }

    #[test]
    fn round_trip_is_exact_to_the_micrometre() {
        for o in [
            origin(),
            GeoOrigin {
                lat: -33.9,
                lon: 151.2,
                alt: 40.0,
            },
            GeoOrigin {
                lat: 64.1,
                lon: -21.9,
                alt: -5.0,
            },
        ] {
            for p in [
                Vector3::new(1.0, 2.0, 3.0),
                Vector3::new(-250.0, 10.5, 0.1),
                Vector3::new(0.0, -999.0, 12.0),
            ] {
                let back = global_to_enu(&o, &enu_to_global(&o, &p));
                assert!((back - p).norm() < 1e-6, "{o:?} {p} → {back}");
            }
        }
    }

    #[test]
    fn axes_point_the_right_way() {
        let o = origin();
        let north = enu_to_global(&o, &Vector3::new(0.0, 100.0, 0.0));
        assert!(north.lat > o.lat && (north.lon - o.lon).abs() < 1e-15);
        let east = enu_to_global(&o, &Vector3::new(100.0, 0.0, 0.0));
        assert!(east.lon > o.lon && (east.lat - o.lat).abs() < 1e-15);
        // ~111 km per degree of latitude.
        let one_deg = global_to_enu(
            &o,
            &LatLonAlt {
                lat: o.lat + 1e-3,
                lon: o.lon,
                alt: o.alt,
            },
        );
        assert!((one_deg.y - 111.0).abs() < 0.3, "{}", one_deg.y);
    }

    #[test]
    fn e7_resolution_is_about_a_centimetre() {
        let o = origin();
        let p = Vector3::new(3.21, -4.56, 1.0);
        let g = enu_to_global(&o, &p);
        let q = global_to_enu(
            &o,
            &LatLonAlt {
                lat: from_e7(to_e7(g.lat)),
                lon: from_e7(to_e7(g.lon)),
                alt: g.alt,
            },
        );
        assert!((q - p).norm() < 0.015, "{}", (q - p).norm());
    }
}
