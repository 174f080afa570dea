//! Command implementations behind `src/main.rs`: argument types, output formatting and exit
//! codes. Flight logic lives in [`crate::flight`]; this module only wires it to the terminal.

use crate::control::Gains;
use crate::flight::{self, FlyConfig, Metrics, PrepareError};
use crate::mission::{self, Mission};
use crate::trajectory::TimeAllocation;
use clap::Args;
use nalgebra::Vector3;
use qp_sitl::params::VehicleParams;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// An error with the exit code it maps to: 2 for bad input, 1 for a failed run.
#[derive(Debug)]
pub enum CliError {
    BadInput(anyhow::Error),
    Failed(anyhow::Error),
}

impl CliError {
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::BadInput(_) => 2,
            CliError::Failed(_) => 1,
        }
    }
}

impl std::fmt::Display for CliError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CliError::BadInput(e) | CliError::Failed(e) => {
                if f.alternate() {
                    write!(f, "{e:#}")
                } else {
                    write!(f, "{e}")
                }
            }
        }
    }
}

impl From<mission::MissionError> for CliError {
    fn from(e: mission::MissionError) -> Self {
        CliError::BadInput(e.into())
    }
}

impl From<PrepareError> for CliError {
    fn from(e: PrepareError) -> Self {
        CliError::BadInput(e.into())
    }
}

pub type CliResult = Result<ExitCode, CliError>;

/// Options shared by every command that plans or flies.
#[derive(Args, Debug, Clone)]
pub struct CommonArgs {
    /// Vehicle preset (`crazyflie`, `flightsim`) or a vehicle JSON file. Default: the mission's
    /// `vehicle`, else `crazyflie`.
    #[arg(long)]
    pub vehicle: Option<String>,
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
    /// Time allocation: `limits` (default: respect speed/acceleration limits) or `seed` (the lab
    /// report's per-segment average speeds).
    #[arg(long, value_parser = ["limits", "seed"])]
    pub time_alloc: Option<String>,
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
}

impl Default for CommonArgs {
    fn default() -> Self {
        CommonArgs {
            vehicle: None,
            gains: None,
            kp: None,
            kd: None,
            ki: None,
            time_alloc: None,
            max_speed: None,
            max_accel: None,
            mass_scale: 1.0,
            thrust_scale: 1.0,
            motor_lag: None,
            battery_endurance: None,
        }
    }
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

/// Load a vehicle preset name or file.
pub fn load_vehicle(spec: &str) -> Result<VehicleParams, CliError> {
    if Path::new(spec).is_file() {
        VehicleParams::from_file(spec).map_err(|e| CliError::BadInput(e.into()))
    } else {
        VehicleParams::preset(spec).ok_or_else(|| {
            CliError::BadInput(anyhow::anyhow!(
                "--vehicle: {spec:?} is neither a vehicle file nor a preset (flightsim, crazyflie)"
            ))
        })
    }
}

impl CommonArgs {
    /// Load the mission and build the flight configuration these options describe.
    pub fn load(&self, path: &Path) -> Result<(Mission, FlyConfig), CliError> {
        let mut mission = mission::load(path)?;
        let vehicle_spec = self
            .vehicle
            .clone()
            .or_else(|| mission.vehicle.clone())
            .unwrap_or_else(|| "crazyflie".into());
        let vehicle = load_vehicle(&vehicle_spec)?;
        let mut gains = match &self.gains {
            None => Gains::tuned(),
            Some(name) => Gains::preset(name).ok_or_else(|| {
                CliError::BadInput(anyhow::anyhow!(
                    "--gains: unknown preset {name:?} (known: {})",
                    Gains::PRESETS.join(", ")
                ))
            })?,
        };
        if let Some(kp) = self.kp {
            gains.kp = kp;
        }
        if let Some(kd) = self.kd {
            gains.kd = kd;
        }
        if let Some(ki) = self.ki {
            gains.ki = ki;
        }
        for (name, v) in [
            ("--max-speed", self.max_speed),
            ("--max-accel", self.max_accel),
        ] {
            if let Some(x) = v {
                if !(x.is_finite() && x > 0.0) {
                    return Err(CliError::BadInput(anyhow::anyhow!(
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
        let nominal = vehicle.clone();
        let mut vehicle = vehicle;
        for (name, v) in [
            ("--mass-scale", self.mass_scale),
            ("--thrust-scale", self.thrust_scale),
        ] {
            if !(v.is_finite() && (0.2..=5.0).contains(&v)) {
                return Err(CliError::BadInput(anyhow::anyhow!(
                    "{name} must be between 0.2 and 5, got {v}"
                )));
            }
        }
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
            .map_err(|e| CliError::BadInput(anyhow::anyhow!("vehicle: {e}")))?;
        let belief = (self.mass_scale != 1.0 || self.thrust_scale != 1.0)
            .then(|| crate::control::VehicleBelief::from_params(&nominal));
        let allocation = match self.time_alloc.as_deref() {
            Some("seed") => Some(TimeAllocation::Seed),
            _ => None,
        };
        let cfg = FlyConfig {
            vehicle,
            belief,
            gains,
            allocation,
            ..FlyConfig::default()
        };
        Ok((mission, cfg))
    }
}

/// `quadpilot plan`.
pub fn plan(path: &Path, common: &CommonArgs, json: bool) -> CliResult {
    let (mission, cfg) = common.load(path)?;
    let prep = flight::prepare(&mission, &cfg)?;
    let dense: usize = prep.legs.iter().map(|l| l.dense_path.len()).sum();
    let expanded: usize = prep.legs.iter().map(|l| l.expanded).sum();
    if json {
        let v = serde_json::json!({
            "mission": mission.name,
            "path_length_m": prep.path_length(),
            "expected_path_length_m": mission.expected_path_length,
            "dense_points": dense,
            "waypoints": prep.waypoints.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
            "expanded": expanded,
            "grid_dims": prep.legs.first().map(|l| l.grid_dims),
            "planning_ms": prep.planning_ms,
            "trajectory_ms": prep.trajectory_ms,
            "trajectory_duration_s": prep.trajectory.duration(),
            "trajectory_segments": prep.trajectory.segments().len(),
            "min_trajectory_clearance_m": prep.fit.min_clearance,
        });
        println!("{v}");
    } else {
        println!(
            "{}: path {:.2} m through {} waypoints ({} A* cells, {} expanded){}",
            mission.name,
            prep.path_length(),
            prep.waypoints.len(),
            dense,
            expanded,
            mission
                .expected_path_length
                .map(|e| format!("; the course expects {e:.2} m"))
                .unwrap_or_default()
        );
        println!(
            "  trajectory: {} segments, {:.2} s, min clearance {:.3} m",
            prep.trajectory.segments().len(),
            prep.trajectory.duration(),
            prep.fit.min_clearance
        );
        println!(
            "  planning {:.2} ms, trajectory {:.3} ms",
            prep.planning_ms, prep.trajectory_ms
        );
        for p in &prep.waypoints {
            println!("  [{:.3}, {:.3}, {:.3}]", p.x, p.y, p.z);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Print the human summary of a flight.
pub fn print_summary(m: &Metrics, robot_radius: f64) {
    let verdict = match (m.reached_goal, m.collided) {
        (true, false) => "reached the goal, no collision".to_string(),
        (true, true) => "reached the goal but COLLIDED".to_string(),
        (false, c) => format!(
            "did NOT reach the goal ({:?}){}",
            m.ending,
            if c { ", COLLIDED" } else { "" }
        ),
    };
    println!("{}: {verdict}", m.mission);
    println!(
        "  path {:.2} m planned, {:.2} m flown, flight time {:.2} s",
        m.path_length_m, m.flown_path_m, m.flight_time_s
    );
    println!(
        "  tracking error RMS {:.2} cm, max {:.2} cm; min clearance {:.3} m (robot radius {robot_radius} m)",
        m.rms_error_m * 100.0,
        m.max_error_m * 100.0,
        m.min_clearance_m
    );
    println!(
        "  planning {:.2} ms, trajectory {:.3} ms; {:.2} s simulated in {:.3} s wall ({:.0}× real time); saturated {:.1} % of ticks",
        m.planning_ms,
        m.trajectory_ms,
        m.sim_time_s,
        m.wall_time_s,
        m.real_time_factor,
        m.saturated_fraction * 100.0
    );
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

/// Where `fly --out` writes.
pub fn ensure_dir(dir: &PathBuf) -> Result<(), CliError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::Failed(anyhow::anyhow!("cannot create {}: {e}", dir.display())))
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
        };
        cfg.validate().map_err(|e| CliError::BadInput(e.into()))?;
        Ok(cfg)
    }
}

/// `quadpilot fly` options.
#[derive(Args, Debug, Clone)]
pub struct FlyArgs {
    /// The mission file (JSON world format with start and goal).
    pub mission: PathBuf,
    /// Print one JSON object (DESIGN §5 fields) instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// Write plots, logs and summary.json into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Pace the simulation to the wall clock (for a human watching in a GCS).
    #[arg(long)]
    pub realtime: bool,
    /// Fly the SITL in this process instead of over MAVLink UDP.
    #[arg(long)]
    pub in_process: bool,
    /// Connect to an already-running SITL at this address instead of starting one.
    #[arg(long)]
    pub sitl: Option<String>,
    /// Do not predict over the known mocap and radio latencies (see the seed's lesson 1).
    #[arg(long)]
    pub no_latency_compensation: bool,
    /// Pin the SITL thread and the autopilot thread to two different CPUs for a lockstep UDP
    /// flight against a SITL started here. Off by default: on a 2-vCPU VM it removed the
    /// context switches but not the time (and twice made a run much slower); it may help on
    /// bare metal.
    #[arg(long)]
    pub pin_cpus: bool,
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub sim: SimArgs,
}

/// `quadpilot sitl` options.
#[derive(Args, Debug, Clone)]
pub struct SitlArgs {
    /// Address to listen on.
    #[arg(long, default_value = qp_sitl::link::DEFAULT_SITL_ADDR)]
    pub bind: String,
    /// Vehicle preset or file.
    #[arg(long, default_value = "crazyflie")]
    pub vehicle: String,
    /// Start at this mission's start point (floor at its lowest bound).
    #[arg(long)]
    pub mission: Option<PathBuf>,
    /// Start position x,y,z (ENU, m) when no mission is given.
    #[arg(long, value_parser = parse_vec3, default_value = "0,0,0")]
    pub start: Vector3<f64>,
    /// Start airborne at rest with rotors at hover (the `fly` convention) instead of landed.
    #[arg(long)]
    pub in_air: bool,
    /// Pace to the wall clock instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Control period the lockstep tick follows, Hz.
    #[arg(long, default_value_t = 100.0)]
    pub control_rate: f64,
    #[command(flatten)]
    pub sim: SimArgs,
}

/// A [`VehicleLink`] that keeps simulated time no faster than the wall clock.
struct Paced<V> {
    inner: V,
    start: Option<(std::time::Instant, f64)>,
}

impl<V: crate::vehicle::VehicleLink> crate::vehicle::VehicleLink for Paced<V> {
    fn arm(&mut self) -> anyhow::Result<()> {
        self.inner.arm()
    }
    fn disarm(&mut self) -> anyhow::Result<()> {
        self.inner.disarm()
    }
    fn next_state(&mut self) -> anyhow::Result<qp_sitl::VehicleState> {
        let s = self.inner.next_state()?;
        let (wall0, sim0) = *self
            .start
            .get_or_insert((std::time::Instant::now(), s.time.secs()));
        let ahead = (s.time.secs() - sim0) - wall0.elapsed().as_secs_f64();
        if ahead > 0.0 {
            std::thread::sleep(std::time::Duration::from_secs_f64(ahead));
        }
        Ok(s)
    }
    fn send_target(
        &mut self,
        target: &qp_sitl::AttitudeTarget,
        for_tick: qp_sitl::SimTime,
    ) -> anyhow::Result<()> {
        self.inner.send_target(target, for_tick)
    }
    fn truth(&self) -> Option<qp_sitl::VehicleState> {
        self.inner.truth()
    }
    fn battery(&self) -> Option<crate::vehicle::Battery> {
        self.inner.battery()
    }
    fn set_attitude_gains(&mut self, gains: qp_sitl::params::AttitudeGains) -> anyhow::Result<()> {
        self.inner.set_attitude_gains(gains)
    }
    fn attitude_gains(&self) -> Option<qp_sitl::params::AttitudeGains> {
        self.inner.attitude_gains()
    }
    fn gains_pending(&self) -> usize {
        self.inner.gains_pending()
    }
    fn take_gain_reports(&mut self) -> Vec<crate::vehicle::GainReport> {
        self.inner.take_gain_reports()
    }
}

fn resolve_addr(s: &str) -> Result<std::net::SocketAddr, CliError> {
    use std::net::ToSocketAddrs;
    let s = s.strip_prefix("udp:").unwrap_or(s);
    s.to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| {
            CliError::BadInput(anyhow::anyhow!("not a UDP address: {s:?} (use HOST:PORT)"))
        })
}

/// The SITL configuration `fly` starts for a mission: at rest at the start point, in the air.
pub fn sitl_config_for(
    mission: &Mission,
    cfg: &FlyConfig,
    harness: qp_sitl::harness::HarnessConfig,
    realtime: bool,
) -> qp_sitl::link::SitlConfig {
    use qp_sitl::link::{Pacing, SitlConfig};
    let mut sc = SitlConfig::new(
        cfg.vehicle.clone(),
        qp_sitl::VehicleState::at_rest(mission.start),
    );
    // An ephemeral port: several `fly` runs (e.g. `batch`, tests) can run side by side.
    sc.bind = "127.0.0.1:0".parse().expect("literal address");
    sc.start_in_air = true;
    sc.ground_height = Some(mission.world.bounds.min.z);
    sc.platforms = mission.world.platforms();
    sc.harness = harness;
    if realtime {
        sc.pacing = Pacing::RealTime;
    }
    sc
}

/// Fly a prepared mission on the vehicle these options choose (in-process, a SITL started
/// here on loopback, or an external SITL) and return the flight.
pub fn fly_prepared(
    prep: &flight::Prepared,
    cfg: &FlyConfig,
    a: &FlyArgs,
) -> Result<flight::Flight, CliError> {
    fly_prepared_with(prep, cfg, a, false)
}

/// [`fly_prepared`]; with `pin`, a lockstep flight against a SITL started here puts the SITL
/// thread and this (the autopilot's) thread on two different CPUs, if at least two are allowed,
/// and restores this thread's affinity right after the flight (so what follows — metrics,
/// report, any thread pool started later — runs on every CPU again). Only for a single flight
/// (`fly`): runs side by side (`batch`) must stay free to spread.
fn fly_prepared_with(
    prep: &flight::Prepared,
    cfg: &FlyConfig,
    a: &FlyArgs,
    pin: bool,
) -> Result<flight::Flight, CliError> {
    use crate::vehicle_link::{InProcessVehicle, UdpVehicle, UdpVehicleConfig};
    let harness = a.sim.harness(cfg.control_period())?;
    let sc = sitl_config_for(&prep.mission, cfg, harness, a.realtime);
    let failed = |e: anyhow::Error| CliError::Failed(e);
    if a.in_process {
        let v = InProcessVehicle::from_config(&sc).map_err(CliError::BadInput)?;
        return if a.realtime {
            let mut p = Paced {
                inner: v,
                start: None,
            };
            flight::fly(prep, &mut p, cfg).map_err(failed)
        } else {
            let mut v = v;
            flight::fly(prep, &mut v, cfg).map_err(failed)
        };
    }
    // With --out, keep the real bytes of the vehicle link as a telemetry log.
    let wire_log = |v: &mut UdpVehicle| -> anyhow::Result<()> {
        if let Some(dir) = &a.out {
            std::fs::create_dir_all(dir)?;
            v.record_tlog(crate::tlog::TlogWriter::create(
                dir.join("vehicle_wire.tlog"),
            )?);
        }
        Ok(())
    };
    let fly_udp = |mut v: UdpVehicle| -> anyhow::Result<flight::Flight> {
        wire_log(&mut v)?;
        let f = flight::fly(prep, &mut v, cfg)?;
        v.finish_tlog()?;
        Ok(f)
    };
    if let Some(addr) = &a.sitl {
        let addr = resolve_addr(addr)?;
        let v = UdpVehicle::connect(addr, UdpVehicleConfig::for_vehicle(&cfg.vehicle))
            .map_err(failed)?;
        return fly_udp(v).map_err(failed);
    }
    let mut sc = sc;
    sc.record_truth = true;
    if let qp_sitl::link::Pacing::Lockstep { grace } = &mut sc.pacing {
        // This SITL serves the autopilot in this very process, so a setpoint later than the
        // default 0.5 s grace is not a lost autopilot (one that fails ends the flight, and
        // stops this SITL, below) but the machine stalling us: a loaded CI box, a busy laptop.
        // Free-running then would fly the vehicle in real time against a stalled autopilot and
        // make the flight depend on the load; waiting keeps a lockstep `fly` (and `batch`) a
        // pure function of its inputs. Still finite, so a real hang ends in a free run and the
        // vehicle's watchdog. An external SITL (`--sitl`) keeps its own grace.
        *grace = (*grace).max(std::time::Duration::from_secs(10));
    }
    use qp_sitl::link::affinity;
    let cpus = if pin && !a.realtime {
        affinity::allowed_cpus()
    } else {
        Vec::new()
    };
    let pinned = cpus.len() >= 2;
    if pinned {
        sc.pin_cpu = Some(cpus[1]);
    }
    let handle = qp_sitl::link::spawn_sitl(sc).map_err(|e| failed(e.into()))?;
    let saved = pinned
        .then(affinity::current_thread)
        .flatten()
        .filter(|_| affinity::pin_current_thread(cpus[0]));
    let result = UdpVehicle::connect(
        handle.local_addr(),
        UdpVehicleConfig::for_vehicle(&cfg.vehicle),
    )
    .and_then(fly_udp);
    if let Some(s) = &saved {
        affinity::restore_current_thread(s);
    }
    let report = handle.stop();
    let mut flight = result.map_err(failed)?;
    match report {
        Ok(r) => {
            flight.attach_truth(&r.truth_log);
            for t in &r.status_texts {
                tracing::info!("SITL: {t}");
            }
            tracing::debug!(
                "SITL: {} ticks, {:.2} s simulated, counters {:?}",
                r.ticks,
                r.sim_time.secs(),
                r.counters
            );
        }
        Err(e) => tracing::warn!("SITL ended with an error: {e}"),
    }
    Ok(flight)
}

/// `quadpilot fly`.
pub fn fly(a: &FlyArgs) -> CliResult {
    let (mission, mut cfg) = a.common.load(&a.mission)?;
    let mut a = a.clone();
    a.sim = a.sim.with_vehicle_realism(&cfg.vehicle);
    let a = &a;
    if !a.no_latency_compensation {
        cfg.latency = a.sim.known_latency();
    }
    let prep = flight::prepare(&mission, &cfg)?;
    // A single lockstep flight: its two threads on two CPUs (see `fly_prepared_with`).
    let flight = fly_prepared_with(&prep, &cfg, a, a.pin_cpus)?;
    let m = flight::metrics(&prep, &flight);
    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        let summary = serde_json::to_string_pretty(&m).expect("metrics serialise");
        std::fs::write(dir.join("summary.json"), summary + "\n").map_err(|e| {
            CliError::Failed(anyhow::anyhow!("cannot write {}: {e}", dir.display()))
        })?;
        let opts = crate::report::ReportOptions {
            vehicle: cfg.vehicle.clone(),
            quiet: a.json,
        };
        crate::report::write_flight_report_with(dir, &prep, &flight, &m, &opts)
            .map_err(CliError::Failed)?;
    }
    if a.json {
        println!("{}", serde_json::to_string(&m).expect("metrics serialise"));
    } else {
        print_summary(&m, mission.robot_radius);
    }
    Ok(if m.reached_goal && !m.collided {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// `quadpilot sitl`: run the vehicle alone until Ctrl-C.
pub fn sitl(a: &SitlArgs) -> CliResult {
    use qp_sitl::link::{run_sitl, Pacing, SitlConfig};
    let params = load_vehicle(&a.vehicle)?;
    let (start, ground, platforms) = match &a.mission {
        Some(p) => {
            let m = mission::load(p)?;
            // Landed on the surface below the start (as `serve` expects), or at the start in
            // the air (as `fly` expects); the map's floor and block tops are the ground.
            let start = if a.in_air {
                m.start
            } else {
                let ground = m.world.surface_below(&m.start);
                Vector3::new(m.start.x, m.start.y, ground)
            };
            (start, Some(m.world.bounds.min.z), m.world.platforms())
        }
        None => (a.start, None, Vec::new()),
    };
    if !(a.control_rate.is_finite() && a.control_rate > 0.0) {
        return Err(CliError::BadInput(anyhow::anyhow!(
            "--control-rate must be positive"
        )));
    }
    let mut sc = SitlConfig::new(params, qp_sitl::VehicleState::at_rest(start));
    sc.bind = resolve_addr(&a.bind)?;
    sc.start_in_air = a.in_air;
    sc.ground_height = ground.or(Some(start.z.min(0.0)));
    sc.platforms = platforms;
    sc.harness = a
        .sim
        .with_vehicle_realism(&sc.params)
        .harness(1.0 / a.control_rate)?;
    if a.realtime {
        sc.pacing = Pacing::RealTime;
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc_handler(move || stop.store(true, std::sync::atomic::Ordering::SeqCst));
    }
    eprintln!("SITL listening on {} (Ctrl-C to stop)", sc.bind);
    let report = run_sitl(sc, stop).map_err(|e| CliError::Failed(e.into()))?;
    eprintln!(
        "SITL stopped: {} ticks, {:.1} s simulated; dropped/clamped {:?}",
        report.ticks,
        report.sim_time.secs(),
        report.counters
    );
    Ok(ExitCode::SUCCESS)
}

/// Install a Ctrl-C handler on a tokio signal task (no extra dependency).
fn ctrlc_handler(f: impl FnOnce() + Send + 'static) -> std::io::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    std::thread::spawn(move || {
        rt.block_on(async {
            if tokio::signal::ctrl_c().await.is_ok() {
                f();
            }
        })
    });
    Ok(())
}
