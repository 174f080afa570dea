//! `quadpilot serve SWARM.json`: every vehicle of a swarm mission on one GCS link.
//!
//! Why it exists: a GCS user of a team expects what PX4 multi-vehicle SITL behind a MAVLink
//! router gives — vehicle i (0-based) is system id i + 1, component 1, each with its own home,
//! parameters, missions, modes, fence and rally points, and QGroundControl, MAVProxy or
//! pymavlink on 14550 see all of them on one link. This file holds what a swarm adds to
//! [`super::serve`], which serves one vehicle as the N = 1 case of the same path:
//! - [`fleet`]: one [`Vehicle`] per vehicle of the file (its own start, waypoints and goal:
//!   [`crate::flight::swarm::vehicle_mission`]), refusing what a swarm cannot be served with
//!   (`--sitl`, a map to discover); `--view` shows each vehicle under `/vehicle/N`;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gcs::link::{GcsLink, LinkOptions};
    use clap::Parser;
    use mavlink::dialects::common as mav;
    use qp_wire::codec::MavMessage;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        a: ServeArgs,
    }

    fn args(extra: &[&str]) -> ServeArgs {
        let mut v = vec!["serve", "m.json"];
        v.extend(extra);
        Cli::parse_from(v).a
    }

    fn out(e: &Endpoint) -> (u16, u16) {
        match e {
            Endpoint::UdpOut { local, remote } => (local.port(), remote.port()),
            Endpoint::UdpIn { .. } => panic!("{e:?}"),
        }
    }

    #[test]
    fn the_api_links_follow_px4_multi_instance_ports_and_the_gcs_link_is_everyones() {
        let a = args(&["--udpin", "127.0.0.1:14555"]);
        let (eps, owned) = layout(&a, 12).unwrap();
        assert_eq!(eps.len(), 1 + 12 + 1);
        assert_eq!(out(&eps[0]), (18570, 14550));
        assert_eq!(out(&eps[1]), (14580, 14540));
        assert_eq!(out(&eps[2]), (14581, 14541));
        assert_eq!(out(&eps[10]), (14589, 14549));
        // Past the tenth, PX4 sends every instance's API link to 14549.
        assert_eq!(out(&eps[11]), (14590, 14549));
        assert_eq!(out(&eps[12]), (14591, 14549));
        assert_eq!(owned[0], vec![0, 1, 13]);
        assert_eq!(owned[11], vec![0, 12, 13]);
        // One vehicle: GCS, API, listener, all its own — the single-vehicle layout.
        let (one, owned) = layout(&a, 1).unwrap();
        assert_eq!(one, a.endpoints().unwrap());
        assert_eq!(owned, vec![vec![0, 1, 2]]);
        assert_eq!(out(&one[1]), (14580, 14540));
        // Ephemeral local ports stay ephemeral.
        let e = args(&["--api-local-port", "0"]);
        assert!(layout(&e, 3).unwrap().0[1..4].iter().all(|x| out(x).0 == 0));
        assert!(layout(&args(&["--no-udpout"]), 2).is_err());
    }

    #[test]
    fn messages_go_by_target_system_and_zero_or_none_is_everyone() {
        let systems = [1, 2, 3];
        let read = |t: u8| {
            MavMessage::PARAM_REQUEST_READ(mav::PARAM_REQUEST_READ_DATA {
                target_system: t,
                target_component: 1,
                ..Default::default()
            })
        };
        assert_eq!(crate::gcs::route(&read(2), &systems), vec![1]);
        assert_eq!(crate::gcs::route(&read(0), &systems), vec![0, 1, 2]);
        assert!(crate::gcs::route(&read(7), &systems).is_empty());
        let hb = MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA::default());
        assert_eq!(crate::gcs::route(&hb, &systems), vec![0, 1, 2]);
    }

    fn setup_signing(target: u8) -> Vec<u8> {
        let m = MavMessage::SETUP_SIGNING(mav::SETUP_SIGNING_DATA {
            initial_timestamp: crate::gcs::signing::now_timestamp(),
            target_system: target,
            target_component: 1,
            secret_key: [7; 32],
        });
        qp_wire::framing::Encoder::new(255, 190).frame(&m)
    }

    #[test]
    fn one_key_for_the_whole_link_set_through_any_served_system() {
        let from: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let link = GcsLink::detached(LinkOptions::default()).unwrap();
        link.set_system_ids(vec![1, 2, 3]);
        link.ingest(0, from, &setup_signing(4));
        assert!(!link.signing(), "system 4 is not served here");
        link.ingest(0, from, &setup_signing(2));
        assert!(
            link.signing(),
            "a SETUP_SIGNING to system 2 sets the link's key"
        );
        // Every view signs with it and speaks as its own system.
        let v2 = link.for_system(2, Some(vec![0]));
        assert_eq!(v2.system_id(), 2);
        assert!(v2.signing() && v2.owns(0) && !v2.owns(1));
        // A single-vehicle link (system 1 only) ignores one for system 2.
        let single = GcsLink::detached(LinkOptions::default()).unwrap();
        single.ingest(0, from, &setup_signing(2));
        assert!(!single.signing());
    }
}
