//! The onboard attitude gains as parameters of the vehicle link: the one table both ends read.
//!
//! Why it is here and not with the vehicle model: a parameter table — names, units, ranges,
//! defaults, the rule a live change must pass — is a contract of the link, as PX4's parameter
//! definitions are. The SITL answers the parameter protocol with it (`qp_sitl::harness`), the
//! autopilot plans and checks its sets with it (`quadpilot::vehicle::param_client`), and the
//! codec ([`crate::codec::param`]) names them on the wire. The vehicle's physics stays in
//! `qp_sitl::params`; the rule needs only its motor time constant ([`MotorLag`]).

use serde::{Deserialize, Serialize};

/// Gains of the onboard attitude/rate controller (`qp_sitl::attitude`), per body axis
/// `[roll, pitch, yaw]`.
///
/// `ω_sp = kp_att · e_att + ff` (clamped to `max_rate`); `M = J (kp_rate (ω_sp − ω) − kd_rate ω̇)
/// + ω × Jω`. Per axis with a first-order motor lag `τ` the closed loop is
/// `τ s³ + (1 + kd_rate) s² + kp_rate s + kp_rate kp_att`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttitudeGains {
    /// Attitude error → rate setpoint, 1/s.
    pub kp_att: [f64; 3],
    /// Rate error → angular acceleration, 1/s.
    pub kp_rate: [f64; 3],
    /// Angular acceleration damping (dimensionless: multiplies the measured ω̇).
    pub kd_rate: [f64; 3],
    /// Rate setpoint limit, rad/s.
    pub max_rate: [f64; 3],
}

impl AttitudeGains {
    /// The parameters' defaults: the gains a vehicle boots with (the `crazyflie` preset flies
    /// them; `flightsim` sets its own loop gains). Tuned for a motor lag τ = 0.06 s: a triple
    /// pole at −p per axis, kd = 3pτ − 1, kp_rate = 3p²τ, kp_att = p/3 with roll/pitch p = 30,
    /// yaw p = 15; robust (no overshoot) for τ from 0.045 to 0.088 s. Measured 30° steps: see
    /// `sitl/tests/model.rs`.
    pub const DEFAULT: AttitudeGains = AttitudeGains {
        kp_att: [10.0, 10.0, 5.0],
        kp_rate: [162.0, 162.0, 40.5],
        kd_rate: [4.4, 4.4, 1.7],
        max_rate: [12.0, 12.0, 6.0],
    };
}

impl Default for AttitudeGains {
    fn default() -> Self {
        AttitudeGains::DEFAULT
    }
}

/// Which [`AttitudeGains`] field a parameter carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GainKind {
    KpAtt,
    KpRate,
    KdRate,
    MaxRate,
}

/// One onboard attitude gain as a named parameter (the vehicle link's parameter service).
///
/// Names are PX4's (`mc_att_control` / `mc_rate_control`); values are in *wire units*: ours
/// where PX4's gains are normalised differently (see [`ATTITUDE_PARAMS`]), deg/s for the rate
/// limits as in PX4.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainParam {
    /// PX4 name, at most 16 characters.
    pub name: &'static str,
    pub kind: GainKind,
    /// 0 roll, 1 pitch, 2 yaw.
    pub axis: usize,
    /// Accepted range in wire units, inclusive.
    pub min: f64,
    pub max: f64,
    /// Wire unit, for humans.
    pub unit: &'static str,
}

impl GainParam {
    /// The value in wire units.
    pub fn get(&self, g: &AttitudeGains) -> f64 {
        let a = self.axis;
        match self.kind {
            GainKind::KpAtt => g.kp_att[a],
            GainKind::KpRate => g.kp_rate[a],
            GainKind::KdRate => g.kd_rate[a],
            GainKind::MaxRate => g.max_rate[a].to_degrees(),
        }
    }

    /// Store `v` (wire units) without any check; see [`AttitudeGains::with_param`].
    pub fn put(&self, g: &mut AttitudeGains, v: f64) {
        let a = self.axis;
        match self.kind {
            GainKind::KpAtt => g.kp_att[a] = v,
            GainKind::KpRate => g.kp_rate[a] = v,
            GainKind::KdRate => g.kd_rate[a] = v,
            GainKind::MaxRate => g.max_rate[a] = v.to_radians(),
        }
    }

    /// `Ok` if `v` is finite and in range.
    pub fn check(&self, v: f64) -> Result<(), GainsError> {
        if !v.is_finite() {
            return Err(GainsError::NotFinite { name: self.name });
        }
        if !(self.min..=self.max).contains(&v) {
            return Err(GainsError::OutOfRange {
                name: self.name,
                value: v,
                min: self.min,
                max: self.max,
            });
        }
        Ok(())
    }
}

const fn gp(
    name: &'static str,
    kind: GainKind,
    axis: usize,
    min: f64,
    max: f64,
    unit: &'static str,
) -> GainParam {
    GainParam {
        name,
        kind,
        axis,
        min,
        max,
        unit,
    }
}

/// Highest rate limit a parameter may set, deg/s (the gyro range,
/// [`crate::codec::MAX_BODY_RATE`] ≈ 2005 deg/s, rounded down).
const RATE_MAX_DEG: f64 = 2000.0;

/// The attitude gains as parameters, in index order (sorted by name, as PX4 lists them).
///
/// | name | field | wire unit | range |
/// |---|---|---|---|
/// | `MC_ROLL_P`, `MC_PITCH_P`, `MC_YAW_P` | `kp_att` | 1/s (rad/s of rate setpoint per rad of error; PX4's unit too) | 0–50 |
/// | `MC_ROLLRATE_P`, `MC_PITCHRATE_P`, `MC_YAWRATE_P` | `kp_rate` | 1/s (rad/s² per rad/s; PX4's is normalised torque, ours is angular acceleration) | 0–2000 |
/// | `MC_ROLLRATE_D`, `MC_PITCHRATE_D`, `MC_YAWRATE_D` | `kd_rate` | dimensionless: multiplies the *measured* ω̇ (D on measurement, `qp_sitl::attitude`) | 0–20 |
/// | `MC_ROLLRATE_MAX`, `MC_PITCHRATE_MAX`, `MC_YAWRATE_MAX` | `max_rate` | deg/s, as PX4 (stored in rad/s) | 10–2000 |
///
/// A set is accepted only if the value is finite, in range, and the resulting gains keep the
/// linearised attitude loop stable ([`AttitudeGains::check_stability`]).
pub const ATTITUDE_PARAMS: [GainParam; 12] = {
    use GainKind::*;
    [
        gp("MC_PITCHRATE_D", KdRate, 1, 0.0, 20.0, ""),
        gp("MC_PITCHRATE_MAX", MaxRate, 1, 10.0, RATE_MAX_DEG, "deg/s"),
        gp("MC_PITCHRATE_P", KpRate, 1, 0.0, 2000.0, "1/s"),
        gp("MC_PITCH_P", KpAtt, 1, 0.0, 50.0, "1/s"),
        gp("MC_ROLLRATE_D", KdRate, 0, 0.0, 20.0, ""),
        gp("MC_ROLLRATE_MAX", MaxRate, 0, 10.0, RATE_MAX_DEG, "deg/s"),
        gp("MC_ROLLRATE_P", KpRate, 0, 0.0, 2000.0, "1/s"),
        gp("MC_ROLL_P", KpAtt, 0, 0.0, 50.0, "1/s"),
        gp("MC_YAWRATE_D", KdRate, 2, 0.0, 20.0, ""),
        gp("MC_YAWRATE_MAX", MaxRate, 2, 10.0, RATE_MAX_DEG, "deg/s"),
        gp("MC_YAWRATE_P", KpRate, 2, 0.0, 2000.0, "1/s"),
        gp("MC_YAW_P", KpAtt, 2, 0.0, 50.0, "1/s"),
    ]
};

/// Why a set of attitude gains (or one of them) was refused. Short texts: they go out as
/// STATUSTEXT (50 characters).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum GainsError {
    #[error("{name}: not a number")]
    NotFinite { name: &'static str },
    #[error("{name}: {value} not in {min}..{max}")]
    OutOfRange {
        name: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{name}: wrong type (REAL32 expected)")]
    WrongType { name: &'static str },
    #[error("no parameter #{0}")]
    NoSuchParam(usize),
    #[error("{axis} loop unstable (|z| = {radius:.4})")]
    Unstable { axis: &'static str, radius: f64 },
}

const AXES: [&str; 3] = ["roll", "pitch", "yaw"];

/// The same parameter value as far as the wire can tell: PARAM_VALUE carries float32, and the
/// vehicle converts rate limits deg/s ↔ rad/s, so a value read back is equal only to within a
/// few float32 ulps. The one notion of "the vehicle has this value" for both ends.
pub fn same_value(a: f64, b: f64) -> bool {
    // Relative only: a small gain (a rate D of 0.01) differs from its float32 self by far
    // less than any absolute floor would allow.
    (a - b).abs() <= 8.0 * f32::EPSILON as f64 * a.abs().max(b.abs())
}

/// What the acceptance rule ([`AttitudeGains::validate_for`]) needs to know of the vehicle:
/// its first-order motor time constant, s (0: rotors follow commands instantly).
pub trait MotorLag {
    fn motor_time_constant(&self) -> f64;
}

impl AttitudeGains {
    /// Every parameter [`same_value`] as in `other`.
    pub fn same_as(&self, other: &AttitudeGains) -> bool {
        ATTITUDE_PARAMS
            .iter()
            .all(|p| same_value(p.get(self), p.get(other)))
    }

    /// Index of the parameter called `name` in [`ATTITUDE_PARAMS`] (exact, case-sensitive).
    pub fn param_index(name: &str) -> Option<usize> {
        ATTITUDE_PARAMS.iter().position(|p| p.name == name)
    }

    /// These gains with parameter `index` set to `v` (wire units), if `v` is finite and in
    /// range. Stability is the caller's check (it needs the vehicle: [`Self::validate_for`]).
    pub fn with_param(&self, index: usize, v: f64) -> Result<AttitudeGains, GainsError> {
        let p = ATTITUDE_PARAMS
            .get(index)
            .ok_or(GainsError::NoSuchParam(index))?;
        p.check(v)?;
        let mut g = *self;
        p.put(&mut g, v);
        Ok(g)
    }

    /// Every parameter in range and the loop stable on vehicle `p` with the controller period
    /// `dt` (s): the rule for a live change.
    pub fn validate_for(&self, p: &impl MotorLag, dt: f64) -> Result<(), GainsError> {
        for param in &ATTITUDE_PARAMS {
            param.check(param.get(self))?;
        }
        self.check_stability(p.motor_time_constant(), dt)
    }

    /// Spectral radius of each axis' closed attitude loop, linearised about hover and
    /// unsaturated, in discrete time exactly as it runs: the controller every `dt` seconds (ω̇
    /// the backward difference of the gyro) holding its command over a first-order motor lag
    /// `tau` and the rigid body (`τ s³ + (1 + kd) s² + kp_rate s + kp_rate kp_att` in
    /// continuous time, `qp_sitl::attitude`). Below 1: stable.
    pub fn loop_radius(&self, tau: f64, dt: f64) -> [f64; 3] {
        let mut out = [f64::INFINITY; 3];
        for (axis, r) in out.iter_mut().enumerate() {
            *r = axis_radius(
                self.kp_att[axis],
                self.kp_rate[axis],
                self.kd_rate[axis],
                tau,
                dt,
            );
        }
        out
    }

    /// `Err` if any axis' loop (see [`Self::loop_radius`]) is not asymptotically stable.
    /// (With `kp_att = 0` or `kp_rate = 0` the attitude is only marginally held: refused.)
    pub fn check_stability(&self, tau: f64, dt: f64) -> Result<(), GainsError> {
        for (axis, r) in self.loop_radius(tau, dt).into_iter().enumerate() {
            if r.is_nan() || r >= 1.0 - 1e-9 {
                return Err(GainsError::Unstable {
                    axis: AXES[axis],
                    radius: r,
                });
            }
        }
        Ok(())
    }
}

/// One axis of [`AttitudeGains::loop_radius`]. State `[θ, ω, a, ω_prev]` (`a` the angular
/// acceleration the motors deliver; dropped when `tau` = 0), exact zero-order-hold step.
fn axis_radius(kp_att: f64, kp_rate: f64, kd: f64, tau: f64, dt: f64) -> f64 {
    use nalgebra::DMatrix;
    if ![kp_att, kp_rate, kd, tau, dt].iter().all(|v| v.is_finite()) || dt <= 0.0 {
        return f64::INFINITY;
    }
    let lag = tau > 1e-9;
    let n = if lag { 3 } else { 2 };
    // Continuous plant x' = A x + B u.
    let mut m = DMatrix::<f64>::zeros(n + 1, n + 1);
    m[(0, 1)] = 1.0;
    if lag {
        m[(1, 2)] = 1.0;
        m[(2, 2)] = -1.0 / tau;
        m[(2, 3)] = 1.0 / tau;
    } else {
        m[(1, 2)] = 1.0;
    }
    let e = (m * dt).exp();
    let phi = e.view((0, 0), (n, n)).into_owned();
    let gamma = e.view((0, n), (n, 1)).into_owned();
    // u = −kp_rate kp_att θ − kp_rate ω − kd (ω − ω_prev)/dt; closed loop on [x, ω_prev].
    let mut k = DMatrix::<f64>::zeros(1, n + 1);
    k[(0, 0)] = -kp_rate * kp_att;
    k[(0, 1)] = -kp_rate - kd / dt;
    k[(0, n)] = kd / dt;
    let mut cl = DMatrix::<f64>::zeros(n + 1, n + 1);
    cl.view_mut((0, 0), (n, n)).copy_from(&phi);
    cl.view_mut((0, 0), (n, n + 1))
        .iter_mut()
        .zip((&gamma * &k).iter())
        .for_each(|(c, gk)| *c += gk);
    cl[(n, 1)] = 1.0;
    cl.complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

// ----------------------------------------------------------------------------------------------
// The parameter service's requests and replies, as they reach the vehicle and leave it
// ----------------------------------------------------------------------------------------------

/// A parameter request as it reaches the vehicle; `index` is into
/// [`ATTITUDE_PARAMS`], values are in wire units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ParamRequest {
    /// PARAM_REQUEST_LIST: every parameter.
    List,
    /// PARAM_REQUEST_READ (by name or index).
    Read(usize),
    /// PARAM_SET.
    Set { index: usize, value: f64 },
    /// A PARAM_SET already refused by the decoder (wrong type, not a number): answered with
    /// the current value and the reason.
    Refused { index: usize, error: GainsError },
}

/// One PARAM_VALUE on its way to the autopilot: the value of `index` now in force (wire
/// units), and why a set was refused, if it was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamReply {
    pub index: usize,
    pub value: f64,
    pub error: Option<GainsError>,
}
