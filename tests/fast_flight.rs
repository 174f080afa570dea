//! Issue 11, fast flight: the time-optimal allocation under the profiles' limits, checked on
//! the reference every millisecond on every course map, the maze's flight-time targets
//! (simulated time is deterministic, so these are exact figures, never wall time), the flown
//! peaks, infeasible limits refused before flight, and a mismatched vehicle that flies.

use qp_wire::units::GRAVITY;
use quadpilot::app::orchestrate::sitl_config_for;
use quadpilot::app::{CommonArgs, SimArgs};
use quadpilot::flight::prepare::PlanningGrid;
use quadpilot::flight::{self, Metrics};
use quadpilot::planner::{plan_on_grid_using, segment_is_clear, Search, SearchScratch};
use quadpilot::trajectory::{self, reference_peaks};
use quadpilot::vehicle::in_process::InProcessVehicle;
use std::path::{Path, PathBuf};

mod common;
use common::{assert_within, fly_json, num, run};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn args(profile: &str) -> CommonArgs {
    CommonArgs {
        profile: Some(profile.into()),
        ..CommonArgs::default()
    }
}

/// Plan `path` under `profile` the way `fly` does.
fn prepare(path: &Path, profile: &str) -> (flight::Prepared, flight::FlyConfig) {
    let (mission, cfg) = args(profile).load(path).unwrap();
    let prep = flight::prepare(&mission, &cfg).unwrap_or_else(|e| panic!("{e:#}"));
    (prep, cfg)
}

/// Fly `path` under `profile`, in process, lockstep.
/// Every mission file in `missions/`, sorted.
fn missions() -> Vec<PathBuf> {
    let mut missions: Vec<PathBuf> = std::fs::read_dir(root().join("missions"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    missions.sort();
    missions
}

fn fly(path: &Path, profile: &str) -> Metrics {
    let (prep, cfg) = prepare(path, profile);
    let h = SimArgs::default().harness(cfg.control_period()).unwrap();
    let sc = sitl_config_for(&prep.mission, &cfg, h, false);
    let mut v = InProcessVehicle::from_config(&sc).unwrap();
    let f = flight::fly(&prep, &mut v, &cfg).unwrap();
    flight::metrics(&prep, &f)
}

/// Fails if any course map's reference, under either profile, exceeds a limit at any
/// millisecond, or if the reported peaks disagree with the samples.
#[test]
fn every_limit_holds_on_every_course_map_at_every_millisecond() {
    // The course's maps (the three without start and goal are in missions/ with them) and
    // every mission.
    let mut maps: Vec<PathBuf> = ["missions/course", "missions"]
        .iter()
        .flat_map(|d| std::fs::read_dir(root().join(d)).unwrap())
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .filter(|p| quadpilot::mission::load(p).is_ok())
        .collect();
    maps.sort();
    assert_eq!(maps.len(), 13, "{maps:?}");
    let mut checked = 0;
    for map in &maps {
        for profile in ["lab", "race"] {
            let (mission, cfg) = args(profile).load(map).unwrap();
            let prep = match flight::prepare(&mission, &cfg) {
                Ok(p) => p,
                // The course's test_forest and test_saw have no path at the default margin
                // (missions/forest and missions/saw are them with their own): nothing to time.
                Err(flight::PrepareError::Plan { .. }) => continue,
                Err(e) => panic!("{e:#}"),
            };
            checked += 1;
            let p = cfg.flight_profile();
            let what = format!("{} / {profile}", map.display());
            assert_within(&prep.trajectory, &p, prep.thrust_to_mass, &what);
            assert_eq!(prep.profile, profile);
            let peaks = reference_peaks(&prep.trajectory, prep.thrust_to_mass);
            assert_eq!(peaks, prep.peaks);
            // Something is active: the allocation is tight, not merely safe.
            let ratio = [
                peaks.speed_m_s / p.max_speed,
                peaks.thrust_fraction / p.thrust_fraction,
                peaks.tilt_deg / p.max_tilt_deg,
                peaks.body_rate_rad_s / p.max_body_rate,
                p.min_thrust_fraction / peaks.min_thrust_fraction,
                peaks.accel_m_s2 / p.max_tilt_deg.to_radians().tan() / GRAVITY,
            ]
            .into_iter()
            .fold(0.0, f64::max);
            assert!(ratio > 0.9, "{what}: no limit active ({ratio})");
        }
    }
    assert!(checked >= 22, "{checked} of {} checked", 2 * maps.len());
}

/// The maze's targets (exact lockstep figures; README "Fast flight"): lab ≤ 10 s at ≤ 1 cm RMS
/// (measured 8.08 s, 0.18 cm), race ≤ 5.0 s with no collision, clearance ≥ 0.25 m, max error
/// ≤ 5 cm, peak thrust ≤ 85 %, tilt ≤ 45° (measured 4.52 s, 2.07 cm max, 0.35 m clearance; 4.55 s,
/// 2.03 cm, 0.37 m before the waypoints were chosen by the fitted duration).
///
/// Fails if either profile misses a target, or if the flown peaks leave the limits.
#[test]
fn the_maze_flies_lab_under_10_s_and_race_under_5_s() {
    let maze = root().join("missions/maze.json");
    let lab = fly(&maze, "lab");
    assert!(lab.reached_goal && !lab.collided, "{lab:?}");
    assert_eq!(lab.flight_time_s, 8.08, "{lab:?}");
    assert!(lab.rms_error_m <= 0.01, "{lab:?}");
    assert_eq!(lab.profile, "lab");

    let race = fly(&maze, "race");
    assert!(race.reached_goal && !race.collided, "{race:?}");
    assert_eq!(race.flight_time_s, 4.52, "{race:?}");
    assert!(race.min_clearance_m >= 0.25, "{race:?}");
    assert!(race.max_error_m <= 0.05, "{race:?}");
    assert!(race.peak_thrust_fraction <= 0.85, "{race:?}");
    assert!(race.peak_tilt_deg <= 45.0, "{race:?}");
    // The flight itself: commanded thrust within the limit, the vehicle's tilt within 45°.
    assert!(race.flown_peak_thrust_fraction <= 0.85, "{race:?}");
    assert!(race.flown_peak_tilt_deg <= 45.0, "{race:?}");
    assert!(race.flown_peak_speed_m_s <= 5.0 * 1.05, "{race:?}");
    assert!(race.path_length_m / race.flight_time_s >= 2.0, "{race:?}");
}

/// Every mission in `missions/` flies clean under both profiles; race is at least 2 m/s
/// average on every one. The tightest is grid_forest (4.8 m with a 1 m climb): its reference
/// averages 2.13 m/s (2.26 s) and the flight 2.08 m/s (2.31 s; 2.01 m/s over 4.9 m in 2.45 s
/// before the waypoints were chosen by the fitted duration). Until the collective thrust
/// was led by the motors' lag and the altitude loop stiffened (`Gains::tuned()`, K_p,z 30 → 45)
/// it flew 2.74 s (1.80 m/s): the last leg's deceleration ends with the thrust falling fast,
/// the motors' lag left the vehicle rising at 0.07 m/s and a ~10 rad/s swing followed that had
/// to decay below the 0.03 m/s of "stopped" (a lower body-rate limit or minimum snap left that
/// settle at 0.25–0.35 s).
///
/// Fails on a collision, a missed goal, a lab RMS over 1 cm, or a slow race.
#[test]
fn every_mission_flies_clean_under_both_profiles() {
    let missions = missions();
    for m in &missions {
        for profile in ["lab", "race"] {
            let r = fly(m, profile);
            let what = format!("{} / {profile}: {r:?}", m.display());
            assert!(r.reached_goal && !r.collided, "{what}");
            if profile == "lab" {
                assert!(r.rms_error_m <= 0.01, "{what}");
            } else {
                assert!(r.max_error_m <= 0.05, "{what}");
                let avg = r.path_length_m / r.flight_time_s;
                assert!(avg >= 2.0, "{what}: {avg} m/s");
            }
        }
    }
}

/// Infeasible limits are a clear error before flight, exit 2: an acceleration the lab
/// profile's tilt (20°: 3.57 m/s² level) cannot give, and a thrust fraction below hover.
#[test]
fn infeasible_limits_are_refused_with_exit_2() {
    let ran = run(&[
        "fly",
        "missions/maze.json",
        "--in-process",
        "--max-accel",
        "5",
    ]);
    assert_eq!(ran.code, Some(2), "{ran:?}");
    assert!(ran.stderr.contains("max_accel"), "{}", ran.stderr);
    assert!(ran.stderr.contains("3.57"), "{}", ran.stderr);
    let ran = run(&["plan", "missions/maze.json", "--thrust-fraction", "0.4"]);
    assert_eq!(ran.code, Some(2), "{ran:?}");
    assert!(ran.stderr.contains("must exceed g"), "{}", ran.stderr);
    // Within the limits the same flag flies.
    let (code, v) = fly_json(&["missions/maze.json", "--in-process", "--max-accel", "3"]);
    assert_eq!(code, 0, "{v}");
}

/// The planner knows only what the autopilot believes: 30 % weaker motors or 50 % more mass
/// than the vehicle file says are flown, not refused (they were exit 2, "thrust fraction …
/// must exceed g", when the planner read the SITL's truth); the plan is the nominal one, and
/// the flight ends on what the vehicle did. With the vertical gains of `Gains::tuned()` (K_p,z
/// 45, the collective led by the motor lag) the mismatch's z error stays inside the
/// integrator's 10 cm zone (measured: 8.2 and 9.7 cm max), so the integrator takes the weight
/// and both reach the goal, far less precisely than the nominal flight; with K_p,z 30 / K_d,z
/// 11 the error left the zone and both ended on their timeout.
///
/// Fails if a mismatched vehicle is refused, planned differently from the nominal one, ends
/// with an exit code that disagrees with its ending, or tracks as if nothing were wrong.
#[test]
fn a_mismatched_vehicle_flies_on_the_believed_plan_and_ends_honestly() {
    let (_, nominal) = fly_json(&["missions/maze.json", "--in-process"]);
    for flag in [["--thrust-scale", "0.7"], ["--mass-scale", "1.5"]] {
        let (code, v) = fly_json(&["missions/maze.json", "--in-process", flag[0], flag[1]]);
        assert_eq!(code, 0, "{flag:?}: {v}");
        assert_eq!(v["reached_goal"], true, "{flag:?}: {v}");
        assert_eq!(v["ending"], "reached_goal", "{flag:?}: {v}");
        for f in ["peak_thrust_fraction", "path_length_m"] {
            assert_eq!(num(&v, f), num(&nominal, f), "{flag:?}: {f}");
        }
        // The mismatch shows in the tracking: ten times the nominal RMS and over 5 cm at worst.
        assert!(
            num(&v, "rms_error_m") > 10.0 * num(&nominal, "rms_error_m"),
            "{flag:?}: {v} vs {nominal}"
        );
        assert!(num(&v, "max_error_m") > 0.05, "{flag:?}: {v}");
    }
}

/// Speed zones (a mission's DO_CHANGE_SPEED, the navigator's legs) under the time-optimal
/// allocation: one fused trajectory whose every segment keeps its zone's speed, and every
/// other limit, at every millisecond — what the commander's navigator gets when it times its
/// fly stages with a profile.
///
/// Fails if a zone's speed or a profile limit is exceeded, or if the slow zone is not slower.
#[test]
fn speed_zones_hold_under_the_optimal_allocation() {
    use quadpilot::flight::prepare;
    use quadpilot::trajectory::{fit_zoned, TimeAllocation};
    use quadpilot::world::{Aabb, World};
    let world = World {
        bounds: Aabb::from_extents([-20.0, 40.0, -20.0, 40.0, 0.0, 10.0]),
        blocks: vec![],
    };
    let x = |a: f64, y: f64| nalgebra::Vector3::new(a, y, 1.0);
    let w = [
        x(0.0, 0.0),
        x(4.0, 0.0),
        x(7.0, 0.0),
        x(7.0, 4.0),
        x(12.0, 4.0),
    ];
    let zones = [2.0, 0.5, 0.5, 1.5];
    let p = qp_sitl::params::FlightProfile::LAB;
    let ttm = 0.575 / 0.030;
    let limits = prepare::profile_limits(&p, ttm, None, None);
    let opts = prepare::trajectory_options_for(TimeAllocation::Optimal(limits), ttm, 0.25, 0.05);
    let f = fit_zoned(&world, &w, &zones, &opts).unwrap();
    assert_within(&f.trajectory, &p, ttm, "zoned");
    let speeds = f.report.segment_speeds.as_ref().unwrap();
    let mut slow_peak: f64 = 0.0;
    for (seg, &v) in f.trajectory.segments().iter().zip(speeds) {
        let n = (seg.duration() / 0.001).ceil() as usize;
        for k in 0..=n {
            let s = seg.eval(seg.duration() * k as f64 / n as f64)[1].norm();
            assert!(s <= v + 1e-6, "segment at {v} m/s flies {s} m/s");
            if v == 0.5 {
                slow_peak = slow_peak.max(s);
            }
        }
    }
    assert!(slow_peak > 0.45 && slow_peak <= 0.5, "{slow_peak}");
}

/// The lab's vehicle file (`sitl/vehicles/crazyflie_lab.json`: mocap latency and noise, radio
/// latency, jitter and loss) flies every mission in `missions/` clean at the default profile
/// (measured: RMS 0.27–0.68 cm).
///
/// Fails on a collision, a missed goal or a lab-vehicle RMS over 1 cm.
#[test]
fn the_lab_vehicle_file_flies_every_mission_clean() {
    let missions = missions();
    assert!(missions.len() >= 8, "{missions:?}");
    for m in &missions {
        let (code, v) = fly_json(&[
            m.to_str().unwrap(),
            "--in-process",
            "--vehicle",
            "sitl/vehicles/crazyflie_lab.json",
        ]);
        let what = format!("{}: {v}", m.display());
        assert_eq!(code, 0, "{what}");
        assert_eq!(v["reached_goal"], true, "{what}");
        assert_eq!(v["collided"], false, "{what}");
        assert!(num(&v, "rms_error_m") <= 0.01, "{what}");
    }
}

/// The waypoints a flight flies are chosen by the fitted trajectory's duration, not by length
/// (issue 12 item 8): on every mission, lab and race, the pipeline's trajectory (the JPS both
/// ways, each grid path pruned from either end, the fastest fit kept) is no longer than the
/// one through the JPS's forward prune (one of its candidates) and at most 0.2 % longer than
/// the one through A*'s forward prune (the pipeline before the choice; measured worst +0.13 %
/// flown, forest lab snap), every segment of its waypoints is exactly clear by the inflation,
/// and on window, where the JPS's own path flew 6 % slower than A*'s, it is shorter than A*'s
/// under both profiles (measured −1.1 % lab, −0.8 % race flown, minimum jerk).
///
/// Fails if the choice keeps a slower candidate, flies an unchecked polyline, or loses what
/// the JPS's switch was measured on.
#[test]
fn the_pruned_waypoints_are_chosen_by_the_fitted_duration() {
    let mut window = Vec::new();
    for path in missions() {
        for profile in ["lab", "race"] {
            let (prep, _) = prepare(&path, profile);
            let m = &prep.mission;
            let what = format!("{} {profile}", m.name);
            let world = m.known_world();
            let grid = PlanningGrid::for_mission(m, None, m.inflation());
            let r = grid.opts.inflation;
            for w in prep.waypoints.windows(2) {
                assert!(segment_is_clear(&world, &w[0], &w[1], r), "{what}: {w:?}");
            }
            // Each leg searched by `search` and pruned forward, joined, then fitted.
            let forward = |search| {
                let mut wps = vec![prep.waypoints[0]];
                let mut from = wps[0];
                for leg in &prep.legs {
                    let to = *leg.waypoints.last().unwrap();
                    let p = plan_on_grid_using(
                        &mut SearchScratch::new(),
                        &grid.grid,
                        &world,
                        from,
                        to,
                        &grid.opts,
                        search,
                    );
                    // A straight leg is not searched; its waypoints are the segment.
                    let leg_wps = p.map_or_else(|_| leg.waypoints.clone(), |p| p.waypoints);
                    wps.extend(leg_wps.into_iter().skip(1));
                    from = to;
                }
                trajectory::fit(&world, &wps, &prep.fit_options)
                    .unwrap_or_else(|e| panic!("{what}: {e}"))
                    .trajectory
                    .duration()
            };
            let now = prep.trajectory.duration();
            let (jps, astar) = (forward(Search::Jps), forward(Search::AStar));
            assert!(
                now <= jps,
                "{what}: {now} s chosen, {jps} s the JPS's forward prune"
            );
            assert!(
                now <= astar * 1.002,
                "{what}: {now} s chosen, {astar} s A*'s"
            );
            if m.name == "window" {
                window.push((profile, now / astar));
            }
        }
    }
    assert_eq!(window.len(), 2, "missions/window.json");
    for (profile, ratio) in window {
        assert!(ratio < 0.995, "window {profile}: {ratio} of A*'s duration");
    }
}
