//! `quadpilot serve SWARM.json`: every vehicle of a swarm mission on one GCS link.
//!
//! Why it exists: a GCS user of a team expects what PX4 multi-vehicle SITL behind a MAVLink
//! router gives — vehicle i (0-based) is system id i + 1, component 1, each with its own home,
//! parameters, missions, modes, fence and rally points, and QGroundControl, MAVProxy or
//! pymavlink on 14550 see all of them on one link. This file holds what a swarm adds to
//! [`super::serve`], which serves one vehicle as the N = 1 case of the same path:
//! - [`fleet`]: one [`Vehicle`] per vehicle of the file (its own start, waypoints and goal:
//!   [`crate::flight::swarm::vehicle_mission`]), refusing what a swarm cannot be served with
//!   (`--sitl`, a map to discover, `--view`);
//! - [`layout`]: the sockets and who owns them — the GCS socket (18570 → 14550) and every
//!   `--udpin` listener carry every vehicle; the API sockets follow PX4 multi-instance SITL
//!   (`px4-rc.mavlink`: local 14580 + i → remote 14540 + i, instances past 9 all sending to
//!   14549), one vehicle each, for MAVSDK's one system per server;
//! - [`route_inbound`]: the router that hands each received message to the vehicle(s) it is
//!   for ([`crate::gcs::route`] by target system, within the socket's owners).
//!
//! The vehicles share one commander loop ([`crate::commander::spawn_seats`]: lockstep, one sim
//! clock) and one airspace ([`crate::commander::Airspace`]): a plan for one vehicle is checked
//! against the others' committed motion and delayed or refused, never flown on hope.

use super::serve::{ServeArgs, Vehicle};
use super::CliError;
use crate::flight::FlyConfig;
use crate::gcs::link::{Endpoint, Inbound};
use crate::mission::Mission;
use std::net::SocketAddr;
use tokio::sync::mpsc;

/// PX4 SITL sends the API link of instances past this one to the same remote port (14549).
pub const API_REMOTE_LAST: u16 = 9;

/// One vehicle as `serve` flies it: its own mission (start, waypoints, goal) and commander.
pub(super) struct FleetVehicle {
    pub mission: Mission,
    pub vehicle: Vehicle,
}

/// The vehicles `serve` flies: the mission's one, or every vehicle of a swarm mission, each as
/// the single-vehicle [`Vehicle::for_mission`] of its own start, waypoints and goal.
pub(super) fn fleet(
    a: &ServeArgs,
    mission: &Mission,
    cfg: &FlyConfig,
) -> Result<Vec<FleetVehicle>, CliError> {
    if !mission.is_swarm() {
        let vehicle = Vehicle::for_mission(a, mission, cfg)?;
        return Ok(vec![FleetVehicle {
            mission: mission.clone(),
            vehicle,
        }]);
    }
    let src = a.mission.display();
    let n = mission.vehicles.len();
    if a.sitl.is_some() {
        return Err(CliError::bad(format!(
            "{src}: a swarm ({n} vehicles) is served on SITLs started here, one per vehicle; \
             --sitl ADDR names one vehicle"
        )));
    }
    if mission.discovers() {
        return Err(CliError::bad(format!(
            "{src}: a swarm flies a known map (no \"map_known\": false, unknown or dynamic blocks)"
        )));
    }
    if a.view.is_some() {
        return Err(CliError::bad(format!(
            "{src}: --view shows one vehicle; serve a swarm without it"
        )));
    }
    (0..n)
        .map(|i| {
            let m = crate::flight::swarm::vehicle_mission(mission, i);
            let vehicle = Vehicle::for_mission(a, &m, cfg)
                .map_err(|e| CliError::bad(format!("vehicle {} (system id {}): {e}", i, i + 1)))?;
            Ok(FleetVehicle {
                mission: m,
                vehicle,
            })
        })
        .collect()
}

/// The GCS link's sockets for `n` vehicles, and which sockets each vehicle broadcasts on (the
/// router delivers a socket's messages only to its owners). Socket 0 is the GCS link (every
/// vehicle), sockets 1..=n the API links (vehicle i: local `--api-local-port` + i → remote
/// `--api-port` + min(i, 9), as PX4's `px4-rc.mavlink`), then the `--udpin` listeners (every
/// vehicle). `--no-udpout`: only the listeners. With one vehicle this is
/// [`ServeArgs::endpoints`]: GCS, API, listeners, all its own.
pub(super) fn layout(
    a: &ServeArgs,
    n: usize,
) -> Result<(Vec<Endpoint>, Vec<Vec<usize>>), CliError> {
    let bad = |e: String| CliError::BadInput(anyhow::anyhow!(e));
    let mut eps = Vec::new();
    let mut owned: Vec<Vec<usize>> = vec![Vec::new(); n];
    if !a.no_udpout {
        let host: std::net::IpAddr = a
            .gcs_host
            .parse()
            .map_err(|e| bad(format!("--gcs-host {:?}: {e}", a.gcs_host)))?;
        let any: std::net::IpAddr = if host.is_loopback() {
            host
        } else if host.is_ipv4() {
            "0.0.0.0".parse().unwrap()
        } else {
            "::".parse().unwrap()
        };
        eps.push(Endpoint::UdpOut {
            local: SocketAddr::new(any, a.gcs_local_port),
            remote: SocketAddr::new(host, a.gcs_port),
        });
        owned.iter_mut().for_each(|o| o.push(0));
        for (i, o) in owned.iter_mut().enumerate() {
            let k = u16::try_from(i).unwrap_or(u16::MAX);
            let local = match a.api_local_port {
                0 => 0,
                p => p
                    .checked_add(k)
                    .ok_or_else(|| bad(format!("--api-local-port {p} + {i} is past 65535")))?,
            };
            let remote = a
                .api_port
                .checked_add(k.min(API_REMOTE_LAST))
                .ok_or_else(|| bad(format!("--api-port {} + {i} is past 65535", a.api_port)))?;
            o.push(eps.len());
            eps.push(Endpoint::UdpOut {
                local: SocketAddr::new(any, local),
                remote: SocketAddr::new(host, remote),
            });
        }
    }
    for u in &a.udpin {
        let s = u.strip_prefix("udpin:").unwrap_or(u);
        owned.iter_mut().for_each(|o| o.push(eps.len()));
        eps.push(Endpoint::parse(&format!("udpin:{s}")).map_err(bad)?);
    }
    if eps.is_empty() {
        return Err(bad(
            "no GCS link: --no-udpout needs at least one --udpin".into()
        ));
    }
    Ok((eps, owned))
}

/// Hand every received message to the vehicles it is for: by its target system
/// ([`crate::gcs::route`]: 0 or none is everyone), among those that own the socket it came in
/// on (an API socket is one vehicle's). Ends when the link or every vehicle has gone.
pub(super) async fn route_inbound(
    mut rx: mpsc::Receiver<Inbound>,
    vehicles: Vec<(u8, Vec<usize>, mpsc::Sender<Inbound>)>,
) {
    let systems: Vec<u8> = vehicles.iter().map(|v| v.0).collect();
    while let Some(m) = rx.recv().await {
        let to = if systems.len() == 1 {
            // One vehicle: no router in between, it hears everything (as today's serve).
            vec![0]
        } else {
            crate::gcs::route(&m.msg, &systems)
        };
        let mut alive = false;
        for i in to {
            let (_, owned, tx) = &vehicles[i];
            if owned.contains(&m.from.socket) && tx.send(m.clone()).await.is_ok() {
                alive = true;
            }
        }
        if !alive && vehicles.iter().all(|v| v.2.is_closed()) {
            return;
        }
    }
}
