//! The O(m) minimum-jerk solve: a block-tridiagonal system in the interior knots' velocity and
//! acceleration, factored once and solved for x, y and z together.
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

use nalgebra::{Matrix2, Matrix2x3, Vector3};

use super::{BoundaryConditions, Segment, TrajectoryError};

/// Coefficients (α, β0, β1, γ0, γ1) of a piece's jerk or snap at one end in terms of its
/// Hermite data: Q · T^j = α Δ + β0 V0 + β1 V1 + γ0 A0 + γ1 A1, with Δ = p1 − p0, V = v T,
/// A = a T² (derived from the quintic Hermite basis; checked against a dense solve in tests).
const JERK_START: [f64; 5] = [60.0, -36.0, -24.0, -9.0, 3.0];
const JERK_END: [f64; 5] = [60.0, -24.0, -36.0, -3.0, 9.0];
const SNAP_START: [f64; 5] = [-360.0, 192.0, 168.0, 36.0, -24.0];
const SNAP_END: [f64; 5] = [360.0, -168.0, -192.0, -24.0, 36.0];

/// One block row of the system.
#[derive(Clone, Copy)]
struct Row {
    b: Matrix2<f64>,
    d: Matrix2<f64>,
    c: Matrix2<f64>,
    r: Matrix2x3<f64>,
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
fn continuity_row(p: &[Vector3<f64>], t: &[f64], k: usize) -> Row {
    let tk = knot_scale(t, k);
    let (ta, tb) = (t[k - 1], t[k]);
    let (ra, rb) = (tk / ta, tk / tb);
    let (sl, sr) = (tk / knot_scale(t, k - 1), tk / knot_scale(t, k + 1));
    let da = p[k] - p[k - 1];
    let db = p[k + 1] - p[k];
    let mut row = Row {
        b: Matrix2::zeros(),
        d: Matrix2::zeros(),
        c: Matrix2::zeros(),
        r: Matrix2x3::zeros(),
    };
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
    let t = durations;
    let p = waypoints;
    let tau = |k: usize| knot_scale(t, k);
    // Scaled known boundary unknowns x_0, x_m (rows: ṽ, ã; columns: x, y, z).
    let scaled = |v: &Vector3<f64>, a: &Vector3<f64>, s: f64| -> Matrix2x3<f64> {
        let mut x = Matrix2x3::zeros();
        x.set_row(0, &row3(&(v * s)));
        x.set_row(1, &row3(&(a * (s * s))));
        x
    };
    let x0 = scaled(&bc.start_vel, &bc.start_acc, tau(0));
    let xm = scaled(&bc.end_vel, &bc.end_acc, tau(m));

    let mut rows: Vec<Row> = Vec::with_capacity(m - 1);
    for k in 1..m {
        let mut row = continuity_row(p, t, k);
        if k == 1 {
            row.r -= row.b * x0;
            row.b = Matrix2::zeros();
        }
        if k == m - 1 {
            row.r -= row.c * xm;
            row.c = Matrix2::zeros();
        }
        rows.push(row);
    }

    factor_and_solve(&mut rows)?;

    // Physical knot states and pieces.
    let state = |k: usize| -> (Vector3<f64>, Vector3<f64>) {
        let x = if k == 0 {
            x0
        } else if k == m {
            xm
        } else {
            rows[k - 1].r
        };
        let s = tau(k);
        (x.row(0).transpose() / s, x.row(1).transpose() / (s * s))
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

/// Block Thomas elimination in place: on return `rows[k].r` holds x_k. The factorisation
/// (D'_k⁻¹ and the multipliers) is computed once and applied to all three columns at once.
fn factor_and_solve(rows: &mut [Row]) -> Result<(), TrajectoryError> {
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
        let inv = invert2(&row.d).ok_or(TrajectoryError::Singular { knot: k + 1 })?;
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
}
