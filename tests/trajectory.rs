//! Minimum-jerk trajectories: the seed's 6m constraints, the O(m) solve against a dense
//! reference, time allocation and clearance repair.

use nalgebra::{DMatrix, Vector3};
use quadpilot::trajectory::{
    self, fit, seed_durations, timing, BoundaryConditions, KinematicLimits, ThrustLimit,
    TimeAllocation, Trajectory, TrajectoryError, TrajectoryOptions,
};
use quadpilot::world::{Aabb, World};

/// Small deterministic generator (xorshift64*), so failures reproduce.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
    fn vec(&mut self, s: f64) -> Vector3<f64> {
        Vector3::new(self.range(-s, s), self.range(-s, s), self.range(-s, s))
    }
}

fn random_case(rng: &mut Rng, m: usize, tmin: f64, tmax: f64) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let mut w = vec![rng.vec(2.0)];
    for _ in 0..m {
        let last = *w.last().unwrap();
        w.push(last + rng.vec(1.0));
    }
    let t = (0..m).map(|_| rng.range(tmin, tmax)).collect();
    (w, t)
}

/// The seed's formulation, literally: 6m unknowns (normalised coefficients c_{i,k} of s^k,
/// s = t/T_i), 6m equations, one dense LU, three right-hand sides.
fn dense_reference(
    w: &[Vector3<f64>],
    t: &[f64],
    bc: &BoundaryConditions,
) -> Vec<[Vector3<f64>; 6]> {
    let m = t.len();
    let n = 6 * m;
    let mut a = DMatrix::<f64>::zeros(n, n);
    let mut c = DMatrix::<f64>::zeros(n, 3);
    let set_rhs = |c: &mut DMatrix<f64>, r: usize, v: &Vector3<f64>| {
        for j in 0..3 {
            c[(r, j)] = v[j];
        }
    };
    // d^j/ds^j of s^k at s = 1: k!/(k−j)!.
    let falling = |k: usize, j: usize| -> f64 { ((k - j + 1)..=k).map(|x| x as f64).product() };
    let mut r = 0;
    // Boundary: p(0), v(0), a(0) and p(T), v(T), a(T).
    a[(r, 0)] = 1.0;
    set_rhs(&mut c, r, &w[0]);
    r += 1;
    a[(r, 1)] = 1.0 / t[0];
    set_rhs(&mut c, r, &bc.start_vel);
    r += 1;
    a[(r, 2)] = 2.0 / (t[0] * t[0]);
    set_rhs(&mut c, r, &bc.start_acc);
    r += 1;
    let last = 6 * (m - 1);
    for k in 0..6 {
        a[(r, last + k)] = 1.0;
    }
    set_rhs(&mut c, r, &w[m]);
    r += 1;
    for k in 1..6 {
        a[(r, last + k)] = k as f64 / t[m - 1];
    }
    set_rhs(&mut c, r, &bc.end_vel);
    r += 1;
    for k in 2..6 {
        a[(r, last + k)] = falling(k, 2) / (t[m - 1] * t[m - 1]);
    }
    set_rhs(&mut c, r, &bc.end_acc);
    r += 1;
    // Waypoint positions at both ends of each interior-touching segment: 2m − 2.
    for i in 0..m {
        if i > 0 {
            a[(r, 6 * i)] = 1.0;
            set_rhs(&mut c, r, &w[i]);
            r += 1;
        }
        if i + 1 < m {
            for k in 0..6 {
                a[(r, 6 * i + k)] = 1.0;
            }
            set_rhs(&mut c, r, &w[i + 1]);
            r += 1;
        }
    }
    // Continuity of derivatives 1–4 at interior knots: 4m − 4 (scaled by T_i^j).
    for i in 0..m.saturating_sub(1) {
        for j in 1..=4 {
            for k in j..6 {
                a[(r, 6 * i + k)] = falling(k, j);
            }
            a[(r, 6 * (i + 1) + j)] = -falling(j, j) * (t[i] / t[i + 1]).powi(j as i32);
            r += 1;
        }
    }
    assert_eq!(r, n);
    let x = a.lu().solve(&c).expect("dense system is regular");
    (0..m)
        .map(|i| {
            std::array::from_fn(|k| {
                Vector3::new(x[(6 * i + k, 0)], x[(6 * i + k, 1)], x[(6 * i + k, 2)])
            })
        })
        .collect()
}

fn rel_err(a: &Vector3<f64>, b: &Vector3<f64>, scale: f64) -> f64 {
    (a - b).norm() / scale.max(1e-300)
}

#[test]
fn passes_through_every_waypoint_at_the_knot_times() {
    let mut rng = Rng(0x1234_5678);
    let (w, t) = random_case(&mut rng, 25, 0.2, 3.0);
    let traj = Trajectory::min_jerk(&w, &t).unwrap();
    assert_eq!(traj.knot_times().len(), w.len());
    assert_eq!(traj.waypoints(), &w[..]);
    let mut acc = 0.0;
    for (i, (&tk, p)) in traj.knot_times().iter().zip(&w).enumerate() {
        assert!((tk - acc).abs() < 1e-12, "knot {i}");
        assert!((traj.sample(tk).pos - p).norm() < 1e-9, "waypoint {i}");
        if i < t.len() {
            acc += t[i];
        }
    }
    assert!((traj.duration() - t.iter().sum::<f64>()).abs() < 1e-12);
}

#[test]
fn derivatives_one_to_four_are_continuous_at_interior_knots() {
    let mut rng = Rng(42);
    let (w, t) = random_case(&mut rng, 12, 0.3, 2.0);
    let traj = Trajectory::min_jerk(&w, &t).unwrap();
    let segs = traj.segments();
    for i in 0..segs.len() - 1 {
        let left = segs[i].eval(segs[i].duration());
        let right = segs[i + 1].eval(0.0);
        for j in 0..5 {
            let scale = 1.0 + left[j].norm();
            assert!(
                rel_err(&left[j], &right[j], scale) < 1e-9,
                "knot {} derivative {j}: {:?} vs {:?}",
                i + 1,
                left[j],
                right[j]
            );
        }
    }
    // Central finite differences of sample() across each knot: they match the derivative one
    // order up to O(h²) where that derivative's own derivative is continuous (vel, acc, jerk) and
    // to O(h) for snap (the 5th derivative may jump); a jump in any of 0–3 would give O(1/h).
    let h = 1e-5;
    for &tk in &traj.knot_times()[1..traj.knot_times().len() - 1] {
        let (a, b, c) = (traj.sample(tk - h), traj.sample(tk), traj.sample(tk + h));
        let fd = |x: Vector3<f64>, z: Vector3<f64>| (z - x) / (2.0 * h);
        for (d, exact, name) in [
            (fd(a.pos, c.pos), b.vel, "vel"),
            (fd(a.vel, c.vel), b.acc, "acc"),
            (fd(a.acc, c.acc), b.jerk, "jerk"),
            (fd(a.jerk, c.jerk), b.snap, "snap"),
        ] {
            let tol = if name == "snap" { 1e-3 } else { 1e-6 };
            assert!(
                (d - exact).norm() < tol * (1.0 + exact.norm()),
                "{name} at t = {tk}: fd {d:?} vs {exact:?}"
            );
        }
        let snap_jump = (c.snap - a.snap).norm();
        assert!(
            snap_jump < 1e-2 * (1.0 + b.snap.norm()),
            "snap jump {snap_jump}"
        );
    }
}

#[test]
fn boundary_conditions_hold() {
    let mut rng = Rng(7);
    let (w, t) = random_case(&mut rng, 6, 0.5, 1.5);
    let rest = Trajectory::min_jerk(&w, &t).unwrap();
    let end = rest.duration();
    for (tt, p) in [(0.0, w[0]), (end, w[6])] {
        let segs = rest.segments();
        let s = if tt == 0.0 {
            segs[0].eval(0.0)
        } else {
            segs[5].eval(segs[5].duration())
        };
        assert!((s[0] - p).norm() < 1e-12);
        assert!(s[1].norm() < 1e-12 && s[2].norm() < 1e-10, "rest at {tt}");
    }
    let bc = BoundaryConditions {
        start_vel: Vector3::new(0.3, -0.2, 0.1),
        start_acc: Vector3::new(-1.0, 0.5, 0.2),
        end_vel: Vector3::new(0.0, 0.4, -0.3),
        end_acc: Vector3::new(0.2, 0.0, 1.0),
    };
    let tr = Trajectory::min_jerk_with_boundary(&w, &t, &bc).unwrap();
    let s0 = tr.segments()[0].eval(0.0);
    let last = tr.segments()[5];
    let s1 = last.eval(last.duration());
    assert!((s0[1] - bc.start_vel).norm() < 1e-10);
    assert!((s0[2] - bc.start_acc).norm() < 1e-10);
    assert!((s1[1] - bc.end_vel).norm() < 1e-10);
    assert!((s1[2] - bc.end_acc).norm() < 1e-10);
    // Outside [0, T]: hold the endpoints, zero derivatives.
    let after = tr.sample(end + 10.0);
    assert_eq!(after.pos, w[6]);
    assert_eq!(after.vel, Vector3::zeros());
    assert_eq!(tr.sample(-1.0).pos, w[0]);
}

#[test]
fn single_segment_is_the_closed_form_quintic() {
    let a = Vector3::new(0.2, 0.3, 1.0);
    let b = Vector3::new(2.0, -1.0, 1.5);
    let tt = 1.7;
    let traj = Trajectory::min_jerk(&[a, b], &[tt]).unwrap();
    for k in 0..=50 {
        let t = tt * k as f64 / 50.0;
        let s = t / tt;
        let d = b - a;
        let f = traj.sample(t);
        let pos = a + d * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5));
        let vel = d * ((30.0 * s.powi(2) - 60.0 * s.powi(3) + 30.0 * s.powi(4)) / tt);
        let acc = d * ((60.0 * s - 180.0 * s.powi(2) + 120.0 * s.powi(3)) / (tt * tt));
        let jerk = d * ((60.0 - 360.0 * s + 360.0 * s * s) / tt.powi(3));
        let snap = d * ((-360.0 + 720.0 * s) / tt.powi(4));
        // Relative to each derivative's scale |d| · 60 / T^j.
        let sc = |j: i32| d.norm() * 60.0 / tt.powi(j);
        assert!((f.pos - pos).norm() < 1e-12 * sc(0));
        assert!((f.vel - vel).norm() < 1e-12 * sc(1));
        assert!((f.acc - acc).norm() < 1e-12 * sc(2));
        assert!((f.jerk - jerk).norm() < 1e-12 * sc(3));
        assert!((f.snap - snap).norm() < 1e-12 * sc(4));
        assert_eq!(f.yaw, 0.0);
        assert_eq!(f.yaw_rate, 0.0);
    }
}

#[test]
fn banded_solve_equals_dense_reference() {
    let mut rng = Rng(0xdead_beef);
    for &m in &[1usize, 2, 3, 5, 10, 40, 100] {
        for trial in 0..3 {
            let (w, t) = random_case(&mut rng, m, 0.1, 3.0);
            let bc = if trial == 0 {
                BoundaryConditions::rest()
            } else {
                BoundaryConditions {
                    start_vel: rng.vec(1.0),
                    start_acc: rng.vec(2.0),
                    end_vel: rng.vec(1.0),
                    end_acc: rng.vec(2.0),
                }
            };
            let fast = Trajectory::min_jerk_with_boundary(&w, &t, &bc).unwrap();
            let dense = dense_reference(&w, &t, &bc);
            let scale = dense
                .iter()
                .flat_map(|c| c.iter().map(|v| v.norm()))
                .fold(0.0, f64::max);
            for (i, (seg, d)) in fast.segments().iter().zip(&dense).enumerate() {
                for (k, (c, cd)) in seg.normalized_coefficients().iter().zip(d).enumerate() {
                    let e = rel_err(c, cd, scale);
                    assert!(
                        e < 1e-9,
                        "m {m} trial {trial} segment {i} c{k}: rel err {e:e}"
                    );
                }
            }
        }
    }
}

#[test]
fn thousand_segments_and_extreme_durations_are_finite_and_continuous() {
    let mut rng = Rng(99);
    for (tmin, tmax) in [(0.01, 0.01), (100.0, 100.0), (0.01, 100.0), (0.1, 2.0)] {
        let (w, t) = random_case(&mut rng, 1000, tmin, tmax);
        let traj = Trajectory::min_jerk(&w, &t).unwrap();
        assert_eq!(traj.segments().len(), 1000);
        for (i, seg) in traj.segments().iter().enumerate() {
            for c in seg.normalized_coefficients() {
                assert!(c.iter().all(|x| x.is_finite()), "segment {i}");
            }
            let p = seg.eval(seg.duration())[0];
            assert!(
                (p - w[i + 1]).norm() < 1e-8,
                "T in [{tmin}, {tmax}] segment {i}"
            );
        }
        // Jerk continuity, relative to the local jerk scale: only meaningful where neighbouring
        // durations are comparable; check it for the uniform cases.
        if tmin == tmax {
            for i in 0..999 {
                let (a, b) = (&traj.segments()[i], &traj.segments()[i + 1]);
                let (l, r) = (a.eval(a.duration()), b.eval(0.0));
                for j in 1..5 {
                    let s = 1.0 + l[j].norm().max(r[j].norm());
                    assert!((l[j] - r[j]).norm() < 1e-8 * s, "T = {tmin} knot {i} d{j}");
                }
            }
        }
    }
}

#[test]
fn invalid_inputs_are_rejected() {
    let w = [Vector3::zeros(), Vector3::x()];
    assert!(matches!(
        Trajectory::min_jerk(&w[..1], &[]),
        Err(TrajectoryError::TooFewWaypoints { got: 1 })
    ));
    assert!(matches!(
        Trajectory::min_jerk(&w, &[1.0, 1.0]),
        Err(TrajectoryError::DurationCount { .. })
    ));
    assert!(matches!(
        Trajectory::min_jerk(&w, &[0.0]),
        Err(TrajectoryError::InvalidDuration { segment: 0, .. })
    ));
    assert!(matches!(
        Trajectory::min_jerk(&[w[0], Vector3::new(f64::NAN, 0.0, 0.0)], &[1.0]),
        Err(TrajectoryError::NonFinite { index: 1, .. })
    ));
}

#[test]
fn seed_rule_gives_the_seeds_durations() {
    // Nine segments along x: 0–2 and 6–8 are "first/last three" at 0.7 m/s; 3, 4, 5 use the
    // distance bands (0.24 → 0.8, 0.3 → 0.9, 0.35 → 1.0 m/s).
    let d = [0.5, 0.2, 0.4, 0.24, 0.3, 0.35, 0.1, 0.5, 0.6];
    let mut w = vec![Vector3::new(1.0, 1.0, 1.0)];
    for di in d {
        let last = *w.last().unwrap();
        w.push(last + Vector3::new(0.0, di, 0.0));
    }
    let t = seed_durations(&w);
    let v = [0.7, 0.7, 0.7, 0.8, 0.9, 1.0, 0.7, 0.7, 0.7];
    for i in 0..9 {
        assert!(
            (t[i] - d[i] / v[i]).abs() < 1e-12,
            "segment {i}: {} vs {}",
            t[i],
            d[i] / v[i]
        );
    }
    assert_eq!(trajectory::allocate(&w, &TimeAllocation::Seed), t);
}

/// Dense check of a trajectory against limits.
fn peak_ratios(traj: &Trajectory, limits: &KinematicLimits) -> [f64; 4] {
    let n = 20_000;
    let mut r = [0.0f64; 4];
    for k in 0..=n {
        let f = traj.sample(traj.duration() * k as f64 / n as f64);
        r[0] = r[0].max(f.vel.norm() / limits.max_speed);
        r[1] = r[1].max(f.acc.norm() / limits.max_accel);
        if let Some(j) = limits.max_jerk {
            r[2] = r[2].max(f.jerk.norm() / j);
        }
        if let Some(th) = limits.thrust {
            r[3] =
                r[3].max((f.acc + Vector3::new(0.0, 0.0, 9.81)).norm() / th.max_specific_thrust());
        }
    }
    r
}

fn zigzag(n: usize) -> Vec<Vector3<f64>> {
    (0..=n)
        .map(|i| {
            let x = 0.5 * i as f64;
            Vector3::new(
                x,
                if i % 2 == 0 { 0.0 } else { 0.4 },
                1.0 + 0.1 * (i % 3) as f64,
            )
        })
        .collect()
}

#[test]
fn limits_allocation_respects_speed_and_acceleration() {
    let mut w = zigzag(12);
    w.push(Vector3::new(12.0, 0.0, 1.0)); // a long straight: speed-limited
    w.push(Vector3::new(12.0, 0.0, 2.5)); // a climb: thrust matters
    for limits in [
        KinematicLimits::speed_accel(1.5, 2.0),
        KinematicLimits::crazyflie(),
        KinematicLimits {
            max_speed: 3.0,
            max_accel: 8.0,
            max_jerk: None,
            thrust: Some(ThrustLimit {
                thrust_to_mass: 19.17,
                fraction: 0.6,
            }),
            attitude: None,
        },
    ] {
        let t0 = trajectory::trapezoid_durations(&w, limits.max_speed, limits.max_accel);
        let (traj, report) =
            timing::retime(&w, &t0, &BoundaryConditions::rest(), &limits, 6).unwrap();
        let r = peak_ratios(&traj, &limits);
        for (name, x) in ["speed", "accel", "jerk", "thrust"].iter().zip(r) {
            assert!(x <= 1.0 + 1e-6, "{limits:?}: {name} at {x} of its limit");
        }
        // Not needlessly slow: some limit is (nearly) active.
        let worst = r.iter().cloned().fold(0.0, f64::max);
        assert!(
            worst > 0.95,
            "{limits:?}: slack trajectory, peak ratio {worst}"
        );
        assert!(report.peak_ratio <= 1.0);
    }
}

#[test]
fn fit_with_default_options_respects_the_crazyflie_limits() {
    let world = World {
        bounds: Aabb::from_extents([-1.0, 14.0, -1.0, 2.0, 0.0, 3.0]),
        blocks: vec![],
    };
    let opts = TrajectoryOptions {
        min_clearance: 0.2,
        ..Default::default()
    };
    let fitted = fit(&world, &zigzag(10), &opts).unwrap();
    let limits = opts.limits().unwrap();
    let r = peak_ratios(&fitted.trajectory, &limits);
    assert!(r.iter().all(|&x| x <= 1.0 + 1e-6), "{r:?}");
    assert!(fitted.report.min_clearance >= 0.2);
}

/// A tight L-turn in a corridor that wraps around a block corner: the straight polyline keeps
/// 0.35 m from everything, but a minimum-jerk curve through just the three corner points swings
/// wide at the turn and into the outer wall.
fn l_corridor() -> (World, Vec<Vector3<f64>>) {
    let world = World {
        bounds: Aabb::from_extents([0.0, 6.0, 0.0, 6.0, 0.0, 2.0]),
        // The inner block: the corridor is 0 ≤ x ≤ 0.8 going down, then 0 ≤ y ≤ 0.8 going right.
        blocks: vec![Aabb::from_extents([0.8, 6.0, 0.8, 6.0, 0.0, 2.0])],
    };
    let w = vec![
        Vector3::new(0.4, 5.5, 1.0),
        Vector3::new(0.4, 0.4, 1.0),
        Vector3::new(5.5, 0.4, 1.0),
    ];
    (world, w)
}

#[test]
fn clearance_repair_fixes_a_bulge_at_a_tight_turn() {
    let (world, w) = l_corridor();
    for allocation in [TimeAllocation::default(), TimeAllocation::Seed] {
        let opts = TrajectoryOptions {
            allocation,
            min_clearance: 0.3,
            ..Default::default()
        };
        // The plain fit (same timing, no repair) bulges into the wall.
        let plain = match opts.limits() {
            Some(l) => {
                let t0 = trajectory::allocate(&w, &allocation);
                timing::retime(&w, &t0, &opts.boundary, &l, opts.retime_passes)
                    .unwrap()
                    .0
            }
            None => Trajectory::min_jerk(&w, &trajectory::allocate(&w, &allocation)).unwrap(),
        };
        let mut per = Vec::new();
        trajectory::fit::sampled_clearance(&world, &plain, 0.01, 0.3, &mut per);
        let plain_min = per.iter().map(|x| x.0).fold(f64::INFINITY, f64::min);
        assert!(
            plain_min < 0.3,
            "{allocation:?}: the test case must bulge (min {plain_min})"
        );

        let fitted = fit(&world, &w, &opts).unwrap();
        let r = &fitted.report;
        assert!(r.iterations > 1 && !r.inserted.is_empty(), "{r:?}");
        assert!(r.min_clearance >= 0.3, "{r:?}");
        // Independent dense check (by time, finer than 1 cm along the path).
        let tr = &fitted.trajectory;
        let n = 50_000;
        let min = (0..=n)
            .map(|k| world.clearance(&tr.position(tr.duration() * k as f64 / n as f64)))
            .fold(f64::INFINITY, f64::min);
        assert!(
            min >= 0.3 - 1e-4,
            "{allocation:?}: dense min clearance {min}"
        );
        // All original waypoints are still on the trajectory.
        for p in &w {
            assert!(tr.waypoints().contains(p));
        }
    }
}

#[test]
fn clearance_repair_reports_failure_when_the_polyline_itself_is_too_close() {
    let (world, w) = l_corridor();
    let opts = TrajectoryOptions {
        min_clearance: 0.45, // more than the polyline's own 0.4 m
        max_iterations: 5,
        ..Default::default()
    };
    match fit(&world, &w, &opts) {
        Err(TrajectoryError::NotRepaired {
            iterations,
            min_clearance,
            required,
            ..
        }) => {
            assert_eq!(iterations, 5);
            assert!(min_clearance < required);
        }
        other => panic!("expected NotRepaired, got {other:?}"),
    }
}

#[test]
fn fit_merges_near_duplicate_waypoints_and_handles_start_equals_goal() {
    let world = World {
        bounds: Aabb::from_extents([-5.0, 5.0, -5.0, 5.0, 0.0, 3.0]),
        blocks: vec![],
    };
    let w = [
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(1.0, 0.0, 1.0),
        Vector3::new(1.0, 0.001, 1.0),
        Vector3::new(2.0, 0.0, 1.0),
    ];
    let f = fit(&world, &w, &TrajectoryOptions::default()).unwrap();
    assert_eq!(f.report.merged, 2);
    assert_eq!(f.trajectory.waypoints().len(), 3);
    assert!(f.trajectory.durations().iter().all(|&t| t > 0.05));
    let h = fit(&world, &w[..2], &TrajectoryOptions::default()).unwrap();
    assert_eq!(h.trajectory.duration(), 0.0);
    assert_eq!(h.trajectory.sample(1.0).pos, w[0]);
}

#[test]
fn yaw_is_constant_and_configurable() {
    let world = World {
        bounds: Aabb::from_extents([-5.0, 5.0, -5.0, 5.0, 0.0, 3.0]),
        blocks: vec![],
    };
    let w = [Vector3::new(0.0, 0.0, 1.0), Vector3::new(1.0, 1.0, 1.0)];
    let opts = TrajectoryOptions {
        yaw: 0.5,
        ..Default::default()
    };
    let f = fit(&world, &w, &opts).unwrap();
    for k in 0..10 {
        let s = f.trajectory.sample(k as f64 * 0.3);
        assert_eq!((s.yaw, s.yaw_rate), (0.5, 0.0));
    }
}

// ---------------------------------------------------------------------------------------------
// Speed zones: one fused trajectory, a speed limit per waypoint interval.

/// A fused, zoned path: its waypoints, each interval's speed, and where each zone starts (input
/// waypoint indices).
struct ZonedPath {
    name: &'static str,
    waypoints: Vec<Vector3<f64>>,
    speeds: Vec<f64>,
}

impl ZonedPath {
    /// Zones as (polyline through these points, speed); consecutive zones share their joint.
    fn new(name: &'static str, zones: &[(&[Vector3<f64>], f64)]) -> Self {
        let mut waypoints = vec![zones[0].0[0]];
        let mut speeds = Vec::new();
        for (pts, v) in zones {
            assert_eq!(pts[0], *waypoints.last().unwrap(), "zones must join");
            for p in &pts[1..] {
                waypoints.push(*p);
                speeds.push(*v);
            }
        }
        ZonedPath {
            name,
            waypoints,
            speeds,
        }
    }

    /// Input waypoint indices where the speed changes.
    fn boundaries(&self) -> Vec<usize> {
        (1..self.speeds.len())
            .filter(|&i| self.speeds[i] != self.speeds[i - 1])
            .collect()
    }

    /// The input waypoints' polylines per zone (for cut-and-stop).
    fn zones(&self) -> Vec<(Vec<Vector3<f64>>, f64)> {
        let mut out: Vec<(Vec<Vector3<f64>>, f64)> = Vec::new();
        for (i, &v) in self.speeds.iter().enumerate() {
            match out.last_mut() {
                Some((pts, s)) if *s == v => pts.push(self.waypoints[i + 1]),
                _ => out.push((vec![self.waypoints[i], self.waypoints[i + 1]], v)),
            }
        }
        out
    }
}

/// Knot time of an input waypoint in a fitted trajectory (it is kept exactly).
fn knot_time_of(traj: &Trajectory, p: &Vector3<f64>) -> f64 {
    let i = traj
        .waypoints()
        .iter()
        .position(|q| q == p)
        .expect("input waypoint kept");
    traj.knot_times()[i]
}

/// Per-zone measurements of a zoned trajectory, sampled every millisecond.
#[derive(Debug)]
struct ZoneStats {
    /// Max sampled speed / zone speed, per zone.
    peak_ratio: Vec<f64>,
    /// Minimum speed within ±`window` s of each boundary (m/s).
    min_boundary_speed: Vec<f64>,
    /// For each boundary: the arc length on the faster side between the boundary and the
    /// nearest point at ≥ 0.9 × the faster zone's speed, i.e. where the speed change happens
    /// (None: that speed is not reached in the zone).
    transition_len: Vec<Option<f64>>,
}

fn zone_stats(path: &ZonedPath, traj: &Trajectory, window: f64) -> ZoneStats {
    let zones = path.zones();
    // Zone time intervals from the knots of the joints.
    let mut edges = vec![0.0];
    let mut joint = 0;
    for (pts, _) in &zones {
        joint += pts.len() - 1;
        edges.push(knot_time_of(traj, &path.waypoints[joint]));
    }
    let dt = 1e-3;
    let n = (traj.duration() / dt).ceil() as usize;
    let samples: Vec<(f64, f64)> = (0..=n)
        .map(|k| {
            let t = (k as f64 * dt).min(traj.duration());
            (t, traj.sample(t).vel.norm())
        })
        .collect();
    let zone_of = |t: f64| edges[1..].partition_point(|&e| e < t).min(zones.len() - 1);
    let mut peak = vec![0.0f64; zones.len()];
    for &(t, v) in &samples {
        let z = zone_of(t);
        peak[z] = peak[z].max(v / zones[z].1);
    }
    let mut min_b = Vec::new();
    let mut trans = Vec::new();
    for b in 0..zones.len() - 1 {
        let tb = edges[b + 1];
        min_b.push(
            samples
                .iter()
                .filter(|(t, _)| (t - tb).abs() <= window)
                .map(|s| s.1)
                .fold(f64::INFINITY, f64::min),
        );
        let fast = if zones[b].1 > zones[b + 1].1 {
            b
        } else {
            b + 1
        };
        let vf = zones[fast].1;
        let k0 = samples.partition_point(|s| s.0 < tb);
        let mut len = 0.0;
        let mut found = None;
        let mut k = k0;
        while k < samples.len() && zone_of(samples[k].0) == fast || k == k0 {
            if samples[k].1 >= 0.9 * vf {
                found = Some(len);
                break;
            }
            len += samples[k].1 * dt;
            if fast == b {
                if k == 0 {
                    break;
                }
                k -= 1;
            } else {
                k += 1;
            }
        }
        trans.push(found);
    }
    ZoneStats {
        peak_ratio: peak,
        min_boundary_speed: min_b,
        transition_len: trans,
    }
}

fn open_world() -> World {
    World {
        bounds: Aabb::from_extents([-20.0, 40.0, -20.0, 40.0, 0.0, 10.0]),
        blocks: vec![],
    }
}

/// Test paths; `corner` says whether the speed changes at a turn.
fn zoned_paths() -> Vec<(ZonedPath, bool)> {
    let x = |a: f64, y: f64| Vector3::new(a, y, 1.0);
    let stair: Vec<Vector3<f64>> = (0..=12)
        .map(|i| x(0.5 * ((i + 1) / 2) as f64, 0.5 * (i / 2) as f64))
        .collect();
    let line = |a: usize, b: usize| (a..=b).map(|i| x(i as f64, 0.0)).collect::<Vec<_>>();
    vec![
        (
            ZonedPath::new(
                "straight, one segment per zone, 1.0/0.3/1.0",
                &[
                    (&[x(0.0, 0.0), x(4.0, 0.0)], 1.0),
                    (&[x(4.0, 0.0), x(7.0, 0.0)], 0.3),
                    (&[x(7.0, 0.0), x(10.0, 0.0)], 1.0),
                ],
            ),
            false,
        ),
        (
            ZonedPath::new(
                "straight, 1 m segments, 2.0/0.5/2.0",
                &[(&line(0, 6), 2.0), (&line(6, 9), 0.5), (&line(9, 15), 2.0)],
            ),
            false,
        ),
        (
            ZonedPath::new(
                "long straight 1.5 then 0.4",
                &[
                    (&[x(0.0, 0.0), x(12.0, 0.0)], 1.5),
                    (&[x(12.0, 0.0), x(16.0, 0.0)], 0.4),
                ],
            ),
            false,
        ),
        (
            ZonedPath::new(
                "L-turn 1.5 then 0.5",
                &[
                    (&[x(0.0, 0.0), x(5.0, 0.0)], 1.5),
                    (&[x(5.0, 0.0), x(5.0, 5.0)], 0.5),
                ],
            ),
            true,
        ),
        (
            ZonedPath::new(
                "staircase, 0.5 m steps, 1.0/0.4",
                &[(&stair[..7], 1.0), (&stair[6..], 0.4)],
            ),
            true,
        ),
        (
            ZonedPath::new(
                "climb 0.4 then cruise 1.2",
                &[
                    (&[x(0.0, 0.0), Vector3::new(1.0, 0.0, 3.0)], 0.4),
                    (
                        &[Vector3::new(1.0, 0.0, 3.0), Vector3::new(9.0, 2.0, 3.0)],
                        1.2,
                    ),
                ],
            ),
            true,
        ),
    ]
}

/// The option sets the zone tests run with: the CrazyFlie defaults and a more agile vehicle.
fn zone_option_sets() -> Vec<TrajectoryOptions> {
    vec![
        TrajectoryOptions::default(),
        TrajectoryOptions {
            allocation: TimeAllocation::Limits {
                max_speed: 1.0,
                max_accel: 4.0,
            },
            max_jerk: Some(20.0),
            ..Default::default()
        },
    ]
}

fn with_speed(opts: &TrajectoryOptions, v: f64) -> TrajectoryOptions {
    match opts.allocation {
        TimeAllocation::Limits { max_accel, .. } => TrajectoryOptions {
            allocation: TimeAllocation::Limits {
                max_speed: v,
                max_accel,
            },
            ..*opts
        },
        TimeAllocation::Seed | TimeAllocation::Optimal(_) => panic!("zones need limits"),
    }
}

/// Today's approach: one rest-to-rest trajectory per zone.
fn cut_and_stop_duration(world: &World, path: &ZonedPath, opts: &TrajectoryOptions) -> f64 {
    path.zones()
        .iter()
        .map(|(pts, v)| {
            fit(world, pts, &with_speed(opts, *v))
                .unwrap()
                .trajectory
                .duration()
        })
        .sum()
}

#[test]
fn zoned_fit_with_one_zone_at_the_global_speed_is_fit_bit_for_bit() {
    let (corridor, l) = l_corridor();
    let open = open_world();
    let mut stair = vec![Vector3::new(0.0, 0.0, 1.0)];
    for k in 0..12 {
        let last = *stair.last().unwrap();
        stair.push(
            last + if k % 2 == 0 {
                Vector3::x()
            } else {
                Vector3::y()
            } * 0.5,
        );
    }
    let cases: Vec<(&World, Vec<Vector3<f64>>, f64)> = vec![
        (&corridor, l, 0.3), // clearance repair inserts midpoints
        (&open, zigzag(10), 0.2),
        (&open, stair, 0.2),
        (
            &open,
            // with near-duplicates that are merged
            vec![
                Vector3::new(0.0, 0.0, 1.0),
                Vector3::new(0.0, 0.0, 1.0),
                Vector3::new(1.0, 0.0, 1.0),
                Vector3::new(1.0, 0.001, 1.0),
                Vector3::new(2.0, 0.0, 1.0),
            ],
            0.2,
        ),
    ];
    for (world, w, clearance) in cases {
        for base in zone_option_sets() {
            for v in [0.5, 1.0, 2.0] {
                let opts = TrajectoryOptions {
                    min_clearance: clearance,
                    ..with_speed(&base, v)
                };
                let plain = fit(world, &w, &opts).unwrap();
                let zoned = trajectory::fit_zoned(world, &w, &vec![v; w.len() - 1], &opts).unwrap();
                assert_eq!(zoned.trajectory, plain.trajectory, "v = {v}");
                assert_eq!(zoned.report.inserted, plain.report.inserted);
                assert_eq!(zoned.report.retime, plain.report.retime);
                let speeds = zoned.report.segment_speeds.unwrap();
                assert_eq!(speeds.len(), zoned.trajectory.segments().len());
                assert!(speeds.iter().all(|&s| s == v));
                assert_eq!(plain.report.segment_speeds, None);
            }
        }
    }
}

#[test]
fn zoned_fit_is_continuous_to_snap_at_zone_boundaries() {
    let world = open_world();
    for opts in zone_option_sets() {
        for (path, _) in zoned_paths() {
            let f = trajectory::fit_zoned(&world, &path.waypoints, &path.speeds, &opts).unwrap();
            let traj = &f.trajectory;
            let segs = traj.segments();
            let boundary_knots: Vec<usize> = path
                .boundaries()
                .iter()
                .map(|&b| {
                    let p = path.waypoints[b];
                    traj.waypoints().iter().position(|q| *q == p).unwrap()
                })
                .collect();
            assert!(!boundary_knots.is_empty());
            // Every interior knot, the boundaries among them: derivatives 0–4 agree.
            for i in 1..segs.len() {
                let left = segs[i - 1].eval(segs[i - 1].duration());
                let right = segs[i].eval(0.0);
                for j in 0..5 {
                    // Jerk and snap carry 1/T³, 1/T⁴ of short transition knots: 1e-8.
                    let scale = 1.0 + left[j].norm().max(right[j].norm());
                    let tol = if j < 3 { 1e-9 } else { 1e-8 };
                    assert!(
                        (left[j] - right[j]).norm() < tol * scale,
                        "{}: knot {i} (boundary: {}) derivative {j}: {:?} vs {:?}",
                        path.name,
                        boundary_knots.contains(&i),
                        left[j],
                        right[j]
                    );
                }
            }
            // The boundary speed is not zero: a real pass-through.
            for &k in &boundary_knots {
                assert!(traj.sample(traj.knot_times()[k]).vel.norm() > 0.05);
            }
        }
    }
}

#[test]
fn zoned_fit_respects_each_zones_speed_and_the_global_limits() {
    let world = open_world();
    for opts in zone_option_sets() {
        let limits = opts.limits().unwrap();
        for (path, _) in zoned_paths() {
            let f = trajectory::fit_zoned(&world, &path.waypoints, &path.speeds, &opts).unwrap();
            let st = zone_stats(&path, &f.trajectory, 0.5);
            for (z, r) in st.peak_ratio.iter().enumerate() {
                assert!(
                    *r <= 1.0 + 1e-3,
                    "{}: zone {z} at {r} of its speed",
                    path.name
                );
            }
            // Acceleration, jerk, thrust: global, as without zones (speed checked per zone).
            let lim = KinematicLimits {
                max_speed: f64::INFINITY,
                ..limits
            };
            let r = peak_ratios(&f.trajectory, &lim);
            assert!(
                r[1..].iter().all(|&x| x <= 1.0 + 1e-3),
                "{}: {r:?}",
                path.name
            );
            // The report's per-segment speeds agree with the zones: every segment lies in one
            // zone (knots of the zone joints are kept).
            let speeds = f.report.segment_speeds.as_ref().unwrap();
            assert_eq!(speeds.len(), f.trajectory.segments().len());
            for (seg, s) in f.trajectory.segments().iter().zip(speeds) {
                let mid = seg.start_time() + 0.5 * seg.duration();
                let p = f.trajectory.position(mid);
                // The input interval nearest to the midpoint carries the same speed.
                let (i, _) = path
                    .waypoints
                    .windows(2)
                    .map(|w| {
                        let d = w[1] - w[0];
                        let u = ((p - w[0]).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                        (p - (w[0] + d * u)).norm()
                    })
                    .enumerate()
                    .fold(
                        (0, f64::INFINITY),
                        |a, (i, d)| if d < a.1 { (i, d) } else { a },
                    );
                assert_eq!(*s, path.speeds[i], "{}", path.name);
            }
        }
    }
}

#[test]
fn zoned_fit_passes_through_a_speed_change_without_stopping_and_beats_cut_and_stop() {
    let world = open_world();
    for opts in zone_option_sets() {
        let (a, j) = match opts.allocation {
            TimeAllocation::Limits { max_accel, .. } => (max_accel, opts.max_jerk.unwrap()),
            _ => unreachable!(),
        };
        for (path, corner) in zoned_paths() {
            let f = trajectory::fit_zoned(&world, &path.waypoints, &path.speeds, &opts).unwrap();
            let st = zone_stats(&path, &f.trajectory, 1.0);
            let cut = cut_and_stop_duration(&world, &path, &opts);
            let fused = f.trajectory.duration();
            println!(
                "a = {a}, j = {j}: {:<44} fused {fused:6.2} s, cut-and-stop {cut:6.2} s                  ({:+5.1} %); peak/zone speed {:?}; min speed ±1 s of boundary {:?};                  transition {:?} m",
                path.name,
                100.0 * (fused / cut - 1.0),
                st.peak_ratio
                    .iter()
                    .map(|x| (x * 1e3).round() / 1e3)
                    .collect::<Vec<_>>(),
                st.min_boundary_speed
                    .iter()
                    .map(|x| (x * 1e3).round() / 1e3)
                    .collect::<Vec<_>>(),
                st.transition_len
                    .iter()
                    .map(|x| x.map(|x| (x * 1e3).round() / 1e3))
                    .collect::<Vec<_>>(),
            );
            assert!(fused < cut, "{}: fused {fused} s ≥ cut {cut} s", path.name);
            let zones = path.zones();
            for (b, vmin) in st.min_boundary_speed.iter().enumerate() {
                let lo = zones[b].1.min(zones[b + 1].1);
                let frac = if corner { 0.15 } else { 0.5 };
                assert!(
                    *vmin > frac * lo,
                    "{}: boundary {b}: min speed {vmin} ≤ {frac} × {lo}",
                    path.name
                );
            }
            // Where the faster zone is long enough to reach (0.9 of) its speed, it does so within
            // a bounded distance of the boundary: twice the constant-acceleration ramp plus the
            // distance covered during the jerk limit's a/j, plus 0.5 m.
            for (b, len) in st.transition_len.iter().enumerate() {
                let (v0, v1) = (zones[b].1, zones[b + 1].1);
                let (lo, hi) = (v0.min(v1), v0.max(v1));
                let bound = 2.0 * ((hi * hi - lo * lo) / (2.0 * a) + hi * a / j) + 0.5;
                let fast_len: f64 = {
                    let pts = &zones[if v0 > v1 { b } else { b + 1 }].0;
                    pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
                };
                // (At a turn the turn itself slows the vehicle further: printed, not bounded.)
                if !corner && fast_len > 2.0 * bound {
                    let len = len.unwrap_or_else(|| panic!("{}: never at speed", path.name));
                    assert!(
                        len <= bound,
                        "{}: transition {len} m > {bound} m",
                        path.name
                    );
                }
            }
        }
    }
}

#[test]
fn zoned_fit_keeps_clearance_on_a_map() {
    // The L corridor: fast down the first leg, slow round the corner and along the second; the
    // fused curve bulges at the corner and is repaired by inserting midpoints, which inherit
    // their segment's zone.
    // The speed changes on the second leg, after the corner (which bulges).
    let (world, mut w) = l_corridor();
    w.insert(2, Vector3::new(3.0, 0.4, 1.0));
    let speeds = [1.0, 1.0, 0.4];
    let path = ZonedPath {
        name: "L corridor",
        waypoints: w.clone(),
        speeds: speeds.to_vec(),
    };
    for base in zone_option_sets() {
        let opts = TrajectoryOptions {
            min_clearance: 0.3,
            ..base
        };
        let f = trajectory::fit_zoned(&world, &w, &speeds, &opts).unwrap();
        let r = &f.report;
        assert!(r.iterations > 1 && !r.inserted.is_empty(), "{r:?}");
        assert!(r.min_clearance >= 0.3);
        let tr = &f.trajectory;
        let n = 50_000;
        let min = (0..=n)
            .map(|k| world.clearance(&tr.position(tr.duration() * k as f64 / n as f64)))
            .fold(f64::INFINITY, f64::min);
        assert!(min >= 0.3 - 1e-4, "dense min clearance {min}");
        for p in &w {
            assert!(tr.waypoints().contains(p));
        }
        let st = zone_stats(&path, tr, 1.0);
        assert!(st.peak_ratio.iter().all(|&x| x <= 1.0 + 1e-3), "{st:?}");
        assert!(st.min_boundary_speed.iter().all(|&v| v > 0.1), "{st:?}");
        // Each inserted midpoint lies on an input interval; the segments on either side of it
        // carry that interval's speed.
        let speeds_out = r.segment_speeds.as_ref().unwrap();
        for m in &r.inserted {
            let k = tr.waypoints().iter().position(|q| q == m).unwrap();
            let i = w
                .windows(2)
                .position(|s| {
                    let d = s[1] - s[0];
                    let u = (m - s[0]).dot(&d) / d.norm_squared();
                    (0.0..=1.0).contains(&u) && (m - (s[0] + d * u)).norm() < 1e-9
                })
                .expect("on the polyline");
            assert_eq!((speeds_out[k - 1], speeds_out[k]), (speeds[i], speeds[i]));
        }
    }
}

#[test]
fn zoned_fit_rejects_bad_zones() {
    let world = open_world();
    let w = [
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(1.0, 0.0, 1.0),
        Vector3::new(2.0, 0.0, 1.0),
    ];
    let opts = TrajectoryOptions::default();
    for zones in [
        &[1.0][..],
        &[1.0, 0.0],
        &[1.0, f64::NAN],
        &[1.0, -1.0],
        &[1.0; 3],
    ] {
        assert!(
            matches!(
                trajectory::fit_zoned(&world, &w, zones, &opts),
                Err(TrajectoryError::InvalidOption {
                    name: "zone_speed",
                    ..
                })
            ),
            "{zones:?}"
        );
    }
    let seed = TrajectoryOptions {
        allocation: TimeAllocation::Seed,
        ..opts
    };
    assert!(matches!(
        trajectory::fit_zoned(&world, &w, &[1.0, 0.5], &seed),
        Err(TrajectoryError::InvalidOption {
            name: "allocation",
            ..
        })
    ));
    // Start = goal: a hold, no segments.
    let h = trajectory::fit_zoned(&world, &[w[0], w[0]], &[1.0], &opts).unwrap();
    assert_eq!(h.trajectory.duration(), 0.0);
}
