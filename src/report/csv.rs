//! The flight as a CSV table: one row per control tick with the state the controller saw, the
//! reference it tracked and the command it sent. Column names carry their unit as a suffix
//! (`_m`, `_m_s`, `_m_s2`, `_rad`, `_rad_s`, `_N`; `_1` for dimensionless); frames are ENU world
//! and FLU body, as inside the stack. The state columns are what the controller was told (the
//! observation, delayed and noisy with mocap faults); `*_true_m` is the simulator's ground truth
//! where the link exposes it (else the observation again).

use crate::flight::{Flight, Tick};
use serde::Serialize;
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

/// One row of `flight.csv`: the field names are [`COLUMNS`], in order (a unit test holds them
/// together).
#[derive(Serialize)]
#[allow(non_snake_case)]
struct TickRow {
    t_s: f64,
    sim_time_s: f64,
    x_m: f64,
    y_m: f64,
    z_m: f64,
    vx_m_s: f64,
    vy_m_s: f64,
    vz_m_s: f64,
    qw_1: f64,
    qx_1: f64,
    qy_1: f64,
    qz_1: f64,
    roll_rad: f64,
    pitch_rad: f64,
    yaw_rad: f64,
    p_rad_s: f64,
    q_rad_s: f64,
    r_rad_s: f64,
    rotor1_rad_s: f64,
    rotor2_rad_s: f64,
    rotor3_rad_s: f64,
    rotor4_rad_s: f64,
    x_ref_m: f64,
    y_ref_m: f64,
    z_ref_m: f64,
    vx_ref_m_s: f64,
    vy_ref_m_s: f64,
    vz_ref_m_s: f64,
    ax_ref_m_s2: f64,
    ay_ref_m_s2: f64,
    az_ref_m_s2: f64,
    yaw_ref_rad: f64,
    ex_m: f64,
    ey_m: f64,
    ez_m: f64,
    error_m: f64,
    fx_des_N: f64,
    fy_des_N: f64,
    fz_des_N: f64,
    thrust_cmd_N: f64,
    thrust_norm_1: f64,
    qw_des_1: f64,
    qx_des_1: f64,
    qy_des_1: f64,
    qz_des_1: f64,
    p_des_rad_s: f64,
    q_des_rad_s: f64,
    r_des_rad_s: f64,
    ax_int_m_s2: f64,
    ay_int_m_s2: f64,
    az_int_m_s2: f64,
    saturated_1: f64,
    x_true_m: f64,
    y_true_m: f64,
    z_true_m: f64,
}

impl TickRow {
    fn of(k: &Tick) -> TickRow {
        let (s, r, o) = (&k.state, &k.reference, &k.output);
        let q = s.attitude.quaternion();
        let (roll, pitch, yaw) = s.attitude.euler_angles();
        let e = s.position - r.pos;
        // No attitude target (rates only): NaN, as "not commanded".
        let qd = o
            .target
            .attitude
            .map(|a| {
                let q = a.quaternion();
                [q.w, q.i, q.j, q.k]
            })
            .unwrap_or([f64::NAN; 4]);
        let wd = o.target.body_rates.unwrap_or_default();
        let truth = k.position();
        TickRow {
            t_s: k.t,
            sim_time_s: s.time.secs(),
            x_m: s.position.x,
            y_m: s.position.y,
            z_m: s.position.z,
            vx_m_s: s.velocity.x,
            vy_m_s: s.velocity.y,
            vz_m_s: s.velocity.z,
            qw_1: q.w,
            qx_1: q.i,
            qy_1: q.j,
            qz_1: q.k,
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: yaw,
            p_rad_s: s.body_rates.x,
            q_rad_s: s.body_rates.y,
            r_rad_s: s.body_rates.z,
            rotor1_rad_s: s.rotor_speeds[0],
            rotor2_rad_s: s.rotor_speeds[1],
            rotor3_rad_s: s.rotor_speeds[2],
            rotor4_rad_s: s.rotor_speeds[3],
            x_ref_m: r.pos.x,
            y_ref_m: r.pos.y,
            z_ref_m: r.pos.z,
            vx_ref_m_s: r.vel.x,
            vy_ref_m_s: r.vel.y,
            vz_ref_m_s: r.vel.z,
            ax_ref_m_s2: r.acc.x,
            ay_ref_m_s2: r.acc.y,
            az_ref_m_s2: r.acc.z,
            yaw_ref_rad: r.yaw,
            ex_m: e.x,
            ey_m: e.y,
            ez_m: e.z,
            error_m: e.norm(),
            fx_des_N: o.force.x,
            fy_des_N: o.force.y,
            fz_des_N: o.force.z,
            thrust_cmd_N: o.thrust.0,
            thrust_norm_1: o.target.thrust.0,
            qw_des_1: qd[0],
            qx_des_1: qd[1],
            qy_des_1: qd[2],
            qz_des_1: qd[3],
            p_des_rad_s: wd.x,
            q_des_rad_s: wd.y,
            r_des_rad_s: wd.z,
            ax_int_m_s2: o.integral_accel.x,
            ay_int_m_s2: o.integral_accel.y,
            az_int_m_s2: o.integral_accel.z,
            saturated_1: if o.saturated { 1.0 } else { 0.0 },
            x_true_m: truth.x,
            y_true_m: truth.y,
            z_true_m: truth.z,
        }
    }
}

/// Write `flight` to `path` (one header line, then one row per tick). Returns the row count.
pub fn write_ticks(path: &Path, flight: &Flight) -> anyhow::Result<usize> {
    let mut w = csv::Writer::from_path(path)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
    // The header even for a flight without ticks (serialize writes it before the first row).
    if flight.ticks.is_empty() {
        w.write_record(COLUMNS)?;
    }
    for k in &flight.ticks {
        w.serialize(TickRow::of(k))?;
    }
    w.flush()?;
    Ok(flight.ticks.len())
}

/// Write a swarm's flights to `path`: the columns of [`write_ticks`] after a first column
/// `vehicle` (system id: `flights[i]` is vehicle i + 1), vehicle by vehicle, tick by tick.
/// Returns the row count.
pub fn write_swarm_ticks(path: &Path, flights: &[Flight]) -> anyhow::Result<usize> {
    let mut w = csv::WriterBuilder::new()
        .has_headers(false)
        .from_path(path)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", path.display()))?;
    let mut header = vec!["vehicle"];
    header.extend(COLUMNS.iter().copied());
    w.write_record(&header)?;
    // Each row is the vehicle's id and the single-vehicle row, serialized as one record.
    let mut rows = 0;
    for (i, f) in flights.iter().enumerate() {
        for k in &f.ticks {
            w.serialize((i + 1, TickRow::of(k)))?;
            rows += 1;
        }
    }
    w.flush()?;
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_row_type_has_the_documented_columns_in_order() {
        let mut w = csv::Writer::from_writer(Vec::new());
        let tick = Tick {
            t: 0.0,
            state: qp_wire::VehicleState::at_rest(nalgebra::Vector3::zeros()),
            truth: None,
            reference: crate::trajectory::FlatOutput::hold(nalgebra::Vector3::zeros(), 0.0),
            output: crate::control::ControlOutput {
                target: qp_wire::AttitudeTarget::level(0.0, qp_wire::NormThrust(0.5)),
                force: nalgebra::Vector3::zeros(),
                thrust: qp_wire::Newtons(0.3),
                saturated: false,
                integral_accel: nalgebra::Vector3::zeros(),
            },
        };
        let row = TickRow::of(&tick);
        w.serialize(row).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        assert_eq!(header, COLUMNS);
    }
}
