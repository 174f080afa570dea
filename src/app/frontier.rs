//! `quadpilot frontier MISSION`: the speed–accuracy frontier (issue 11 item 5).
//!
//! Flies the mission along a sweep from gentle to the limit — the vehicle file's `lab` profile
//! (scale 0) interpolated field by field to its `race` profile (scale 1) in `--steps` steps —
//! under both objectives (minimum jerk and minimum snap), plus two reference points per
//! objective: the seed's rule (`--time-alloc seed`) and the old heuristic (`--time-alloc
//! limits`). Every run is an ordinary in-process lockstep `fly`, on a rayon pool of `--jobs`
//! threads with a progress bar, as in `batch`. Writes `frontier.csv`, `frontier.md` and the
//! plot `frontier.png`/`frontier.svg` (flight time against RMS and max error, one series per
//! objective, reference points marked) to `--out`.
//!
//! Saturated fraction is the flight's
//! [`Metrics::saturated_fraction`](crate::flight::Metrics::saturated_fraction): the fraction of
//! control ticks whose command hit the thrust clamp or the tilt limit.

use super::runs::{self, number, Align, RunRow};
use super::{CliError, CliResult, CommonArgs, FlyArgs, SimArgs};
use crate::flight;
use crate::report::plot::{self, DrawResult, Figure};
use crate::trajectory::{Objective, TimeAllocation};
use clap::Args;
use plotters::coord::Shift;
use plotters::prelude::*;
use qp_sitl::params::FlightProfile;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `quadpilot frontier` options.
#[derive(Args, Debug, Clone)]
pub struct FrontierArgs {
    pub mission: PathBuf,
    /// Directory for frontier.csv, frontier.md and frontier.png/svg.
    #[arg(long, default_value = "out/frontier")]
    pub out: PathBuf,
    /// Sweep points from lab (scale 0) to race (scale 1), both included (≥ 2).
    #[arg(long, default_value_t = 10)]
    pub steps: usize,
    /// Parallel runs (default: the number of cores).
    #[arg(long, short = 'j')]
    pub jobs: Option<usize>,
    /// Print the rows as JSON lines instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Vehicle preset or file (default: the mission's, else `crazyflie`).
    #[arg(long)]
    pub vehicle: Option<String>,
}

/// Which point of the frontier a run is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Point {
    /// The lab → race interpolation at this scale in [0, 1].
    Sweep(f64),
    /// `--time-alloc seed`.
    Seed,
    /// `--time-alloc limits`.
    Limits,
}

impl Point {
    fn label(&self) -> String {
        match *self {
            Point::Sweep(0.0) => "lab".into(),
            Point::Sweep(1.0) => "race".into(),
            Point::Sweep(s) => format!("{s:.2}"),
            Point::Seed => "seed".into(),
            Point::Limits => "limits".into(),
        }
    }
}

/// One row of the frontier table (also a row of `frontier.csv`: the field names are its
/// columns; SI units).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FrontierRow {
    pub objective: String,
    /// `lab`, a scale between, `race`, or the reference `seed` / `limits`.
    pub point: String,
    /// Scale from lab (0) to race (1); empty for the reference points.
    pub scale: Option<f64>,
    /// `ok`, `failed` (collided or missed the goal) or `error` (did not fly).
    pub status: String,
    pub flight_time_s: Option<f64>,
    pub rms_error_m: Option<f64>,
    pub max_error_m: Option<f64>,
    pub min_clearance_m: Option<f64>,
    pub saturated_fraction: Option<f64>,
    pub peak_thrust_fraction: Option<f64>,
    pub peak_tilt_deg: Option<f64>,
    pub peak_speed_m_s: Option<f64>,
    pub trajectory_ms: Option<f64>,
    pub error: Option<String>,
}

impl FrontierRow {
    pub fn ok(&self) -> bool {
        self.status == "ok"
    }
}

impl RunRow for FrontierRow {
    fn ok(&self) -> bool {
        FrontierRow::ok(self)
    }
}

/// The profile at `scale` between `lab` (0) and `race` (1), field by field.
pub fn interpolate(lab: &FlightProfile, race: &FlightProfile, scale: f64) -> FlightProfile {
    let f = |a: f64, b: f64| a + (b - a) * scale;
    FlightProfile {
        max_speed: f(lab.max_speed, race.max_speed),
        thrust_fraction: f(lab.thrust_fraction, race.thrust_fraction),
        min_thrust_fraction: f(lab.min_thrust_fraction, race.min_thrust_fraction),
        max_tilt_deg: f(lab.max_tilt_deg, race.max_tilt_deg),
        max_body_rate: f(lab.max_body_rate, race.max_body_rate),
    }
}

/// The runs of the frontier, in table order: per objective the sweep, then the references.
pub fn points(steps: usize) -> Vec<(Objective, Point)> {
    let steps = steps.max(2);
    let mut out = Vec::new();
    for o in Objective::ALL {
        for k in 0..steps {
            let s = if k + 1 == steps {
                1.0
            } else {
                k as f64 / (steps - 1) as f64
            };
            out.push((o, Point::Sweep(s)));
        }
        out.push((o, Point::Seed));
        out.push((o, Point::Limits));
    }
    out
}

/// Fly one point of the frontier; every failure becomes a row.
pub fn run_one(a: &FrontierArgs, objective: Objective, point: Point) -> FrontierRow {
    let mut row = FrontierRow {
        objective: objective.name().into(),
        point: point.label(),
        scale: match point {
            Point::Sweep(s) => Some(s),
            _ => None,
        },
        status: "error".into(),
        flight_time_s: None,
        rms_error_m: None,
        max_error_m: None,
        min_clearance_m: None,
        saturated_fraction: None,
        peak_thrust_fraction: None,
        peak_tilt_deg: None,
        peak_speed_m_s: None,
        trajectory_ms: None,
        error: None,
    };
    let common = CommonArgs {
        vehicle: a.vehicle.clone(),
        objective: Some(objective.name().into()),
        time_alloc: match point {
            Point::Seed => Some("seed".into()),
            Point::Limits => Some("limits".into()),
            Point::Sweep(_) => None,
        },
        ..CommonArgs::default()
    };
    let mut fly = FlyArgs {
        mission: a.mission.clone(),
        json: false,
        out: None,
        realtime: false,
        in_process: true,
        sitl: None,
        no_latency_compensation: false,
        pin_cpus: false,
        common,
        sim: SimArgs::default(),
    };
    let result = runs::fly_scored(&mut fly, |mission, cfg| {
        if let Point::Sweep(s) = point {
            let p = &cfg.vehicle.profiles;
            cfg.profile_limits = Some(interpolate(&p.lab, &p.race, s));
            cfg.profile = point.label();
            if let TimeAllocation::Optimal(l) = flight::default_allocation(mission, cfg) {
                l.check_feasible()
                    .map_err(|e| CliError::bad(format!("scale {s}: {e}")))?;
            }
        }
        Ok(())
    });
    match result {
        Ok(m) => {
            (row.status, row.error) = runs::verdict(&m);
            row.flight_time_s = Some(m.flight_time_s);
            row.rms_error_m = Some(m.rms_error_m);
            row.max_error_m = Some(m.max_error_m);
            row.min_clearance_m = Some(m.min_clearance_m);
            row.saturated_fraction = Some(m.saturated_fraction);
            row.peak_thrust_fraction = Some(m.peak_thrust_fraction);
            row.peak_tilt_deg = Some(m.peak_tilt_deg);
            row.peak_speed_m_s = Some(m.peak_speed_m_s);
            row.trajectory_ms = Some(m.trajectory_ms);
        }
        Err(e) => row.error = Some(runs::error_note(&e)),
    }
    row
}

/// Fly every point on `--jobs` threads, in table order.
pub fn run_all(a: &FrontierArgs, quiet: bool) -> anyhow::Result<Vec<FrontierRow>> {
    runs::fly_all(
        a.jobs,
        &points(a.steps),
        "flights",
        quiet,
        |&(o, p)| run_one(a, o, p),
        |row| format!("{} {}: {}", row.objective, row.point, row.status),
    )
}

const TITLES: [&str; 11] = [
    "objective",
    "profile / scale",
    "status",
    "flight (s)",
    "RMS (cm)",
    "max (cm)",
    "clearance (m)",
    "saturated (%)",
    "peak thrust (%)",
    "peak tilt (°)",
    "trajectory (ms)",
];

fn cells(r: &FrontierRow) -> [String; 11] {
    [
        r.objective.clone(),
        r.point.clone(),
        r.status.clone(),
        number(r.flight_time_s, 1.0, 2),
        number(r.rms_error_m, 100.0, 2),
        number(r.max_error_m, 100.0, 2),
        number(r.min_clearance_m, 1.0, 3),
        number(r.saturated_fraction, 100.0, 1),
        number(r.peak_thrust_fraction, 100.0, 0),
        number(r.peak_tilt_deg, 1.0, 1),
        number(r.trajectory_ms, 1.0, 1),
    ]
}

/// The table as GitHub Markdown (with a note per run that did not fly clean).
pub fn markdown_table(rows: &[FrontierRow]) -> String {
    let mut out = runs::markdown(
        TITLES,
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        rows.iter().map(cells),
    );
    for r in rows.iter().filter(|r| !r.ok()) {
        out.push_str(&format!(
            "\n{} {}: {}",
            r.objective,
            r.point,
            r.error.as_deref().unwrap_or(&r.status)
        ));
    }
    out
}

/// The table as aligned text.
pub fn text_table(rows: &[FrontierRow]) -> String {
    let body: Vec<[String; 11]> = rows.iter().map(cells).collect();
    runs::aligned(TITLES, &body, |i| {
        if i < 3 {
            Align::Left
        } else {
            Align::Right
        }
    })
}

/// The table as CSV, one [`FrontierRow`] a line.
pub fn csv_table(rows: &[FrontierRow]) -> anyhow::Result<String> {
    runs::csv(rows)
}

/// The frontier plot: flight time (x) against RMS and max tracking error (y, cm, two panels),
/// one series per objective along the sweep, the seed and limits references as marked points.
pub struct FrontierPlot<'a> {
    pub mission: String,
    pub rows: &'a [FrontierRow],
}

impl FrontierPlot<'_> {
    fn flown(&self) -> impl Iterator<Item = &FrontierRow> {
        self.rows.iter().filter(|r| r.flight_time_s.is_some())
    }

    fn panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        title: &str,
        error: impl Fn(&FrontierRow) -> Option<f64>,
    ) -> DrawResult<DB> {
        let x = plot::padded_range(self.flown().filter_map(|r| r.flight_time_s), 0.05, 1.0);
        let y0 = plot::padded_range(self.flown().filter_map(&error).map(|e| e * 100.0), 0.1, 0.1);
        let y = 0.0f64.min(y0.start)..y0.end;
        let mut chart = ChartBuilder::on(area)
            .caption(title, plot::caption_font())
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(x, y)?;
        plot::mesh(&mut chart, "flight time (s)", "tracking error (cm)")?;
        for (o, color) in [
            (Objective::Jerk, plot::BLUE),
            (Objective::Snap, plot::ORANGE),
        ] {
            let mut pts: Vec<(f64, f64, &str)> = self
                .flown()
                .filter(|r| r.objective == o.name() && r.scale.is_some())
                .filter_map(|r| Some((r.flight_time_s?, error(r)? * 100.0, r.point.as_str())))
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            plot::labelled_line(
                &mut chart,
                pts.iter().map(|p| (p.0, p.1)),
                color.stroke_width(2),
                format!("minimum {o}: lab → race"),
                color.stroke_width(3),
            )?;
            chart.draw_series(
                pts.iter()
                    .map(|p| Circle::new((p.0, p.1), 4, color.filled())),
            )?;
            // Label the two profiles at the ends of the sweep.
            chart.draw_series(
                pts.iter()
                    .filter(|p| p.2 == "lab" || p.2 == "race")
                    .map(|p| {
                        EmptyElement::at((p.0, p.1))
                            + Text::new(format!("{o} {}", p.2), (8, -4), plot::small_font())
                    }),
            )?;
            let refs: Vec<(f64, f64, &str)> = self
                .flown()
                .filter(|r| r.objective == o.name() && r.scale.is_none())
                .filter_map(|r| Some((r.flight_time_s?, error(r)? * 100.0, r.point.as_str())))
                .collect();
            chart
                .draw_series(
                    refs.iter()
                        .map(|p| TriangleMarker::new((p.0, p.1), 7, color.filled())),
                )?
                .label(format!("minimum {o}: seed rule, limits heuristic"))
                .legend(move |(px, py)| TriangleMarker::new((px + 11, py), 6, color.filled()));
            chart.draw_series(refs.iter().map(|p| {
                EmptyElement::at((p.0, p.1))
                    + Text::new(format!("{o} {}", p.2), (8, -18), plot::small_font())
            }))?;
        }
        plot::legend(&mut chart, SeriesLabelPosition::UpperRight)
    }
}

impl Figure for FrontierPlot<'_> {
    fn size(&self) -> (u32, u32) {
        (1100, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let root = root.titled(
            &format!("{}: speed–accuracy frontier", self.mission),
            plot::title_font(),
        )?;
        let panels = root.split_evenly((2, 1));
        self.panel(&panels[0], "RMS tracking error", |r| r.rms_error_m)?;
        self.panel(&panels[1], "max tracking error", |r| r.max_error_m)
    }
}

/// Write the CSV, the Markdown table and the plot to `dir`.
pub fn write_outputs(dir: &Path, mission: &str, rows: &[FrontierRow]) -> Result<(), CliError> {
    runs::write_tables(dir, "frontier", rows, markdown_table(rows))?;
    let fig = FrontierPlot {
        mission: mission.into(),
        rows,
    };
    plot::render(dir, "frontier", &fig).map_err(CliError::Failed)?;
    Ok(())
}

/// `quadpilot frontier`.
pub fn run(a: &FrontierArgs, quiet: bool) -> CliResult {
    if a.steps < 2 {
        return Err(CliError::bad(format!(
            "--steps must be at least 2 (lab and race), got {}",
            a.steps
        )));
    }
    // Bad input (a missing mission, an unknown vehicle) is exit 2 before anything flies.
    CommonArgs {
        vehicle: a.vehicle.clone(),
        ..CommonArgs::default()
    }
    .load(&a.mission)?;
    let wall = Instant::now();
    let rows = run_all(a, quiet).map_err(CliError::Failed)?;
    let name = a
        .mission
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    write_outputs(&a.out, &name, &rows)?;
    runs::print_and_score(&rows, a.json, text_table, |ok, total| {
        format!(
            "{ok}/{total} flights ok in {:.1} s wall; frontier.csv, frontier.md, frontier.png/svg in {}",
            wall.elapsed().as_secs_f64(),
            a.out.display()
        )
    })
}
