//! The O(m) minimum-jerk solve: a block-tridiagonal system in the interior knots' velocity and
//! acceleration, factored once and solved for x, y and z together; and the minimum-snap solve
//! ([`min_snap_segments`]), the same with 3×3 blocks in velocity, acceleration and jerk.
//!
//! Each piece i is the quintic Hermite interpolant of (p, v, a) at its two knots, so the seed's
//! boundary, waypoint and derivative 1–2 continuity constraints hold by construction. What is
//! left are jerk and snap continuity at the m−1 interior knots: two equations per knot, each
//! touching only the knot and its two neighbours. With 2×2 blocks this is
//!
//! ```text
//!   B_k x_{k−1} + D_k x_k + C_k x_{k+1} = r_k      (k = 1 … m−1, x_k = (ṽ_k, ã_k))
//! ```
//!
//! These are the stationarity conditions of the (convex) jerk integral, so the matrix is a
//! row-scaled symmetric positive-definite one and block elimination without pivoting is safe.
//!
//! Scaling: knot k has a time scale τ_k (the shorter adjacent duration); its unknowns are
//! ṽ_k = v_k τ_k (metres) and ã_k = a_k τ_k² (metres), and its jerk/snap equations are multiplied
//! by τ_k³ / τ_k⁴. Every entry is then a power of a duration *ratio*, so the system is invariant
//! to the absolute time scale (T = 0.01 s or 100 s give the same numbers).

use nalgebra::{Matrix2, Matrix3, SMatrix, Vector3};

use super::{BoundaryConditions, Segment, TrajectoryError};

/// Coefficients (α, β0, β1, γ0, γ1) of a piece's jerk or snap at one end in terms of its
/// Hermite data: Q · T^j = α Δ + β0 V0 + β1 V1 + γ0 A0 + γ1 A1, with Δ = p1 − p0, V = v T,
/// A = a T² (derived from the quintic Hermite basis; checked against a dense solve in tests).
const JERK_START: [f64; 5] = [60.0, -36.0, -24.0, -9.0, 3.0];
const JERK_END: [f64; 5] = [60.0, -24.0, -36.0, -3.0, 9.0];
const SNAP_START: [f64; 5] = [-360.0, 192.0, 168.0, 36.0, -24.0];
const SNAP_END: [f64; 5] = [360.0, -168.0, -192.0, -24.0, 36.0];

/// One block row of the system, `N` unknowns per knot (2 for jerk: ṽ, ã; 3 for snap: ṽ, ã, j̃),
/// columns x, y, z.
#[derive(Clone, Copy)]
struct Row<const N: usize> {
    b: SMatrix<f64, N, N>,
    d: SMatrix<f64, N, N>,
    c: SMatrix<f64, N, N>,
    r: SMatrix<f64, N, 3>,
}

impl<const N: usize> Row<N> {
    fn zeros() -> Self {
        Row {
            b: SMatrix::zeros(),
            d: SMatrix::zeros(),
            c: SMatrix::zeros(),
            r: SMatrix::zeros(),
        }
    }
}

/// The scaled unknowns x_0 … x_m of every knot: the interior ones from the block rows of knots
/// 1 … m − 1 (`row_at`), the two ends known (`x0`, `xm`, folded into the right-hand sides).
fn solve_knots<const N: usize>(
    m: usize,
    row_at: impl Fn(usize) -> Row<N>,
    x0: SMatrix<f64, N, 3>,
    xm: SMatrix<f64, N, 3>,
    invert: fn(&SMatrix<f64, N, N>) -> Option<SMatrix<f64, N, N>>,
) -> Result<Vec<SMatrix<f64, N, 3>>, TrajectoryError> {
    let mut rows: Vec<Row<N>> = Vec::with_capacity(m - 1);
    for k in 1..m {
        let mut row = row_at(k);
        if k == 1 {
            row.r -= row.b * x0;
            row.b = SMatrix::zeros();
        }
        if k == m - 1 {
            row.r -= row.c * xm;
            row.c = SMatrix::zeros();
        }
        rows.push(row);
    }
    factor_and_solve(&mut rows, invert)?;
    let mut x = Vec::with_capacity(m + 1);
    x.push(x0);
    x.extend(rows.iter().map(|r| r.r));
    x.push(xm);
    Ok(x)
}

/// Scaled knot unknowns whose first rows are ṽ = v s and ã = a s² (the rest zero).
fn scaled<const N: usize>(v: &Vector3<f64>, a: &Vector3<f64>, s: f64) -> SMatrix<f64, N, 3> {
    let mut x = SMatrix::<f64, N, 3>::zeros();
    x.set_row(0, &row3(&(v * s)));
    x.set_row(1, &row3(&(a * (s * s))));
    x
}

/// Check inputs; returns m.
pub(crate) fn validate(
    waypoints: &[Vector3<f64>],
    durations: &[f64],
) -> Result<usize, TrajectoryError> {
    if waypoints.len() < 2 {
        return Err(TrajectoryError::TooFewWaypoints {
            got: waypoints.len(),
        });
    }
    if durations.len() + 1 != waypoints.len() {
        return Err(TrajectoryError::DurationCount {
            waypoints: waypoints.len(),
            durations: durations.len(),
        });
    }
    if let Some(i) = waypoints
        .iter()
        .position(|p| !p.iter().all(|x| x.is_finite()))
    {
        return Err(TrajectoryError::NonFinite {
            what: "waypoint",
            index: i,
        });
    }
    if let Some(i) = durations.iter().position(|t| !(t.is_finite() && *t > 0.0)) {
        return Err(TrajectoryError::InvalidDuration {
            segment: i,
            value: durations[i],
        });
    }
    Ok(durations.len())
}

/// Row vector (3 columns) from a Vector3.
#[inline]
fn row3(v: &Vector3<f64>) -> nalgebra::RowVector3<f64> {
    v.transpose()
}

/// Time scale τ_k of knot `k` of `m = t.len()` segments: the shorter adjacent duration.
fn knot_scale(t: &[f64], k: usize) -> f64 {
    let m = t.len();
    if k == 0 {
        t[0]
    } else if k == m {
        t[m - 1]
    } else {
        t[k - 1].min(t[k])
    }
}

/// The block row of interior knot `k`: snap (row 0) and jerk (row 1) continuity between the
/// pieces before and after it, in the scaled unknowns of knots k − 1, k, k + 1.
fn continuity_row(p: &[Vector3<f64>], t: &[f64], k: usize) -> Row<2> {
    let tk = knot_scale(t, k);
    let (ta, tb) = (t[k - 1], t[k]);
    let (ra, rb) = (tk / ta, tk / tb);
    let (sl, sr) = (tk / knot_scale(t, k - 1), tk / knot_scale(t, k + 1));
    let da = p[k] - p[k - 1];
    let db = p[k + 1] - p[k];
    let mut row = Row::<2>::zeros();
    // Equation e (0: snap, order 4; 1: jerk, order 3): Q_end(a) − Q_start(b) = 0.
    for (e, (end, start, j)) in [(SNAP_END, SNAP_START, 4), (JERK_END, JERK_START, 3)]
        .into_iter()
        .enumerate()
    {
        let pa = ra.powi(j - 2); // ρ_a^{j−2}
        let pb = rb.powi(j - 2);
        // Segment a: its start knot is k−1 (B), its end knot is k (D).
        row.b[(e, 0)] += end[1] * pa * ra * sl;
        row.b[(e, 1)] += end[3] * pa * sl * sl;
        row.d[(e, 0)] += end[2] * pa * ra;
        row.d[(e, 1)] += end[4] * pa;
        // Segment b (subtracted): its start knot is k (D), its end knot is k+1 (C).
        row.d[(e, 0)] -= start[1] * pb * rb;
        row.d[(e, 1)] -= start[3] * pb;
        row.c[(e, 0)] -= start[2] * pb * rb * sr;
        row.c[(e, 1)] -= start[4] * pb * sr * sr;
        // Right-hand side: −(α_end ρa^j Δa − α_start ρb^j Δb).
        let rhs = -(da * (end[0] * pa * ra * ra) - db * (start[0] * pb * rb * rb));
        row.r.set_row(e, &row3(&rhs));
    }
    row
}

/// Solve for the knot velocities and accelerations (physical units), m + 1 of each, and build the
/// pieces. O(m) time, three O(m) vectors.
pub fn min_jerk_segments(
    waypoints: &[Vector3<f64>],
    durations: &[f64],
    bc: &BoundaryConditions,
) -> Result<Vec<Segment>, TrajectoryError> {
    let m = validate(waypoints, durations)?;
    check_boundary(bc)?;
    let t = durations;
    let p = waypoints;
    let tau = |k: usize| knot_scale(t, k);
    let x = solve_knots(
        m,
        |k| continuity_row(p, t, k),
        scaled(&bc.start_vel, &bc.start_acc, tau(0)),
        scaled(&bc.end_vel, &bc.end_acc, tau(m)),
        invert2,
    )?;
    // Physical knot states and pieces.
    let state = |k: usize| -> (Vector3<f64>, Vector3<f64>) {
        let s = tau(k);
        (
            x[k].row(0).transpose() / s,
            x[k].row(1).transpose() / (s * s),
        )
    };
    let mut segments = Vec::with_capacity(m);
    let mut start = 0.0;
    let (mut v0, mut a0) = state(0);
    for i in 0..m {
        let (v1, a1) = state(i + 1);
        segments.push(Segment::hermite(
            start,
            t[i],
            [p[i], v0, a0],
            [p[i + 1], v1, a1],
        ));
        start += t[i];
        v0 = v1;
        a0 = a1;
    }
    Ok(segments)
}

/// Finite boundary velocities and accelerations.
fn check_boundary(bc: &BoundaryConditions) -> Result<(), TrajectoryError> {
    for (i, v) in [bc.start_vel, bc.start_acc, bc.end_vel, bc.end_acc]
        .iter()
        .enumerate()
    {
        if !v.iter().all(|x| x.is_finite()) {
            return Err(TrajectoryError::NonFinite {
                what: "boundary condition",
                index: i,
            });
        }
    }
    Ok(())
}

/// Block Thomas elimination in place: on return `rows[k].r` holds x_k. The factorisation
/// (D'_k⁻¹ and the multipliers) is computed once and applied to all three columns at once.
fn factor_and_solve<const N: usize>(
    rows: &mut [Row<N>],
    invert: fn(&SMatrix<f64, N, N>) -> Option<SMatrix<f64, N, N>>,
) -> Result<(), TrajectoryError> {
    let n = rows.len();
    if n == 0 {
        return Ok(());
    }
    // Forward: D'_k = D_k − B_k D'_{k−1}⁻¹ C_{k−1};  r'_k = r_k − B_k D'_{k−1}⁻¹ r'_{k−1}.
    // Store D'_k⁻¹ in `d` and D'_k⁻¹ C_k in `c` (for the back substitution).
    for k in 0..n {
        if k > 0 {
            let (prev, cur) = rows.split_at_mut(k);
            let prev = &prev[k - 1];
            let cur = &mut cur[0];
            // prev.c = D'_{k−1}⁻¹ C_{k−1}, prev.r = D'_{k−1}⁻¹ r'_{k−1}.
            cur.d -= cur.b * prev.c;
            cur.r -= cur.b * prev.r;
        }
        let row = &mut rows[k];
        let inv = invert(&row.d).ok_or(TrajectoryError::Singular { knot: k + 1 })?;
        row.d = inv;
        row.c = inv * row.c;
        row.r = inv * row.r;
    }
    // Back: x_k = D'_k⁻¹ r'_k − D'_k⁻¹ C_k x_{k+1}.
    for k in (0..n - 1).rev() {
        let next = rows[k + 1].r;
        let row = &mut rows[k];
        row.r -= row.c * next;
    }
    Ok(())
}

/// 2×2 inverse with a relative singularity test.
#[inline]
fn invert2(m: &Matrix2<f64>) -> Option<Matrix2<f64>> {
    let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)];
    let scale = m.abs().max();
    if !(det.is_finite() && det.abs() > 1e-300 && det.abs() > 1e-14 * scale * scale) {
        return None;
    }
    let inv_det = 1.0 / det;
    Some(Matrix2::new(
        m[(1, 1)] * inv_det,
        -m[(0, 1)] * inv_det,
        -m[(1, 0)] * inv_det,
        m[(0, 0)] * inv_det,
    ))
}

// ---------------------------------------------------------------------------------------------
// Minimum snap: the same structure one order up.
//
// Each piece is the septic Hermite interpolant of (p, v, a, j) at its two knots
// ([`Segment::hermite7`]), so waypoints and continuity of derivatives 1–3 hold by construction;
// the unknowns are (ṽ_k, ã_k, j̃_k) = (v τ, a τ², j τ³) at the interior knots and the equations
// continuity of derivatives 6, 5 and 4 (in that order: the stationarity conditions of the snap
// integral with respect to v, a and j — integrating ∫ p⁗ δp⁗ by parts leaves the jump of p⁽⁶⁾
// against δv, of p⁽⁵⁾ against δa, of p⁽⁴⁾ against δj), each scaled by τ_k^order. So the matrix is
// again a row-scaled symmetric positive-definite one, with 3×3 blocks, eliminated without
// pivoting; the scaling makes every entry a power of a duration ratio, as for jerk. The ends
// have zero jerk besides the boundary velocity and acceleration (rest-to-rest: v = a = j = 0).

/// Derivative 4, 5 and 6 of a septic Hermite piece at its start and end in terms of its data:
/// Q · T^j = α Δ + β0 V0 + β1 V1 + γ0 A0 + γ1 A1 + δ0 J0 + δ1 J1 with Δ = p1 − p0, V = v T,
/// A = a T², J = j T³ (from the septic Hermite basis; checked against a dense solve in tests).
const D4_START: [f64; 7] = [840.0, -480.0, -360.0, -120.0, 60.0, -16.0, -4.0];
const D4_END: [f64; 7] = [-840.0, 360.0, 480.0, 60.0, -120.0, 4.0, 16.0];
const D5_START: [f64; 7] = [-10080.0, 5400.0, 4680.0, 1200.0, -840.0, 120.0, 60.0];
const D5_END: [f64; 7] = [-10080.0, 4680.0, 5400.0, 840.0, -1200.0, 60.0, 120.0];
const D6_START: [f64; 7] = [50400.0, -25920.0, -24480.0, -5400.0, 4680.0, -480.0, -360.0];
const D6_END: [f64; 7] = [-50400.0, 24480.0, 25920.0, 4680.0, -5400.0, 360.0, 480.0];

/// The block row of interior knot `k` for minimum snap: continuity of derivatives 6, 5, 4.
fn snap_continuity_row(p: &[Vector3<f64>], t: &[f64], k: usize) -> Row<3> {
    let tk = knot_scale(t, k);
    let (ta, tb) = (t[k - 1], t[k]);
    let (ra, rb) = (tk / ta, tk / tb);
    let (sl, sr) = (tk / knot_scale(t, k - 1), tk / knot_scale(t, k + 1));
    let da = p[k] - p[k - 1];
    let db = p[k + 1] - p[k];
    let mut row = Row::<3>::zeros();
    for (e, (end, start, j)) in [
        (D6_END, D6_START, 6),
        (D5_END, D5_START, 5),
        (D4_END, D4_START, 4),
    ]
    .into_iter()
    .enumerate()
    {
        // The order-n datum of a knot enters piece i as x̃ (T_i/τ_knot)^n; times τ_k^j / T_i^j.
        for n in 1..=3 {
            let col = n - 1;
            let pa = ra.powi(j - n as i32);
            let pb = rb.powi(j - n as i32);
            let ni = n as i32;
            // Segment a: start knot k−1 (B), end knot k (D).
            row.b[(e, col)] += end[2 * n - 1] * pa * sl.powi(ni);
            row.d[(e, col)] += end[2 * n] * pa;
            // Segment b (subtracted): start knot k (D), end knot k+1 (C).
            row.d[(e, col)] -= start[2 * n - 1] * pb;
            row.c[(e, col)] -= start[2 * n] * pb * sr.powi(ni);
        }
        let rhs = -(da * (end[0] * ra.powi(j)) - db * (start[0] * rb.powi(j)));
        row.r.set_row(e, &row3(&rhs));
    }
    row
}

/// The minimum-snap pieces: solve for the knot velocities, accelerations and jerks (zero jerk
/// at both ends) and build septic Hermite pieces. O(m) time, as [`min_jerk_segments`].
pub fn min_snap_segments(
    waypoints: &[Vector3<f64>],
    durations: &[f64],
    bc: &BoundaryConditions,
) -> Result<Vec<Segment>, TrajectoryError> {
    let m = validate(waypoints, durations)?;
    check_boundary(bc)?;
    let t = durations;
    let p = waypoints;
    let tau = |k: usize| knot_scale(t, k);
    // Zero jerk at both ends besides the boundary velocity and acceleration.
    let x = solve_knots(
        m,
        |k| snap_continuity_row(p, t, k),
        scaled(&bc.start_vel, &bc.start_acc, tau(0)),
        scaled(&bc.end_vel, &bc.end_acc, tau(m)),
        invert3,
    )?;
    let state = |k: usize| -> [Vector3<f64>; 3] {
        let s = tau(k);
        [
            x[k].row(0).transpose() / s,
            x[k].row(1).transpose() / (s * s),
            x[k].row(2).transpose() / (s * s * s),
        ]
    };
    let mut segments = Vec::with_capacity(m);
    let mut start = 0.0;
    let mut from = state(0);
    for i in 0..m {
        let to = state(i + 1);
        segments.push(Segment::hermite7(
            start,
            t[i],
            [p[i], from[0], from[1], from[2]],
            [p[i + 1], to[0], to[1], to[2]],
        ));
        start += t[i];
        from = to;
    }
    Ok(segments)
}

/// 3×3 inverse with a relative singularity test (as [`invert2`]).
#[inline]
fn invert3(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let det = m.determinant();
    let scale = m.abs().max();
    if !(det.is_finite() && det.abs() > 1e-300 && det.abs() > 1e-14 * scale * scale * scale) {
        return None;
    }
    m.try_inverse()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Jerk/snap continuity at interior knots for very short and very long durations.
    #[test]
    fn scale_invariant() {
        let w: Vec<Vector3<f64>> = (0..6)
            .map(|i| Vector3::new(i as f64, (i * i % 3) as f64, 0.1 * i as f64))
            .collect();
        for scale in [0.01, 1.0, 100.0] {
            let d: Vec<f64> = [1.0, 0.5, 2.0, 1.0, 0.7]
                .iter()
                .map(|x| x * scale)
                .collect();
            let segs = min_jerk_segments(&w, &d, &BoundaryConditions::rest()).unwrap();
            for i in 0..segs.len() - 1 {
                let l = segs[i].eval(segs[i].duration());
                let r = segs[i + 1].eval(0.0);
                for j in 0..5 {
                    let tol = 1e-9 * (1.0 + l[j].norm().max(r[j].norm()));
                    assert!(
                        (l[j] - r[j]).norm() < tol,
                        "scale {scale} knot {i} deriv {j}"
                    );
                }
            }
        }
    }

    fn snap_example() -> (Vec<Vector3<f64>>, Vec<f64>) {
        let w = vec![
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(1.0, 0.5, 1.2),
            Vector3::new(1.5, 1.5, 1.0),
            Vector3::new(2.5, 1.0, 0.6),
            Vector3::new(3.0, 2.0, 1.0),
        ];
        (w, vec![1.0, 0.6, 1.5, 0.8])
    }

    /// ∫|p⁗|² dt over all pieces, exactly (5-point Gauss–Legendre; the integrand has degree 6).
    fn snap_integral(segs: &[Segment]) -> f64 {
        let x = [
            0.0,
            -0.538_469_310_105_683_1,
            0.538_469_310_105_683_1,
            -0.906_179_845_938_664,
            0.906_179_845_938_664,
        ];
        let wt = [
            0.568_888_888_888_888_9,
            0.478_628_670_499_366_5,
            0.478_628_670_499_366_5,
            0.236_926_885_056_189_1,
            0.236_926_885_056_189_1,
        ];
        segs.iter()
            .map(|s| {
                let h = s.duration() / 2.0;
                x.iter()
                    .zip(wt)
                    .map(|(xi, wi)| wi * h * s.eval(h * (1.0 + xi))[4].norm_squared())
                    .sum::<f64>()
            })
            .sum()
    }

    /// The septic Hermite pieces' coefficients and the banded solve agree with the seed's
    /// formulation: a dense 8m × 8m system in monomial coefficients (waypoints, rest ends with
    /// zero jerk, derivatives 1–6 continuous), solved by LU.
    #[test]
    fn min_snap_matches_a_dense_solve() {
        let (w, t) = snap_example();
        let m = t.len();
        let n = 8 * m;
        // Row of the k-th derivative of τ^0..τ^7 at τ.
        let basis = |tau: f64, k: usize| -> [f64; 8] {
            let mut r = [0.0; 8];
            for (i, ri) in r.iter_mut().enumerate().skip(k) {
                let f: f64 = (i - k + 1..=i).map(|x| x as f64).product();
                *ri = f * tau.powi((i - k) as i32);
            }
            r
        };
        let mut a = nalgebra::DMatrix::<f64>::zeros(n, n);
        let mut rhs = nalgebra::DMatrix::<f64>::zeros(n, 3);
        let mut row = 0;
        let put =
            |a: &mut nalgebra::DMatrix<f64>, row: usize, piece: usize, b: [f64; 8], sign: f64| {
                for (i, bi) in b.iter().enumerate() {
                    a[(row, 8 * piece + i)] += sign * bi;
                }
            };
        for i in 0..m {
            put(&mut a, row, i, basis(0.0, 0), 1.0);
            rhs.set_row(row, &w[i].transpose());
            row += 1;
            put(&mut a, row, i, basis(t[i], 0), 1.0);
            rhs.set_row(row, &w[i + 1].transpose());
            row += 1;
        }
        for k in 1..=3 {
            put(&mut a, row, 0, basis(0.0, k), 1.0);
            row += 1;
            put(&mut a, row, m - 1, basis(t[m - 1], k), 1.0);
            row += 1;
        }
        for (i, &ti) in t.iter().enumerate().take(m - 1) {
            for k in 1..=6 {
                put(&mut a, row, i, basis(ti, k), 1.0);
                put(&mut a, row, i + 1, basis(0.0, k), -1.0);
                row += 1;
            }
        }
        assert_eq!(row, n);
        let coef = a.lu().solve(&rhs).expect("dense system solvable");
        let segs = min_snap_segments(&w, &t, &BoundaryConditions::rest()).unwrap();
        for (i, seg) in segs.iter().enumerate() {
            assert_eq!(seg.degree(), 7);
            for (k, c) in seg.coefficients().iter().enumerate() {
                let r = coef.row(8 * i + k);
                let dense = Vector3::new(r[0], r[1], r[2]);
                assert!(
                    (c - dense).norm() < 1e-9 * (1.0 + dense.norm()),
                    "piece {i} coefficient {k}: {c:?} vs {dense:?}"
                );
            }
        }
    }

    /// Derivatives 0–6 continuous at every interior knot, jerk zero at the rest ends, for very
    /// short and very long durations (the scaling).
    #[test]
    fn min_snap_is_c6_and_scale_invariant() {
        let (w, t) = snap_example();
        for scale in [0.01, 1.0, 100.0] {
            let d: Vec<f64> = t.iter().map(|x| x * scale).collect();
            let segs = min_snap_segments(&w, &d, &BoundaryConditions::rest()).unwrap();
            for i in 0..segs.len() - 1 {
                for order in 0..=6 {
                    let l = segs[i].derivative(segs[i].duration(), order);
                    let r = segs[i + 1].derivative(0.0, order);
                    let tol = 1e-9 * (1.0 + l.norm().max(r.norm()));
                    assert!(
                        (l - r).norm() < tol,
                        "scale {scale} knot {} derivative {order}: {l:?} vs {r:?}",
                        i + 1
                    );
                }
                // eval agrees with the power sum.
                let e = segs[i].eval(0.3 * segs[i].duration());
                for (order, v) in e.iter().enumerate() {
                    let p = segs[i].derivative(0.3 * segs[i].duration(), order);
                    assert!((v - p).norm() <= 1e-9 * (1.0 + p.norm()));
                }
            }
            let last = segs.last().unwrap();
            for order in 1..=3 {
                let big = segs[0].derivative(0.5 * segs[0].duration(), order).norm();
                assert!(segs[0].derivative(0.0, order).norm() < 1e-9 * big);
                let big = last.derivative(0.5 * last.duration(), order).norm();
                assert!(last.derivative(last.duration(), order).norm() < 1e-9 * big);
            }
        }
    }

    /// The solve minimises the snap integral: moving any interior knot's velocity,
    /// acceleration or jerk (keeping the pieces septic Hermite) raises it.
    #[test]
    fn min_snap_minimises_the_snap_integral() {
        let (w, t) = snap_example();
        let segs = min_snap_segments(&w, &t, &BoundaryConditions::rest()).unwrap();
        let best = snap_integral(&segs);
        // Knot data (v, a, j) of the solution.
        let m = t.len();
        let knot = |k: usize| -> [Vector3<f64>; 3] {
            if k == m {
                let s = &segs[m - 1];
                let e = s.eval(s.duration());
                [e[1], e[2], e[3]]
            } else {
                let e = segs[k].eval(0.0);
                [e[1], e[2], e[3]]
            }
        };
        let data: Vec<[Vector3<f64>; 3]> = (0..=m).map(knot).collect();
        let rebuild = |data: &[[Vector3<f64>; 3]]| -> Vec<Segment> {
            let mut start = 0.0;
            (0..m)
                .map(|i| {
                    let [v0, a0, j0] = data[i];
                    let [v1, a1, j1] = data[i + 1];
                    let s =
                        Segment::hermite7(start, t[i], [w[i], v0, a0, j0], [w[i + 1], v1, a1, j1]);
                    start += t[i];
                    s
                })
                .collect()
        };
        assert!((snap_integral(&rebuild(&data)) - best).abs() <= 1e-9 * best);
        for k in 1..m {
            for order in 0..3 {
                for axis in 0..3 {
                    for eps in [1e-3, -1e-3] {
                        let mut d = data.clone();
                        d[k][order][axis] += eps;
                        let worse = snap_integral(&rebuild(&d));
                        assert!(
                            worse > best,
                            "knot {k} derivative {} axis {axis} by {eps}: {worse} ≤ {best}",
                            order + 1
                        );
                    }
                }
            }
        }
    }

    /// Non-rest boundary velocity and acceleration are met (jerk zero at both ends).
    #[test]
    fn min_snap_meets_boundary_conditions() {
        let (w, t) = snap_example();
        let bc = BoundaryConditions {
            start_vel: Vector3::new(0.5, 0.0, 0.1),
            start_acc: Vector3::new(0.0, 1.0, 0.0),
            end_vel: Vector3::new(-0.2, 0.3, 0.0),
            end_acc: Vector3::new(0.4, 0.0, -0.3),
        };
        let segs = min_snap_segments(&w, &t, &bc).unwrap();
        let first = segs[0].eval(0.0);
        let last = segs[3].eval(segs[3].duration());
        assert!((first[1] - bc.start_vel).norm() < 1e-12);
        assert!((first[2] - bc.start_acc).norm() < 1e-12);
        assert!((last[1] - bc.end_vel).norm() < 1e-12);
        assert!((last[2] - bc.end_acc).norm() < 1e-12);
        assert!(first[3].norm() < 1e-9 && last[3].norm() < 1e-9);
        assert!((last[0] - w[4]).norm() < 1e-12);
    }
}
