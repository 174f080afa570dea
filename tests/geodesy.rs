//! The one geodesy (`quadpilot::geo`): PX4's azimuthal-equidistant projection on a 6 371 km
//! sphere. Checked four ways:
//! - against PX4's own formulas (geo.cpp's `project`/`reproject`, transcribed literally below);
//! - by property tests: local → global → local and global → local → global within 1 mm over
//!   ±10 km, at origin altitudes −400…9000 m, latitudes up to ±85° and longitudes near ±180°,
//!   and through MAVLink's degE7 integers within [`e7_error_bound`];
//! - against an independent implementation of the same convention, PROJ's
//!   `+proj=aeqd +R=6371000` through pyproj (`tests/geodesy/pyproj_check.py`, the Python from
//!   `QUADPILOT_PYTHON` or `.venv` as the interop tests find it: without pyproj the test FAILS
//!   and says to run `scripts/test.sh`);
//! - end to end, for the bug it fixes: an exported `.plan` re-imported, and the same lat/lon
//!   uploaded as `MISSION_ITEM_INT` through `mission_items`, land on the same local points.

// The `_INT` frame names are what GCSs send.
#![allow(deprecated)]

mod interop;

use mavlink::dialects::common::MavCmd;
use nalgebra::Vector3;
use proptest::prelude::*;
use quadpilot::commander::NavItem;
use quadpilot::gcs::mission_items::{self, ItemContext};
use quadpilot::gcs::mission_service::MissionItem;
use quadpilot::geo::{
    e7_error_bound, enu_to_global, from_e7, global_to_enu, to_e7, wrap_lon, GeoOrigin, LatLonAlt,
    EARTH_RADIUS,
};
use quadpilot::plan_formats::{self, ExportOptions};
use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

fn origin(lat: f64, lon: f64, alt: f64) -> GeoOrigin {
    GeoOrigin { lat, lon, alt }
}

/// The horizontal distance between two nearby geodetic points on the sphere, m.
fn apart(a: &LatLonAlt, b: &LatLonAlt) -> f64 {
    let north = (a.lat - b.lat).to_radians() * EARTH_RADIUS;
    let east = wrap_lon(a.lon - b.lon).to_radians() * EARTH_RADIUS * a.lat.to_radians().cos();
    north.hypot(east)
}

fn horizontal(v: &Vector3<f64>) -> f64 {
    v.x.hypot(v.y)
}

/// Origins across the globe: PX4 SITL's default home at 488 m, the altitude extremes, ±85°, and
/// both sides of the antimeridian.
fn origins() -> Vec<GeoOrigin> {
    vec![
        GeoOrigin::default(),
        origin(0.0, 0.0, 0.0),
        origin(47.397_742, 8.545_594, 488.0),
        origin(-33.86, 151.21, 40.0),
        origin(85.0, -21.9, 9000.0),
        origin(-85.0, 179.999, -400.0),
        origin(10.0, -179.999_9, 0.0),
        origin(-60.0, -180.0, 120.0),
        origin(64.13, 179.999, 15.0),
        origin(39.95, 180.0, 0.0),
    ]
}

/// Points from 0 to 10 km from the origin, in eight directions.
fn points() -> Vec<Vector3<f64>> {
    let mut v = vec![Vector3::zeros(), Vector3::new(0.001, 0.0, 0.0)];
    for d in [0.5, 7.0, 120.0, 2_500.0, 10_000.0] {
        for k in 0..8 {
            let az = k as f64 * std::f64::consts::FRAC_PI_4 + 0.1;
            v.push(Vector3::new(d * az.cos(), d * az.sin(), 0.3 * k as f64));
        }
    }
    v
}

// ---------------------------------------------------------------------------------------------
// PX4's formulas
// ---------------------------------------------------------------------------------------------

/// PX4's `MapProjection::project` (src/lib/geo/geo.cpp), literally, in f64: (north, east).
fn px4_project(o: &GeoOrigin, lat: f64, lon: f64) -> (f64, f64) {
    let (ref_lat, ref_lon) = (o.lat.to_radians(), o.lon.to_radians());
    let (lat_rad, lon_rad) = (lat.to_radians(), lon.to_radians());
    let (sin_lat, cos_lat) = lat_rad.sin_cos();
    let cos_d_lon = (lon_rad - ref_lon).cos();
    let arg = (ref_lat.sin() * sin_lat + ref_lat.cos() * cos_lat * cos_d_lon).clamp(-1.0, 1.0);
    let c = arg.acos();
    let k = if c.abs() > 0.0 { c / c.sin() } else { 1.0 };
    (
        k * (ref_lat.cos() * sin_lat - ref_lat.sin() * cos_lat * cos_d_lon) * EARTH_RADIUS,
        k * cos_lat * (lon_rad - ref_lon).sin() * EARTH_RADIUS,
    )
}

/// PX4's `MapProjection::reproject`, literally, in f64: (lat, lon).
fn px4_reproject(o: &GeoOrigin, x: f64, y: f64) -> (f64, f64) {
    let (ref_lat, ref_lon) = (o.lat.to_radians(), o.lon.to_radians());
    let (x_rad, y_rad) = (x / EARTH_RADIUS, y / EARTH_RADIUS);
    let c = (x_rad * x_rad + y_rad * y_rad).sqrt();
    if c.abs() == 0.0 {
        return (o.lat, o.lon);
    }
    let (sin_c, cos_c) = c.sin_cos();
    let arg = (cos_c * ref_lat.sin() + (x_rad * sin_c * ref_lat.cos()) / c).clamp(-1.0, 1.0);
    let lat_rad = arg.asin();
    let lon_rad =
        ref_lon + (y_rad * sin_c).atan2(c * ref_lat.cos() * cos_c - x_rad * ref_lat.sin() * sin_c);
    (lat_rad.to_degrees(), lon_rad.to_degrees())
}

#[test]
fn it_is_px4s_projection() {
    let (mut worst_fwd, mut worst_inv) = (0.0f64, 0.0f64);
    for o in origins() {
        for p in points() {
            let global = enu_to_global(&o, &p);
            let (lat, lon) = px4_reproject(&o, p.y, p.x);
            let theirs = LatLonAlt {
                lat,
                lon,
                alt: global.alt,
            };
            worst_inv = worst_inv.max(apart(&global, &theirs));
            let (n, e) = px4_project(&o, global.lat, global.lon);
            let ours = global_to_enu(&o, &global);
            worst_fwd = worst_fwd.max((ours.y - n).hypot(ours.x - e));
            assert_eq!(global.alt, o.alt + p.z);
            assert!((ours.z - p.z).abs() < 1e-9);
        }
    }
    println!("vs PX4's formulas: reproject {worst_inv:.2e} m, project {worst_fwd:.2e} m");
    // Agreement to PX4's own f64 rounding (its asin near ±85° dominates).
    assert!(worst_inv < 1e-7, "reproject differs by {worst_inv} m");
    assert!(worst_fwd < 1e-7, "project differs by {worst_fwd} m");
}

/// PX4's formulas round-trip too, only less well near the poles: measured, for the module doc.
#[test]
fn round_trip_errors_ours_and_px4s() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let (mut ours, mut px4) = (0.0f64, 0.0f64);
    for _ in 0..100_000 {
        let o = origin(rng.range(-85.0, 85.0), rng.range(-180.0, 180.0), 0.0);
        let d = 10f64.powf(rng.range(-3.0, 4.0));
        let az = rng.range(0.0, std::f64::consts::TAU);
        let p = Vector3::new(d * az.sin(), d * az.cos(), 0.0);
        ours = ours.max(horizontal(&(global_to_enu(&o, &enu_to_global(&o, &p)) - p)));
        let (lat, lon) = px4_reproject(&o, p.y, p.x);
        let (n, e) = px4_project(&o, lat, lon);
        px4 = px4.max((n - p.y).hypot(e - p.x));
    }
    println!("round trip over ±10 km, |lat| ≤ 85°: ours {ours:.2e} m, PX4's form {px4:.2e} m");
    assert!(ours < 1e-8, "{ours}");
    assert!(px4 < 1e-6, "{px4}");
}

/// xorshift64*: a deterministic sample without a dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

// ---------------------------------------------------------------------------------------------
// Fixed cases
// ---------------------------------------------------------------------------------------------

#[test]
fn origin_maps_to_origin_and_axes_are_enu() {
    for o in origins() {
        let global = enu_to_global(&o, &Vector3::zeros());
        assert_eq!(
            (global.lat, global.lon, global.alt),
            (o.lat, wrap_lon(o.lon), o.alt)
        );
        assert_eq!(global_to_enu(&o, &global), Vector3::zeros());
        let north = enu_to_global(&o, &Vector3::new(0.0, 100.0, 0.0));
        assert!(north.lat > o.lat, "{o:?}");
        let east = global_to_enu(&o, &enu_to_global(&o, &Vector3::new(100.0, 0.0, 0.0)));
        assert!((east - Vector3::new(100.0, 0.0, 0.0)).norm() < 1e-8);
    }
    // 1e-3° of latitude is R·π/180·1e-3 = 111.19 m on the sphere.
    let o = GeoOrigin::default();
    let one = global_to_enu(
        &o,
        &LatLonAlt {
            lat: o.lat + 1e-3,
            lon: o.lon,
            alt: o.alt,
        },
    );
    assert!((one.y - 111.194_93).abs() < 1e-4, "{}", one.y);
    assert!(one.x.abs() < 1e-9);
}

/// plan_formats' round trip before the one geodesy: the same origins, grid and tolerance.
#[test]
fn enu_geodetic_round_trip() {
    let grid = |span: f64| {
        let mut v = Vec::new();
        for i in -2..=2 {
            for j in -2..=2 {
                for k in 0..=2 {
                    v.push(Vector3::new(
                        i as f64 * span / 2.0 + 0.123,
                        j as f64 * span / 2.0 - 0.456,
                        k as f64 * span / 10.0,
                    ));
                }
            }
        }
        v
    };
    for o in [
        GeoOrigin::default(),
        origin(0.0, 0.0, 0.0),
        origin(-33.86, 151.21, 40.0),
        origin(64.13, -21.9, 15.0),
        origin(47.397, 8.545, 488.0),
        origin(10.0, 179.9999, 0.0),
    ] {
        for p in grid(200.0) {
            let back = global_to_enu(&o, &enu_to_global(&o, &p));
            assert!((back - p).norm() < 1e-8, "{o:?} {p} → {back}");
        }
    }
}

/// plan_formats' direction checks, as they were.
#[test]
fn directions_are_enu() {
    let o = GeoOrigin::default();
    let global = enu_to_global(&o, &Vector3::new(0.0, 111.0, 2.0));
    assert!(
        global.lat > o.lat && (global.lat - o.lat - 0.001).abs() < 1e-5,
        "{}",
        global.lat
    );
    assert!((global.lon - o.lon).abs() < 1e-12);
    assert_eq!(global.alt, o.alt + 2.0);
    let global = enu_to_global(&o, &Vector3::new(10.0, 0.0, 0.0));
    assert!(global.lon > o.lon, "east is +lon");
    // Across the antimeridian, the short way round.
    let o = origin(0.0, 179.99999, 0.0);
    let back = global_to_enu(&o, &enu_to_global(&o, &Vector3::new(5.0, 0.0, 0.0)));
    assert!((back.x - 5.0).abs() < 1e-6, "{back}");
}

#[test]
fn longitudes_wrap_into_minus_180_to_180() {
    assert_eq!(wrap_lon(180.0), -180.0);
    assert_eq!(wrap_lon(-180.0), -180.0);
    assert_eq!(wrap_lon(179.5), 179.5);
    assert_eq!(wrap_lon(190.0), -170.0);
    assert_eq!(wrap_lon(-190.0), 170.0);
    assert_eq!(wrap_lon(540.0), -180.0);
    assert!((-180.0..180.0).contains(&wrap_lon(-180.0 - 1e-14)));
    // East of an origin at 179.9999° is beyond the antimeridian.
    let o = origin(0.0, 179.999_9, 0.0);
    let global = enu_to_global(&o, &Vector3::new(50.0, 0.0, 0.0));
    assert!(
        global.lon < -179.999 && global.lon >= -180.0,
        "{}",
        global.lon
    );
    assert!((global_to_enu(&o, &global).x - 50.0).abs() < 1e-8);
    // And the same place written as +180.0004° is the same point.
    let same = LatLonAlt {
        lon: global.lon + 360.0,
        ..global
    };
    assert!((global_to_enu(&o, &same).x - 50.0).abs() < 1e-6);
}

#[test]
fn e7_helpers_and_bound() {
    assert_eq!(to_e7(39.952_02), 399_520_200);
    assert!((from_e7(-751_904_100) + 75.190_41).abs() < 1e-12);
    assert_eq!(to_e7(1e9), i32::MAX);
    assert_eq!(to_e7(-1e9), i32::MIN);
    assert!((e7_error_bound(0.0) - 0.007_862).abs() < 1e-5);
    assert!((e7_error_bound(90.0) - 0.005_560).abs() < 1e-5);
    // Quantising a point moves it by at most the bound; the worst case is half a step in both.
    let global = LatLonAlt {
        lat: 0.000_000_05,
        lon: 0.000_000_05,
        alt: 0.0,
    };
    let moved = apart(&global, &global.through_e7());
    assert!(moved <= e7_error_bound(0.0) && moved > 0.99 * e7_error_bound(0.0));
}

// ---------------------------------------------------------------------------------------------
// Property tests
// ---------------------------------------------------------------------------------------------

/// Longitudes anywhere, but a third of them within 0.01° of the antimeridian on either side.
fn longitude() -> impl Strategy<Value = f64> {
    prop_oneof![-180.0..-179.99f64, 179.99..180.0f64, -180.0..180.0f64]
}

fn any_origin() -> impl Strategy<Value = GeoOrigin> {
    (-85.0..=85.0f64, longitude(), -400.0..=9000.0f64).prop_map(|(lat, lon, alt)| GeoOrigin {
        lat,
        lon,
        alt,
    })
}

/// A local point within ±10 km horizontally, −500…500 m vertically.
fn local_point() -> impl Strategy<Value = Vector3<f64>> {
    (
        -10_000.0..=10_000.0f64,
        -10_000.0..=10_000.0f64,
        -500.0..=500.0f64,
    )
        .prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

proptest! {
    // An integration test has no lib.rs beside it to persist failures next to: print them only.
    #![proptest_config(ProptestConfig {
        cases: 2000,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn local_global_local_within_a_millimetre(o in any_origin(), p in local_point()) {
        let global = enu_to_global(&o, &p);
        prop_assert!((-180.0..180.0).contains(&global.lon), "{global:?}");
        prop_assert!(global.lat.abs() <= 90.0);
        let back = global_to_enu(&o, &global);
        prop_assert!((back - p).norm() < 1e-3, "{o:?} {p} → {global:?} → {back}");
    }

    #[test]
    fn global_local_global_within_a_millimetre(
        o in any_origin(),
        // ±0.09° of latitude (±10 km), and of longitude as many degrees as 10 km east is.
        (dlat, east_fraction, alt) in (-0.09..=0.09f64, -1.0..=1.0f64, -1000.0..=10_000.0f64),
    ) {
        let lat = o.lat + dlat;
        let dlon = east_fraction * 0.09 / lat.to_radians().cos();
        let global = LatLonAlt { lat, lon: wrap_lon(o.lon + dlon), alt };
        let p = global_to_enu(&o, &global);
        prop_assert!(p.x.abs() < 10_200.0 && p.y.abs() < 10_200.0, "{p}");
        let back = enu_to_global(&o, &p);
        prop_assert!(apart(&back, &global) < 1e-3, "{o:?} {global:?} → {p} → {back:?}");
        prop_assert!((back.alt - global.alt).abs() < 1e-6);
        prop_assert!((-180.0..180.0).contains(&back.lon));
    }

    /// Through MAVLink's integers (MISSION_ITEM_INT, GLOBAL_POSITION_INT, HOME_POSITION): the
    /// local point comes back within e7_error_bound of the point's latitude (≤ 7.9 mm).
    #[test]
    fn through_deg_e7_within_the_quantisation_bound(o in any_origin(), p in local_point()) {
        let global = enu_to_global(&o, &p).through_e7();
        let back = global_to_enu(&o, &global);
        let bound = e7_error_bound(global.lat);
        prop_assert!(horizontal(&(back - p)) <= bound, "{o:?} {p}: off {}", horizontal(&(back - p)));
        prop_assert!((back.z - p.z).abs() < 1e-9);
        // The same through the mission item's own codec.
        let item = MissionItem {
            seq: 1,
            frame: mavlink::dialects::common::MavFrame::MAV_FRAME_GLOBAL_INT,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            current: false,
            autocontinue: true,
            params: [0.0; 4],
            x: enu_to_global(&o, &p).lat,
            y: enu_to_global(&o, &p).lon,
            z: 0.0,
        };
        let wire = MissionItem::from_item_int(&item.to_item_int(1, 1));
        prop_assert_eq!((wire.x, wire.y), (global.lat, global.lon));
    }
}

// ---------------------------------------------------------------------------------------------
// PROJ
// ---------------------------------------------------------------------------------------------

#[test]
fn pyproj_agrees_to_a_millimetre() {
    let py = interop::python_with("pyproj", "pyproj==3.7.2");
    let script = interop::root().join("tests/geodesy/pyproj_check.py");
    let mut cases = Vec::new();
    for o in origins() {
        for p in points() {
            cases.push((o, p, enu_to_global(&o, &p)));
        }
    }
    let input: String = cases
        .iter()
        .map(|(o, p, global)| {
            format!(
                "{:?} {:?} {:?} {:?} {:?} {:?}\n",
                o.lat, o.lon, p.x, p.y, global.lat, global.lon
            )
        })
        .collect();
    let mut child = Command::new(&py)
        .arg(&script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || stdin.write_all(input.as_bytes()));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), cases.len(), "{text}");
    let (mut worst_inv, mut worst_fwd) = (0.0f64, 0.0f64);
    for ((o, p, global), line) in cases.iter().zip(&lines) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        let theirs = LatLonAlt {
            lat: v[0],
            lon: v[1],
            alt: global.alt,
        };
        let inv = apart(global, &theirs);
        let fwd = (v[2] - p.x).hypot(v[3] - p.y);
        assert!(
            inv < 1e-3,
            "{o:?} {p}: PROJ inverse {theirs:?}, ours {global:?}"
        );
        assert!(
            fwd < 1e-3,
            "{o:?} {global:?}: PROJ forward ({}, {}), ours {p}",
            v[2],
            v[3]
        );
        worst_inv = worst_inv.max(inv);
        worst_fwd = worst_fwd.max(fwd);
    }
    println!(
        "PROJ aeqd +R=6371000, {} points to 10 km: inverse {worst_inv:.2e} m, forward {worst_fwd:.2e} m",
        cases.len()
    );
}

// ---------------------------------------------------------------------------------------------
// The bug: a .plan and MISSION_ITEM_INT decoded to different points
// ---------------------------------------------------------------------------------------------

/// A 300 m strip east of the origin: at lat 10° the antimeridian is 110 m east of 179.999°.
fn strip_mission(origin: &GeoOrigin) -> quadpilot::mission::Mission {
    let text = format!(
        r#"{{"bounds": {{"extents": [-20, 300, -20, 20, 0, 10]}}, "blocks": [],
            "start": [1, 1, 1], "waypoints": [[150, 5, 2], [60, -8, 4]], "goal": [280, -5, 3],
            "origin": {{"lat": {}, "lon": {}, "alt": {}}}}}"#,
        origin.lat, origin.lon, origin.alt
    );
    quadpilot::mission::parse(&text, Path::new("strip.json")).unwrap()
}

#[test]
fn plan_file_and_mission_item_int_decode_to_the_same_point() {
    for o in [
        origin(47.397_742, 8.545_594, 488.0),
        origin(10.0, 179.999, 0.0),
        origin(-10.0, 179.999_5, 488.0),
    ] {
        let m = strip_mission(&o);
        let plan = plan_formats::parse_plan(
            &plan_formats::to_plan(&m, &ExportOptions { land: true }),
            "x",
        )
        .unwrap();
        // The .plan as the file says.
        let from_file =
            plan_formats::item_positions(&plan.items, &m.origin, plan.home.map(|h| h.alt));
        // The same items as a GCS uploads them: MISSION_ITEM_INT (degE7), then mission_items.
        let uploaded: Vec<MissionItem> = plan
            .items
            .iter()
            .map(|it| MissionItem::from_item_int(&it.to_item_int(1, 1)))
            .collect();
        for it in &uploaded {
            assert!((-180.0..=180.0).contains(&it.y), "{it:?}");
        }
        let ctx = ItemContext {
            world: m.world.clone(),
            origin: m.origin,
            home: Vector3::new(m.start.x, m.start.y, m.world.surface_below(&m.start)),
            inflation: m.inflation(),
            default_speed: 1.0,
        };
        let steps = mission_items::to_steps(&uploaded, &ctx).unwrap();
        assert_eq!(steps.len(), from_file.len());
        let mut worst = 0.0f64;
        for (step, (cmd, want)) in steps.iter().zip(&from_file) {
            let off = match (step.item, cmd) {
                (NavItem::Takeoff { z: Some(z) }, MavCmd::MAV_CMD_NAV_TAKEOFF) => {
                    (z - want.z).abs()
                }
                (NavItem::Waypoint { pos, .. }, MavCmd::MAV_CMD_NAV_WAYPOINT) => {
                    (pos - want).norm()
                }
                (NavItem::Land { xy: Some([x, y]) }, MavCmd::MAV_CMD_NAV_LAND) => {
                    (x - want.x).hypot(y - want.y)
                }
                other => panic!("{other:?}"),
            };
            worst = worst.max(off);
        }
        // Both are the route, within degE7 rounding.
        for (k, want) in m.route().iter().enumerate() {
            assert!((from_file[k].1 - want).norm() < 1e-6, "{o:?} point {k}");
        }
        println!("{o:?}: .plan vs MISSION_ITEM_INT differ by {worst:.4} m at most");
        assert!(worst <= 0.01, "{o:?}: {worst} m apart");
    }
}
