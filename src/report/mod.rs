//! Flight reports: what `fly --out DIR` writes beside `summary.json` for a person to look at.
//!
//! | file | what |
//! |---|---|
//! | `map_top.{png,svg}` | top view (x–y): blocks shaded by height, A* path, waypoints, trajectory, flown path |
//! | `map_side.{png,svg}` | side views x–z and y–z, translucent blocks |
//! | `map_3d.{png,svg}` | 3D view, faces shaded by a light from above |
//! | `tracking.{png,svg}` | position per axis vs time with the reference, and the error |
//! | `actuators.{png,svg}` | rotor speeds and collective thrust vs time with the limits |
//! | `flight.csv` | state, reference and command, one row per control tick ([`csv::COLUMNS`]) |
//! | `vehicle.tlog` | the vehicle link as MAVLink (see [`crate::tlog`]) |
//! | `flight.mcap` | the flight in 3D and as time series for Foxglove (see [`crate::view`]) |
//!
//! `summary.json` gains `final_position_m` (where the vehicle ended, ENU) and `report_files`.
//!
//! Submodules: [`plot`] (font, palette, PNG+SVG rendering), [`map`], [`series`], [`csv`], and
//! [`progress`] (indicatif bars that stay quiet when nobody is watching).

pub mod csv;
pub mod flight_tlog;
pub mod map;
pub mod plot;
pub mod progress;
pub mod series;

use crate::flight::{Flight, Metrics, Prepared};
use anyhow::Context;
use qp_sitl::params::VehicleParams;
use std::path::{Path, PathBuf};

/// What a report needs besides the flight.
#[derive(Debug, Clone)]
pub struct ReportOptions {
    /// The simulated vehicle (for the rotor-speed and thrust limits).
    pub vehicle: VehicleParams,
    /// No progress output.
    pub quiet: bool,
}

/// Write everything a person wants to look at after a flight into `dir` (summary.json is
/// already there); returns the files written. The caller passes the flown vehicle (for the
/// rotor-speed and thrust limits) in `opts`.
pub fn write_flight_report(
    dir: &Path,
    prep: &Prepared,
    flight: &Flight,
    metrics: &Metrics,
    opts: &ReportOptions,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let bar = progress::steps(8, "report", opts.quiet);
    let mut files = Vec::new();

    bar.set_message("flight.csv");
    let csv_path = dir.join("flight.csv");
    csv::write_ticks(&csv_path, flight)?;
    files.push(csv_path);
    bar.inc(1);

    bar.set_message("vehicle.tlog");
    let tlog_path = dir.join("vehicle.tlog");
    flight_tlog::write_flight_tlog(&tlog_path, flight)?;
    files.push(tlog_path);
    bar.inc(1);

    bar.set_message("flight.mcap");
    let mcap_path = dir.join("flight.mcap");
    crate::view::record::write_flight_mcap(&mcap_path, prep, flight, &opts.vehicle)?;
    files.push(mcap_path);
    bar.inc(1);

    let scene = map::MapScene::from_flight(prep, flight);
    bar.set_message("map_top");
    files.extend(plot::render(dir, "map_top", &map::TopView(&scene))?);
    bar.inc(1);
    bar.set_message("map_side");
    files.extend(plot::render(dir, "map_side", &map::SideView(&scene))?);
    bar.inc(1);
    bar.set_message("map_3d");
    files.extend(plot::render(dir, "map_3d", &map::View3d::new(&scene))?);
    bar.inc(1);
    bar.set_message("tracking");
    let tracking = series::Tracking::from_flight(prep, flight, metrics);
    files.extend(plot::render(dir, "tracking", &tracking)?);
    bar.inc(1);
    bar.set_message("actuators");
    let act = series::Actuators::from_flight(prep, flight, metrics, &opts.vehicle);
    files.extend(plot::render(dir, "actuators", &act)?);
    bar.inc(1);
    bar.finish_and_clear();

    augment_summary(dir, flight, &files)?;
    for f in &files {
        tracing::info!("wrote {}", f.display());
    }
    Ok(files)
}

/// Everything a person wants to look at after a swarm flight, into `dir` (`preps[i]`,
/// `flights[i]` are vehicle i + 1's): one `flight.csv` with a `vehicle` column, one
/// `vehicle_N.tlog` per vehicle, the map pictures with every vehicle's track, and
/// `flight.mcap` with every vehicle under `/vehicle/N` ([`crate::view::record::write_swarm_mcap`]).
/// Returns the files written. (The per-vehicle time-series plots are one vehicle's reports.)
pub fn write_swarm_report(
    dir: &Path,
    title: &str,
    preps: &[Prepared],
    flights: &[Flight],
    opts: &ReportOptions,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let bar = progress::steps(4 + flights.len() as u64, "report", opts.quiet);
    let mut files = Vec::new();
    bar.set_message("flight.csv");
    let csv_path = dir.join("flight.csv");
    csv::write_swarm_ticks(&csv_path, flights)?;
    files.push(csv_path);
    bar.inc(1);
    for (i, f) in flights.iter().enumerate() {
        let name = format!("vehicle_{}.tlog", i + 1);
        bar.set_message(name.clone());
        let path = dir.join(name);
        let system = u8::try_from(i + 1).context("a swarm has at most 254 vehicles")?;
        flight_tlog::write_flight_tlog_as(&path, f, system)?;
        files.push(path);
        bar.inc(1);
    }
    bar.set_message("flight.mcap");
    let mcap_path = dir.join("flight.mcap");
    crate::view::record::write_swarm_mcap(&mcap_path, title, preps, flights, &opts.vehicle)?;
    files.push(mcap_path);
    bar.inc(1);
    let scene = map::MapScene::from_swarm(title, preps, flights);
    bar.set_message("map_top");
    files.extend(plot::render(dir, "map_top", &map::TopView(&scene))?);
    bar.inc(1);
    bar.set_message("map_side");
    files.extend(plot::render(dir, "map_side", &map::SideView(&scene))?);
    bar.inc(1);
    bar.finish_and_clear();
    for f in &files {
        tracing::info!("wrote {}", f.display());
    }
    Ok(files)
}

/// Add `final_position_m` and `report_files` to `dir/summary.json` (if it exists), keeping
/// every field already there, in its order.
fn augment_summary(dir: &Path, flight: &Flight, files: &[PathBuf]) -> anyhow::Result<()> {
    let path = dir.join("summary.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(());
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let Some(obj) = v.as_object() else {
        return Ok(());
    };
    let mut extra = Vec::new();
    if let (false, Some(last)) = (obj.contains_key("final_position_m"), flight.ticks.last()) {
        let p = last.position();
        extra.push(format!(
            "  \"final_position_m\": {}",
            serde_json::json!([p.x, p.y, p.z])
        ));
    }
    if !obj.contains_key("report_files") {
        let names: Vec<String> = files
            .iter()
            .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
            .collect();
        extra.push(format!("  \"report_files\": {}", serde_json::json!(names)));
    }
    let body = text.trim_end();
    let Some(inner) = body.strip_suffix('}') else {
        return Ok(());
    };
    if extra.is_empty() {
        return Ok(());
    }
    let inner = inner.trim_end();
    let sep = if inner.ends_with('{') { "\n" } else { ",\n" };
    let out = format!("{inner}{sep}{}\n}}\n", extra.join(",\n"));
    debug_assert!(serde_json::from_str::<serde_json::Value>(&out).is_ok());
    std::fs::write(&path, out).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
