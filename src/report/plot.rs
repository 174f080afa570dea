//! What every figure shares: the embedded font, the palette, and rendering one drawing to both
//! PNG (for a quick look) and SVG (for papers and zooming).
//!
//! Figures implement [`Figure`] once, generically over the plotters backend, and [`render`]
//! draws them twice. The font is DejaVu Sans, compiled in, so pictures look the same on every
//! machine and need no system font library.

use anyhow::anyhow;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Once;

/// The font family name every figure uses (registered by [`init_fonts`]).
pub const FONT: &str = "sans-serif";

/// Register the embedded DejaVu Sans as `sans-serif` (idempotent).
pub fn init_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let faces: [(FontStyle, &'static [u8]); 3] = [
            (FontStyle::Normal, dejavu::sans::regular()),
            (FontStyle::Bold, dejavu::sans::bold()),
            (FontStyle::Oblique, dejavu::sans::oblique()),
        ];
        for (style, bytes) in faces {
            if plotters::style::register_font(FONT, style, bytes).is_err() {
                tracing::warn!("the embedded plot font did not load; plots may lack text");
            }
        }
    });
}

/// Result of drawing on backend `DB`.
pub type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// A picture that can be drawn on any plotters backend.
pub trait Figure {
    /// Size in pixels (the SVG uses the same user units).
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB>;
}

/// Draw `fig` into `dir/stem.png` and `dir/stem.svg`; returns both paths.
pub fn render(dir: &Path, stem: &str, fig: &impl Figure) -> anyhow::Result<Vec<PathBuf>> {
    let png = dir.join(format!("{stem}.png"));
    let svg = dir.join(format!("{stem}.svg"));
    render_png(&png, fig)?;
    render_svg(&svg, fig)?;
    Ok(vec![png, svg])
}

/// Draw `fig` as a PNG at `path` (best zlib compression with adaptive filters: plots are mostly
/// flat colour, so this keeps them small enough to commit).
pub fn render_png(path: &Path, fig: &impl Figure) -> anyhow::Result<()> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    init_fonts();
    let (w, h) = fig.size();
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        fig.draw(&root)
            .and_then(|_| root.present())
            .map_err(|e| anyhow!("drawing {}: {e}", path.display()))?;
    }
    let file = std::fs::File::create(path)
        .map_err(|e| anyhow!("cannot create {}: {e}", path.display()))?;
    PngEncoder::new_with_quality(
        std::io::BufWriter::new(file),
        CompressionType::Best,
        FilterType::Adaptive,
    )
    .write_image(&buf, w, h, image::ColorType::Rgb8)
    .map_err(|e| anyhow!("writing {}: {e}", path.display()))
}

/// Draw `fig` as an SVG at `path`.
pub fn render_svg(path: &Path, fig: &impl Figure) -> anyhow::Result<()> {
    init_fonts();
    let root = SVGBackend::new(path, fig.size()).into_drawing_area();
    fig.draw(&root)
        .and_then(|_| root.present())
        .map_err(|e| anyhow!("drawing {}: {e}", path.display()))
}

// ---------------------------------------------------------------------------------------------
// Palette (colour-blind-safe "tableau" hues) and styles
// ---------------------------------------------------------------------------------------------

pub const BLUE: RGBColor = RGBColor(31, 119, 180);
pub const ORANGE: RGBColor = RGBColor(255, 127, 14);
pub const GREEN: RGBColor = RGBColor(44, 160, 44);
pub const RED: RGBColor = RGBColor(214, 39, 40);
pub const PURPLE: RGBColor = RGBColor(148, 103, 189);
pub const GREY: RGBColor = RGBColor(127, 127, 127);
pub const DARK: RGBColor = RGBColor(40, 40, 40);
/// The four rotors.
pub const ROTORS: [RGBColor; 4] = [BLUE, ORANGE, GREEN, PURPLE];

/// Flown path.
pub const FLOWN: RGBColor = RED;
/// Reference trajectory.
pub const REFERENCE: RGBColor = BLUE;
/// A* path.
pub const ASTAR: RGBColor = GREY;

pub fn title_font() -> TextStyle<'static> {
    (FONT, 22).into_font().style(FontStyle::Bold).color(&DARK)
}

pub fn caption_font() -> TextStyle<'static> {
    (FONT, 17).into_font().color(&DARK)
}

pub fn label_font() -> TextStyle<'static> {
    (FONT, 14).into_font().color(&DARK)
}

pub fn small_font() -> TextStyle<'static> {
    (FONT, 13).into_font().color(&DARK)
}

/// A time-series style chart (both axes f64).
pub type Chart2d<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draw `chart`'s grid in the house style: axis descriptions, tick labels with as many
/// decimals as the ranges need ([`tick_format`]), a faint light grid.
pub fn mesh<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    x_desc: &str,
    y_desc: &str,
) -> DrawResult<DB> {
    let (xf, yf) = (tick_format(&chart.x_range()), tick_format(&chart.y_range()));
    chart
        .configure_mesh()
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(label_font())
        .axis_desc_style(label_font())
        .light_line_style(GREY.mix(0.08))
        .max_light_lines(2)
        .draw()
}

/// Draw `chart`'s legend box in the house style at `pos`.
pub fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
) -> DrawResult<DB> {
    chart
        .configure_series_labels()
        .label_font(small_font())
        .background_style(WHITE.mix(0.85))
        .border_style(GREY)
        .position(pos)
        .draw()
}

/// A legend entry's sample: a short line in `style`.
pub fn legend_line(style: ShapeStyle) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> + 'static {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style)
}

/// Draw `points` as a line in `style`, with a legend entry `label` whose sample is drawn in
/// `key` (often the same style; thin lines get a bolder sample so the legend reads).
pub fn labelled_line<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    points: impl IntoIterator<Item = (f64, f64)>,
    style: ShapeStyle,
    label: impl Into<String>,
    key: ShapeStyle,
) -> DrawResult<DB> {
    chart
        .draw_series(LineSeries::new(points, style))?
        .label(label)
        .legend(legend_line(key));
    Ok(())
}

/// A dashed horizontal line at `y` across `x` (a limit, a hover value): `dash` pixels on,
/// `gap` off; with a `label`, a legend entry in the same style.
pub fn dashed_hline<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    x: &Range<f64>,
    y: f64,
    (dash, gap): (i32, i32),
    style: ShapeStyle,
    label: Option<String>,
) -> DrawResult<DB> {
    let series = chart.draw_series(DashedLineSeries::new(
        [(x.start, y), (x.end, y)],
        dash,
        gap,
        style,
    ))?;
    if let Some(label) = label {
        series.label(label).legend(legend_line(style));
    }
    Ok(())
}

/// A dashed vertical marker at `x` from `y.start` to `y.end`.
pub fn dashed_vline<DB: DrawingBackend>(
    chart: &mut Chart2d<'_, DB>,
    x: f64,
    y: &Range<f64>,
    color: RGBColor,
) -> DrawResult<DB> {
    chart.draw_series(DashedLineSeries::new(
        [(x, y.start), (x, y.end)],
        5,
        4,
        color.stroke_width(1),
    ))?;
    Ok(())
}

/// A legend entry's sample: a marker.
pub fn legend_dot(color: RGBColor) -> impl Fn((i32, i32)) -> Circle<(i32, i32), i32> + 'static {
    move |(x, y)| Circle::new((x + 11, y), 4, color.filled())
}

/// The range of `values` padded by `pad` of its span (and at least `min_span` wide).
pub fn padded_range(values: impl IntoIterator<Item = f64>, pad: f64, min_span: f64) -> Range<f64> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.into_iter().filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let span = (hi - lo).max(min_span);
    let mid = 0.5 * (lo + hi);
    let half = 0.5 * span * (1.0 + 2.0 * pad);
    (mid - half)..(mid + half)
}

/// Colour from a mission's `[r, g, b]` (0–1) scaled by `shade` (0–1).
pub fn shaded(rgb: [f64; 3], shade: f64) -> RGBColor {
    let c = |v: f64| ((v * shade).clamp(0.0, 1.0) * 255.0).round() as u8;
    RGBColor(c(rgb[0]), c(rgb[1]), c(rgb[2]))
}

/// Keep at most `max` points of a long series (evenly strided, the last point kept).
pub fn decimate<T: Copy>(points: &[T], max: usize) -> Vec<T> {
    if points.len() <= max || max < 2 {
        return points.to_vec();
    }
    let stride = points.len().div_ceil(max);
    let mut out: Vec<T> = points.iter().step_by(stride).copied().collect();
    if let Some(last) = points.last() {
        out.push(*last);
    }
    out
}

/// Tick-label text for an axis spanning `range`: as many decimals as the tick spacing needs,
/// and never "-0".
pub fn tick_format(range: &Range<f64>) -> impl Fn(&f64) -> String + 'static {
    let span = (range.end - range.start).abs().max(1e-12);
    let step = span / 8.0;
    let decimals = (-step.log10().floor()).clamp(0.0, 6.0) as usize;
    move |v: &f64| {
        let s = format!("{:.*}", decimals, v);
        if s.trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            s.trim_start_matches('-').to_string()
        } else {
            s
        }
    }
}
