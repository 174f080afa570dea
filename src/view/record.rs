//! `flight.mcap`: the flight as the live view would have shown it, written beside the report
//! of every `fly --out DIR` (zstd chunks). The same topics and schemas as [`super::live`]; log
//! times are the ticks' simulated times, so the file plays back at the flight's own pace.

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
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let opts = McapWriteOptions::new().compression(Some(McapCompression::Zstd));
    let writer = ctx
        .mcap_writer_with_options(opts)
        .create(std::io::BufWriter::new(file))
        .with_context(|| format!("starting {}", path.display()))?;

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
