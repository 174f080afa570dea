//! `flight.mcap`: the flight as the live view would have shown it, written beside the report
//! of every `fly --out DIR` (zstd chunks), a swarm's with every vehicle under its own prefix
//! ([`write_swarm_mcap`]). The same topics and schemas as [`super::live`]; log times are the
//! ticks' simulated times, so the file plays back at the flight's own pace.

use super::{arm_length, nanos, MapView, Plan, Sample, Topics, TruthView, VehicleView};
use crate::flight::{Flight, Prepared};
use crate::report::map::MapScene;
use anyhow::Context as _;
use foxglove::{Context, McapCompression, McapWriteOptions};
use qp_sitl::params::VehicleParams;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

/// Write `flight` (flown on `vehicle` with the prepared mission `prep`) to `path` as MCAP.
pub fn write_flight_mcap(
    path: &Path,
    prep: &Prepared,
    flight: &Flight,
    vehicle: &VehicleParams,
) -> anyhow::Result<()> {
    // A context of its own: flights written side by side (`batch`) never share a channel.
    let ctx = Context::new();
    let writer = create(&ctx, path)?;

    let m = &prep.mission;
    let mut meta = BTreeMap::new();
    meta.insert("mission".to_string(), m.name.clone());
    meta.insert("controller".to_string(), format!("{:?}", flight.controller));
    meta.insert("ending".to_string(), format!("{:?}", flight.ending));
    meta.insert("ticks".to_string(), flight.ticks.len().to_string());
    writer
        .write_metadata("quadpilot.flight", meta)
        .with_context(|| format!("writing {}", path.display()))?;

    let latch = Arc::new(super::Latch::default());
    let map = MapView::new(&ctx, latch.clone());
    let mut truth = TruthView::of_mission(&ctx, latch.clone(), m);
    let mut v = VehicleView::new(&ctx, Topics::default(), vehicle, latch);
    if flight.discovery.is_some() {
        v.discovering();
    }
    let ns0 = nanos(flight.ticks.first().map_or(0.0, |t| t.state.time.secs()));
    let scene = MapScene::from_flight(prep, flight);
    map.log(&scene.world, &scene.colors, ns0);
    v.log_model(arm_length(vehicle), m.robot_radius, ns0);
    if flight.discovery.is_some() {
        // The plan as it was before take-off; each repair replaces it (its changes below).
        v.log_plan(&super::live::plan_of_prepared(prep), ns0);
    } else {
        v.log_plan(&Plan::of_scene(&scene, m), ns0);
    }
    let mut changes = flight.scene.iter().peekable();
    for tick in &flight.ticks {
        let ns = nanos(tick.state.time.secs());
        if let Some(tv) = &mut truth {
            tv.log_at(tick.t, ns);
        }
        v.log_sample(&Sample::of_tick(tick));
        // A change is taken after its tick (the loop's order).
        while let Some(c) = changes.next_if(|c| nanos(c.time) <= ns) {
            v.log_scene(c);
        }
    }
    for c in changes {
        v.log_scene(c);
    }
    if let Some(last) = flight.ticks.last() {
        v.log_track(last.position(), nanos(last.state.time.secs()));
    }
    writer
        .close()
        .with_context(|| format!("finishing {}", path.display()))?;
    Ok(())
}

/// A zstd MCAP writer on `path` in `ctx`.
fn create(
    ctx: &Arc<Context>,
    path: &Path,
) -> anyhow::Result<foxglove::McapWriterHandle<std::io::BufWriter<std::fs::File>>> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let opts = McapWriteOptions::new().compression(Some(McapCompression::Zstd));
    ctx.mcap_writer_with_options(opts)
        .create(std::io::BufWriter::new(file))
        .with_context(|| format!("starting {}", path.display()))
}

/// Write a flown swarm to `path` as MCAP: the shared `/map` once, then vehicle i (`preps[i]`,
/// `flights[i]`, system id i + 1) under [`Topics::of_vehicle`]`(i + 1)` in its own colour
/// ([`super::fleet_rgb`]): its model and plan once, and per tick its pose, setpoint and
/// telemetry, its track at 5 Hz. The vehicles' flights share their ticks (one lockstep world),
/// so the messages are written tick by tick, every vehicle's in turn: log times never go back.
pub fn write_swarm_mcap(
    path: &Path,
    mission_name: &str,
    preps: &[Prepared],
    flights: &[Flight],
    vehicle: &VehicleParams,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        !preps.is_empty() && preps.len() == flights.len(),
        "{} plans for {} flights",
        preps.len(),
        flights.len()
    );
    let ctx = Context::new();
    let writer = create(&ctx, path)?;
    let mut meta = BTreeMap::new();
    meta.insert("mission".to_string(), mission_name.to_string());
    meta.insert("vehicles".to_string(), flights.len().to_string());
    meta.insert(
        "controller".to_string(),
        format!("{:?}", flights[0].controller),
    );
    let ticks = flights.iter().map(|f| f.ticks.len()).max().unwrap_or(0);
    meta.insert("ticks".to_string(), ticks.to_string());
    for (i, f) in flights.iter().enumerate() {
        meta.insert(format!("ending_{}", i + 1), format!("{:?}", f.ending));
    }
    writer
        .write_metadata("quadpilot.swarm", meta)
        .with_context(|| format!("writing {}", path.display()))?;

    let latch = Arc::new(super::Latch::default());
    let map = MapView::new(&ctx, latch.clone());
    let ns0 = flights
        .iter()
        .filter_map(|f| f.ticks.first())
        .map(|t| nanos(t.state.time.secs()))
        .min()
        .unwrap_or(0);
    let m = &preps[0].mission;
    map.log(&m.world, &m.colors, ns0);
    let mut views: Vec<VehicleView> = preps
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut v = VehicleView::new(&ctx, Topics::of_vehicle(i + 1), vehicle, latch.clone())
                .with_color(super::fleet_rgb(i));
            v.log_model(arm_length(vehicle), p.mission.robot_radius, ns0);
            v.log_plan(&super::live::plan_of_prepared(p), ns0);
            v
        })
        .collect();
    for k in 0..ticks {
        for (v, f) in views.iter_mut().zip(flights) {
            if let Some(tick) = f.ticks.get(k) {
                v.log_sample(&Sample::of_tick(tick));
            }
        }
    }
    for (v, f) in views.iter().zip(flights) {
        if let Some(last) = f.ticks.last() {
            v.log_track(last.position(), nanos(last.state.time.secs()));
        }
    }
    writer
        .close()
        .with_context(|| format!("finishing {}", path.display()))?;
    Ok(())
}
