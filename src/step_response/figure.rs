//! The step-response picture (`step_<axis>.png/.svg`): above, the response and the reference
//! with the 2 % band and the Table I marks (10 % and 90 % crossings, delay, settling, peak) and
//! the figures as text; below, the commanded thrust against the maximum and the tilt from
//! vertical (right axis).

use super::metrics::first_crossing;
use super::{format_time, StepConfig, StepMetrics, StepRecord};
use crate::report::plot::{self, Chart2d, DrawResult, Figure};
use plotters::coord::Shift;
use plotters::prelude::*;
use qp_sitl::params::VehicleParams;

/// The step-response picture of one recorded step test.
pub struct StepFigure<'a> {
    pub cfg: &'a StepConfig,
    pub rec: &'a StepRecord,
    pub metrics: StepMetrics,
    pub vehicle: &'a VehicleParams,
}

impl Figure for StepFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (1100, 800)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let (cfg, rec) = (self.cfg, self.rec);
        let i = cfg.axis.index();
        root.fill(&WHITE)?;
        let root = root.titled(
            &format!(
                "step response, {} {:+.2} m ({}; K_p {:.1}, K_d {:.1}, K_i {:.1})",
                cfg.axis.name(),
                cfg.size,
                self.vehicle.name,
                cfg.gains.kp[i],
                cfg.gains.kd[i],
                cfg.gains.ki[i]
            ),
            plot::title_font(),
        )?;
        let (upper, lower) = root.split_vertically(520);
        let t0 = rec.t.first().copied().unwrap_or(-1.0).max(-0.5);
        let t1 = rec.t.last().copied().unwrap_or(1.0);
        self.draw_response(&upper, t0, t1)?;
        self.draw_figures(&upper)?;
        self.draw_thrust(&lower, t0, t1)
    }
}

impl StepFigure<'_> {
    /// `(t, v)` for the recorded ticks from `t0` on.
    fn since_t0<'s>(
        &'s self,
        t0: f64,
        v: impl IntoIterator<Item = f64> + 's,
    ) -> impl Iterator<Item = (f64, f64)> + 's {
        self.rec
            .t
            .iter()
            .copied()
            .zip(v)
            .filter(move |(t, _)| *t >= t0)
    }

    /// The response, the reference step and the 2 % band, with the marks.
    fn draw_response<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        t0: f64,
        t1: f64,
    ) -> DrawResult<DB> {
        let (cfg, rec, m) = (self.cfg, self.rec, &self.metrics);
        let i = cfg.axis.index();
        let y0 = cfg.at[i];
        let target = y0 + cfg.size;
        let pts: Vec<(f64, f64)> = self
            .since_t0(t0, rec.position.iter().map(|p| p[i]))
            .collect();
        let yr = plot::padded_range(pts.iter().map(|p| p.1).chain([y0, target]), 0.08, 0.05);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(38)
            .y_label_area_size(70)
            .right_y_label_area_size(60)
            .build_cartesian_2d(t0..t1, yr.clone())?;
        let name = cfg.axis.name();
        plot::mesh(&mut chart, "time from the step (s)", &format!("{name} (m)"))?;
        // 2 % band around the final value.
        let band = 0.02 * (m.final_value - y0).abs();
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, m.final_value - band), (t1, m.final_value + band)],
                plot::GREEN.mix(0.3).filled(),
            )))?
            .label("±2 % of the final value")
            .legend(|(x, y)| {
                Rectangle::new([(x, y - 5), (x + 22, y + 5)], plot::GREEN.mix(0.3).filled())
            });
        let reference = plot::REFERENCE.stroke_width(1);
        let steps = self.since_t0(t0, rec.reference.iter().map(|r| r[i]));
        plot::labelled_line(&mut chart, steps, reference, "reference (step)", reference)?;
        let flown = plot::FLOWN.stroke_width(2);
        plot::labelled_line(&mut chart, pts.clone(), flown, "response", flown)?;
        self.draw_marks(&mut chart, &pts)?;
        plot::legend(&mut chart, SeriesLabelPosition::LowerRight)
    }

    /// Marks on the response: 10 % and 90 % crossings, delay, settling, and the peak.
    fn draw_marks<DB: DrawingBackend>(
        &self,
        chart: &mut Chart2d<'_, DB>,
        pts: &[(f64, f64)],
    ) -> DrawResult<DB> {
        let m = &self.metrics;
        let y0 = self.cfg.at[self.cfg.axis.index()];
        let f = m.final_value - y0;
        let at = |t: f64| {
            pts.windows(2)
                .find(|w| w[1].0 >= t)
                .map(|w| w[0].1 + (w[1].1 - w[0].1) * (t - w[0].0) / (w[1].0 - w[0].0).max(1e-12))
                .unwrap_or(m.final_value)
        };
        let mut marks: Vec<(f64, &str, RGBColor)> = Vec::new();
        let t10 = first_crossing_pts(pts, y0, f, 0.1);
        if let Some(t) = t10 {
            marks.push((t, "10 %", plot::DARK));
        }
        if let Some(t) = t10.zip(m.rise_time_s).map(|(a, r)| a + r) {
            marks.push((t, "90 %", plot::DARK));
        }
        if let Some(t) = m.delay_s {
            marks.push((t, "delay", plot::PURPLE));
        }
        if let Some(t) = m.settling_time_s {
            marks.push((t, "settled", plot::GREEN));
        }
        for (t, label, c) in &marks {
            let y = at(*t);
            // Labels right of the mark; the delay's below it (it sits near the 10 % mark).
            let dy = if *label == "delay" { 6 } else { -16 };
            chart.draw_series(std::iter::once(
                EmptyElement::at((*t, y))
                    + Circle::new((0, 0), 5, c.filled())
                    + Text::new(label.to_string(), (9, dy), plot::small_font().color(c)),
            ))?;
        }
        if m.overshoot > 0.0 {
            let y = y0 + f * (1.0 + m.overshoot);
            chart.draw_series(std::iter::once(
                EmptyElement::at((m.peak_time_s, y))
                    + Cross::new((0, 0), 6, plot::RED.stroke_width(2))
                    + Text::new(
                        format!("peak: overshoot {:.1} %", m.overshoot * 100.0),
                        (10, -18),
                        plot::small_font(),
                    ),
            ))?;
        }
        Ok(())
    }

    /// The Table I figures as text beside the response.
    fn draw_figures<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        let m = &self.metrics;
        let lines = [
            format!("rise time 10–90 %: {}", format_time(m.rise_time_s)),
            format!("settling time 2 %: {}", format_time(m.settling_time_s)),
            format!("overshoot: {:.1} %", m.overshoot * 100.0),
            format!("delay (2 % dead time): {}", format_time(m.delay_s)),
            format!(
                "steady-state error: {:.1} mm",
                m.steady_state_error * 1000.0
            ),
        ];
        let font = plot::label_font();
        for (k, l) in lines.iter().enumerate() {
            area.draw(&Text::new(
                l.clone(),
                (700, 280 + 20 * k as i32),
                font.clone(),
            ))?;
        }
        Ok(())
    }

    /// Commanded thrust against the maximum, and the tilt on the right axis.
    fn draw_thrust<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        t0: f64,
        t1: f64,
    ) -> DrawResult<DB> {
        let rec = self.rec;
        let max_t = self.vehicle.max_thrust().0;
        let hi = rec.thrust.iter().copied().fold(max_t, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(38)
            .y_label_area_size(70)
            .right_y_label_area_size(60)
            .build_cartesian_2d(t0..t1, 0.0..hi)?
            .set_secondary_coord(t0..t1, 0.0..45.0);
        plot::mesh(&mut chart, "time from the step (s)", "thrust (N)")?;
        chart
            .configure_secondary_axes()
            .y_desc("tilt (°)")
            .label_style(plot::label_font())
            .axis_desc_style(plot::label_font())
            .draw()?;
        let limit = plot::RED.stroke_width(2);
        let label = format!("max thrust {max_t:.3} N");
        plot::dashed_hline(&mut chart, &(t0..t1), max_t, (8, 5), limit, Some(label))?;
        let thrust = plot::BLUE.stroke_width(2);
        let commanded = self.since_t0(t0, rec.thrust.iter().copied());
        let what = "commanded thrust (before clamping)";
        plot::labelled_line(&mut chart, commanded, thrust, what, thrust)?;
        chart
            .draw_secondary_series(LineSeries::new(
                self.since_t0(t0, rec.tilt_deg.iter().copied()),
                plot::ORANGE.stroke_width(1),
            ))?
            .label("tilt from vertical (right axis)")
            .legend(plot::legend_line(plot::ORANGE.stroke_width(2)));
        plot::legend(&mut chart, SeriesLabelPosition::UpperRight)
    }
}

/// The first time the points `(t, y)` from the step on reach `level` of the change `f` from
/// `y0`.
fn first_crossing_pts(pts: &[(f64, f64)], y0: f64, f: f64, level: f64) -> Option<f64> {
    if f.abs() < 1e-12 {
        return None;
    }
    let (t, s): (Vec<f64>, Vec<f64>) = pts
        .iter()
        .filter(|p| p.0 >= 0.0)
        .map(|p| (p.0, (p.1 - y0) / f))
        .unzip();
    first_crossing(&t, &s, level)
}
