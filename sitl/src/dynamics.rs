//! Rigid-body quadrotor with motors, integrated with fixed-step RK4.
//!
//! State: position/velocity (ENU), attitude quaternion (FLU body → ENU world), body rates (FLU),
//! and the four rotor speeds, which follow their commands through a first-order lag
//! `ω̇ = (ω_cmd − ω)/τ` integrated inside the RK4 state (τ = 0: rotors jump to the command).
//! Forces: rotor thrust along body +z, gravity 9.81 m/s² along −z, optional linear body drag
//! and an external world-frame force (wind, gusts). Moments: rotor thrust lever arms per layout
//! and the rotor reaction torques `±k_drag ω²`.
//!
//! The floor is flat at `ground_height` (z of the centre of mass when resting); [`Platform`]s
//! (the tops of a map's blocks) are raised floors over their footprint, so a vehicle can take
//! off from and land on a block while the ground beside it stays low. The support under a body
//! is the highest surface under its centre of mass that is not above it ([`Dynamics::ground_below`]);
//! the body is a point for contact (a CrazyFlie's 46 mm arms are ignored) and block *sides* are
//! not walls here — flying into one is a collision the flight metrics report, not physics. A
//! body at or below its support that cannot lift off rests: z clamped, vertical velocity
//! zeroed, horizontal velocity damped by friction, attitude levelled (heading kept), rates
//! zeroed. It never sinks or bounces.
//!
//! [`Mixer`] maps a wrench (collective thrust + body moments) to per-rotor thrusts and back,
//! with the saturation policy of [`Mixer::allocate`].

use crate::params::{RotorLayout, VehicleParams};
use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use qp_wire::state::VehicleState;
use qp_wire::units::GRAVITY;

/// Collective thrust (N, along body +z) and body moments (N·m, FLU).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    pub thrust: f64,
    pub moment: Vector3<f64>,
}

/// The result of [`Mixer::allocate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocation {
    /// Per-rotor thrust, N, in motor order, within the rotor limits.
    pub rotor_thrusts: [f64; 4],
    /// What those thrusts produce.
    pub achieved: Wrench,
    /// Whether the request had to be changed to fit the rotor limits.
    pub saturated: bool,
}

/// Wrench ↔ rotor thrusts for one layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Mixer {
    layout: RotorLayout,
    /// `[T, Mx, My, Mz]ᵀ = a · F`.
    a: Matrix4<f64>,
    a_inv: Matrix4<f64>,
    f_min: f64,
    f_max: f64,
    k_thrust: f64,
}

impl Mixer {
    pub fn new(p: &VehicleParams) -> Mixer {
        let kappa = p.k_drag / p.k_thrust;
        let g = p.layout.geometry(p.arm_length);
        let mut a = Matrix4::zeros();
        for (i, &(x, y, s)) in g.iter().enumerate() {
            a[(0, i)] = 1.0;
            a[(1, i)] = y;
            a[(2, i)] = -x;
            a[(3, i)] = s * kappa;
        }
        let a_inv = if kappa > 0.0 {
            a.try_inverse()
                .expect("mixer matrix of a symmetric layout is invertible")
        } else {
            // No yaw authority: invert the thrust/roll/pitch part, yaw column zero.
            let mut b = a;
            for i in 0..4 {
                b[(3, i)] = g[i].2;
            }
            let mut inv = b.try_inverse().expect("invertible");
            for i in 0..4 {
                inv[(i, 3)] = 0.0;
            }
            inv
        };
        Mixer {
            layout: p.layout,
            a,
            a_inv,
            f_min: p.k_thrust * p.rotor_speed_min * p.rotor_speed_min,
            f_max: p.k_thrust * p.rotor_speed_max * p.rotor_speed_max,
            k_thrust: p.k_thrust,
        }
    }

    pub fn layout(&self) -> RotorLayout {
        self.layout
    }

    /// Per-rotor thrust limits, N.
    pub fn rotor_thrust_limits(&self) -> (f64, f64) {
        (self.f_min, self.f_max)
    }

    /// The wrench produced by per-rotor thrusts.
    pub fn to_wrench(&self, f: &[f64; 4]) -> Wrench {
        let w = self.a * Vector4::from_column_slice(f);
        Wrench {
            thrust: w[0],
            moment: Vector3::new(w[1], w[2], w[3]),
        }
    }

    /// Exact inverse (no limits): the per-rotor thrusts that produce `w`.
    pub fn rotor_thrusts_unlimited(&self, w: &Wrench) -> [f64; 4] {
        let f = self.a_inv * Vector4::new(w.thrust, w.moment.x, w.moment.y, w.moment.z);
        [f[0], f[1], f[2], f[3]]
    }

    /// Rotor speeds for per-rotor thrusts (negative thrust reads as 0).
    pub fn rotor_speeds(&self, f: &[f64; 4]) -> [f64; 4] {
        f.map(|fi| (fi.max(0.0) / self.k_thrust).sqrt())
    }

    /// Allocate `w` to rotor thrusts within `[f_min, f_max]` per rotor, by priority:
    ///
    /// 1. **Collective thrust** is clamped into the rotor range and kept exactly whenever the
    ///    roll/pitch demand fits around it.
    /// 2. **Roll/pitch moments** come next: if they overflow the top of the range, the
    ///    collective is *lowered* by the least amount that makes room (PX4's non-airmode mixer
    ///    and the CrazyFlie's power distribution do the same: attitude authority at full
    ///    throttle, since a vehicle that cannot hold its attitude cannot hold its altitude
    ///    either). The collective is never *raised* to make room (no "air mode": zero thrust
    ///    stays zero), so where the range still cannot hold them, roll and pitch are scaled
    ///    down together (direction kept) to the largest that fits.
    /// 3. **Yaw moment** gets what is left: scaled down, never shifting the collective, so
    ///    that no rotor leaves its range.
    ///
    /// Near hover the collective moves by at most a few per cent (hover sits 2 % above the
    /// middle of the range); only near full thrust does it give way noticeably.
    pub fn allocate(&self, w: &Wrench) -> Allocation {
        const EPS: f64 = 1e-12;
        let (f_min, f_max) = (self.f_min, self.f_max);
        let col = |j: usize, v: f64| -> [f64; 4] {
            [
                self.a_inv[(0, j)] * v,
                self.a_inv[(1, j)] * v,
                self.a_inv[(2, j)] * v,
                self.a_inv[(3, j)] * v,
            ]
        };
        let rx = col(1, w.moment.x);
        let ry = col(2, w.moment.y);
        let mut r = [0.0; 4];
        for i in 0..4 {
            r[i] = rx[i] + ry[i];
        }
        let r_max = r.iter().cloned().fold(0.0, f64::max);
        let r_min = r.iter().cloned().fold(0.0, f64::min);
        let c_wanted = w.thrust / 4.0;
        let c_des = c_wanted.clamp(f_min, f_max);
        // Largest roll/pitch scale that fits when the collective may only be lowered.
        let mut s_rp: f64 = 1.0;
        if r_max - r_min > f_max - f_min {
            s_rp = s_rp.min((f_max - f_min) / (r_max - r_min));
        }
        if r_min < 0.0 {
            s_rp = s_rp.min((c_des - f_min) / -r_min);
        }
        let s_rp = s_rp.max(0.0);
        let c = c_des.min(f_max - s_rp * r_max).max(f_min - s_rp * r_min);
        let mut f = [0.0; 4];
        for i in 0..4 {
            f[i] = c + s_rp * r[i];
        }
        let y = col(3, w.moment.z);
        let mut t_yaw: f64 = 1.0;
        for i in 0..4 {
            if y[i] > EPS {
                t_yaw = t_yaw.min(((f_max - f[i]) / y[i]).max(0.0));
            } else if y[i] < -EPS {
                t_yaw = t_yaw.min(((f_min - f[i]) / y[i]).max(0.0));
            }
        }
        for i in 0..4 {
            f[i] = (f[i] + t_yaw * y[i]).clamp(f_min, f_max);
        }
        let tol = 1e-9 * f_max.max(1e-9);
        let saturated = s_rp < 1.0 - 1e-9 || (c - c_wanted).abs() > tol || t_yaw < 1.0 - 1e-9;
        Allocation {
            rotor_thrusts: f,
            achieved: self.to_wrench(&f),
            saturated,
        }
    }
}

/// How the body met the floor in the last step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Contact {
    Airborne,
    /// On the floor and not producing enough force to lift off.
    Resting,
}

/// Integration state (the quaternion is kept raw inside a step, renormalised after).
#[derive(Clone, Copy)]
struct X {
    p: Vector3<f64>,
    v: Vector3<f64>,
    q: Quaternion<f64>,
    w: Vector3<f64>,
    r: [f64; 4],
}

impl X {
    fn axpy(&self, h: f64, d: &X) -> X {
        let mut r = self.r;
        for (ri, di) in r.iter_mut().zip(d.r.iter()) {
            *ri += h * di;
        }
        X {
            p: self.p + d.p * h,
            v: self.v + d.v * h,
            q: self.q + d.q * h,
            w: self.w + d.w * h,
            r,
        }
    }
}

/// How far (m) at or below its support a body counts as touching it.
const CONTACT_TOLERANCE: f64 = 1e-9;

/// Time-friction constant for horizontal sliding on the floor, s.
const FLOOR_FRICTION_TAU: f64 = 0.05;

/// A horizontal surface a body can rest on: the top of a block, `min`/`max` its footprint
/// (x, y), `z` the resting height of the centre of mass on it (the floor's convention).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Platform {
    pub min: [f64; 2],
    pub max: [f64; 2],
    pub z: f64,
}

impl Platform {
    fn under(&self, p: &Vector3<f64>) -> bool {
        p.x >= self.min[0] && p.x <= self.max[0] && p.y >= self.min[1] && p.y <= self.max[1]
    }
}

/// The physical model of one vehicle. Cheap to step: no allocation.
#[derive(Debug, Clone)]
pub struct Dynamics {
    mass: f64,
    inv_mass: f64,
    inertia: Vector3<f64>,
    inv_inertia: Vector3<f64>,
    k_thrust: f64,
    tau: f64,
    inv_tau: f64,
    linear_drag: Vector3<f64>,
    has_drag: bool,
    rotor_max: f64,
    mixer: Mixer,
    /// z of the floor (the centre of mass when resting), m.
    pub ground_height: f64,
    /// Raised floors above `ground_height` (block tops), sorted by `z`; empty: the floor is
    /// flat. Set with [`Dynamics::set_platforms`].
    platforms: Vec<Platform>,
    /// External world-frame force (wind, gusts), N.
    pub external_force: Vector3<f64>,
}

impl Dynamics {
    pub fn new(p: &VehicleParams) -> Dynamics {
        Dynamics {
            mass: p.mass,
            inv_mass: 1.0 / p.mass,
            inertia: Vector3::from(p.inertia),
            inv_inertia: Vector3::from(p.inertia.map(|j| 1.0 / j)),
            k_thrust: p.k_thrust,
            tau: p.motor_time_constant,
            inv_tau: if p.motor_time_constant > 0.0 {
                1.0 / p.motor_time_constant
            } else {
                0.0
            },
            linear_drag: Vector3::from(p.linear_drag),
            has_drag: p.linear_drag.iter().any(|&c| c != 0.0),
            rotor_max: p.rotor_speed_max,
            mixer: Mixer::new(p),
            ground_height: 0.0,
            platforms: Vec::new(),
            external_force: Vector3::zeros(),
        }
    }

    pub fn mixer(&self) -> &Mixer {
        &self.mixer
    }

    /// The wrench the rotors produce at the given speeds.
    /// Collective rotor thrust at the given speeds, N.
    pub fn collective_thrust(&self, rotor_speeds: &[f64; 4]) -> f64 {
        self.k_thrust * rotor_speeds.iter().map(|w| w * w).sum::<f64>()
    }

    pub fn wrench(&self, rotor_speeds: &[f64; 4]) -> Wrench {
        let f = rotor_speeds.map(|w| self.k_thrust * w * w);
        self.mixer.to_wrench(&f)
    }

    /// Clamp a rotor speed command into `[0, rotor_speed_max]` (NaN → 0). The armed idle
    /// speed `rotor_speed_min` is the mixer's business; a disarmed motor stops.
    pub fn clamp_rotor_command(&self, cmd: &[f64; 4]) -> [f64; 4] {
        cmd.map(|w| {
            if w.is_nan() {
                0.0
            } else {
                w.clamp(0.0, self.rotor_max)
            }
        })
    }

    /// Non-gravitational force on the body (rotors, drag, external), world frame; `r` is the
    /// body → world rotation matrix.
    fn applied_force(&self, r: &Matrix3<f64>, v: &Vector3<f64>, thrust: f64) -> Vector3<f64> {
        let mut f_body = Vector3::new(0.0, 0.0, thrust);
        if self.has_drag {
            let v_body = r.tr_mul(v);
            f_body -= self.linear_drag.component_mul(&v_body);
        }
        r * f_body + self.external_force
    }

    fn derivative(&self, x: &X, cmd: &[f64; 4]) -> X {
        let r = quat_to_matrix(&x.q);
        let wr = self.wrench(&x.r);
        let a = self.applied_force(&r, &x.v, wr.thrust) * self.inv_mass
            - Vector3::new(0.0, 0.0, GRAVITY);
        let jw = self.inertia.component_mul(&x.w);
        let wdot = (wr.moment - x.w.cross(&jw)).component_mul(&self.inv_inertia);
        let qdot = x.q * Quaternion::from_parts(0.0, x.w) * 0.5;
        let mut rdot = [0.0; 4];
        if self.tau > 0.0 {
            for i in 0..4 {
                rdot[i] = (cmd[i] - x.r[i]) * self.inv_tau;
            }
        }
        X {
            p: x.v,
            v: a,
            q: qdot,
            w: wdot,
            r: rdot,
        }
    }

    /// Net upward force (N) on the body excluding the floor's reaction.
    pub fn net_vertical_force(&self, s: &VehicleState) -> f64 {
        let r = s.attitude.to_rotation_matrix().into_inner();
        self.applied_force(&r, &s.velocity, self.collective_thrust(&s.rotor_speeds))
            .z
            - self.mass * GRAVITY
    }

    /// The block tops to rest on (any order; kept sorted by height).
    pub fn set_platforms(&mut self, mut platforms: Vec<Platform>) {
        platforms.retain(|p| p.z.is_finite());
        platforms.sort_by(|a, b| a.z.total_cmp(&b.z));
        self.platforms = platforms;
    }

    pub fn platforms(&self) -> &[Platform] {
        &self.platforms
    }

    /// The highest platform top in `[lo, hi]` whose footprint holds `p`'s x, y. A binary search
    /// on height, then only the tops inside the band are looked at: the physics step asks for a
    /// band about one step of travel wide, so a map's many blocks cost nothing in flight.
    fn top_in(&self, p: &Vector3<f64>, lo: f64, hi: f64) -> Option<f64> {
        let end = self.platforms.partition_point(|pl| pl.z <= hi);
        self.platforms[..end]
            .iter()
            .rev()
            .take_while(|pl| pl.z >= lo)
            .find(|pl| pl.under(p))
            .map(|pl| pl.z)
    }

    /// The support under `p`: the highest of the floor and the platforms under `p` that are
    /// not above it (a body inside a block's footprint but below its top falls to the floor).
    pub fn ground_below(&self, p: &Vector3<f64>) -> f64 {
        let g = self.ground_height;
        self.top_in(p, g, p.z + CONTACT_TOLERANCE)
            .map_or(g, |z| z.max(g))
    }

    /// The support within `tol` of `p` (touching it), if any: a platform top or the floor.
    fn support_touching(&self, p: &Vector3<f64>) -> Option<f64> {
        let (lo, hi) = (p.z - CONTACT_TOLERANCE, p.z + CONTACT_TOLERANCE);
        self.top_in(p, lo.max(self.ground_height), hi)
            .or((self.ground_height >= lo || p.z <= self.ground_height)
                .then_some(self.ground_height))
    }

    /// Whether `s` sits on its support without the force to lift off.
    pub fn is_resting(&self, s: &VehicleState) -> bool {
        s.position.z <= self.ground_below(&s.position) + CONTACT_TOLERANCE
            && s.velocity.z <= CONTACT_TOLERANCE
            && self.net_vertical_force(s) <= 0.0
    }

    /// Advance `s` by `dt` with rotor speed command `cmd` (rad/s, clamped to the rotor limits).
    /// `s.time` is left to the caller.
    pub fn step(&self, s: &mut VehicleState, cmd: &[f64; 4], dt: f64) -> Contact {
        let cmd = self.clamp_rotor_command(cmd);
        if self.tau <= 0.0 {
            s.rotor_speeds = cmd;
        }
        let p0 = s.position;
        if s.velocity.z <= CONTACT_TOLERANCE {
            if let Some(ground) = self.support_touching(&p0) {
                if self.net_vertical_force(s) <= 0.0 {
                    self.rest(s, &cmd, dt, ground);
                    return Contact::Resting;
                }
            }
        }
        let x0 = X {
            p: s.position,
            v: s.velocity,
            q: *s.attitude.quaternion(),
            w: s.body_rates,
            r: s.rotor_speeds,
        };
        let k1 = self.derivative(&x0, &cmd);
        let k2 = self.derivative(&x0.axpy(0.5 * dt, &k1), &cmd);
        let k3 = self.derivative(&x0.axpy(0.5 * dt, &k2), &cmd);
        let k4 = self.derivative(&x0.axpy(dt, &k3), &cmd);
        let mut x = x0;
        x = x.axpy(dt / 6.0, &k1);
        x = x.axpy(dt / 3.0, &k2);
        x = x.axpy(dt / 3.0, &k3);
        x = x.axpy(dt / 6.0, &k4);
        s.position = x.p;
        s.velocity = x.v;
        s.attitude = UnitQuaternion::from_quaternion(x.q);
        s.body_rates = x.w;
        s.rotor_speeds = x.r.map(|w| w.clamp(0.0, self.rotor_max));
        // The support is the one under the body at the start of the step: a descent through a
        // block's top within this step lands on it.
        if s.position.z < p0.z {
            let top = self.top_in(&p0, s.position.z, p0.z + CONTACT_TOLERANCE);
            let ground = top.map_or(self.ground_height, |z| z.max(self.ground_height));
            if s.position.z < ground {
                s.position.z = ground;
                s.velocity.z = s.velocity.z.max(0.0);
            }
        }
        Contact::Airborne
    }

    fn rest(&self, s: &mut VehicleState, cmd: &[f64; 4], dt: f64, ground: f64) {
        if self.tau > 0.0 {
            let k = 1.0 - (-dt / self.tau).exp();
            for (w, c) in s.rotor_speeds.iter_mut().zip(cmd) {
                *w += (c - *w) * k;
            }
        }
        let damp = (-dt / FLOOR_FRICTION_TAU).exp();
        s.velocity.x *= damp;
        s.velocity.y *= damp;
        s.velocity.z = 0.0;
        s.position.x += s.velocity.x * dt;
        s.position.y += s.velocity.y * dt;
        // Sliding off a platform's edge: the next step finds the lower support and falls.
        s.position.z = ground;
        s.attitude = level(&s.attitude);
        s.body_rates = Vector3::zeros();
    }

    /// Specific force (what an accelerometer reads), body frame FLU, m/s².
    pub fn specific_force(&self, s: &VehicleState, resting: bool) -> Vector3<f64> {
        if resting {
            return s
                .attitude
                .inverse_transform_vector(&Vector3::new(0.0, 0.0, GRAVITY));
        }
        let r = s.attitude.to_rotation_matrix().into_inner();
        let f = self.applied_force(&r, &s.velocity, self.collective_thrust(&s.rotor_speeds));
        r.tr_mul(&f) * self.inv_mass
    }
}

/// Rotation matrix of a (nearly) unit quaternion, without normalising.
fn quat_to_matrix(q: &Quaternion<f64>) -> Matrix3<f64> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (xy, xz, yz) = (x * y, x * z, y * z);
    let (wx, wy, wz) = (w * x, w * y, w * z);
    Matrix3::new(
        1.0 - 2.0 * (yy + zz),
        2.0 * (xy - wz),
        2.0 * (xz + wy),
        2.0 * (xy + wz),
        1.0 - 2.0 * (xx + zz),
        2.0 * (yz - wx),
        2.0 * (xz - wy),
        2.0 * (yz + wx),
        1.0 - 2.0 * (xx + yy),
    )
}

/// Heading (ENU yaw, radians from +x counter-clockwise) of an attitude: the direction of the
/// body x axis projected on the horizontal plane.
pub fn heading(q: &UnitQuaternion<f64>) -> f64 {
    let fwd = q.transform_vector(&Vector3::x());
    if fwd.x.abs() < 1e-12 && fwd.y.abs() < 1e-12 {
        // Nose straight up/down: use the body y axis instead.
        let left = q.transform_vector(&Vector3::y());
        return left.y.atan2(left.x) - std::f64::consts::FRAC_PI_2;
    }
    fwd.y.atan2(fwd.x)
}

/// The level attitude with the same heading.
pub fn level(q: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(0.0, 0.0, heading(q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::VehicleParams;

    const DT: f64 = 0.001;

    fn params(name: &str) -> VehicleParams {
        VehicleParams::preset(name).unwrap()
    }

    #[test]
    fn mixer_round_trip_both_layouts() {
        for layout in [RotorLayout::Plus, RotorLayout::X] {
            let mut p = params("flightsim");
            p.layout = layout;
            let m = Mixer::new(&p);
            let w = Wrench {
                thrust: 0.3,
                moment: Vector3::new(1e-3, -2e-3, 1e-4),
            };
            let f = m.rotor_thrusts_unlimited(&w);
            let back = m.to_wrench(&f);
            assert!((back.thrust - w.thrust).abs() < 1e-12);
            assert!((back.moment - w.moment).norm() < 1e-12);
            let alloc = m.allocate(&w);
            assert!(!alloc.saturated, "{layout:?}");
            assert!((alloc.achieved.moment - w.moment).norm() < 1e-12);
            // Pure thrust → equal rotors.
            let f = m.rotor_thrusts_unlimited(&Wrench {
                thrust: 0.4,
                moment: Vector3::zeros(),
            });
            assert!(f.iter().all(|&x| (x - 0.1).abs() < 1e-12), "{f:?}");
        }
    }

    #[test]
    fn layouts_have_the_documented_signs() {
        // FLU: +Mx lifts the left side, +My drops the nose, +Mz yaws left.
        // Plus: the left rotor (2, CCW) gives +Mx and −Mz; the front rotor (1, CW) lifts the
        // nose (−My) and gives +Mz.
        let mut p = params("flightsim");
        let m = Mixer::new(&p);
        let w = m.to_wrench(&[0.0, 0.1, 0.0, 0.0]);
        assert!(w.moment.x > 0.0 && w.moment.y.abs() < 1e-15 && w.moment.z < 0.0);
        let w = m.to_wrench(&[0.1, 0.0, 0.0, 0.0]);
        assert!(w.moment.y < 0.0 && w.moment.z > 0.0);
        // X: M1 front-right (CW) lifts the right side (−Mx) and the nose (−My), +Mz.
        p.layout = RotorLayout::X;
        let m = Mixer::new(&p);
        let w = m.to_wrench(&[0.1, 0.0, 0.0, 0.0]);
        assert!(w.moment.x < 0.0 && w.moment.y < 0.0 && w.moment.z > 0.0);
        let w = m.to_wrench(&[0.0, 0.0, 0.0, 0.1]); // M4 front-left
        assert!(w.moment.x > 0.0 && w.moment.y < 0.0 && w.moment.z < 0.0);
    }

    #[test]
    fn saturation_policy() {
        let p = params("crazyflie");
        let m = Mixer::new(&p);
        let hover = p.mass * GRAVITY;
        // Huge yaw at hover: collective and roll/pitch kept exactly, yaw reduced.
        let w = Wrench {
            thrust: hover,
            moment: Vector3::new(2e-3, -1e-3, 1.0),
        };
        let a = m.allocate(&w);
        assert!(a.saturated);
        assert!((a.achieved.thrust - hover).abs() < 1e-12);
        assert!((a.achieved.moment.xy() - w.moment.xy()).norm() < 1e-12);
        assert!(a.achieved.moment.z > 0.0 && a.achieved.moment.z < 1.0);
        // Huge roll at hover: full-range roll, collective lowered by < 3 %, pitch ratio kept.
        let w = Wrench {
            thrust: hover,
            moment: Vector3::new(1.0, 0.5, 0.0),
        };
        let a = m.allocate(&w);
        assert!(a.saturated);
        assert!(
            a.achieved.thrust <= hover && a.achieved.thrust > 0.97 * hover,
            "{a:?}"
        );
        assert!((a.achieved.moment.y / a.achieved.moment.x - 0.5).abs() < 1e-9);
        let (fmin, fmax) = m.rotor_thrust_limits();
        assert!(
            a.rotor_thrusts.iter().any(|&f| (f - fmin).abs() < 1e-15)
                && a.rotor_thrusts.iter().any(|&f| (f - fmax).abs() < 1e-15)
        );
        // Zero thrust: never boosted to make room.
        let w = Wrench {
            thrust: 0.0,
            moment: Vector3::new(1e-3, 0.0, 1e-4),
        };
        let a = m.allocate(&w);
        assert!(a.saturated && a.achieved.thrust == 0.0 && a.rotor_thrusts == [0.0; 4]);
        // Near full thrust: roll kept, collective lowered just enough.
        let tmax = p.max_thrust().0;
        let w = Wrench {
            thrust: 0.98 * tmax,
            moment: Vector3::new(2e-3, 0.0, 0.0),
        };
        let a = m.allocate(&w);
        assert!(a.saturated);
        assert!((a.achieved.moment.x - 2e-3).abs() < 1e-12);
        assert!(a.achieved.thrust < 0.98 * tmax);
        let top = a.rotor_thrusts.iter().cloned().fold(0.0, f64::max);
        assert!((top - fmax).abs() < 1e-12, "lowered only as far as needed");
        for f in a.rotor_thrusts {
            assert!((0.0..=fmax).contains(&f));
        }
    }

    #[test]
    fn free_fall_matches_kinematics() {
        let mut p = params("crazyflie");
        p.linear_drag = [0.0; 3];
        let mut d = Dynamics::new(&p);
        d.ground_height = f64::NEG_INFINITY;
        let mut s = VehicleState::at_rest(Vector3::new(1.0, 2.0, 3.0));
        s.velocity = Vector3::new(0.5, -0.2, 1.0);
        let n = 2000;
        for _ in 0..n {
            d.step(&mut s, &[0.0; 4], DT);
        }
        let t = n as f64 * DT;
        let expect = Vector3::new(
            1.0 + 0.5 * t,
            2.0 - 0.2 * t,
            3.0 + t - 0.5 * GRAVITY * t * t,
        );
        assert!(
            (s.position - expect).norm() < 1e-9,
            "{}",
            s.position - expect
        );
        assert!((s.velocity - Vector3::new(0.5, -0.2, 1.0 - GRAVITY * t)).norm() < 1e-9);
    }

    #[test]
    fn torque_free_spin_conserves_energy_and_momentum() {
        let mut p = params("flightsim");
        p.inertia = [1.43e-5, 2.0e-5, 2.89e-5]; // asymmetric: a real tumbling test
        let mut d = Dynamics::new(&p);
        d.ground_height = f64::NEG_INFINITY;
        let j = Vector3::from(p.inertia);
        let mut s = VehicleState::at_rest(Vector3::zeros());
        s.body_rates = Vector3::new(3.0, 0.5, 10.0); // near the stable major axis
        let energy = |s: &VehicleState| 0.5 * s.body_rates.dot(&j.component_mul(&s.body_rates));
        let momentum = |s: &VehicleState| s.attitude * j.component_mul(&s.body_rates);
        let (e0, l0) = (energy(&s), momentum(&s));
        let mut w_min = f64::INFINITY;
        for _ in 0..2000 {
            d.step(&mut s, &[0.0; 4], DT);
            w_min = w_min.min(s.body_rates.x);
        }
        assert!(w_min < 0.0, "the body rates must actually precess");
        assert!(
            ((energy(&s) - e0) / e0).abs() < 1e-8,
            "{} vs {}",
            energy(&s),
            e0
        );
        assert!((momentum(&s) - l0).norm() / l0.norm() < 1e-8);
        assert!((s.attitude.quaternion().norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn motor_lag_is_first_order() {
        let p = params("crazyflie");
        let mut d = Dynamics::new(&p);
        d.ground_height = f64::NEG_INFINITY;
        let mut s = VehicleState::at_rest(Vector3::new(0.0, 0.0, 100.0));
        let cmd = [2000.0; 4];
        for k in 1..=300 {
            d.step(&mut s, &cmd, DT);
            let t = k as f64 * DT;
            let expect = 2000.0 * (1.0 - (-t / 0.06).exp());
            assert!((s.rotor_speeds[0] - expect).abs() < 1e-6, "t={t}");
        }
        // Same on the ground (exact discretisation while resting).
        let mut d = Dynamics::new(&p);
        d.ground_height = 0.0;
        let mut s = VehicleState::at_rest(Vector3::zeros());
        for k in 1..=100 {
            d.step(&mut s, &[1000.0; 4], DT);
            let expect = 1000.0 * (1.0 - (-(k as f64) * DT / 0.06).exp());
            assert!((s.rotor_speeds[2] - expect).abs() < 1e-9);
        }
        // Commands are clamped to the rotor range.
        assert_eq!(
            d.clamp_rotor_command(&[5000.0, -3.0, f64::NAN, 10.0]),
            [2500.0, 0.0, 0.0, 10.0]
        );
    }

    #[test]
    fn resting_body_stays_put_and_lifts_off_with_thrust() {
        let p = params("crazyflie");
        let mut d = Dynamics::new(&p);
        d.ground_height = 0.2;
        let mut s = VehicleState::at_rest(Vector3::new(0.0, 0.0, 0.5));
        s.velocity = Vector3::new(1.0, 0.0, -1.0);
        s.attitude = UnitQuaternion::from_euler_angles(0.2, 0.1, 0.7);
        s.body_rates = Vector3::new(1.0, 2.0, 3.0);
        let half = [0.7 * p.hover_rotor_speed(); 4];
        for _ in 0..3000 {
            d.step(&mut s, &half, DT);
            assert!(s.position.z >= 0.2 - 1e-12);
        }
        assert_eq!(s.position.z, 0.2);
        assert!(s.velocity.norm() < 1e-12);
        assert!(s.body_rates.norm() == 0.0);
        assert!((heading(&s.attitude) - heading(&level(&s.attitude))).abs() < 1e-12);
        assert!(s.attitude.angle_to(&level(&s.attitude)) < 1e-12);
        let x = s.position.x;
        for _ in 0..1000 {
            d.step(&mut s, &half, DT);
        }
        assert_eq!(s.position.x, x, "a resting body does not creep");
        // Full thrust: lifts off.
        for _ in 0..500 {
            d.step(&mut s, &[2500.0; 4], DT);
        }
        assert!(s.position.z > 0.3, "{}", s.position.z);
    }

    #[test]
    fn platforms_are_raised_floors_over_their_footprint_only() {
        let p = params("crazyflie");
        let mut d = Dynamics::new(&p);
        d.ground_height = 0.0;
        d.set_platforms(vec![
            Platform {
                min: [1.0, 1.0],
                max: [2.0, 2.0],
                z: 0.5,
            },
            // A lower top elsewhere and a higher one overlapping: the highest not above wins.
            Platform {
                min: [5.0, 5.0],
                max: [6.0, 6.0],
                z: 0.2,
            },
            Platform {
                min: [1.0, 1.0],
                max: [1.2, 1.2],
                z: 2.0,
            },
        ]);
        assert_eq!(d.ground_below(&Vector3::new(1.1, 1.1, 2.5)), 2.0);
        assert_eq!(d.ground_below(&Vector3::new(1.1, 1.1, 1.5)), 0.5);
        assert_eq!(d.ground_below(&Vector3::new(5.5, 5.5, 1.5)), 0.2);
        // Support: the top over the footprint from above, the floor beside it and beneath it
        // (a body inside the block is not lifted onto the top).
        assert_eq!(d.ground_below(&Vector3::new(1.5, 1.5, 0.8)), 0.5);
        assert_eq!(d.ground_below(&Vector3::new(1.5, 1.5, 0.5)), 0.5);
        assert_eq!(d.ground_below(&Vector3::new(1.5, 1.5, 0.3)), 0.0);
        assert_eq!(d.ground_below(&Vector3::new(2.5, 1.5, 0.8)), 0.0);
        // A dropped body lands on the top and rests there with the motors off...
        let mut s = VehicleState::at_rest(Vector3::new(1.5, 1.5, 1.0));
        let mut min_z = f64::INFINITY;
        for _ in 0..2000 {
            d.step(&mut s, &[0.0; 4], DT);
            min_z = min_z.min(s.position.z);
        }
        assert_eq!(s.position.z, 0.5);
        assert!(min_z >= 0.5, "never sinks into the block: {min_z}");
        assert!(d.is_resting(&s));
        // ...beside it, the same drop reaches the floor.
        let mut s = VehicleState::at_rest(Vector3::new(2.5, 1.5, 1.0));
        for _ in 0..2000 {
            d.step(&mut s, &[0.0; 4], DT);
        }
        assert_eq!(s.position.z, 0.0);
        // Sliding off the edge: the body falls to the floor.
        let mut s = VehicleState::at_rest(Vector3::new(1.99, 1.5, 0.5));
        s.velocity = Vector3::new(1.0, 0.0, 0.0);
        for _ in 0..2000 {
            d.step(&mut s, &[0.0; 4], DT);
        }
        assert!(s.position.x > 2.0, "{}", s.position.x);
        assert_eq!(s.position.z, 0.0);
        // Full thrust lifts off the top as off the floor.
        let mut s = VehicleState::at_rest(Vector3::new(1.5, 1.5, 0.5));
        for _ in 0..500 {
            d.step(&mut s, &[2500.0; 4], DT);
        }
        assert!(s.position.z > 0.6, "{}", s.position.z);
    }
}
