//! Vehicle parameters: the physical CrazyFlie 2.0 model, the onboard controller gains, the
//! commander watchdog and the battery, with the two presets of DESIGN.md §6.
//!
//! A vehicle file is JSON. It may name a `"preset"` (`"flightsim"` or `"crazyflie"`; the
//! default is `"crazyflie"`) and override any subset of the fields below, nested sections
//! included (`{"preset": "crazyflie", "mass": 0.032, "attitude": {"kp_att": [9, 9, 3]}}`).
//! Unknown keys are rejected so a typo never silently falls back to a default, and every error
//! names the file and the offending field.

use crate::units::{Newtons, NormThrust};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Standard gravity used by the model, m/s², acting along −z (ENU).
pub const GRAVITY: f64 = 9.81;

/// Where the four rotors sit and which way they spin. Body frame FLU (x forward, y left, z up),
/// viewed from above. "CW" rotors push a reaction torque of `+k_drag ω²` about body +z onto the
/// airframe (yaw left); "CCW" rotors push `−k_drag ω²`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RotorLayout {
    /// MEAM620 flightsim / RotorPy order: motor 1 at `+x` (front, CW), 2 at `+y` (left, CCW),
    /// 3 at `−x` (back, CW), 4 at `−y` (right, CCW); each `arm_length` from the centre.
    Plus,
    /// CrazyFlie 2.x order: M1 front-right `(+x,−y)` (CW), M2 back-right `(−x,−y)` (CCW),
    /// M3 back-left `(−x,+y)` (CW), M4 front-left `(+x,+y)` (CCW); each `arm_length` from the
    /// centre along the diagonals, as in the firmware's power distribution (M1/M3 take `+yaw`).
    X,
}

impl RotorLayout {
    /// Rotor positions `(x, y)` in the body frame (metres) and spin sign (`+1` = CW, reaction
    /// torque `+z`), in motor order.
    pub fn geometry(self, arm_length: f64) -> [(f64, f64, f64); 4] {
        let l = arm_length;
        match self {
            RotorLayout::Plus => [
                (l, 0.0, 1.0),
                (0.0, l, -1.0),
                (-l, 0.0, 1.0),
                (0.0, -l, -1.0),
            ],
            RotorLayout::X => {
                let d = l * std::f64::consts::FRAC_1_SQRT_2;
                [(d, -d, 1.0), (-d, -d, -1.0), (-d, d, 1.0), (d, d, -1.0)]
            }
        }
    }
}

/// Gains of the onboard attitude/rate controller (see [`crate::attitude`]), per body axis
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

impl Default for AttitudeGains {
    fn default() -> Self {
        VehicleParams::crazyflie().attitude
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

/// Highest rate limit a parameter may set, deg/s (the gyro range, [`crate::wire::MAX_BODY_RATE`]
/// ≈ 2005 deg/s, rounded down).
const RATE_MAX_DEG: f64 = 2000.0;

/// The attitude gains as parameters, in index order (sorted by name, as PX4 lists them).
///
/// | name | field | wire unit | range |
/// |---|---|---|---|
/// | `MC_ROLL_P`, `MC_PITCH_P`, `MC_YAW_P` | `kp_att` | 1/s (rad/s of rate setpoint per rad of error; PX4's unit too) | 0–50 |
/// | `MC_ROLLRATE_P`, `MC_PITCHRATE_P`, `MC_YAWRATE_P` | `kp_rate` | 1/s (rad/s² per rad/s; PX4's is normalised torque, ours is angular acceleration) | 0–2000 |
/// | `MC_ROLLRATE_D`, `MC_PITCHRATE_D`, `MC_YAWRATE_D` | `kd_rate` | dimensionless: multiplies the *measured* ω̇ (D on measurement, [`crate::attitude`]) | 0–20 |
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
    pub fn validate_for(&self, p: &VehicleParams, dt: f64) -> Result<(), GainsError> {
        for param in &ATTITUDE_PARAMS {
            param.check(param.get(self))?;
        }
        self.check_stability(p.motor_time_constant, dt)
    }

    /// Spectral radius of each axis' closed attitude loop, linearised about hover and
    /// unsaturated, in discrete time exactly as it runs: the controller every `dt` seconds (ω̇
    /// the backward difference of the gyro) holding its command over a first-order motor lag
    /// `tau` and the rigid body (`τ s³ + (1 + kd) s² + kp_rate s + kp_rate kp_att` in
    /// continuous time, [`crate::attitude`]). Below 1: stable.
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

/// Commander watchdog like the CrazyFlie's (and PX4's offboard loss): all in simulated time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogParams {
    /// No setpoint for this long (s) → level the attitude and hold hover thrust.
    pub level_s: f64,
    /// No setpoint for this long (s) → descend at `land_descent_rate`, cut on touchdown.
    pub land_s: f64,
    /// Descent rate while landing, m/s (positive).
    pub land_descent_rate: f64,
    /// Vertical-speed loop gain of the watchdog (levelling holds 0, landing the descent), 1/s.
    pub land_speed_gain: f64,
}

impl Default for WatchdogParams {
    fn default() -> Self {
        WatchdogParams {
            level_s: 0.5,
            land_s: 2.0,
            land_descent_rate: 0.5,
            land_speed_gain: 4.0,
        }
    }
}

/// A deliberately simple battery: the state of charge drains in proportion to the thrust
/// produced (`endurance_s` is the hover time on a full pack), and the voltage factor — the
/// fraction of nominal rotor speed a motor reaches for a given command — falls linearly from
/// 1 (full) to `empty_factor` (empty). Thrust for a given command therefore sags with the
/// square of the factor, as on the real vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatteryParams {
    pub enabled: bool,
    /// Hover endurance on a full pack, s.
    pub endurance_s: f64,
    /// Voltage factor when empty, in `(0, 1]`.
    pub empty_factor: f64,
    /// Pack voltage full / empty, V (reported only).
    pub voltage_full: f64,
    pub voltage_empty: f64,
}

impl Default for BatteryParams {
    fn default() -> Self {
        VehicleParams::crazyflie().battery
    }
}

/// Everything that defines one simulated vehicle. SI units; inertia is the body-frame diagonal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    /// Free-form label (the preset name unless overridden).
    pub name: String,
    /// kg.
    pub mass: f64,
    /// Principal moments of inertia `[Ixx, Iyy, Izz]`, kg·m².
    pub inertia: [f64; 3],
    /// Rotor hub distance from the centre of mass, m.
    pub arm_length: f64,
    /// rad/s.
    pub rotor_speed_min: f64,
    /// rad/s (nominal, full battery).
    pub rotor_speed_max: f64,
    /// Rotor thrust `F = k_thrust ω²`, N/(rad/s)².
    pub k_thrust: f64,
    /// Rotor reaction torque `Q = k_drag ω²`, N·m/(rad/s)².
    pub k_drag: f64,
    /// First-order motor time constant on rotor speed, s; 0 = rotors follow commands instantly.
    pub motor_time_constant: f64,
    pub layout: RotorLayout,
    /// Linear drag on the body-frame air velocity, `F = −c ∘ v_body`, N/(m/s); zeros = none.
    pub linear_drag: [f64; 3],
    pub attitude: AttitudeGains,
    pub watchdog: WatchdogParams,
    pub battery: BatteryParams,
    /// The lab this vehicle flies in: mocap, radio and air (all off unless a vehicle file says
    /// so; the `fly`/`sitl` flags override each value they set).
    pub realism: Realism,
}

/// Motion-capture, radio and wind conditions a vehicle file can carry, so a "lab" is one file.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Realism {
    /// Motion-capture latency, s (Vicon + network: 0.010–0.030).
    pub mocap_latency_s: f64,
    /// Motion-capture position noise (standard deviation per axis), m (Vicon: ≤ 0.002).
    pub mocap_noise_m: f64,
    /// Setpoint radio latency, s.
    pub radio_latency_s: f64,
    /// Half-width of uniform jitter on the radio latency, s.
    pub radio_jitter_s: f64,
    /// Probability of losing a setpoint, 0..1.
    pub radio_loss: f64,
    /// Mean wind, ENU, m/s.
    pub wind: [f64; 3],
    /// Gust standard deviation per axis, m/s.
    pub gust_std: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        VehicleParams::crazyflie()
    }
}

/// Why parameters could not be loaded. `file` is the path, or `<memory>` for parameters built in
/// code.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    #[error("{file}: cannot read vehicle file: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}: not valid JSON: {source}")]
    Syntax {
        file: String,
        source: serde_json::Error,
    },
    #[error("{file}: field `{field}`: {reason}")]
    Field {
        file: String,
        field: String,
        reason: String,
    },
}

impl ParamsError {
    /// The offending field (dotted path, e.g. `attitude.kp_att`), when there is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            ParamsError::Field { field, .. } => Some(field),
            _ => None,
        }
    }

    fn in_file(self, name: &str) -> Self {
        match self {
            ParamsError::Io { source, .. } => ParamsError::Io {
                file: name.into(),
                source,
            },
            ParamsError::Syntax { source, .. } => ParamsError::Syntax {
                file: name.into(),
                source,
            },
            ParamsError::Field { field, reason, .. } => ParamsError::Field {
                file: name.into(),
                field,
                reason,
            },
        }
    }
}

const MEMORY: &str = "<memory>";

impl VehicleParams {
    /// Preset names accepted by [`VehicleParams::preset`] and a file's `"preset"` key.
    pub const PRESETS: [&'static str; 2] = ["flightsim", "crazyflie"];

    /// `"flightsim"`: the MEAM620 course simulator — no motor lag, Plus layout, no drag, no
    /// battery sag. `"crazyflie"`: the realistic default — τ = 0.06 s motor lag, X layout, small
    /// drag, mild battery sag.
    pub fn preset(name: &str) -> Option<VehicleParams> {
        match name {
            "flightsim" => Some(Self::flightsim()),
            "crazyflie" => Some(Self::crazyflie()),
            _ => None,
        }
    }

    fn common() -> VehicleParams {
        VehicleParams {
            name: String::new(),
            mass: 0.030,
            inertia: [1.43e-5, 1.43e-5, 2.89e-5],
            arm_length: 0.046,
            rotor_speed_min: 0.0,
            rotor_speed_max: 2500.0,
            k_thrust: 2.3e-8,
            k_drag: 7.8e-11,
            motor_time_constant: 0.0,
            layout: RotorLayout::Plus,
            linear_drag: [0.0; 3],
            attitude: AttitudeGains {
                kp_att: [0.0; 3],
                kp_rate: [0.0; 3],
                kd_rate: [0.0; 3],
                max_rate: [12.0, 12.0, 6.0],
            },
            watchdog: WatchdogParams::default(),
            battery: BatteryParams {
                enabled: false,
                endurance_s: 420.0,
                empty_factor: 0.92,
                voltage_full: 4.2,
                voltage_empty: 3.5,
            },
            realism: Realism::default(),
        }
    }

    fn flightsim() -> VehicleParams {
        let mut p = Self::common();
        p.name = "flightsim".into();
        // No motor lag: per axis s² + kp_rate s + kp_rate kp_att, a critically damped pair at
        // −30 rad/s (roll/pitch) and −15 rad/s (yaw). Measured 30° steps: see tests/model.rs.
        p.attitude.kp_att = [15.0, 15.0, 7.5];
        p.attitude.kp_rate = [60.0, 60.0, 30.0];
        p.attitude.kd_rate = [0.0, 0.0, 0.0];
        p
    }

    fn crazyflie() -> VehicleParams {
        let mut p = Self::common();
        p.name = "crazyflie".into();
        p.motor_time_constant = 0.06;
        p.layout = RotorLayout::X;
        p.linear_drag = [0.01, 0.01, 0.02];
        // With τ = 0.06 s, a triple pole at −p: kd = 3pτ − 1, kp_rate = 3p²τ, kp_att = p/3;
        // roll/pitch p = 30, yaw p = 15. Robust (no overshoot) for τ from 0.045 to 0.088 s.
        // Measured 30° steps: see tests/model.rs.
        p.attitude.kp_att = [10.0, 10.0, 5.0];
        p.attitude.kp_rate = [162.0, 162.0, 40.5];
        p.attitude.kd_rate = [4.4, 4.4, 1.7];
        p.battery.enabled = true;
        p
    }

    /// Parse a vehicle file's text (see the module doc). `Field` errors name the field.
    pub fn from_json_str(text: &str) -> Result<VehicleParams, ParamsError> {
        use serde_json::Value;
        let overrides: Value =
            serde_json::from_str(text).map_err(|source| ParamsError::Syntax {
                file: MEMORY.into(),
                source,
            })?;
        let Value::Object(mut overrides) = overrides else {
            return Err(field_err(
                "(top level)",
                "a vehicle file must be a JSON object",
            ));
        };
        let preset = match overrides.remove("preset") {
            None => "crazyflie".to_string(),
            Some(Value::String(s)) => s,
            Some(other) => {
                return Err(field_err(
                    "preset",
                    &format!("expected a preset name string, got {other}"),
                ))
            }
        };
        let Some(base) = Self::preset(&preset) else {
            return Err(field_err(
                "preset",
                &format!("unknown preset {preset:?} (known: {:?})", Self::PRESETS),
            ));
        };
        let base = serde_json::to_value(&base).expect("params serialise");
        let mut merged = base.clone();
        let overrides = Value::Object(overrides);
        merge(&mut merged, &overrides);
        let params: VehicleParams = match serde_json::from_value(merged) {
            Ok(p) => p,
            Err(e) => {
                // Attribute the failure to one field: apply each overridden leaf alone.
                let mut leaves = Vec::new();
                leaf_paths(&base, &overrides, &mut Vec::new(), &mut leaves);
                for (path, value) in leaves {
                    let mut one = base.clone();
                    set_path(&mut one, &path, value);
                    if let Err(e1) = serde_json::from_value::<VehicleParams>(one) {
                        return Err(field_err(&path.join("."), &e1.to_string()));
                    }
                }
                return Err(field_err("(combination)", &e.to_string()));
            }
        };
        params.validate()?;
        Ok(params)
    }

    /// Load a vehicle file. Errors name the file and the field.
    pub fn from_file(path: impl AsRef<Path>) -> Result<VehicleParams, ParamsError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Io {
            file: name.clone(),
            source,
        })?;
        Self::from_json_str(&text).map_err(|e| e.in_file(&name))
    }

    /// Reject values the model cannot fly with: non-positive or non-finite mass, inertia,
    /// coefficients, timeouts; negative drag or gains; thrust-to-weight ≤ 1.
    pub fn validate(&self) -> Result<(), ParamsError> {
        fn positive(field: &str, v: f64) -> Result<(), ParamsError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(field_err(
                    field,
                    &format!("must be positive and finite, got {v}"),
                ))
            }
        }
        fn non_negative(field: &str, v: f64) -> Result<(), ParamsError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(field_err(
                    field,
                    &format!("must be non-negative and finite, got {v}"),
                ))
            }
        }
        positive("mass", self.mass)?;
        for (i, &v) in self.inertia.iter().enumerate() {
            positive(&format!("inertia[{i}]"), v)?;
        }
        positive("arm_length", self.arm_length)?;
        non_negative("rotor_speed_min", self.rotor_speed_min)?;
        positive("rotor_speed_max", self.rotor_speed_max)?;
        if self.rotor_speed_max <= self.rotor_speed_min {
            return Err(field_err("rotor_speed_max", "must exceed rotor_speed_min"));
        }
        positive("k_thrust", self.k_thrust)?;
        non_negative("k_drag", self.k_drag)?;
        non_negative("motor_time_constant", self.motor_time_constant)?;
        for (i, &v) in self.linear_drag.iter().enumerate() {
            non_negative(&format!("linear_drag[{i}]"), v)?;
        }
        let a = &self.attitude;
        for i in 0..3 {
            non_negative(&format!("attitude.kp_att[{i}]"), a.kp_att[i])?;
            non_negative(&format!("attitude.kp_rate[{i}]"), a.kp_rate[i])?;
            non_negative(&format!("attitude.kd_rate[{i}]"), a.kd_rate[i])?;
            positive(&format!("attitude.max_rate[{i}]"), a.max_rate[i])?;
        }
        let w = &self.watchdog;
        positive("watchdog.level_s", w.level_s)?;
        positive("watchdog.land_s", w.land_s)?;
        if w.land_s < w.level_s {
            return Err(field_err(
                "watchdog.land_s",
                "must not be shorter than level_s",
            ));
        }
        positive("watchdog.land_descent_rate", w.land_descent_rate)?;
        positive("watchdog.land_speed_gain", w.land_speed_gain)?;
        let b = &self.battery;
        positive("battery.endurance_s", b.endurance_s)?;
        positive("battery.empty_factor", b.empty_factor)?;
        if b.empty_factor > 1.0 {
            return Err(field_err("battery.empty_factor", "must be at most 1"));
        }
        positive("battery.voltage_full", b.voltage_full)?;
        positive("battery.voltage_empty", b.voltage_empty)?;
        let r = &self.realism;
        non_negative("realism.mocap_latency_s", r.mocap_latency_s)?;
        non_negative("realism.mocap_noise_m", r.mocap_noise_m)?;
        non_negative("realism.radio_latency_s", r.radio_latency_s)?;
        non_negative("realism.radio_jitter_s", r.radio_jitter_s)?;
        non_negative("realism.gust_std", r.gust_std)?;
        if !(0.0..=1.0).contains(&r.radio_loss) {
            return Err(field_err("realism.radio_loss", "must be within [0, 1]"));
        }
        if r.wind.iter().any(|w| !w.is_finite()) {
            return Err(field_err("realism.wind", "must be finite"));
        }
        let weight = self.mass * GRAVITY;
        if self.max_thrust().0 <= weight {
            return Err(field_err(
                "rotor_speed_max",
                &format!(
                    "max thrust {:.4} N does not exceed the weight {:.4} N",
                    self.max_thrust().0,
                    weight
                ),
            ));
        }
        Ok(())
    }

    /// Collective thrust at full rotor speed (fresh battery): `4 k_thrust ω_max²` (0.575 N).
    pub fn max_thrust(&self) -> Newtons {
        Newtons(4.0 * self.k_thrust * self.rotor_speed_max * self.rotor_speed_max)
    }

    /// Collective thrust at minimum rotor speed.
    pub fn min_thrust(&self) -> Newtons {
        Newtons(4.0 * self.k_thrust * self.rotor_speed_min * self.rotor_speed_min)
    }

    /// The rotor speed at which four rotors carry the weight, rad/s (≈ 1789).
    pub fn hover_rotor_speed(&self) -> f64 {
        (self.mass * GRAVITY / (4.0 * self.k_thrust)).sqrt()
    }

    /// The thrust curve: `T = u · T_max` with `u` clamped to `[0, 1]` (NaN → 0). Linear in
    /// force, so the offboard controller inverts it with nothing but `T_max`.
    pub fn thrust_from_normalised(&self, u: NormThrust) -> Newtons {
        Newtons(u.clamped().0 * self.max_thrust().0)
    }

    /// Inverse of [`Self::thrust_from_normalised`], clamped to `[0, 1]`.
    pub fn normalised_from_thrust(&self, t: Newtons) -> NormThrust {
        NormThrust(t.0 / self.max_thrust().0).clamped()
    }

    /// Normalised thrust that balances the weight (≈ 0.512).
    pub fn hover_thrust(&self) -> NormThrust {
        self.normalised_from_thrust(Newtons(self.mass * GRAVITY))
    }
}

fn field_err(field: &str, reason: &str) -> ParamsError {
    ParamsError::Field {
        file: MEMORY.into(),
        field: field.into(),
        reason: reason.into(),
    }
}

/// Deep-merge `over` into `base`: objects merge key by key, anything else replaces.
fn merge(base: &mut serde_json::Value, over: &serde_json::Value) {
    use serde_json::Value;
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (slot, v) => *slot = v.clone(),
    }
}

/// The paths of the overridden leaves (a leaf: a non-object, or an object where the base has
/// none).
fn leaf_paths(
    base: &serde_json::Value,
    over: &serde_json::Value,
    prefix: &mut Vec<String>,
    out: &mut Vec<(Vec<String>, serde_json::Value)>,
) {
    use serde_json::Value;
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                prefix.push(k.clone());
                match b.get(k) {
                    Some(bv) => leaf_paths(bv, v, prefix, out),
                    None => out.push((prefix.clone(), v.clone())),
                }
                prefix.pop();
            }
        }
        _ => out.push((prefix.clone(), over.clone())),
    }
}

fn set_path(root: &mut serde_json::Value, path: &[String], value: serde_json::Value) {
    let mut cur = root;
    for (i, k) in path.iter().enumerate() {
        let obj = cur.as_object_mut().expect("leaf paths walk objects");
        if i + 1 == path.len() {
            obj.insert(k.clone(), value);
            return;
        }
        cur = obj.get_mut(k).expect("leaf paths exist in base");
    }
    *cur = value;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicles_dir() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("vehicles")
    }

    #[test]
    fn figures_match_design() {
        for name in VehicleParams::PRESETS {
            let p = VehicleParams::preset(name).unwrap();
            p.validate().unwrap();
            assert!((p.max_thrust().0 - 0.575).abs() < 1e-12, "{name}");
            assert!((p.hover_rotor_speed() - 1788.6).abs() < 0.5, "{name}");
            let u = p.hover_thrust().0;
            assert!((u - 0.030 * 9.81 / 0.575).abs() < 1e-12, "{name}: {u}");
        }
        let f = VehicleParams::preset("flightsim").unwrap();
        assert_eq!(f.layout, RotorLayout::Plus);
        assert_eq!(f.motor_time_constant, 0.0);
        assert_eq!(f.linear_drag, [0.0; 3]);
        assert!(!f.battery.enabled);
        let c = VehicleParams::preset("crazyflie").unwrap();
        assert_eq!(c.layout, RotorLayout::X);
        assert_eq!(c.motor_time_constant, 0.06);
        assert!(c.battery.enabled);
        assert_eq!(c.watchdog.level_s, 0.5);
        assert_eq!(c.watchdog.land_s, 2.0);
        assert!(VehicleParams::preset("nope").is_none());
    }

    #[test]
    fn thrust_curve_round_trip_and_clamp() {
        let p = VehicleParams::preset("crazyflie").unwrap();
        for i in 0..=100 {
            let u = NormThrust(i as f64 / 100.0);
            let t = p.thrust_from_normalised(u);
            assert!((t.0 - u.0 * 0.575).abs() < 1e-12);
            assert!((p.normalised_from_thrust(t).0 - u.0).abs() < 1e-12);
        }
        assert!((p.thrust_from_normalised(NormThrust(1.5)).0 - 0.575).abs() < 1e-15);
        assert_eq!(p.thrust_from_normalised(NormThrust(-0.5)).0, 0.0);
        assert_eq!(p.thrust_from_normalised(NormThrust(f64::NAN)).0, 0.0);
        assert_eq!(p.normalised_from_thrust(Newtons(10.0)).0, 1.0);
        assert_eq!(p.normalised_from_thrust(Newtons(-1.0)).0, 0.0);
    }

    #[test]
    fn validate_rejects_nonsense() {
        type Breaker = Box<dyn Fn(&mut VehicleParams)>;
        let cases: Vec<(&str, Breaker)> = vec![
            ("mass", Box::new(|p| p.mass = 0.0)),
            ("mass", Box::new(|p| p.mass = f64::NAN)),
            ("inertia[1]", Box::new(|p| p.inertia[1] = -1e-5)),
            ("inertia[2]", Box::new(|p| p.inertia[2] = f64::INFINITY)),
            ("k_thrust", Box::new(|p| p.k_thrust = 0.0)),
            (
                "motor_time_constant",
                Box::new(|p| p.motor_time_constant = -0.1),
            ),
            ("rotor_speed_max", Box::new(|p| p.rotor_speed_max = 1000.0)), // T/W < 1
            (
                "attitude.kp_att[0]",
                Box::new(|p| p.attitude.kp_att[0] = f64::NAN),
            ),
            ("watchdog.land_s", Box::new(|p| p.watchdog.land_s = 0.1)),
            (
                "battery.empty_factor",
                Box::new(|p| p.battery.empty_factor = 1.5),
            ),
        ];
        for (field, f) in cases {
            let mut p = VehicleParams::preset("crazyflie").unwrap();
            f(&mut p);
            let e = p.validate().unwrap_err();
            assert_eq!(e.field(), Some(field), "{e}");
        }
    }

    #[test]
    fn presets_load_from_shipped_files() {
        for name in VehicleParams::PRESETS {
            let path = vehicles_dir().join(format!("{name}.json"));
            let p = VehicleParams::from_file(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(p, VehicleParams::preset(name).unwrap(), "{name}");
        }
    }

    #[test]
    fn overrides_only_some_fields() {
        let p = VehicleParams::from_json_str(
            r#"{"preset": "flightsim", "mass": 0.032, "attitude": {"kp_att": [9, 9, 3]},
                "battery": {"enabled": true}}"#,
        )
        .unwrap();
        let base = VehicleParams::preset("flightsim").unwrap();
        assert_eq!(p.mass, 0.032);
        assert_eq!(p.attitude.kp_att, [9.0, 9.0, 3.0]);
        assert_eq!(p.attitude.kp_rate, base.attitude.kp_rate);
        assert!(p.battery.enabled);
        assert_eq!(p.battery.endurance_s, base.battery.endurance_s);
        assert_eq!(p.layout, RotorLayout::Plus);
        // No preset → crazyflie.
        let c = VehicleParams::from_json_str(r#"{"layout": "plus"}"#).unwrap();
        assert_eq!(c.motor_time_constant, 0.06);
        assert_eq!(c.layout, RotorLayout::Plus);
    }

    #[test]
    fn bad_files_name_the_file_and_field() {
        let dir = std::env::temp_dir().join(format!("qp_params_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases = [
            (r#"{"preset": "crazyflie", "mas": 0.03}"#, "mas"),
            (r#"{"mass": "heavy"}"#, "mass"),
            (r#"{"attitude": {"kp_att": [1, 2]}}"#, "attitude.kp_att"),
            (
                r#"{"attitude": {"kp_attt": [1, 2, 3]}}"#,
                "attitude.kp_attt",
            ),
            (r#"{"layout": "hex"}"#, "layout"),
            (r#"{"preset": "cf3"}"#, "preset"),
            (r#"{"mass": -1}"#, "mass"),
            (r#"{"watchdog": {"level_s": 0}}"#, "watchdog.level_s"),
        ];
        for (i, (text, field)) in cases.iter().enumerate() {
            let path = dir.join(format!("bad{i}.json"));
            std::fs::write(&path, text).unwrap();
            let e = VehicleParams::from_file(&path).unwrap_err();
            assert_eq!(e.field(), Some(*field), "{text}: {e}");
            let msg = e.to_string();
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            assert!(msg.contains(field), "{msg}");
        }
        let path = dir.join("syntax.json");
        std::fs::write(&path, "{\"mass\": ").unwrap();
        let e = VehicleParams::from_file(&path).unwrap_err();
        assert!(matches!(e, ParamsError::Syntax { .. }), "{e}");
        assert!(e.to_string().contains("syntax.json"));
        let e = VehicleParams::from_file(dir.join("missing.json")).unwrap_err();
        assert!(matches!(e, ParamsError::Io { .. }), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn gain_params_are_sorted_unique_short_and_round_trip() {
        let names: Vec<_> = ATTITUDE_PARAMS.iter().map(|p| p.name).collect();
        let mut sorted = names.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(names, sorted, "index order is name order, no duplicates");
        assert!(names.iter().all(|n| n.len() <= 16 && n.is_ascii()));
        assert!(names.contains(&"MC_PITCHRATE_MAX") && "MC_PITCHRATE_MAX".len() == 16);
        for name in VehicleParams::PRESETS {
            let p = VehicleParams::preset(name).unwrap();
            let g = p.attitude;
            for (i, param) in ATTITUDE_PARAMS.iter().enumerate() {
                assert_eq!(AttitudeGains::param_index(param.name), Some(i));
                let v = param.get(&g);
                param.check(v).unwrap_or_else(|e| panic!("{name}: {e}"));
                let back = g.with_param(i, v).unwrap();
                assert!((param.get(&back) - v).abs() < 1e-9);
            }
            // Defaults are stable (and well inside).
            let r = g.loop_radius(p.motor_time_constant, 0.002);
            assert!(r.iter().all(|&r| r < 0.99), "{name}: {r:?}");
            g.validate_for(&p, 0.002).unwrap();
        }
        // Rate limits travel in deg/s.
        let g = VehicleParams::preset("crazyflie").unwrap().attitude;
        let i = AttitudeGains::param_index("MC_ROLLRATE_MAX").unwrap();
        assert!((ATTITUDE_PARAMS[i].get(&g) - 12f64.to_degrees()).abs() < 1e-9);
        let g2 = g.with_param(i, 180.0).unwrap();
        assert!((g2.max_rate[0] - std::f64::consts::PI).abs() < 1e-12);
        assert_eq!(AttitudeGains::param_index("mc_roll_p"), None);
    }

    #[test]
    fn out_of_range_and_nan_gains_are_refused() {
        let g = VehicleParams::preset("crazyflie").unwrap().attitude;
        let i = AttitudeGains::param_index("MC_ROLLRATE_P").unwrap();
        for bad in [f64::NAN, f64::INFINITY, -1.0, 2000.5] {
            assert!(g.with_param(i, bad).is_err(), "{bad}");
        }
        assert!(matches!(
            g.with_param(i, f64::NAN),
            Err(GainsError::NotFinite { .. })
        ));
        let j = AttitudeGains::param_index("MC_YAWRATE_MAX").unwrap();
        assert!(matches!(
            g.with_param(j, 5.0),
            Err(GainsError::OutOfRange { .. })
        ));
    }

    #[test]
    fn stability_check_matches_the_closed_loop_theory() {
        // Continuous Routh–Hurwitz for τ s³ + (1 + kd) s² + kp s + kp ka: stable iff
        // 1 + kd > τ ka. With τ = 0.06, kd = 0: the boundary is ka = 16.7. The discrete loop
        // (500 Hz, ω̇ by backward difference) is a little less stable than the continuous one.
        let r = |ka: f64, kp: f64, kd: f64, tau: f64| axis_radius(ka, kp, kd, tau, 0.002);
        assert!(r(14.0, 100.0, 0.0, 0.06) < 1.0);
        assert!(r(19.0, 100.0, 0.0, 0.06) > 1.0);
        // Damping on measured ω̇ buys the margin back (the crazyflie preset's trick).
        assert!(r(19.0, 100.0, 1.0, 0.06) < 1.0);
        // Without motor lag, D on the measured ω̇ through a backward difference diverges at
        // kd ≥ 1 (ω_{k+1} − ω_k = −kd (ω_k − ω_{k−1}) + …).
        assert!(r(15.0, 60.0, 0.5, 0.0) < 1.0);
        assert!(r(15.0, 60.0, 1.2, 0.0) > 1.0);
        // No attitude or no rate gain: marginal, refused.
        let mut g = VehicleParams::preset("crazyflie").unwrap().attitude;
        g.kp_att[0] = 0.0;
        assert!(matches!(
            g.check_stability(0.06, 0.002),
            Err(GainsError::Unstable { axis: "roll", .. })
        ));
        // A too-hot rate gain at 500 Hz.
        let mut g = VehicleParams::preset("flightsim").unwrap().attitude;
        g.kp_rate[1] = 1500.0;
        assert!(g.check_stability(0.0, 0.002).is_err());
        assert!(r(f64::NAN, 1.0, 0.0, 0.06).is_infinite());
    }
}
