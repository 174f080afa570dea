//! Vehicle parameters: the physical CrazyFlie 2.0 model, the onboard controller gains, the
//! commander watchdog and the battery, with the two presets of DESIGN.md §6.
//!
//! A vehicle file is JSON. It may name a `"preset"` (`"flightsim"` or `"crazyflie"`; the
//! default is `"crazyflie"`) and override any subset of the fields below, nested sections
//! included (`{"preset": "crazyflie", "mass": 0.032, "attitude": {"kp_att": [9, 9, 3]}}`).
//! Unknown keys are rejected so a typo never silently falls back to a default, and every error
//! names the file and the offending field.

use qp_wire::units::{Newtons, NormThrust};
use serde::{Deserialize, Serialize};
use std::path::Path;

// The onboard gain table lives in qp_wire::gains (the autopilot's parameter service shares it)
// and gravity in qp_wire::units.
use qp_wire::gains::AttitudeGains;
use qp_wire::units::GRAVITY;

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
    /// Named limit sets the planner times trajectories with (`--profile lab|race`). What the
    /// autopilot believes of its vehicle: the model-mismatch flags never change them.
    pub profiles: Profiles,
    /// The range sensor the vehicle carries (simulated only when enabled).
    pub range_sensor: crate::sensor::RangeSensorParams,
    /// The gains of the autopilot's alternative position controllers on this vehicle (the
    /// simulator does not read them; [`crate::controller_gains`]).
    pub controllers: crate::controller_gains::ControllerGains,
}

/// The flight profiles of a vehicle file: `lab` (the default: accurate, safe for a lab) and
/// `race` (fast, near the vehicle's limits).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Profiles {
    pub lab: FlightProfile,
    pub race: FlightProfile,
}

impl Default for Profiles {
    fn default() -> Self {
        Profiles {
            lab: FlightProfile::LAB,
            race: FlightProfile::RACE,
        }
    }
}

impl Profiles {
    /// Profile names, as `--profile` takes them.
    pub const NAMES: [&'static str; 2] = ["lab", "race"];

    pub fn get(&self, name: &str) -> Option<&FlightProfile> {
        match name {
            "lab" => Some(&self.lab),
            "race" => Some(&self.race),
            _ => None,
        }
    }
}

/// One limit set for the time-optimal allocation, checked on the reference every millisecond.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlightProfile {
    /// m/s.
    pub max_speed: f64,
    /// Largest thrust, as a fraction of the vehicle's maximum (the rest is feedback's).
    pub thrust_fraction: f64,
    /// Smallest thrust, as a fraction of the maximum (attitude authority).
    pub min_thrust_fraction: f64,
    /// Largest tilt of the thrust from vertical, degrees.
    pub max_tilt_deg: f64,
    /// Largest body rate the reference asks of the attitude loop, rad/s.
    pub max_body_rate: f64,
}

impl FlightProfile {
    /// CrazyFlie lab flying: ≤ 10 s on the course maze at ≤ 1 cm RMS, with room for +20 %
    /// mass, battery sag, wind and latency.
    pub const LAB: FlightProfile = FlightProfile {
        max_speed: 2.0,
        thrust_fraction: 0.7,
        min_thrust_fraction: 0.2,
        max_tilt_deg: 20.0,
        max_body_rate: 1.5,
    };
    /// CrazyFlie racing: the maze in ≤ 5 s, peak thrust ≤ 85 %, tilt ≤ 45°.
    pub const RACE: FlightProfile = FlightProfile {
        max_speed: 5.0,
        thrust_fraction: 0.85,
        min_thrust_fraction: 0.15,
        max_tilt_deg: 40.0,
        max_body_rate: 5.0,
    };
}

impl Default for FlightProfile {
    fn default() -> Self {
        FlightProfile::LAB
    }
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

/// The gain-change rule ([`AttitudeGains::validate_for`]) on this vehicle.
impl qp_wire::gains::MotorLag for VehicleParams {
    fn motor_time_constant(&self) -> f64 {
        self.motor_time_constant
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
            // The parameters' defaults, which are the CrazyFlie's tuning (see the constant).
            attitude: AttitudeGains::DEFAULT,
            watchdog: WatchdogParams::default(),
            battery: BatteryParams {
                enabled: false,
                endurance_s: 420.0,
                empty_factor: 0.92,
                voltage_full: 4.2,
                voltage_empty: 3.5,
            },
            realism: Realism::default(),
            profiles: Profiles::default(),
            range_sensor: crate::sensor::RangeSensorParams::default(),
            controllers: crate::controller_gains::ControllerGains::default(),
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
        // The attitude gains are the parameters' defaults (common()), tuned for this τ: a
        // triple pole per axis, see `AttitudeGains::DEFAULT`.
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
        self.controllers
            .check()
            .map_err(|(field, rule)| field_err(&field, &rule))?;
        for (name, p) in [("lab", &self.profiles.lab), ("race", &self.profiles.race)] {
            let f = |k: &str| format!("profiles.{name}.{k}");
            positive(&f("max_speed"), p.max_speed)?;
            positive(&f("max_body_rate"), p.max_body_rate)?;
            if !(p.thrust_fraction > 0.0 && p.thrust_fraction <= 1.0) {
                return Err(field_err(&f("thrust_fraction"), "must be within (0, 1]"));
            }
            if !(p.min_thrust_fraction >= 0.0 && p.min_thrust_fraction < p.thrust_fraction) {
                return Err(field_err(
                    &f("min_thrust_fraction"),
                    "must be within [0, thrust_fraction)",
                ));
            }
            if !(p.max_tilt_deg > 0.0 && p.max_tilt_deg < 90.0) {
                return Err(field_err(&f("max_tilt_deg"), "must be within (0, 90)"));
            }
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
    use qp_wire::gains::{GainsError, ATTITUDE_PARAMS};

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
    fn profiles_are_checked_and_overridable_by_name() {
        let p = VehicleParams::from_json_str(r#"{"profiles": {"race": {"max_tilt_deg": 30}}}"#)
            .unwrap();
        assert_eq!(p.profiles.race.max_tilt_deg, 30.0);
        assert_eq!(p.profiles.race.max_speed, FlightProfile::RACE.max_speed);
        assert_eq!(p.profiles.lab, FlightProfile::LAB);
        let e = VehicleParams::from_json_str(r#"{"profiles": {"lab": {"max_tilt_deg": 95}}}"#)
            .unwrap_err();
        assert_eq!(e.field(), Some("profiles.lab.max_tilt_deg"), "{e}");
        let e = VehicleParams::from_json_str(
            r#"{"profiles": {"race": {"min_thrust_fraction": 0.9, "thrust_fraction": 0.8}}}"#,
        )
        .unwrap_err();
        assert_eq!(e.field(), Some("profiles.race.min_thrust_fraction"), "{e}");
        assert!(VehicleParams::from_json_str(r#"{"profiles": {"sprint": {}}}"#).is_err());
    }

    #[test]
    fn controller_gains_are_optional_overridable_and_checked() {
        use crate::controller_gains::{ControllerGains, PidGains};
        let p = VehicleParams::from_json_str(
            r#"{"controllers": {"pid": {"kp_pos": [3, 3, 4]}, "indi": {"filter_hz": 12}}}"#,
        )
        .unwrap();
        assert_eq!(p.controllers.pid.kp_pos, [3.0, 3.0, 4.0]);
        assert_eq!(p.controllers.pid.kp_vel, PidGains::default().kp_vel);
        assert_eq!(p.controllers.indi.filter_hz, 12.0);
        assert_eq!(
            p.controllers.mellinger,
            ControllerGains::default().mellinger
        );
        let e = VehicleParams::from_json_str(r#"{"controllers": {"lqr": {}}}"#).unwrap_err();
        assert!(e.to_string().contains("lqr"), "{e}");
        let e = VehicleParams::from_json_str(r#"{"controllers": {"pid": {"kp": [1, 1, 1]}}}"#)
            .unwrap_err();
        assert!(e.to_string().contains("kp"), "{e}");
        let e =
            VehicleParams::from_json_str(r#"{"controllers": {"mellinger": {"kd": [0.2, -1, 0]}}}"#)
                .unwrap_err();
        assert_eq!(e.field(), Some("controllers.mellinger.kd[1]"), "{e}");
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
        let r = |ka: f64, kp: f64, kd: f64, tau: f64| {
            let g = AttitudeGains {
                kp_att: [ka; 3],
                kp_rate: [kp; 3],
                kd_rate: [kd; 3],
                ..AttitudeGains::DEFAULT
            };
            g.loop_radius(tau, 0.002)[0]
        };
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
