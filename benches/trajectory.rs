//! Minimum-jerk solve cost: the O(m) block-tridiagonal solve (three axes) at 10/100/1000
//! segments against the seed's dense 6m×6m nalgebra LU at 100 segments, in the same run; and the
//! cost of sampling; and allocation + fit of the maze, the 30 m hall and the 6 km field,
//! time-optimal against the `limits` heuristic (issue 11).
//!
//! `cargo bench --bench trajectory`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::{DMatrix, Vector3};
use quadpilot::trajectory::Trajectory;

fn case(m: usize) -> (Vec<Vector3<f64>>, Vec<f64>) {
    // Deterministic, irregular: a 3D zigzag with varying segment lengths and durations.
    let w = (0..=m)
        .map(|i| {
            let f = i as f64;
            Vector3::new(0.3 * f, (0.7 * f).sin(), 1.0 + 0.3 * (1.3 * f).cos())
        })
        .collect();
    let t = (0..m)
        .map(|i| 0.4 + 0.3 * (i as f64 * 0.9).sin().abs())
        .collect();
    (w, t)
}

/// The seed's formulation: 6m normalised coefficients, 6m equations, dense LU, 3 RHS.
fn dense_solve(w: &[Vector3<f64>], t: &[f64]) -> DMatrix<f64> {
    let m = t.len();
    let n = 6 * m;
    let mut a = DMatrix::<f64>::zeros(n, n);
    let mut c = DMatrix::<f64>::zeros(n, 3);
    let falling = |k: usize, j: usize| -> f64 { ((k - j + 1)..=k).map(|x| x as f64).product() };
    let mut r = 0;
    a[(r, 0)] = 1.0;
    for j in 0..3 {
        c[(r, j)] = w[0][j];
    }
    r += 1;
    a[(r, 1)] = 1.0 / t[0];
    r += 1;
    a[(r, 2)] = 2.0 / (t[0] * t[0]);
    r += 1;
    let last = 6 * (m - 1);
    for k in 0..6 {
        a[(r, last + k)] = 1.0;
    }
    for j in 0..3 {
        c[(r, j)] = w[m][j];
    }
    r += 1;
    for k in 1..6 {
        a[(r, last + k)] = k as f64 / t[m - 1];
    }
    r += 1;
    for k in 2..6 {
        a[(r, last + k)] = falling(k, 2) / (t[m - 1] * t[m - 1]);
    }
    r += 1;
    for i in 0..m {
        if i > 0 {
            a[(r, 6 * i)] = 1.0;
            for j in 0..3 {
                c[(r, j)] = w[i][j];
            }
            r += 1;
        }
        if i + 1 < m {
            for k in 0..6 {
                a[(r, 6 * i + k)] = 1.0;
            }
            for j in 0..3 {
                c[(r, j)] = w[i + 1][j];
            }
            r += 1;
        }
    }
    for i in 0..m - 1 {
        for j in 1..=4 {
            for k in j..6 {
                a[(r, 6 * i + k)] = falling(k, j);
            }
            a[(r, 6 * (i + 1) + j)] = -falling(j, j) * (t[i] / t[i + 1]).powi(j as i32);
            r += 1;
        }
    }
    a.lu().solve(&c).expect("regular")
}

fn solve(c: &mut Criterion) {
    let mut g = c.benchmark_group("min_jerk_solve_3axes");
    for m in [10usize, 100, 1000] {
        let (w, t) = case(m);
        g.bench_with_input(BenchmarkId::new("banded", m), &m, |b, _| {
            b.iter(|| Trajectory::min_jerk(black_box(&w), black_box(&t)).unwrap())
        });
    }
    let (w, t) = case(100);
    g.sample_size(10);
    g.bench_function(BenchmarkId::new("dense_lu", 100), |b| {
        b.iter(|| dense_solve(black_box(&w), black_box(&t)))
    });
    g.finish();
}

fn sample(c: &mut Criterion) {
    let (w, t) = case(100);
    let traj = Trajectory::min_jerk(&w, &t).unwrap();
    let end = traj.duration();
    let mut g = c.benchmark_group("sample");
    // 1000 samples spread over the whole trajectory (binary search + Horner, all derivatives).
    g.bench_function("flat_output_x1000_m100", |b| {
        b.iter(|| {
            let mut acc = Vector3::zeros();
            for k in 0..1000 {
                acc += traj.sample(black_box(end * k as f64 / 1000.0)).snap;
            }
            acc
        })
    });
    g.bench_function("position_x1000_m100", |b| {
        b.iter(|| {
            let mut acc = Vector3::zeros();
            for k in 0..1000 {
                acc += traj.position(black_box(end * k as f64 / 1000.0));
            }
            acc
        })
    });
    g.finish();
}

/// The whole planner-facing pipeline on a 20 m staircase (40 segments, a turn every 2 m) in a
/// world with a row of blocks: allocation, retiming against the CrazyFlie limits and the
/// clearance check at 1 cm.
fn fit(c: &mut Criterion) {
    use quadpilot::trajectory::{fit, TrajectoryOptions};
    use quadpilot::world::{Aabb, World};
    let mut w = vec![Vector3::new(0.0, 0.0, 1.0)];
    for k in 0..10 {
        for _ in 0..4 {
            let l = *w.last().unwrap();
            let step = if k % 2 == 0 {
                Vector3::new(0.5, 0.0, 0.0)
            } else {
                Vector3::new(0.0, 0.5, 0.0)
            };
            w.push(l + step);
        }
    }
    let blocks = (0..20)
        .map(|i| {
            let x = -3.0 - 0.5 * i as f64;
            Aabb::from_extents([x, x + 0.2, 0.0, 10.0, 0.0, 3.0])
        })
        .collect();
    let world = World {
        bounds: Aabb::from_extents([-15.0, 20.0, -1.0, 20.0, 0.0, 3.0]),
        blocks,
    };
    let opts = TrajectoryOptions {
        min_clearance: 0.25,
        ..Default::default()
    };
    c.bench_function("fit/staircase_40seg_20blocks", |b| {
        b.iter(|| fit(black_box(&world), black_box(&w), &opts).unwrap())
    });
    // The same path in two speed zones (1.0 then 0.4 m/s from the middle): one fused trajectory.
    let zones: Vec<f64> = (0..w.len() - 1)
        .map(|i| if i < 20 { 1.0 } else { 0.4 })
        .collect();
    c.bench_function("fit_zoned/staircase_40seg_20blocks_2zones", |b| {
        b.iter(|| {
            quadpilot::trajectory::fit_zoned(black_box(&world), black_box(&w), &zones, &opts)
                .unwrap()
        })
    });
}

/// Issue 11: allocation + fit of a mission's planned route (the same waypoints `fly` fits),
/// under the time-optimal allocation (lab and race profiles) against today's `limits`
/// heuristic as the same-run baseline: the maze, the 30 m hall with 160 blocks
/// (tests/fixtures/hall/hall.json) and the 6 km field (tests/fixtures/field/field_6km.json).
fn allocation(c: &mut Criterion) {
    use quadpilot::app::CommonArgs;
    use quadpilot::flight::{self, prepare};
    for (group, file) in [
        ("allocation_fit/maze", "missions/maze.json"),
        ("allocation_fit/hall", "tests/fixtures/hall/hall.json"),
        (
            "allocation_fit/field_6km",
            "tests/fixtures/field/field_6km.json",
        ),
    ] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
        let mut g = c.benchmark_group(group);
        g.sample_size(20);
        for (name, alloc) in [
            ("optimal_lab", None),
            ("optimal_race", None),
            ("limits", Some("limits")),
        ] {
            let args = CommonArgs {
                profile: Some(
                    if name == "optimal_race" {
                        "race"
                    } else {
                        "lab"
                    }
                    .into(),
                ),
                time_alloc: alloc.map(str::to_string),
                ..CommonArgs::default()
            };
            let (mission, cfg) = args.load(&path).unwrap();
            let prep = flight::prepare(&mission, &cfg).unwrap();
            let route = prepare::Route {
                legs: prep.legs.clone(),
                dense_path: prep.dense_path.clone(),
                waypoints: prep.waypoints.clone(),
                zone_speed: vec![None; prep.waypoints.len() - 1],
                alternatives: vec![Vec::new(); prep.legs.len()],
            };
            let allocation = cfg
                .allocation
                .unwrap_or_else(|| flight::default_allocation(&mission, &cfg));
            let opts = prepare::trajectory_options_for(
                allocation,
                prep.thrust_to_mass,
                mission.robot_radius,
                mission.margin,
            );
            g.bench_function(name, |b| {
                b.iter(|| {
                    prepare::fit_route(black_box(&mission.world), &mut route.clone(), &opts)
                        .unwrap()
                })
            });
        }
        g.finish();
    }
}

criterion_group!(benches, solve, sample, fit, allocation);
criterion_main!(benches);
