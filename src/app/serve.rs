//! `quadpilot serve MISSION.json`: the autopilot as a MAVLink vehicle waiting for a GCS.
//!
//! Why it exists: it wires the pieces for a GCS user — the SITL (started here on loopback, or
//! an external one with `--sitl ADDR`), the vehicle link, the [`commander`](crate::commander)
//! thread and the [`gcs`](crate::gcs) task — and nothing else. The vehicle starts landed on the
//! surface below the mission's start point, with home there; the onboard mission is the
//! file's (take off to the start height, fly the waypoints and the goal, land), until a GCS
//! uploads another. It runs until Ctrl-C or SIGTERM ([`super::signal`]) or `--duration`, and
//! then writes the signing state (`--signing-state`) before it exits.

use super::{parse_udp_addr, signal, CliError, CliResult, CommonArgs};
use crate::commander::{self, Commander, LoopConfig, Tuning};
use crate::gcs::link::{Endpoint, GcsLink, LinkOptions};
use crate::gcs::signing::{self, FarAhead, SetupPolicy, SigningKey, SigningState};
use crate::gcs::Gcs;
use crate::mission::Mission;
use crate::vehicle::udp::{UdpVehicle, UdpVehicleConfig};
use clap::Args;
use nalgebra::Vector3;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// `quadpilot serve` options.
#[derive(Args, Debug, Clone)]
pub struct ServeArgs {
    /// The mission file: map, start (home is on the surface below it), waypoints, goal.
    pub mission: PathBuf,
    /// Connect to an already-running SITL at this address instead of starting one.
    #[arg(long, conflicts_with = "sitl_local")]
    pub sitl: Option<String>,
    /// Start the SITL in this process on loopback (the default).
    #[arg(long)]
    pub sitl_local: bool,
    /// GCS port that telemetry is sent to (QGroundControl listens on 14550).
    #[arg(long, default_value_t = 14550)]
    pub gcs_port: u16,
    /// API port that telemetry is sent to (MAVSDK listens on 14540).
    #[arg(long, default_value_t = 14540)]
    pub api_port: u16,
    /// Local port of the GCS link (PX4 SITL: 18570; 0 = any free port).
    #[arg(long, default_value_t = 18570)]
    pub gcs_local_port: u16,
    /// Local port of the API link (PX4 SITL: 14580; 0 = any free port).
    #[arg(long, default_value_t = 14580)]
    pub api_local_port: u16,
    /// Host the GCS and API ports are on.
    #[arg(long, default_value = "127.0.0.1")]
    pub gcs_host: String,
    /// Do not send to the GCS/API ports; serve only `--udpin` listeners.
    #[arg(long)]
    pub no_udpout: bool,
    /// Also listen here for remote GCSs (`udpin`), e.g. 0.0.0.0:14555. Repeatable.
    #[arg(long)]
    pub udpin: Vec<String>,
    /// Simulated seconds per wall second (1 = real time, the default; 0 = as fast as the
    /// SITL runs, for tests).
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Exit after this many wall seconds (tests, demos); default: until Ctrl-C.
    #[arg(long)]
    pub duration: Option<f64>,
    /// MAVLink 2 signing on the GCS link: a file holding the 32-byte secret key as 64 hex
    /// characters. Every frame sent is signed; commands, mission and parameter writes, mode
    /// changes and setpoints must be signed with it (HEARTBEAT and reads may stay unsigned).
    #[arg(long, value_name = "FILE", conflicts_with = "signing_passphrase")]
    pub signing_key: Option<PathBuf>,
    /// Signing key from a passphrase, as MAVProxy's `signing setup PASSPHRASE` makes it:
    /// SHA-256 of the passphrase. Visible to other users in the process list: prefer the
    /// environment variable QUADPILOT_SIGNING_PASSPHRASE (used when neither this nor
    /// --signing-key is given).
    #[arg(long, value_name = "PASSPHRASE")]
    pub signing_passphrase: Option<String>,
    /// Keep the signing key and the last signing timestamp in this file (PX4's
    /// mavlink-signing-key.bin layout: 32-byte key + little-endian u64), written with mode
    /// 0600 at start, on every SETUP_SIGNING, every 10 s, at once when a GCS ahead of our clock
    /// pulls the stamp up, and at shutdown. On start the key
    /// from --signing-key / a passphrase wins over the stored one; without those, the stored
    /// key is used. Outgoing stamps resume after the stored one either way — except that a
    /// stored stamp more than a day ahead of the clock is ignored when the key is given on
    /// the command line (it can only come from an older version, a hand-made file or a clock
    /// set back).
    #[arg(long, value_name = "FILE")]
    pub signing_state: Option<PathBuf>,
    /// Which SETUP_SIGNING messages a GCS may set the signing key with. `open`: any GCS while
    /// signing is off (MAVProxy's `signing setup`), once a key is set only a frame signed with
    /// it; `signed`: only a frame signed with the current key (a key holder rotates it, nobody
    /// on the network can give an unsigned vehicle a key and lock its operator out); `refuse`:
    /// never, the key comes only from --signing-key, a passphrase or --signing-state.
    #[arg(long, value_enum, value_name = "POLICY", default_value = "open")]
    pub setup_signing: crate::gcs::signing::SetupPolicy,
    /// Record every datagram sent and received on the GCS link(s) to this `.tlog`
    /// (wall-clock µs since 1970, as QGroundControl and MAVProxy write).
    #[arg(long, value_name = "FILE")]
    pub tlog: Option<PathBuf>,
    /// Serve a live 3D view to Foxglove (Open connection → Foxglove WebSocket) at ADDR
    /// (`--view` alone: 127.0.0.1:8765; port 0: any free port). A swarm: vehicle N (system
    /// id N) under `/vehicle/N`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, require_equals = true,
          default_missing_value = crate::view::live::DEFAULT_ADDR)]
    pub view: Option<String>,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// The environment variable a signing passphrase may come from.
pub const PASSPHRASE_ENV: &str = "QUADPILOT_SIGNING_PASSPHRASE";

/// Where the signing key came from, for the log (never the key).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeySource {
    File,
    Passphrase,
    PassphraseEnv,
    StateFile,
}

impl ServeArgs {
    /// The configured signing key: `--signing-key`, `--signing-passphrase`, else
    /// `QUADPILOT_SIGNING_PASSPHRASE` (`env` is how it is read, for tests).
    pub fn signing_key_with(
        &self,
        env: impl Fn(&str) -> Option<std::ffi::OsString>,
    ) -> Result<Option<(crate::gcs::signing::SigningKey, KeySource)>, CliError> {
        use crate::gcs::signing::SigningKey;
        let bad = |e: String| CliError::BadInput(anyhow::anyhow!(e));
        if let Some(p) = &self.signing_key {
            return Ok(Some((
                SigningKey::from_file(p).map_err(bad)?,
                KeySource::File,
            )));
        }
        if let Some(p) = &self.signing_passphrase {
            let k = SigningKey::from_passphrase(p)
                .map_err(|e| bad(format!("--signing-passphrase: {e}")))?;
            return Ok(Some((k, KeySource::Passphrase)));
        }
        match env(PASSPHRASE_ENV) {
            Some(v) => {
                let v = v
                    .into_string()
                    .map_err(|_| bad(format!("{PASSPHRASE_ENV} is not valid UTF-8")))?;
                let k = SigningKey::from_passphrase(&v)
                    .map_err(|e| bad(format!("{PASSPHRASE_ENV}: {e}")))?;
                Ok(Some((k, KeySource::PassphraseEnv)))
            }
            None => Ok(None),
        }
    }

    /// The GCS link endpoints these options describe for one vehicle (GCS, API, `--udpin`
    /// listeners; [`super::serve_swarm::layout`] with one vehicle).
    pub fn endpoints(&self) -> Result<Vec<Endpoint>, CliError> {
        Ok(super::serve_swarm::layout(self, 1)?.0)
    }
}

/// The signing set-up `serve` starts with: the key and where it came from, and the state file's
/// contents with how far to trust its stamp.
struct Signing {
    key: Option<SigningKey>,
    source: Option<KeySource>,
    stored: Option<SigningState>,
    far_ahead: FarAhead,
}

impl Signing {
    /// The key from the command line or the environment, else from `--signing-state`.
    fn from_args(a: &ServeArgs) -> Result<Signing, CliError> {
        let configured = a.signing_key_with(|k| std::env::var_os(k))?;
        let stored = match &a.signing_state {
            Some(p) => SigningState::load(p).map_err(CliError::bad)?,
            None => None,
        };
        // A stored stamp more than a day ahead of the clock cannot come from the signing rules
        // (an older version, a hand-made file, a clock set back): with the key given here it is
        // ignored and the stamps start from the clock; with the key from the file it is kept.
        let far_ahead = if configured.is_some() {
            FarAhead::Ignore
        } else {
            FarAhead::Keep
        };
        if let Some(st) = &stored {
            warn_far_ahead(st, far_ahead);
        }
        let (key, source) = match (configured, &stored) {
            (Some((k, s)), _) => (Some(k), Some(s)),
            (None, Some(st)) if st.key.is_some() => (st.key.clone(), Some(KeySource::StateFile)),
            _ => (None, None),
        };
        Ok(Signing {
            key,
            source,
            stored,
            far_ahead,
        })
    }
}

/// Say so when the stored signing stamp is more than a day ahead of the clock, and what is done.
fn warn_far_ahead(st: &SigningState, far_ahead: FarAhead) {
    let now = signing::now_timestamp();
    if !signing::far_ahead(st.timestamp, now) {
        return;
    }
    let days = (st.timestamp - now) as f64 / (86_400.0 * 100_000.0);
    match far_ahead {
        FarAhead::Ignore => eprintln!(
            "GCS link: the stored signing timestamp is {days:.1} days ahead of the \
             clock: ignored (key given at start), stamps start from the clock"
        ),
        FarAhead::Keep => eprintln!(
            "GCS link: the stored signing timestamp is {days:.1} days ahead of the \
             clock: kept (key from the state file); give the key with --signing-key \
             or a passphrase to start from the clock"
        ),
    }
}

/// The vehicle as `serve` flies it: its commander, and where home is.
pub(super) struct Vehicle {
    pub(super) commander: Commander,
    tuning: Tuning,
    home: Vector3<f64>,
    floor: f64,
}

impl Vehicle {
    /// Home is the surface below the start (a block top or the floor); the floor where no
    /// block is stays the map's. The file's own mission must pass the commander's checks.
    pub(super) fn for_mission(
        a: &ServeArgs,
        mission: &Mission,
        cfg: &crate::flight::FlyConfig,
    ) -> Result<Vehicle, CliError> {
        let floor = mission.world.bounds.min.z;
        let home = Vector3::new(
            mission.start.x,
            mission.start.y,
            // Where the vehicle really stands (it measures that before take-off).
            mission.truth_world().surface_below(&mission.start),
        );
        let mut tuning = Tuning::for_mission(mission, cfg.gains, &home);
        tuning.controller = cfg.controller;
        let steps = Commander::file_mission(mission);
        let commander = Commander::new(mission, cfg.vehicle.clone(), tuning, home, floor, steps);
        if let Err(e) = commander.check_mission(&Commander::file_mission(mission)) {
            return Err(CliError::bad(format!("{}: {e}", a.mission.display())));
        }
        Ok(Vehicle {
            commander,
            tuning,
            home,
            floor,
        })
    }
}

/// The SITL `serve` flies: the one at `--sitl`, else one spawned here, landed at home,
/// lockstep (the commander paces it to the wall clock).
fn start_sitl(
    a: &ServeArgs,
    mission: &Mission,
    vehicle: &qp_sitl::params::VehicleParams,
    home: Vector3<f64>,
    floor: f64,
) -> Result<(SocketAddr, Option<qp_sitl::link::SitlHandle>), CliError> {
    if let Some(s) = &a.sitl {
        return Ok((parse_udp_addr(s)?, None));
    }
    // The truth: its blocks, and the range sensor when the mission discovers its map (the
    // commander plans only on what it knows and learns).
    let mut sc = super::orchestrate::truth_sitl_config(
        mission,
        vehicle,
        qp_wire::VehicleState::at_rest(home),
    );
    sc.start_in_air = false;
    sc.ground_height = Some(floor);
    let h = qp_sitl::link::spawn_sitl(sc).map_err(|e| CliError::Failed(e.into()))?;
    Ok((h.local_addr(), Some(h)))
}

/// `quadpilot serve`: one vehicle, or every vehicle of a swarm mission
/// ([`super::serve_swarm`]), on one GCS link.
pub fn serve(a: &ServeArgs) -> CliResult {
    let (mission, cfg) = a.common.load_any(&a.mission)?;
    if !(a.speedup.is_finite() && a.speedup >= 0.0) {
        return Err(CliError::bad(format!(
            "--speedup must be ≥ 0, got {}",
            a.speedup
        )));
    }
    let fleet = super::serve_swarm::fleet(a, &mission, &cfg)?;
    let (endpoints, owned) = super::serve_swarm::layout(a, fleet.len())?;
    let signing = Signing::from_args(a)?;
    let failed = |e: anyhow::Error| CliError::Failed(e);

    let mut sitls = Vec::new();
    let mut seats: Vec<(Commander, Box<dyn crate::vehicle::VehicleLink + Send>)> = Vec::new();
    let mut gcs_side = Vec::new();
    let separation = mission.is_swarm().then_some(mission.separation_m);
    let airspace = separation.map(|_| commander::Airspace::new(fleet.len()));
    for (i, f) in fleet.into_iter().enumerate() {
        let v = f.vehicle;
        let (sitl_addr, sitl_handle) = start_sitl(a, &f.mission, &cfg.vehicle, v.home, v.floor)?;
        sitls.extend(sitl_handle);
        let vehicle = UdpVehicle::connect(sitl_addr, UdpVehicleConfig::for_vehicle(&cfg.vehicle))
            .map_err(failed)?;
        let mut c = v.commander;
        if let (Some(air), Some(sep)) = (&airspace, separation) {
            c.join_airspace(air.clone(), i, sep);
        }
        seats.push((c, Box::new(vehicle)));
        gcs_side.push(GcsVehicle {
            system_id: (i + 1) as u8,
            mission: f.mission,
            home: v.home,
            tuning: v.tuning,
            owned: owned[i].clone(),
            sitl_addr,
        });
    }
    let speedup = (a.speedup > 0.0).then_some(a.speedup);
    let (io, thread) =
        commander::spawn_seats(seats, LoopConfig { speedup }).map_err(|e| failed(e.into()))?;

    // The live view reads the commander's snapshot from a thread of its own (never the loop).
    let live = match &a.view {
        Some(addr) => {
            let l = crate::view::live::LiveView::start(addr, "quadpilot serve")
                .map_err(CliError::bad)?;
            l.announce();
            Some(l)
        }
        None => None,
    };
    // A swarm's vehicles each under `/vehicle/N` (N its system id); one vehicle's as before.
    let feed = live.as_ref().map(|l| {
        use crate::view::live::SnapshotFeed;
        if mission.is_swarm() {
            let handles = io.iter().map(|s| s.handle.clone()).collect();
            SnapshotFeed::start_swarm(l, &mission, &cfg.vehicle, handles)
        } else {
            SnapshotFeed::start(l, &mission, &cfg.vehicle, io[0].handle.clone())
        }
    });

    let stop = Arc::new(AtomicBool::new(false));
    // Ctrl-C and SIGTERM (kill, systemd) are a clean stop: the signing state gets written.
    signal::stop_on_signal(&stop);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| failed(e.into()))?;
    let run = GcsRun {
        a,
        name: &mission.name,
        vehicles: gcs_side,
        endpoints: &endpoints,
        signing,
    };
    let result = rt.block_on(run.run(io, stop));
    let stopped = thread.stop();
    feed.into_iter().for_each(|f| f.stop());
    live.into_iter().for_each(|l| l.stop());
    for h in sitls {
        let _ = h.stop();
    }
    result.map_err(failed)?;
    stopped.map_err(failed)?;
    Ok(ExitCode::SUCCESS)
}

/// What the GCS side knows of one vehicle: its system id, its own mission (the map context
/// its uploads are checked in, where its file mission lands), its home and tuning, the sockets
/// it owns, and its SITL.
struct GcsVehicle {
    system_id: u8,
    mission: Mission,
    home: Vector3<f64>,
    tuning: Tuning,
    owned: Vec<usize>,
    sitl_addr: SocketAddr,
}

/// The GCS side of a `serve` run, inside the tokio runtime.
struct GcsRun<'a> {
    a: &'a ServeArgs,
    name: &'a str,
    vehicles: Vec<GcsVehicle>,
    endpoints: &'a [Endpoint],
    signing: Signing,
}

impl GcsRun<'_> {
    /// Bind the GCS link, announce it, and route messages between it and every vehicle until
    /// `stop` (a signal, or `--duration`); then write the signing state and report the signing
    /// counters.
    async fn run(self, io: Vec<commander::SeatIo>, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
        let a = self.a;
        let link_opts = LinkOptions {
            signing_key: self.signing.key.clone(),
            tlog: a.tlog.clone(),
            setup_signing: a.setup_signing,
        };
        let (link, rx) = GcsLink::bind_with(self.endpoints, link_opts).await?;
        link.set_system_ids(self.vehicles.iter().map(|v| v.system_id).collect());
        if let Some(p) = &a.signing_state {
            link.persist_signing(
                p.clone(),
                self.signing.stored.as_ref(),
                self.signing.far_ahead,
            )
            .map_err(|e| anyhow::anyhow!("signing state: {e}"))?;
        }
        self.announce(&link);
        if let Some(d) = a.duration {
            let flag = stop.clone();
            tokio::spawn(async move {
                tokio::time::sleep(std::time::Duration::from_secs_f64(d.max(0.0))).await;
                flag.store(true, Ordering::Relaxed);
            });
        }
        let mut routes = Vec::new();
        let mut tasks = Vec::new();
        for (v, seat) in self.vehicles.iter().zip(io) {
            let m = &v.mission;
            let items = crate::gcs::mission_items::ItemContext {
                // Items are checked against what the autopilot knows, never the truth.
                world: m.known_world(),
                origin: m.origin,
                home: v.home,
                inflation: m.robot_radius + v.tuning.plan_margin,
                default_speed: v.tuning.max_speed,
            };
            let view = link.for_system(v.system_id, Some(v.owned.clone()));
            let gcs = Gcs::with_link(view, seat.handle, items, [m.goal.x, m.goal.y]);
            let (tx, rx) = tokio::sync::mpsc::channel(1024);
            routes.push((v.system_id, v.owned.clone(), tx));
            tasks.push(tokio::spawn(gcs.run(rx, seat.events, stop.clone())));
        }
        let router = tokio::spawn(super::serve_swarm::route_inbound(rx, routes));
        for t in tasks {
            t.await?;
        }
        router.abort();
        if a.signing_state.is_some() {
            link.save_signing_state()
                .map_err(|e| anyhow::anyhow!("signing state at shutdown: {e}"))?;
        }
        report_signing(&link);
        Ok(())
    }

    /// What the operator should know once the link is up: signing, where it sends and listens.
    fn announce(&self, link: &GcsLink) {
        let a = self.a;
        match self.signing.source {
            Some(s) => eprintln!(
                "GCS link: MAVLink 2 signing on (key from {})",
                match s {
                    KeySource::File => "--signing-key",
                    KeySource::Passphrase => "--signing-passphrase",
                    KeySource::PassphraseEnv => PASSPHRASE_ENV,
                    KeySource::StateFile => "--signing-state",
                }
            ),
            None => eprintln!(
                "GCS link: signing off{}",
                match a.setup_signing {
                    SetupPolicy::Open => " (a GCS may set a key with SETUP_SIGNING)",
                    SetupPolicy::Signed | SetupPolicy::Refuse => " (SETUP_SIGNING not taken)",
                }
            ),
        }
        if let Some(p) = &a.signing_state {
            eprintln!("GCS link: signing state kept in {}", p.display());
        }
        for (i, ep) in self.endpoints.iter().enumerate() {
            let local = link.local_addr(i);
            match ep {
                Endpoint::UdpOut { remote, .. } => {
                    eprintln!("GCS link: {} → {remote}", fmt_addr(local))
                }
                Endpoint::UdpIn { .. } => eprintln!("GCS link: listening on {}", fmt_addr(local)),
            }
        }
        if let [v] = &self.vehicles[..] {
            let home = v.home;
            eprintln!(
                "quadpilot serving {} (home [{:.2}, {:.2}, {:.2}], SITL at {}); Ctrl-C to stop",
                self.name, home.x, home.y, home.z, v.sitl_addr
            );
            return;
        }
        for v in &self.vehicles {
            let home = v.home;
            eprintln!(
                "vehicle {} (system id {}): home [{:.2}, {:.2}, {:.2}], SITL at {}, API link \
                 socket {}",
                v.system_id - 1,
                v.system_id,
                home.x,
                home.y,
                home.z,
                v.sitl_addr,
                v.owned
                    .get(1)
                    .filter(|_| !a.no_udpout)
                    .and_then(|&s| link.local_addr(s))
                    .map_or("-".into(), |l| l.to_string())
            );
        }
        eprintln!(
            "quadpilot serving {} ({} vehicles, system ids 1–{}); Ctrl-C to stop",
            self.name,
            self.vehicles.len(),
            self.vehicles.len()
        );
    }
}

/// The GCS link's counters in the log, and its signing verdicts on stderr when signing was in
/// play.
fn report_signing(link: &GcsLink) {
    let c = link.counters();
    tracing::info!("GCS link counters: {c:?}");
    if link.signing() || c.setup_signing != Default::default() {
        let (a, s) = (c.auth, c.setup_signing);
        eprintln!(
            "GCS link signing: {} signed, {} unsigned accepted, refused {} unsigned / {} bad \
             signature / {} replayed; SETUP_SIGNING {} installed, {} disabled, {} refused",
            a.signed,
            a.unsigned_accepted,
            a.unsigned_refused,
            a.bad_signature,
            a.replayed,
            s.installed,
            s.disabled,
            s.refused
        );
    }
}

fn fmt_addr(a: Option<SocketAddr>) -> String {
    a.map(|a| a.to_string()).unwrap_or_else(|| "?".into())
}
