//! The command line behind `src/main.rs` (DESIGN §5): one small file per command, and here what
//! they share — the options of everything that plans or flies ([`CommonArgs`]) and of the
//! simulated link and world ([`SimArgs`]), turning them into a flight configuration, and the
//! parsers of vehicles, vectors and UDP addresses. Flight logic lives in [`crate::flight`]; this
//! module only wires it to the terminal, and nothing outside `app/` imports it.

/// `println!` to stdout, but a reader that went away (`quadpilot fly … | head`) ends the process
/// quietly instead of panicking ([`write_stdout`]).
macro_rules! outln {
    ($($t:tt)*) => {
        $crate::app::write_stdout(format_args!("{}\n", format_args!($($t)*)))
    };
}

/// `print!` to stdout, as [`outln!`].
macro_rules! out {
    ($($t:tt)*) => {
        $crate::app::write_stdout(format_args!($($t)*))
    };
}

pub mod batch;
pub mod compare;
pub mod error;
pub mod fly;
pub mod frontier;
pub mod identify;
pub mod orchestrate;
pub mod plan;
mod runs;
pub mod serve;
pub mod serve_swarm;
pub mod shard;
pub mod signal;
pub mod sitl;
pub mod step;
pub mod swarm;
pub mod upload;

pub use error::{CliError, CliResult};
pub use fly::FlyArgs;
pub use sitl::SitlArgs;

use crate::control::{ControllerKind, Gains, VehicleBelief};
use crate::flight::{self, FlyConfig};
use crate::mission::{self, Mission};
use crate::trajectory::{Objective, TimeAllocation};
use clap::Args;
use nalgebra::Vector3;
use qp_sitl::params::{FlightProfile, VehicleParams};
use std::net::SocketAddr;
use std::path::Path;

/// Write `args` to stdout and flush. `println!` panics when stdout's reader has gone (the Rust
/// runtime ignores SIGPIPE, so the write fails with `BrokenPipe`): here that ends the process
/// quietly with status 0, as a closed pipe means nobody wants the rest; any other write error
/// is said on stderr and ends it with status 1.
pub fn write_stdout(args: std::fmt::Arguments) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|()| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("error: writing to stdout: {e}");
        std::process::exit(1);
    }
}

/// Options shared by every command that plans or flies.
#[derive(Args, Debug, Clone)]
pub struct CommonArgs {
    /// Vehicle preset (`crazyflie`, `flightsim`) or a vehicle JSON file. Default: the mission's
    /// `vehicle`, else `crazyflie`.
    #[arg(long)]
    pub vehicle: Option<String>,
    /// Position controller: se3 (default; geometric SE(3)), pid (cascaded, PX4/CrazyFlie),
    /// mellinger (Mellinger & Kumar), indi (incremental dynamic inversion on the IMU). Gains:
    /// `--gains` for se3, the vehicle file's `controllers` for the others.
    #[arg(long, default_value_t = ControllerKind::Se3)]
    pub controller: ControllerKind,
    /// Controller gain preset: tuned (default), seed (the lab report's hardware gains), aggressive.
    #[arg(long)]
    pub gains: Option<String>,
    /// Override K_p as x,y,z (1/s²).
    #[arg(long, value_parser = parse_vec3)]
    pub kp: Option<Vector3<f64>>,
    /// Override K_d as x,y,z (1/s).
    #[arg(long, value_parser = parse_vec3)]
    pub kd: Option<Vector3<f64>>,
    /// Override K_i as x,y,z (1/s³); 0,0,0 disables the integrator.
    #[arg(long, value_parser = parse_vec3)]
    pub ki: Option<Vector3<f64>>,
    /// Time allocation: `optimal` (default: minimum time under the profile's thrust, tilt, body
    /// rate and speed limits), `limits` (the heuristic: respect speed/acceleration limits) or
    /// `seed` (the lab report's per-segment average speeds).
    #[arg(long, value_parser = ["optimal", "limits", "seed"])]
    pub time_alloc: Option<String>,
    /// Flight profile: `lab` (default) or `race`, named limit sets of the vehicle file.
    #[arg(long, value_parser = ["lab", "race"])]
    pub profile: Option<String>,
    /// What the trajectory minimises: `jerk` (default; piecewise quintic) or `snap` (piecewise
    /// septic, minimum snap), under any time allocation.
    #[arg(long, value_parser = ["jerk", "snap"])]
    pub objective: Option<String>,
    /// Largest thrust as a fraction of the maximum (overrides the profile's).
    #[arg(long)]
    pub thrust_fraction: Option<f64>,
    /// Largest tilt of the reference's thrust from vertical, degrees (overrides the profile's).
    #[arg(long)]
    pub max_tilt: Option<f64>,
    /// Largest body rate of the reference, rad/s (overrides the profile's).
    #[arg(long)]
    pub max_body_rate: Option<f64>,
    /// Speed limit for time allocation, m/s (overrides the mission's `max_speed`).
    #[arg(long)]
    pub max_speed: Option<f64>,
    /// Acceleration limit for time allocation, m/s² (overrides the mission's `max_accel`).
    #[arg(long)]
    pub max_accel: Option<f64>,
    /// Model mismatch: the simulated vehicle's mass is this times the nominal one, while the
    /// controller keeps believing the nominal mass (1.2 = 20 % heavier).
    #[arg(long, default_value_t = 1.0)]
    pub mass_scale: f64,
    /// Model mismatch: the simulated thrust coefficient is this times the nominal one, while the
    /// controller believes the nominal (0.85 = 15 % weaker motors).
    #[arg(long, default_value_t = 1.0)]
    pub thrust_scale: f64,
    /// Motor time constant of the simulated vehicle, s (overrides the vehicle's).
    #[arg(long)]
    pub motor_lag: Option<f64>,
    /// Enable battery sag with this hover endurance on a full pack, s (the voltage factor falls
    /// as the charge drains, lowering the maximum thrust over the flight).
    #[arg(long)]
    pub battery_endurance: Option<f64>,
    /// The autopilot starts knowing only the map's bounds (the mission's `"map_known": false`):
    /// it discovers the blocks with the vehicle's range sensor and replans in flight.
    #[arg(long)]
    pub unknown_map: bool,
}

impl Default for CommonArgs {
    fn default() -> Self {
        CommonArgs {
            vehicle: None,
            controller: ControllerKind::Se3,
            gains: None,
            kp: None,
            kd: None,
            ki: None,
            time_alloc: None,
            profile: None,
            objective: None,
            thrust_fraction: None,
            max_tilt: None,
            max_body_rate: None,
            max_speed: None,
            max_accel: None,
            mass_scale: 1.0,
            thrust_scale: 1.0,
            motor_lag: None,
            battery_endurance: None,
            unknown_map: false,
        }
    }
}

impl CommonArgs {
    /// Load the mission and build the flight configuration these options describe. Checks run
    /// in a fixed order (mission, vehicle, gains, limits, model mismatch), so the first problem
    /// reported is always the same one. A swarm mission is refused ([`refuse_swarm`]): every
    /// command that loads through here flies or serves one vehicle.
    pub fn load(&self, path: &Path) -> Result<(Mission, FlyConfig), CliError> {
        let mission = mission::load(path)?;
        refuse_swarm(&mission)?;
        self.configure(mission)
    }

    /// [`CommonArgs::load`] that also takes a swarm mission (`quadpilot plan` plans one).
    pub fn load_any(&self, path: &Path) -> Result<(Mission, FlyConfig), CliError> {
        self.configure(mission::load(path)?)
    }

    /// [`CommonArgs::load`] for a mission already in hand (one made in code, such as
    /// `compare`'s figure-8 room): the same checks, in the same order, after loading.
    pub fn configure(&self, mut mission: Mission) -> Result<(Mission, FlyConfig), CliError> {
        if self.unknown_map {
            mission.map_known = false;
        }
        let spec = self
            .vehicle
            .clone()
            .or_else(|| mission.vehicle.clone())
            .unwrap_or_else(|| "crazyflie".into());
        let nominal = load_vehicle(&spec)?;
        let gains = gains_from(self.gains.as_deref(), self.kp, self.kd, self.ki)?;
        self.apply_limits(&mut mission)?;
        let vehicle = self.simulated(&nominal)?;
        // The autopilot believes the vehicle file, whatever the flags make the simulated
        // vehicle (mass, thrust, motor lag): the controller leads the motors' lag it believes.
        let belief = Some(VehicleBelief::from_params(&nominal));
        let allocation = match self.time_alloc.as_deref() {
            Some("seed") => Some(TimeAllocation::Seed),
            Some("limits") => Some(flight::prepare::limits_allocation(&mission)),
            _ => None,
        };
        let profile = self.profile.clone().unwrap_or_else(|| "lab".into());
        let profile_limits = self.profile_overrides(&nominal, &profile)?;
        let cfg = FlyConfig {
            vehicle,
            belief,
            controller: self.controller,
            gains,
            allocation,
            profile,
            profile_limits,
            objective: self.objective.as_deref().map_or(Objective::Jerk, |o| {
                Objective::parse(o).expect("clap checks the objective name")
            }),
            ..FlyConfig::default()
        };
        if cfg.allocation.is_none() {
            // Infeasible limits are bad input before anything is planned, let alone flown.
            if let TimeAllocation::Optimal(l) = flight::default_allocation(&mission, &cfg) {
                l.check_feasible()
                    .map_err(|e| CliError::bad(format!("profile {}: {e}", cfg.profile)))?;
            }
        }
        Ok((mission, cfg))
    }

    /// The profile's limits with `--thrust-fraction`, `--max-tilt`, `--max-body-rate` over them
    /// (`None` when none is given: the vehicle file's profile as it is).
    fn profile_overrides(
        &self,
        nominal: &VehicleParams,
        profile: &str,
    ) -> Result<Option<FlightProfile>, CliError> {
        if self.thrust_fraction.is_none() && self.max_tilt.is_none() && self.max_body_rate.is_none()
        {
            return Ok(None);
        }
        let mut p = *nominal
            .profiles
            .get(profile)
            .expect("clap checks the profile name");
        if let Some(f) = self.thrust_fraction {
            if !(f > 0.0 && f <= 1.0) {
                return Err(CliError::bad(format!(
                    "--thrust-fraction must be within (0, 1], got {f}"
                )));
            }
            p.thrust_fraction = f;
        }
        if let Some(t) = self.max_tilt {
            if !(t > 0.0 && t < 90.0) {
                return Err(CliError::bad(format!(
                    "--max-tilt must be within (0, 90) degrees, got {t}"
                )));
            }
            p.max_tilt_deg = t;
        }
        if let Some(w) = self.max_body_rate {
            if !(w.is_finite() && w > 0.0) {
                return Err(CliError::bad(format!(
                    "--max-body-rate must be a positive number, got {w}"
                )));
            }
            p.max_body_rate = w;
        }
        Ok(Some(p))
    }

    /// `--max-speed` / `--max-accel` over the mission's own limits.
    fn apply_limits(&self, mission: &mut Mission) -> Result<(), CliError> {
        for (name, v) in [
            ("--max-speed", self.max_speed),
            ("--max-accel", self.max_accel),
        ] {
            if let Some(x) = v {
                if !(x.is_finite() && x > 0.0) {
                    return Err(CliError::bad(format!(
                        "{name} must be a positive number, got {x}"
                    )));
                }
            }
        }
        if self.max_speed.is_some() {
            mission.max_speed = self.max_speed;
        }
        if self.max_accel.is_some() {
            mission.max_accel = self.max_accel;
        }
        Ok(())
    }

    /// The vehicle the simulator flies: the nominal one with the model-mismatch options.
    pub(crate) fn simulated(&self, nominal: &VehicleParams) -> Result<VehicleParams, CliError> {
        for (name, v) in [
            ("--mass-scale", self.mass_scale),
            ("--thrust-scale", self.thrust_scale),
        ] {
            if !(v.is_finite() && (0.2..=5.0).contains(&v)) {
                return Err(CliError::bad(format!(
                    "{name} must be between 0.2 and 5, got {v}"
                )));
            }
        }
        let mut vehicle = nominal.clone();
        vehicle.mass *= self.mass_scale;
        vehicle.k_thrust *= self.thrust_scale;
        if let Some(tau) = self.motor_lag {
            vehicle.motor_time_constant = tau;
        }
        if let Some(e) = self.battery_endurance {
            vehicle.battery.enabled = true;
            vehicle.battery.endurance_s = e;
        }
        vehicle
            .validate()
            .map_err(|e| CliError::bad(format!("vehicle: {e}")))?;
        Ok(vehicle)
    }
}

/// Options of the vehicle link and the simulated world that `fly` and `sitl` share.
#[derive(Args, Debug, Clone, Default)]
pub struct SimArgs {
    /// Seed for every random process (faults, mocap noise, gusts).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Setpoint-link latency, ms (one way, autopilot → vehicle).
    #[arg(long, default_value_t = 0.0)]
    pub latency_ms: f64,
    /// Half-width of uniform jitter on the setpoint latency, ms.
    #[arg(long, default_value_t = 0.0)]
    pub jitter_ms: f64,
    /// Probability of losing a setpoint, 0..1.
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Probability of duplicating a setpoint, 0..1.
    #[arg(long, default_value_t = 0.0)]
    pub duplicate: f64,
    /// Probability of reordering a setpoint, 0..1.
    #[arg(long, default_value_t = 0.0)]
    pub reorder: f64,
    /// Motion-capture latency, ms (Vicon + network: 10–30 ms).
    #[arg(long, default_value_t = 0.0)]
    pub mocap_latency_ms: f64,
    /// Motion-capture position noise (standard deviation), mm (Vicon: ≤ 2 mm).
    #[arg(long, default_value_t = 0.0)]
    pub mocap_noise_mm: f64,
    /// Constant wind x,y,z (ENU), m/s.
    #[arg(long, value_parser = parse_vec3)]
    pub wind: Option<Vector3<f64>>,
    /// Random gusts: standard deviation of the gust speed per axis, m/s (1 s correlation).
    #[arg(long, default_value_t = 0.0)]
    pub gust_std: f64,
    /// A motor failure at this simulated time, s: the vehicle cuts its motors and disarms (a
    /// fault for testing that the autopilot notices; the SITL says so in a STATUSTEXT).
    #[arg(long, value_name = "SECONDS")]
    pub motor_cut_at: Option<f64>,
    /// Range sensor: farthest return, m (over the mission's `"sensor"` and the vehicle file).
    #[arg(long, value_name = "M")]
    pub sensor_range: Option<f64>,
    /// Range sensor: complete scans per second.
    #[arg(long, value_name = "HZ")]
    pub sensor_rate: Option<f64>,
    /// Range sensor: standard deviation of the distance noise, m.
    #[arg(long, value_name = "M")]
    pub sensor_noise: Option<f64>,
    /// Range sensor: rays per ring (evenly spaced around the body z axis).
    #[arg(long, value_name = "N")]
    pub sensor_azimuths: Option<usize>,
    /// Range sensor: ring elevations, degrees, comma-separated (e.g. -30,0,30).
    #[arg(
        long,
        value_name = "DEG,...",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub sensor_elevations: Option<Vec<f64>>,
    /// A fault: the range sensor goes silent at this simulated time, s (the autopilot holds,
    /// then descends and ends the flight as a failsafe).
    #[arg(long, value_name = "SECONDS")]
    pub sensor_stops_at: Option<f64>,
}

impl SimArgs {
    /// The delays these options inject, as the controller may know them.
    pub fn known_latency(&self) -> flight::LatencyCompensation {
        flight::LatencyCompensation {
            mocap: self.mocap_latency_ms / 1e3,
            radio: self.latency_ms / 1e3,
        }
    }

    /// These options with the vehicle file's `realism` section filling in every value the
    /// command line left at zero (a flag given on the command line wins).
    pub fn with_vehicle_realism(&self, vehicle: &VehicleParams) -> SimArgs {
        let r = &vehicle.realism;
        let or = |flag: f64, file: f64| if flag != 0.0 { flag } else { file };
        SimArgs {
            mocap_latency_ms: or(self.mocap_latency_ms, r.mocap_latency_s * 1e3),
            mocap_noise_mm: or(self.mocap_noise_mm, r.mocap_noise_m * 1e3),
            latency_ms: or(self.latency_ms, r.radio_latency_s * 1e3),
            jitter_ms: or(self.jitter_ms, r.radio_jitter_s * 1e3),
            loss: or(self.loss, r.radio_loss),
            wind: self
                .wind
                .or_else(|| (r.wind != [0.0; 3]).then(|| Vector3::from(r.wind))),
            gust_std: or(self.gust_std, r.gust_std),
            ..self.clone()
        }
    }

    /// The `--sensor-*` flags as overrides of the range sensor.
    pub fn sensor_overrides(&self) -> qp_sitl::sensor::SensorOverrides {
        qp_sitl::sensor::SensorOverrides {
            range_m: self.sensor_range,
            rate_hz: self.sensor_rate,
            noise_sd_m: self.sensor_noise,
            azimuths: self.sensor_azimuths,
            elevations_deg: self.sensor_elevations.clone(),
            stops_after_s: self.sensor_stops_at,
            min_range_m: None,
        }
    }

    /// The range sensor a run simulates: the vehicle file's, then the mission's `"sensor"`,
    /// then these flags; switched on when `enabled`. A combination that cannot work is bad
    /// input (exit 2), said before anything flies.
    pub fn range_sensor(
        &self,
        params: &mut VehicleParams,
        mission: &qp_sitl::sensor::SensorOverrides,
        enabled: bool,
    ) -> Result<(), CliError> {
        let s = &mut params.range_sensor;
        mission.then(&self.sensor_overrides()).apply(s);
        s.enabled |= enabled;
        s.validate().map_err(CliError::bad)?;
        // The autopilot takes half a second without a reading for a stopped sensor: a sensor
        // that legitimately reads more sparsely would end every flight as a failsafe.
        let per_s = s.rays() as f64 * s.rate_hz;
        let silence = crate::flight::replan::SENSOR_SILENCE_S;
        if s.enabled && per_s * silence < 4.0 {
            return Err(CliError::bad(format!(
                "range_sensor: {per_s} readings/s is too sparse: the autopilot holds after \
                 {silence} s without one, so it needs at least {} readings/s",
                4.0 / silence
            )));
        }
        Ok(())
    }

    /// Whether a different seed can change a flight (noise or faults are on).
    pub fn seeded(&self) -> bool {
        self.mocap_noise_mm != 0.0
            || self.jitter_ms != 0.0
            || self.loss != 0.0
            || self.duplicate != 0.0
            || self.reorder != 0.0
    }

    /// The harness configuration these options describe (control period from `cfg`).
    pub fn harness(
        &self,
        control_period: f64,
    ) -> Result<qp_sitl::harness::HarnessConfig, CliError> {
        use qp_sitl::faults::{LinkFaults, MocapConfig};
        let faults = LinkFaults {
            latency: self.latency_ms / 1e3,
            jitter: self.jitter_ms / 1e3,
            loss: self.loss,
            duplicate: self.duplicate,
            reorder: self.reorder,
            ..LinkFaults::none()
        };
        let noise = self.mocap_noise_mm / 1e3;
        let mocap = MocapConfig {
            latency: self.mocap_latency_ms / 1e3,
            rate_hz: 100.0,
            position_noise: noise,
            // The onboard estimate's velocity/attitude noise scales with the position noise.
            velocity_noise: noise * 5.0,
            attitude_noise: noise,
            rate_noise: noise * 5.0,
        };
        let cfg = qp_sitl::harness::HarnessConfig {
            control_period,
            faults,
            mocap,
            seed: self.seed,
            wind: qp_sitl::environment::WindConfig {
                mean: self.wind.map(|w| [w.x, w.y, w.z]).unwrap_or_default(),
                gust_std: self.gust_std,
                ..Default::default()
            },
            motor_cut_at: self.motor_cut_at,
        };
        cfg.validate().map_err(|e| CliError::BadInput(e.into()))?;
        Ok(cfg)
    }
}

/// Commands that fly one vehicle refuse a swarm mission (rather than fly its first vehicle):
/// `quadpilot plan` plans one and `quadpilot fly` flies one ([`swarm`]).
pub fn refuse_swarm(mission: &crate::mission::Mission) -> Result<(), CliError> {
    if mission.is_swarm() {
        return Err(CliError::bad(format!(
            "{}: vehicles: a swarm mission ({} vehicles) is planned by `quadpilot plan`, flown by `quadpilot fly` and served by `quadpilot serve`, not by this command",
            mission.source.display(),
            mission.vehicles.len()
        )));
    }
    Ok(())
}

/// Load a vehicle preset name or file (what `--vehicle` and a mission's `vehicle` name).
pub fn load_vehicle(spec: &str) -> Result<VehicleParams, CliError> {
    if Path::new(spec).is_file() {
        VehicleParams::from_file(spec).map_err(|e| CliError::BadInput(e.into()))
    } else {
        VehicleParams::preset(spec).ok_or_else(|| {
            CliError::bad(format!(
                "--vehicle: {spec:?} is neither a vehicle file nor a preset (flightsim, crazyflie)"
            ))
        })
    }
}

/// The controller gains of `--gains PRESET` (default: tuned) with `--kp/--kd/--ki` over them.
pub fn gains_from(
    preset: Option<&str>,
    kp: Option<Vector3<f64>>,
    kd: Option<Vector3<f64>>,
    ki: Option<Vector3<f64>>,
) -> Result<Gains, CliError> {
    let mut gains = match preset {
        None => Gains::tuned(),
        Some(name) => Gains::preset(name).ok_or_else(|| {
            CliError::bad(format!(
                "--gains: unknown preset {name:?} (known: {})",
                Gains::PRESETS.join(", ")
            ))
        })?,
    };
    if let Some(kp) = kp {
        gains.kp = kp;
    }
    if let Some(kd) = kd {
        gains.kd = kd;
    }
    if let Some(ki) = ki {
        gains.ki = ki;
    }
    Ok(gains)
}

/// Parse `x,y,z` (or one number for all three axes) from the command line.
pub fn parse_vec3(s: &str) -> Result<Vector3<f64>, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vector3::new(*x, *y, *z)),
        [k] if k.is_finite() => Ok(Vector3::repeat(*k)),
        _ => Err("expected x,y,z (three finite numbers) or one number".into()),
    }
}

/// The one UDP-address parser, for every address a command is given (`fly --sitl`,
/// `sitl --bind`, `serve --sitl`, `upload --to`): `udp:HOST:PORT`, `udpout:HOST:PORT` (as
/// MAVProxy and QGC write a link) or a bare `HOST:PORT`; HOST may be a name. Other link kinds
/// (`tcp:`, `serial:`, `udpin:`) are refused by name rather than looked up as host names.
pub fn parse_udp_addr(s: &str) -> Result<SocketAddr, CliError> {
    use std::net::ToSocketAddrs;
    if ["tcp:", "serial:", "udpin:"]
        .iter()
        .any(|p| s.starts_with(p))
    {
        return Err(CliError::bad(format!(
            "{s:?}: only UDP addresses are supported (udp:HOST:PORT or HOST:PORT)"
        )));
    }
    let rest = s
        .strip_prefix("udpout:")
        .or_else(|| s.strip_prefix("udp:"))
        .unwrap_or(s);
    let not_udp = |why: String| {
        CliError::bad(format!(
            "not a UDP address: {s:?} (use udp:HOST:PORT or HOST:PORT; {why})"
        ))
    };
    rest.to_socket_addrs()
        .map_err(|e| not_udp(e.to_string()))?
        .next()
        .ok_or_else(|| not_udp("the name resolves to no address".into()))
}

/// Set up tracing: `-q` errors only, default warnings, `-v` info, `-vv` debug; `RUST_LOG` wins.
pub fn init_logging(verbose: u8, quiet: bool) {
    let level = if quiet {
        "error"
    } else {
        match verbose {
            0 => "warn",
            1 => "info",
            2 => "debug",
            _ => "trace",
        }
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Create an output directory (`--out`), or fail the run saying which.
pub fn ensure_dir(dir: &Path) -> Result<(), CliError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::failed(format!("cannot create {}: {e}", dir.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The autopilot believes the vehicle file whatever the flags do to the simulated vehicle:
    /// `--motor-lag` alone (no mass or thrust flag) once handed the controller the simulated lag
    /// to lead its thrust by.
    #[test]
    fn the_belief_is_the_vehicle_file_not_the_simulated_vehicle() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/maze.json");
        let a = CommonArgs {
            motor_lag: Some(0.09),
            ..CommonArgs::default()
        };
        let (_, cfg) = a.load(&path).unwrap();
        assert_eq!(cfg.vehicle.motor_time_constant, 0.09);
        assert_eq!(cfg.belief().motor_time_constant, 0.06);
        let (_, plain) = CommonArgs::default().load(&path).unwrap();
        assert_eq!(cfg.belief(), plain.belief());
    }

    #[test]
    fn udp_addresses_in_every_spelling_the_commands_took() {
        let a: SocketAddr = "127.0.0.1:18570".parse().unwrap();
        for s in [
            "udp:127.0.0.1:18570",
            "udpout:127.0.0.1:18570",
            "127.0.0.1:18570",
        ] {
            assert_eq!(parse_udp_addr(s).unwrap(), a, "{s}");
        }
        assert_eq!(parse_udp_addr("udp:[::1]:9").unwrap().port(), 9);
        assert_eq!(parse_udp_addr("localhost:9").unwrap().port(), 9);
        for s in [
            "tcp:127.0.0.1:5760",
            "serial:/dev/ttyUSB0",
            "udpin:0.0.0.0:14550",
        ] {
            let e = parse_udp_addr(s).unwrap_err().to_string();
            assert!(e.contains("only UDP"), "{s}: {e}");
        }
        for s in ["udp:nowhere", "127.0.0.1", ""] {
            let e = parse_udp_addr(s).unwrap_err();
            assert_eq!(e.exit_code(), 2);
            assert!(e.to_string().contains("HOST:PORT"), "{s}: {e}");
        }
    }

    #[test]
    fn vectors_take_three_numbers_or_one() {
        assert_eq!(parse_vec3("1, 2,3").unwrap(), Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(parse_vec3("2").unwrap(), Vector3::repeat(2.0));
        assert!(parse_vec3("1,2").is_err());
        assert!(parse_vec3("1,inf,2").is_err());
    }
}
