//! The simulated vehicle: rigid body + motors at 1 kHz, onboard attitude controller at 500 Hz,
//! battery, and the commander watchdog, as plain step functions (no I/O, no allocation).
//!
//! Watchdog (simulated time, like the CrazyFlie commander and PX4's offboard loss): while armed,
//! no accepted target for `watchdog.level_s` → [`Watchdog::Levelling`] (level at the held
//! heading, hover thrust with the vertical speed held at zero, so it neither climbs nor sinks
//! away); for `watchdog.land_s` → [`Watchdog::Landing`] (level, vertical speed
//! controlled to `−land_descent_rate` from the vehicle's own state), and on touchdown the
//! motors are cut and the vehicle disarms ([`Watchdog::Cut`], until the next [`Sim::arm`]). A
//! new target returns an armed vehicle to [`Watchdog::Nominal`]. On the ground the watchdog
//! never adds thrust: levelling keeps at most the last thrust, landing cuts at once.

use crate::attitude::AttitudeController;
use crate::dynamics::{heading, Dynamics};
use crate::params::VehicleParams;
use nalgebra::{UnitQuaternion, Vector3};
use qp_wire::gains::{AttitudeGains, GainsError};
use qp_wire::state::{AttitudeTarget, VehicleState};
use qp_wire::units::GRAVITY;
use qp_wire::units::{Newtons, NormThrust, SimTime};

/// Physics step, s (1 kHz).
pub const PHYSICS_DT: f64 = 0.001;
/// The attitude controller runs every this many physics steps (500 Hz).
pub const ATTITUDE_DIVIDER: u32 = 2;
/// Attitude controller period, s.
pub const ATTITUDE_DT: f64 = PHYSICS_DT * ATTITUDE_DIVIDER as f64;

/// What an IMU would read (noise-free; noise belongs to whoever publishes it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Specific force, body FLU, m/s² (reads +9.81 on z when resting level).
    pub accel_body: Vector3<f64>,
    /// Angular velocity, body FLU, rad/s.
    pub gyro_body: Vector3<f64>,
}

/// Commander watchdog state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Watchdog {
    /// Targets are arriving (or the vehicle is disarmed).
    Nominal,
    /// No target for `level_s`: level, hover thrust (vertical speed held at zero).
    Levelling,
    /// No target for `land_s`: controlled descent.
    Landing,
    /// Landed by the watchdog and disarmed; cleared by [`Sim::arm`].
    Cut,
}

/// One simulated CrazyFlie.
#[derive(Debug, Clone)]
pub struct Sim {
    params: VehicleParams,
    dynamics: Dynamics,
    controller: AttitudeController,
    state: VehicleState,
    steps: u64,
    armed: bool,
    target: AttitudeTarget,
    last_target: SimTime,
    rejected_targets: u64,
    watchdog: Watchdog,
    hold_heading: f64,
    land_integral: f64,
    /// Rotor commands the motors are driven towards (after the battery factor, 0 disarmed).
    applied_cmd: [f64; 4],
    /// Controller output at nominal battery.
    controller_cmd: [f64; 4],
    saturated: bool,
    battery_soc: f64,
}

impl Sim {
    /// A disarmed vehicle in `initial` (rotor speeds as given, normally zero). The floor is at
    /// z = 0, or at the initial height if that is lower (never start underground); see
    /// [`Sim::set_ground_height`]. `params` should be validated ([`VehicleParams::validate`];
    /// the presets and [`VehicleParams::from_file`] are).
    pub fn new(params: VehicleParams, initial: VehicleState) -> Sim {
        let mut dynamics = Dynamics::new(&params);
        dynamics.ground_height = initial.position.z.min(0.0);
        let controller = AttitudeController::new(&params, ATTITUDE_DT);
        let hold_heading = heading(&initial.attitude);
        let mut state = initial;
        state.time = SimTime(0.0);
        Sim {
            params,
            dynamics,
            controller,
            state,
            steps: 0,
            armed: false,
            target: AttitudeTarget::level(hold_heading, NormThrust(0.0)),
            last_target: SimTime(0.0),
            rejected_targets: 0,
            watchdog: Watchdog::Nominal,
            hold_heading,
            land_integral: 0.0,
            applied_cmd: [0.0; 4],
            controller_cmd: [0.0; 4],
            saturated: false,
            battery_soc: 1.0,
        }
    }

    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// The onboard attitude gains in force.
    pub fn attitude_gains(&self) -> &AttitudeGains {
        self.controller.gains()
    }

    /// Change the onboard attitude gains live: refused (nothing changes) unless every value is
    /// in range and the loop stays stable on this vehicle ([`AttitudeGains::validate_for`]).
    /// Takes effect on the next attitude tick; the controller keeps its state (gyro history),
    /// and [`Sim::params`] reports the new gains.
    pub fn set_attitude_gains(&mut self, gains: AttitudeGains) -> Result<(), GainsError> {
        gains.validate_for(&self.params, ATTITUDE_DT)?;
        self.params.attitude = gains;
        self.controller.set_gains(gains);
        Ok(())
    }

    pub fn dynamics(&self) -> &Dynamics {
        &self.dynamics
    }

    pub fn set_ground_height(&mut self, z: f64) {
        self.dynamics.ground_height = z;
    }

    /// Block tops to rest on besides the floor ([`crate::dynamics::Platform`]).
    pub fn set_platforms(&mut self, platforms: Vec<crate::dynamics::Platform>) {
        self.dynamics.set_platforms(platforms);
    }

    /// The surface under the vehicle now: a platform or the floor.
    pub fn ground_below(&self) -> f64 {
        self.dynamics.ground_below(&self.state.position)
    }

    pub fn ground_height(&self) -> f64 {
        self.dynamics.ground_height
    }

    /// Arm: motors live, thrust zero until a target arrives; the watchdog starts timing now
    /// and a previous [`Watchdog::Cut`] is cleared. Arming an armed vehicle changes nothing.
    pub fn arm(&mut self) {
        if self.armed {
            return;
        }
        self.controller.reset();
        self.land_integral = 0.0;
        self.armed = true;
        self.watchdog = Watchdog::Nominal;
        self.hold_heading = heading(&self.state.attitude);
        self.target = AttitudeTarget::level(self.hold_heading, NormThrust(0.0));
        self.last_target = self.time();
    }

    /// Disarm: the motors spin down through their lag and the controller stops.
    pub fn disarm(&mut self) {
        self.armed = false;
        if self.watchdog != Watchdog::Cut {
            self.watchdog = Watchdog::Nominal;
        }
        self.controller.reset();
        self.controller_cmd = [0.0; 4];
        self.applied_cmd = [0.0; 4];
    }

    pub fn is_armed(&self) -> bool {
        self.armed
    }

    /// Start in the air at rest as the course simulator does: armed, rotors at hover speed,
    /// holding level at the current heading with hover thrust (as if that target had just
    /// arrived). Works on an armed vehicle too.
    pub fn arm_in_air(&mut self) {
        self.arm();
        self.watchdog = Watchdog::Nominal;
        self.hold_heading = heading(&self.state.attitude);
        self.last_target = self.time();
        let w = self.params.hover_rotor_speed() / self.battery_factor();
        let w = w.min(self.params.rotor_speed_max);
        self.state.rotor_speeds = [w; 4];
        self.controller_cmd = [self.params.hover_rotor_speed(); 4];
        self.applied_cmd = [w; 4];
        self.target = AttitudeTarget::level(self.hold_heading, self.params.hover_thrust());
    }

    /// Accept a target from the offboard loop. Non-finite attitude, rates or thrust → the
    /// target is ignored (and does not feed the watchdog); thrust is clamped to `[0, 1]`; the
    /// quaternion is renormalised.
    pub fn set_target(&mut self, target: AttitudeTarget) {
        let finite_q = target
            .attitude
            .is_none_or(|q| q.coords.iter().all(|c| c.is_finite()) && q.coords.norm() > 1e-6);
        let finite_w = target
            .body_rates
            .is_none_or(|w| w.iter().all(|c| c.is_finite()));
        if !(finite_q && finite_w && target.thrust.0.is_finite()) {
            self.rejected_targets += 1;
            return;
        }
        self.target = AttitudeTarget {
            attitude: target
                .attitude
                .map(|q| UnitQuaternion::new_normalize(q.into_inner())),
            body_rates: target.body_rates,
            thrust: target.thrust.clamped(),
        };
        self.last_target = self.time();
        if self.armed {
            self.watchdog = Watchdog::Nominal;
        }
    }

    /// The last accepted target.
    pub fn target(&self) -> AttitudeTarget {
        self.target
    }

    /// How many targets [`Sim::set_target`] has ignored as non-finite.
    pub fn rejected_targets(&self) -> u64 {
        self.rejected_targets
    }

    /// One physics step; the controller and watchdog run first on every
    /// [`ATTITUDE_DIVIDER`]-th step.
    pub fn step(&mut self) {
        if self.steps.is_multiple_of(ATTITUDE_DIVIDER as u64) {
            self.control_tick();
        }
        let factor = self.battery_factor();
        self.applied_cmd = if self.armed {
            self.controller_cmd.map(|w| w * factor)
        } else {
            [0.0; 4]
        };
        self.dynamics
            .step(&mut self.state, &self.applied_cmd, PHYSICS_DT);
        if self.params.battery.enabled && self.armed {
            let load = self.thrust().0 / (self.params.mass * GRAVITY);
            let drain = load * PHYSICS_DT / self.params.battery.endurance_s;
            self.battery_soc = (self.battery_soc - drain).max(0.0);
        }
        self.steps += 1;
        self.state.time = SimTime(self.steps as f64 * PHYSICS_DT);
    }

    /// `round(seconds / PHYSICS_DT)` steps (none for negative or non-finite input).
    pub fn run_for(&mut self, seconds: f64) {
        if !(seconds.is_finite() && seconds > 0.0) {
            return;
        }
        let n = (seconds / PHYSICS_DT).round() as u64;
        for _ in 0..n {
            self.step();
        }
    }

    fn control_tick(&mut self) {
        if !self.armed {
            self.controller_cmd = [0.0; 4];
            self.saturated = false;
            return;
        }
        let since = self.time().0 - self.last_target.0;
        let wd = &self.params.watchdog;
        let next = if since >= wd.land_s - 1e-9 {
            Watchdog::Landing
        } else if since >= wd.level_s - 1e-9 {
            Watchdog::Levelling
        } else {
            Watchdog::Nominal
        };
        if next != self.watchdog {
            if self.watchdog == Watchdog::Nominal {
                self.hold_heading = heading(&self.state.attitude);
            }
            if self.watchdog == Watchdog::Nominal {
                self.land_integral = 0.0;
            }
            self.watchdog = next;
        }
        let landed = self.is_landed();
        let hover = self.params.hover_thrust();
        let target = match self.watchdog {
            Watchdog::Nominal => self.target,
            Watchdog::Levelling => {
                let thrust = if landed {
                    NormThrust(self.target.thrust.0.min(hover.0))
                } else {
                    self.vertical_speed_thrust(0.0)
                };
                AttitudeTarget::level(self.hold_heading, thrust)
            }
            Watchdog::Landing => {
                if landed {
                    self.disarm();
                    self.watchdog = Watchdog::Cut;
                    return;
                }
                AttitudeTarget::level(
                    self.hold_heading,
                    self.vertical_speed_thrust(-self.params.watchdog.land_descent_rate),
                )
            }
            Watchdog::Cut => {
                // Unreachable while armed (Cut disarms); stay safe.
                self.disarm();
                return;
            }
        };
        let out = self
            .controller
            .update(&target, &self.state, self.dynamics.mixer());
        self.controller_cmd = out.rotor_speeds;
        self.saturated = out.allocation.saturated;
    }

    /// The watchdog's vertical-speed PI loop (hover thrust plus correction, tilt-compensated),
    /// from the vehicle's own state (a real flight controller has baro/flow for this).
    fn vertical_speed_thrust(&mut self, vz_setpoint: f64) -> NormThrust {
        let k = self.params.watchdog.land_speed_gain;
        let err = vz_setpoint - self.state.velocity.z;
        self.land_integral = (self.land_integral + err * ATTITUDE_DT).clamp(-1.0, 1.0);
        let accel = k * err + 0.25 * k * k * self.land_integral;
        let tilt_cos = self
            .state
            .attitude
            .transform_vector(&Vector3::z())
            .z
            .max(0.5);
        let thrust = self.params.mass * (GRAVITY + accel) / tilt_cos;
        self.params.normalised_from_thrust(Newtons(thrust))
    }

    pub fn time(&self) -> SimTime {
        self.state.time
    }

    /// Ground truth.
    pub fn state(&self) -> VehicleState {
        self.state
    }

    /// Overwrite the ground-truth state (tests, resets). The time is kept.
    pub fn set_state(&mut self, s: VehicleState) {
        let t = self.state.time;
        self.state = s;
        self.state.time = t;
        self.controller.reset();
    }

    pub fn imu(&self) -> ImuSample {
        ImuSample {
            accel_body: self.dynamics.specific_force(&self.state, self.is_landed()),
            gyro_body: self.state.body_rates,
        }
    }

    pub fn watchdog(&self) -> Watchdog {
        self.watchdog
    }

    /// Resting on the floor (not producing the force to lift off).
    pub fn is_landed(&self) -> bool {
        self.dynamics.is_resting(&self.state)
    }

    /// Actual collective rotor thrust now.
    pub fn thrust(&self) -> Newtons {
        Newtons(self.dynamics.collective_thrust(&self.state.rotor_speeds))
    }

    /// The speeds the motors are being driven towards, rad/s (battery factor applied, zero
    /// when disarmed).
    pub fn commanded_rotor_speeds(&self) -> [f64; 4] {
        self.applied_cmd
    }

    /// Whether the mixer had to alter the controller's request in the last attitude tick.
    pub fn saturated(&self) -> bool {
        self.saturated
    }

    /// Fraction of nominal rotor speed the motors reach for a command (1.0 = fresh battery).
    pub fn battery_factor(&self) -> f64 {
        let b = &self.params.battery;
        if b.enabled {
            b.empty_factor + (1.0 - b.empty_factor) * self.battery_soc
        } else {
            1.0
        }
    }

    /// State of charge, `[0, 1]` (stays 1 with the battery model off).
    pub fn battery_remaining(&self) -> f64 {
        self.battery_soc
    }

    /// Pack voltage, V (linear in the state of charge).
    pub fn battery_voltage(&self) -> f64 {
        let b = &self.params.battery;
        b.voltage_empty + (b.voltage_full - b.voltage_empty) * self.battery_soc
    }

    pub fn set_external_force(&mut self, f: Vector3<f64>) {
        self.dynamics.external_force = f;
    }
}
