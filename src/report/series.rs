//! Time-series pictures: position tracking per axis with the reference and the error (the
//! seed's fig. 5), and rotor speeds and collective thrust with their saturation limits
//! (figs. 7–8).

use super::plot::{self, DrawResult, Figure};
use crate::flight::{Flight, Metrics, Prepared};
use plotters::coord::Shift;
use plotters::prelude::*;
use qp_sitl::params::VehicleParams;

/// Position tracking of one flight.
pub struct Tracking {
    pub title: String,
    pub t: Vec<f64>,
    pub pos: Vec<[f64; 3]>,
    pub reference: Vec<[f64; 3]>,
    /// End of the trajectory (the hold at the goal follows), s.
    pub t_end: f64,
    pub rms_m: f64,
    pub max_m: f64,
}

impl Tracking {
    pub fn from_flight(prep: &Prepared, flight: &Flight, m: &Metrics) -> Self {
        let ticks = plot::decimate(&flight.ticks, 1500);
        Tracking {
            title: prep.mission.name.clone(),
            t: ticks.iter().map(|k| k.t).collect(),
            pos: ticks.iter().map(|k| k.position().into()).collect(),
            reference: ticks.iter().map(|k| k.reference.pos.into()).collect(),
            t_end: prep.trajectory.duration(),
            rms_m: m.rms_error_m,
            max_m: m.max_error_m,
        }
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];

fn time_range(t: &[f64]) -> std::ops::Range<f64> {
    let end = t.last().copied().unwrap_or(1.0).max(1e-3);
    t.first().copied().unwrap_or(0.0).min(0.0)..end
}

impl Figure for Tracking {
    fn size(&self) -> (u32, u32) {
        (1400, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let root = root.titled(
            &format!(
                "{}: position tracking (RMS error {:.2} cm, max {:.2} cm over the trajectory)",
                self.title,
                self.rms_m * 100.0,
                self.max_m * 100.0
            ),
            plot::title_font(),
        )?;
        let cells = root.split_evenly((3, 2));
        let tr = time_range(&self.t);
        for axis in 0..3 {
            // Left: position and reference.
            let yr = plot::padded_range(
                self.pos
                    .iter()
                    .chain(self.reference.iter())
                    .map(|p| p[axis]),
                0.08,
                0.05,
            );
            let mut chart = ChartBuilder::on(&cells[2 * axis])
                .margin(10)
                .x_label_area_size(38)
                .y_label_area_size(60)
                .caption(format!("{} position", AXES[axis]), plot::caption_font())
                .build_cartesian_2d(tr.clone(), yr.clone())?;
            plot::mesh(&mut chart, "time (s)", &format!("{} (m)", AXES[axis]))?;
            plot::dashed_vline(&mut chart, self.t_end, &yr, plot::GREY)?;
            let reference = plot::REFERENCE.mix(0.6).stroke_width(4);
            let points = self
                .t
                .iter()
                .zip(&self.reference)
                .map(|(t, p)| (*t, p[axis]));
            plot::labelled_line(&mut chart, points, reference, "reference", reference)?;
            let points = self.t.iter().zip(&self.pos).map(|(t, p)| (*t, p[axis]));
            let (flown, key) = (plot::FLOWN.stroke_width(1), plot::FLOWN.stroke_width(2));
            plot::labelled_line(&mut chart, points, flown, "flown", key)?;
            plot::legend(&mut chart, SeriesLabelPosition::UpperLeft)?;

            // Right: error in cm.
            let err: Vec<(f64, f64)> = self
                .t
                .iter()
                .zip(self.pos.iter().zip(&self.reference))
                .map(|(t, (p, r))| (*t, (p[axis] - r[axis]) * 100.0))
                .collect();
            let er = plot::padded_range(err.iter().map(|e| e.1).chain([0.0]), 0.1, 0.5);
            let mut chart = ChartBuilder::on(&cells[2 * axis + 1])
                .margin(10)
                .x_label_area_size(38)
                .y_label_area_size(60)
                .caption(
                    format!("{} error (flown − reference)", AXES[axis]),
                    plot::caption_font(),
                )
                .build_cartesian_2d(tr.clone(), er.clone())?;
            plot::mesh(&mut chart, "time (s)", &format!("e_{} (cm)", AXES[axis]))?;
            chart.draw_series(LineSeries::new(
                [(tr.start, 0.0), (tr.end, 0.0)],
                plot::DARK.mix(0.5).stroke_width(1),
            ))?;
            plot::dashed_vline(&mut chart, self.t_end, &er, plot::GREY)?;
            let (error, key) = (plot::RED.stroke_width(1), plot::RED.stroke_width(2));
            plot::labelled_line(&mut chart, err, error, "error", key)?;
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
                .label("end of trajectory (dashed)")
                .legend(plot::legend_line(plot::GREY.stroke_width(1)));
            plot::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    }
}

/// Rotor speeds and collective thrust of one flight, with the vehicle's limits.
pub struct Actuators {
    pub title: String,
    pub t: Vec<f64>,
    /// Rotor speeds, rad/s; `None` when the link did not carry them.
    pub rotors: Option<Vec<[f64; 4]>>,
    /// Commanded collective thrust before clamping, N.
    pub thrust_cmd: Vec<f64>,
    /// Thrust the rotors produced (k_thrust Σω²), N, when rotor speeds are known.
    pub thrust_rotors: Option<Vec<f64>>,
    pub rotor_min: f64,
    pub rotor_max: f64,
    pub rotor_hover: f64,
    pub max_thrust: f64,
    pub weight: f64,
    pub saturated_fraction: f64,
}

impl Actuators {
    pub fn from_flight(
        prep: &Prepared,
        flight: &Flight,
        m: &Metrics,
        vehicle: &VehicleParams,
    ) -> Self {
        let ticks = plot::decimate(&flight.ticks, 4000);
        // Rotor speeds: the simulator's truth if the link exposed it, else what the wire carried.
        let rotor_speeds =
            |k: &crate::flight::Tick| k.truth.as_ref().unwrap_or(&k.state).rotor_speeds;
        let have_rotors = flight
            .ticks
            .iter()
            .any(|k| rotor_speeds(k).iter().any(|w| *w != 0.0));
        let rotors: Option<Vec<[f64; 4]>> =
            have_rotors.then(|| ticks.iter().map(rotor_speeds).collect());
        let thrust_rotors = rotors.as_ref().map(|r| {
            r.iter()
                .map(|w| vehicle.k_thrust * w.iter().map(|x| x * x).sum::<f64>())
                .collect()
        });
        Actuators {
            title: prep.mission.name.clone(),
            t: ticks.iter().map(|k| k.t).collect(),
            rotors,
            thrust_cmd: ticks.iter().map(|k| k.output.thrust.0).collect(),
            thrust_rotors,
            rotor_min: vehicle.rotor_speed_min,
            rotor_max: vehicle.rotor_speed_max,
            rotor_hover: vehicle.hover_rotor_speed(),
            max_thrust: vehicle.max_thrust().0,
            weight: vehicle.mass * qp_wire::units::GRAVITY,
            saturated_fraction: m.saturated_fraction,
        }
    }
}

impl Actuators {
    /// Rotor speeds on `yr`; `limits`: the full range with the saturation limits, else a zoom.
    fn rotor_panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        yr: std::ops::Range<f64>,
        limits: bool,
    ) -> DrawResult<DB> {
        let tr = time_range(&self.t);
        let caption = if limits {
            "rotor speeds and their limits"
        } else {
            "rotor speeds, zoomed"
        };
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(70)
            .caption(caption, plot::caption_font())
            .build_cartesian_2d(tr.clone(), yr.clone())?;
        plot::mesh(&mut chart, "time (s)", "rotor speed (rad/s)")?;
        if limits {
            let limit = plot::RED.stroke_width(2);
            let label = format!("limits {:.0} / {:.0} rad/s", self.rotor_min, self.rotor_max);
            plot::dashed_hline(&mut chart, &tr, self.rotor_max, (8, 5), limit, Some(label))?;
            let low = self.rotor_min.max(yr.end * 0.003);
            plot::dashed_hline(&mut chart, &tr, low, (8, 5), limit, None)?;
        }
        let hover = format!("hover {:.0} rad/s", self.rotor_hover);
        let style = plot::DARK.stroke_width(1);
        plot::dashed_hline(
            &mut chart,
            &tr,
            self.rotor_hover,
            (4, 4),
            style,
            Some(hover),
        )?;
        match &self.rotors {
            Some(r) => {
                for i in 0..4 {
                    let c = plot::ROTORS[i];
                    let points = self.t.iter().zip(r).map(|(t, w)| (*t, w[i]));
                    let style = c.stroke_width(if limits { 2 } else { 1 });
                    let label = format!("rotor {}", i + 1);
                    plot::labelled_line(&mut chart, points, style, label, c.stroke_width(2))?;
                }
            }
            None => {
                chart.draw_series(std::iter::once(Text::new(
                    "rotor speeds not carried by this link (see the thrust below)",
                    (
                        tr.start + 0.05 * (tr.end - tr.start),
                        yr.start + 0.3 * (yr.end - yr.start),
                    ),
                    plot::caption_font(),
                )))?;
            }
        }
        if limits {
            plot::legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        }
        Ok(())
    }
}

impl Figure for Actuators {
    fn size(&self) -> (u32, u32) {
        (1200, 900)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let root = root.titled(
            &format!(
                "{}: actuators (command saturated on {:.1} % of control ticks)",
                self.title,
                self.saturated_fraction * 100.0
            ),
            plot::title_font(),
        )?;
        let (upper, lower) = root.split_vertically(560);
        let (full, zoom) = upper.split_vertically(280);
        let tr = time_range(&self.t);

        // Rotor speeds against their limits, then zoomed on what they did.
        self.rotor_panel(&full, 0.0..self.rotor_max * 1.08, true)?;
        let zr = match &self.rotors {
            Some(r) => plot::padded_range(
                r.iter()
                    .flat_map(|w| w.iter().copied())
                    .chain([self.rotor_hover]),
                0.1,
                20.0,
            ),
            None => (self.rotor_hover - 100.0)..(self.rotor_hover + 100.0),
        };
        self.rotor_panel(&zoom, zr, false)?;

        // Collective thrust.
        let hi = self
            .thrust_cmd
            .iter()
            .copied()
            .fold(self.max_thrust, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(&lower)
            .margin(12)
            .x_label_area_size(38)
            .y_label_area_size(70)
            .caption("collective thrust", plot::caption_font())
            .build_cartesian_2d(tr.clone(), 0.0..hi)?;
        plot::mesh(&mut chart, "time (s)", "thrust (N)")?;
        let max = format!("max thrust {:.3} N", self.max_thrust);
        let limit = plot::RED.stroke_width(2);
        plot::dashed_hline(&mut chart, &tr, self.max_thrust, (8, 5), limit, Some(max))?;
        let weight = format!("weight m·g {:.3} N", self.weight);
        let style = plot::GREY.stroke_width(1);
        plot::dashed_hline(&mut chart, &tr, self.weight, (4, 4), style, Some(weight))?;
        let cmd_label = if self.rotors.is_some() {
            "commanded (before clamping)"
        } else {
            "commanded (rotor speeds not on the wire: command vs max thrust)"
        };
        let commanded = self.t.iter().zip(&self.thrust_cmd).map(|(t, f)| (*t, *f));
        let style = plot::BLUE.stroke_width(2);
        plot::labelled_line(&mut chart, commanded, style, cmd_label, style)?;
        if let Some(f) = &self.thrust_rotors {
            let produced = self.t.iter().zip(f).map(|(t, f)| (*t, *f));
            let (style, key) = (plot::ORANGE.stroke_width(1), plot::ORANGE.stroke_width(2));
            let label = "produced by the rotors (k_T Σω²)";
            plot::labelled_line(&mut chart, produced, style, label, key)?;
        }
        plot::legend(&mut chart, SeriesLabelPosition::LowerRight)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Over a link that carries no rotor speeds, the figure says so and still shows the thrust.
    #[test]
    fn actuators_without_rotor_speeds_render() {
        let v = VehicleParams::default();
        let t: Vec<f64> = (0..500).map(|i| i as f64 * 0.01).collect();
        let fig = Actuators {
            title: "no rotors".into(),
            thrust_cmd: t.iter().map(|t| 0.3 + 0.4 * (-t).exp()).collect(),
            t,
            rotors: None,
            thrust_rotors: None,
            rotor_min: v.rotor_speed_min,
            rotor_max: v.rotor_speed_max,
            rotor_hover: v.hover_rotor_speed(),
            max_thrust: v.max_thrust().0,
            weight: v.mass * qp_wire::units::GRAVITY,
            saturated_fraction: 0.1,
        };
        let dir = std::env::var_os("QUADPILOT_KEEP_PLOTS")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(std::env::temp_dir);
        let files = plot::render(&dir, "actuators_no_rotors", &fig).unwrap();
        let svg = std::fs::read_to_string(&files[1]).unwrap();
        assert!(svg.contains("not carried by this link"));
        assert!(svg.contains("rotor speeds not on the wire"));
    }
}
