//! PNG charts: several series against one x axis, with labelled markers.
//!
//! The font is embedded (DejaVu Sans, see `assets/fonts/`), so plots render the
//! same on a bare server as on a desktop.

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::{Path, PathBuf};
use std::sync::Once;

use crate::error::{Classify, ExitCode};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the embedded font under the family name `sans-serif` (once per process).
pub fn ensure_font() {
    REGISTER.call_once(|| {
        for style in [
            FontStyle::Normal,
            FontStyle::Bold,
            FontStyle::Italic,
            FontStyle::Oblique,
        ] {
            // The font is ours and known good; a failure would only lose text.
            let _ = register_font("sans-serif", style, FONT);
        }
    });
}

/// A failure to draw or write a PNG.
#[derive(Debug, thiserror::Error)]
#[error("{path}: cannot write the plot: {message}")]
pub struct PlotError {
    pub path: PathBuf,
    pub message: String,
}

impl Classify for PlotError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::Runtime
    }
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeriesStyle {
    /// A polyline through the points.
    Line,
    /// Vertical stems from the x axis (spectra of discrete lines).
    Stems,
    /// Polyline with a dot on every point (few points, e.g. per pin).
    LinePoints,
}

/// One series of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub style: SeriesStyle,
}

/// A vertical marker with a label (e.g. a characteristic order).
#[derive(Debug, Clone)]
pub struct Marker {
    pub x: f64,
    pub label: String,
}

/// A chart: title, axis labels (with units), series and markers.
#[derive(Debug, Clone)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub markers: Vec<Marker>,
    /// Logarithmic y axis (values ≤ 0 are clipped to the smallest positive value).
    pub y_log: bool,
    /// The y values are levels in dB: a linear axis whose stems rise from the bottom.
    pub y_db: bool,
    /// Optional fixed x range; by default the range of the data.
    pub x_range: Option<(f64, f64)>,
    pub size: (u32, u32),
}

impl Chart {
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            markers: Vec::new(),
            y_log: false,
            y_db: false,
            x_range: None,
            size: (1200, 700),
        }
    }

    pub fn series(
        mut self,
        label: impl Into<String>,
        x: Vec<f64>,
        y: Vec<f64>,
        style: SeriesStyle,
    ) -> Self {
        self.series.push(Series {
            label: label.into(),
            x,
            y,
            style,
        });
        self
    }
}

/// Distinct colours for up to eight series (then they repeat).
pub fn palette(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    C[i % C.len()]
}

fn finite_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo <= hi).then_some((lo, hi))
}

fn widen((lo, hi): (f64, f64)) -> (f64, f64) {
    if hi > lo {
        (lo, hi)
    } else {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        (lo - d, hi + d)
    }
}

/// Rows of marker labels at most: a label that finds no free row keeps its line only.
const MAX_LABEL_ROWS: usize = 6;

/// Stacks labels so that none overlaps another: `spans` are each label's pixel extent
/// (left, right); each gets the first row (0 at the top) where it stays `gap` pixels
/// clear of the labels already placed there, or `None` when all `max_rows` are taken.
fn label_rows(spans: &[(i32, i32)], gap: i32, max_rows: usize) -> Vec<Option<usize>> {
    let mut order: Vec<usize> = (0..spans.len()).collect();
    order.sort_by_key(|&i| spans[i].0);
    // The right edge of the last label placed in each row.
    let mut right: Vec<i32> = Vec::new();
    let mut rows = vec![None; spans.len()];
    for i in order {
        let (l, r) = spans[i];
        match right.iter().position(|&e| l >= e + gap) {
            Some(k) => {
                right[k] = r;
                rows[i] = Some(k);
            }
            None if right.len() < max_rows => {
                right.push(r);
                rows[i] = Some(right.len() - 1);
            }
            None => {}
        }
    }
    rows
}

/// Draws `chart` into a PNG at `path`.
pub fn write_chart(path: &Path, chart: &Chart) -> Result<(), PlotError> {
    ensure_font();
    let err = |m: String| PlotError {
        path: path.to_owned(),
        message: m,
    };
    let root = BitMapBackend::new(path, chart.size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    draw_panel(&root, chart, PanelStyle::SINGLE).map_err(err)?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

type Ctx<'a, Y> =
    ChartContext<'a, BitMapBackend<'a>, Cartesian2d<plotters::coord::types::RangedCoordf64, Y>>;

fn draw_body<'a, Y>(
    ctx: &mut Ctx<'a, Y>,
    chart: &Chart,
    y_lo: f64,
    y_hi: f64,
    baseline: f64,
) -> Result<(), Box<dyn std::error::Error + 'a>>
where
    Y: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let log_label = |v: &f64| format!("{v:.0e}");
    let mut mesh = ctx.configure_mesh();
    if chart.y_log {
        // plotters prints log ticks as 9.99999999e-5; one significant digit reads better.
        mesh.y_label_formatter(&log_label);
    }
    mesh.x_desc(chart.x_label.as_str())
        .y_desc(chart.y_label.as_str())
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    let grey = RGBColor(120, 120, 120);
    let font = ("sans-serif", 14).into_font().color(&grey);
    let in_x = |x: f64| {
        let (lo, hi) = (ctx.x_range().start, ctx.x_range().end);
        x >= lo && x <= hi
    };
    let shown: Vec<&Marker> = chart.markers.iter().filter(|m| in_x(m.x)).collect();
    let spans: Vec<(i32, i32)> = shown
        .iter()
        .map(|m| {
            let x = ctx.backend_coord(&(m.x, y_hi)).0;
            let w = ctx
                .plotting_area()
                .estimate_text_size(&m.label, &font)
                .map_or(8 * m.label.chars().count() as i32, |(w, _)| w as i32);
            (x + 2, x + 2 + w)
        })
        .collect();
    let rows = label_rows(&spans, 6, MAX_LABEL_ROWS);
    for (m, row) in shown.iter().zip(rows) {
        ctx.draw_series(DashedLineSeries::new(
            [(m.x, y_lo), (m.x, y_hi)],
            6,
            4,
            ShapeStyle::from(&grey).stroke_width(1),
        ))?;
        if let (Some(row), false) = (row, m.label.is_empty()) {
            ctx.draw_series(std::iter::once(
                EmptyElement::at((m.x, y_hi))
                    + Text::new(m.label.clone(), (2, 2 + 16 * row as i32), font.clone()),
            ))?;
        }
    }
    for (k, s) in chart.series.iter().enumerate() {
        let c = palette(k);
        let pts =
            s.x.iter()
                .copied()
                .zip(s.y.iter().copied())
                .filter(|(x, y)| x.is_finite() && y.is_finite());
        let anno = match s.style {
            SeriesStyle::Line => {
                ctx.draw_series(LineSeries::new(pts, ShapeStyle::from(&c).stroke_width(2)))?
            }
            SeriesStyle::LinePoints => {
                let pts: Vec<_> = pts.collect();
                ctx.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
                ctx.draw_series(LineSeries::new(pts, ShapeStyle::from(&c).stroke_width(2)))?
            }
            SeriesStyle::Stems => ctx.draw_series(pts.map(|(x, y)| {
                PathElement::new(
                    vec![(x, baseline.max(y_lo)), (x, y.max(y_lo))],
                    ShapeStyle::from(&c).stroke_width(1),
                )
            }))?,
        };
        if !s.label.is_empty() {
            anno.label(s.label.clone()).legend(move |(x, y)| {
                PathElement::new(
                    vec![(x, y), (x + 20, y)],
                    ShapeStyle::from(&c).stroke_width(3),
                )
            });
        }
    }
    if chart.series.iter().any(|s| !s.label.is_empty()) {
        ctx.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 16))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let x: Vec<f64> = (0..100).map(f64::from).collect();
        let y: Vec<f64> = x.iter().map(|v| (v / 10.0).sin()).collect();
        let mut chart = Chart::new("Test", "x [s]", "y [m]").series(
            "sin",
            x.clone(),
            y.clone(),
            SeriesStyle::Line,
        );
        chart.markers.push(Marker {
            x: 50.0,
            label: "half".into(),
        });
        write_chart(&path, &chart).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let log = Chart {
            y_log: true,
            ..chart.clone()
        }
        .series(
            "abs",
            x,
            y.iter().map(|v| v.abs() + 1e-3).collect(),
            SeriesStyle::Stems,
        );
        write_chart(&path, &log).unwrap();
    }

    #[test]
    fn labels_never_overlap() {
        // Five labels 30 px wide, 10 px apart: the second row takes every other one.
        let spans: Vec<(i32, i32)> = (0..5).map(|i| (10 * i, 10 * i + 30)).collect();
        let rows = label_rows(&spans, 4, 6);
        for (i, a) in spans.iter().enumerate() {
            for (j, b) in spans.iter().enumerate().skip(i + 1) {
                if rows[i] == rows[j] {
                    assert!(a.1 + 4 <= b.0 || b.1 + 4 <= a.0, "{i} and {j} overlap");
                }
            }
        }
        assert_eq!(rows[0], Some(0));
        assert_eq!(rows[1], Some(1));
        // With one row only, the overlapping ones get none.
        let one = label_rows(&spans, 4, 1);
        assert_eq!(one, vec![Some(0), None, None, None, Some(0)]);
    }

    #[test]
    fn empty_chart_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_chart(&dir.path().join("e.png"), &Chart::new("t", "x", "y")).unwrap_err();
        assert!(e.to_string().contains("no finite data"));
    }
}

/// Draws several charts stacked vertically in one PNG at `path`, under one `title`
/// (each chart keeps its own title, axis labels and legend). `size` is the whole
/// image in pixels. Each panel is drawn as by [`write_chart`].
pub fn write_panels(
    path: &Path,
    title: &str,
    panels: &[Chart],
    size: (u32, u32),
) -> Result<(), PlotError> {
    ensure_font();
    let err = |m: String| PlotError {
        path: path.to_owned(),
        message: m,
    };
    if panels.is_empty() {
        return Err(err("no panels to plot".into()));
    }
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let body = root
        .titled(title, ("sans-serif", 28))
        .map_err(|e| err(e.to_string()))?;
    let areas = body.split_evenly((panels.len(), 1));
    for (area, chart) in areas.iter().zip(panels) {
        draw_panel(area, chart, PanelStyle::STACKED)
            .map_err(|m| format!("panel `{}`: {m}", chart.title))
            .map_err(err)?;
    }
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// Caption size and margin of a chart: larger alone on a page, smaller when stacked.
#[derive(Clone, Copy)]
struct PanelStyle {
    caption: u32,
    margin: u32,
}

impl PanelStyle {
    const SINGLE: Self = Self {
        caption: 26,
        margin: 16,
    };
    const STACKED: Self = Self {
        caption: 22,
        margin: 14,
    };
}

/// Draws one chart into `area`: ranges from the data (log or linear y), axes, series.
fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    chart: &Chart,
    style: PanelStyle,
) -> Result<(), String> {
    let x_range = chart
        .x_range
        .or_else(|| finite_range(chart.series.iter().flat_map(|s| s.x.iter().copied())))
        .map(widen)
        .ok_or_else(|| "no finite data to plot".to_owned())?;
    let in_x = |x: f64| x >= x_range.0 && x <= x_range.1;
    let ys = chart.series.iter().flat_map(|s| {
        s.x.iter()
            .zip(&s.y)
            .filter(|(x, _)| in_x(**x))
            .map(|(_, y)| *y)
    });
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&chart.title, ("sans-serif", style.caption))
        .margin(style.margin)
        .x_label_area_size(50)
        .y_label_area_size(90);
    if chart.y_log {
        let (lo, hi) = finite_range(ys.filter(|y| *y > 0.0))
            .ok_or_else(|| "no positive data for a log axis".to_owned())?;
        let (lo, hi) = (lo * 0.5, hi * 2.0);
        let mut ctx = builder
            .build_cartesian_2d(x_range.0..x_range.1, (lo..hi).log_scale())
            .map_err(|e| e.to_string())?;
        draw_body(&mut ctx, chart, lo, hi, lo).map_err(|e| e.to_string())?;
    } else {
        let (lo, hi) = widen(finite_range(ys).ok_or_else(|| "no finite data to plot".to_owned())?);
        let pad = 0.06 * (hi - lo);
        let lo = if lo >= 0.0 && !chart.y_db {
            0.0
        } else {
            lo - pad
        };
        let hi = hi + pad;
        let mut ctx = builder
            .build_cartesian_2d(x_range.0..x_range.1, lo..hi)
            .map_err(|e| e.to_string())?;
        let base = if chart.y_db { lo } else { 0.0f64.clamp(lo, hi) };
        draw_body(&mut ctx, chart, lo, hi, base).map_err(|e| e.to_string())?;
    }
    Ok(())
}

#[cfg(test)]
mod panel_tests {
    use super::*;

    #[test]
    fn writes_a_two_panel_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        let x: Vec<f64> = (0..12).map(f64::from).collect();
        let top = Chart::new("top", "x [deg]", "F [N]").series(
            "a",
            x.clone(),
            x.iter().map(|v| v * v).collect(),
            SeriesStyle::LinePoints,
        );
        let bottom = Chart::new("bottom", "index", "F [N]").series(
            "b",
            x.clone(),
            x.iter().map(|v| -v).collect(),
            SeriesStyle::Stems,
        );
        write_panels(&path, "Two panels", &[top.clone(), bottom], (800, 900)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let e = write_panels(&path, "none", &[], (800, 900)).unwrap_err();
        assert!(e.to_string().contains("no panels"));
        let empty = Chart::new("empty", "x", "y");
        let e = write_panels(&path, "t", &[top, empty], (800, 900)).unwrap_err();
        assert!(e.to_string().contains("panel `empty`"), "{e}");
    }
}
