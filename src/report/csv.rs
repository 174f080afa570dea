//! The flight as a CSV table: one row per control tick with the state the controller saw, the
//! reference it tracked and the command it sent. Column names carry their unit as a suffix
//! (`_m`, `_m_s`, `_m_s2`, `_rad`, `_rad_s`, `_N`; `_1` for dimensionless); frames are ENU world
//! and FLU body, as inside the stack. The state columns are what the controller was told (the
//! observation, delayed and noisy with mocap faults); `*_true_m` is the simulator's ground truth
//! where the link exposes it (else the observation again).

use crate::flight::Flight;
use std::io::Write;
use std::path::Path;

/// The header of [`write_ticks`], in column order.
pub const COLUMNS: &[&str] = &[
    "t_s",
    "sim_time_s",
    "x_m",
    "y_m",
    "z_m",
    "vx_m_s",
    "vy_m_s",
    "vz_m_s",
    "qw_1",
    "qx_1",
    "qy_1",
    "qz_1",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "p_rad_s",
    "q_rad_s",
    "r_rad_s",
    "rotor1_rad_s",
    "rotor2_rad_s",
    "rotor3_rad_s",
    "rotor4_rad_s",
    "x_ref_m",
    "y_ref_m",
    "z_ref_m",
    "vx_ref_m_s",
    "vy_ref_m_s",
    "vz_ref_m_s",
    "ax_ref_m_s2",
    "ay_ref_m_s2",
    "az_ref_m_s2",
    "yaw_ref_rad",
    "ex_m",
    "ey_m",
    "ez_m",
    "error_m",
    "fx_des_N",
    "fy_des_N",
    "fz_des_N",
    "thrust_cmd_N",
    "thrust_norm_1",
    "qw_des_1",
    "qx_des_1",
    "qy_des_1",
    "qz_des_1",
    "p_des_rad_s",
    "q_des_rad_s",
    "r_des_rad_s",
    "ax_int_m_s2",
    "ay_int_m_s2",
    "az_int_m_s2",
    "saturated_1",
    "x_true_m",
    "y_true_m",
    "z_true_m",
];

/// Write `flight` to `path` (one header line, then one row per tick). Returns the row count.
pub fn write_ticks(path: &Path, flight: &Flight) -> anyhow::Result<usize> {
    let f = std::fs::File::create(path)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    writeln!(w, "{}", COLUMNS.join(","))?;
    let mut row: Vec<f64> = Vec::with_capacity(COLUMNS.len());
    for k in &flight.ticks {
        let s = &k.state;
        let r = &k.reference;
        let o = &k.output;
        row.clear();
        row.push(k.t);
        row.push(s.time.secs());
        row.extend(s.position.iter());
        row.extend(s.velocity.iter());
        let q = s.attitude.quaternion();
        row.extend([q.w, q.i, q.j, q.k]);
        let (roll, pitch, yaw) = s.attitude.euler_angles();
        row.extend([roll, pitch, yaw]);
        row.extend(s.body_rates.iter());
        row.extend(s.rotor_speeds.iter());
        row.extend(r.pos.iter());
        row.extend(r.vel.iter());
        row.extend(r.acc.iter());
        row.push(r.yaw);
        let e = s.position - r.pos;
        row.extend(e.iter());
        row.push(e.norm());
        row.extend(o.force.iter());
        row.push(o.thrust.0);
        row.push(o.target.thrust.0);
        match o.target.attitude {
            Some(a) => {
                let q = a.quaternion();
                row.extend([q.w, q.i, q.j, q.k]);
            }
            None => row.extend([f64::NAN; 4]),
        }
        match o.target.body_rates {
            Some(w) => row.extend(w.iter()),
            None => row.extend([0.0; 3]),
        }
        row.extend(o.integral_accel.iter());
        row.push(if o.saturated { 1.0 } else { 0.0 });
        row.extend(k.position().iter());
        debug_assert_eq!(row.len(), COLUMNS.len());
        let line: Vec<String> = row.iter().map(|v| format_value(*v)).collect();
        writeln!(w, "{}", line.join(","))?;
    }
    w.flush()?;
    Ok(flight.ticks.len())
}

/// Shortest text that reads back to the same f64 (`NaN` for a missing value).
fn format_value(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v == v.trunc() && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v}")
    }
}
