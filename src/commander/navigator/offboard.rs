//! Offboard (OFFBOARD): the reference follows the setpoints a GCS streams — a position target
//! is approached in a straight, unplanned move at most at the cruise speed (as PX4 offboard
//! does), a velocity target is integrated. Entry and loss of the stream are the commander's
//! (`failsafe.rs`).

use crate::commander::OffboardSetpoint;
use crate::trajectory::FlatOutput;
use nalgebra::Vector3;

/// Move the offboard reference toward the setpoint: position targets are approached at most at
/// `max_speed` (a straight, unplanned move, as PX4 offboard does), velocity targets integrate.
pub(super) fn reference(
    r: &FlatOutput,
    sp: &OffboardSetpoint,
    dt: f64,
    max_speed: f64,
) -> FlatOutput {
    let mut out = *r;
    let ff_vel = sp.vel.unwrap_or_else(Vector3::zeros);
    match sp.pos {
        Some(p) => {
            let err = p - r.pos;
            let step = max_speed * dt;
            let mv = if err.norm() > step && step > 0.0 {
                err * (step / err.norm())
            } else {
                err
            };
            out.pos = r.pos + mv;
            out.vel = if err.norm() > step && dt > 0.0 {
                mv / dt
            } else {
                ff_vel
            };
        }
        None => {
            let v = if ff_vel.norm() > max_speed {
                ff_vel * (max_speed / ff_vel.norm())
            } else {
                ff_vel
            };
            out.pos = r.pos + v * dt;
            out.vel = v;
        }
    }
    out.acc = sp.acc.unwrap_or_else(Vector3::zeros);
    out.jerk = Vector3::zeros();
    out.snap = Vector3::zeros();
    if let Some(y) = sp.yaw {
        out.yaw = y;
    }
    out.yaw_rate = 0.0;
    out
}
