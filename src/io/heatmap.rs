//! Order-map PNG: a heat map of RMS amplitude (dB) over order × time, with the
//! shaft speed against the same time axis and a colour bar (paper Figure 10).

use std::path::Path;

use plotters::prelude::*;

use super::plot::{Marker, PlotError, ensure_font};
use crate::dsp::ordermap::OrderMap;

/// A perceptually ordered colour scale (dark blue → green → yellow), t in [0, 1].
fn colour(t: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |u: f64, v: f64| (u + (v - u) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Writes the order map up to `max_order` with vertical `markers` (characteristic
/// orders). Colours span `range_db` below the map's maximum.
pub fn write_order_map(
    path: &Path,
    map: &OrderMap,
    max_order: f64,
    markers: &[Marker],
    title: &str,
    range_db: f64,
) -> Result<(), PlotError> {
    ensure_font();
    let err = |m: String| PlotError {
        path: path.to_owned(),
        message: m,
    };
    if map.rows.is_empty() || map.bins() == 0 {
        return Err(err("the order map is empty".into()));
    }
    let bins = ((max_order / map.resolution).floor() as usize + 1).min(map.bins());
    let max_order = (bins - 1) as f64 * map.resolution;
    let peak = map
        .rows
        .iter()
        .flat_map(|r| r.amplitude_rms[..bins].iter().copied())
        .filter(|a| a.is_finite())
        .fold(0.0f64, f64::max);
    if peak <= 0.0 {
        return Err(err("the order map holds no positive amplitude".into()));
    }
    let ref_db = 20.0 * peak.log10();
    let t0 = map.rows[0].start_time_s;
    let t1 = map
        .rows
        .iter()
        .map(|r| r.end_time_s)
        .fold(f64::NEG_INFINITY, f64::max);
    let (t0, t1) = if t1 > t0 { (t0, t1) } else { (t0, t0 + 1.0) };
    let root = BitMapBackend::new(path, (1400, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| err(e.to_string()))?;
    let (heat_area, rest) = root.split_horizontally(1000);
    let (speed_area, bar_area) = rest.split_horizontally(260);

    let mut heat = ChartBuilder::on(&heat_area)
        .margin(12)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..max_order, t0..t1)
        .map_err(|e| err(e.to_string()))?;
    heat.configure_mesh()
        .disable_mesh()
        .x_desc("order [cycles per input revolution]")
        .y_desc("time [s]")
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    // At most ~900 columns: each shows the largest bin it covers.
    let cols = bins.min(900);
    let per = bins as f64 / cols as f64;
    for (i, row) in map.rows.iter().enumerate() {
        let y0 = row.start_time_s;
        let y1 = map
            .rows
            .get(i + 1)
            .map_or(row.end_time_s, |n| n.start_time_s.min(row.end_time_s));
        let cells = (0..cols).map(|c| {
            let b0 = (c as f64 * per) as usize;
            let b1 = (((c + 1) as f64 * per) as usize).clamp(b0 + 1, bins);
            let a = row.amplitude_rms[b0..b1]
                .iter()
                .copied()
                .fold(0.0f64, f64::max);
            let dbv = 20.0 * a.max(1e-300).log10() - ref_db;
            let x0 = b0 as f64 * map.resolution;
            let x1 = b1 as f64 * map.resolution;
            Rectangle::new([(x0, y0), (x1, y1)], colour(1.0 + dbv / range_db).filled())
        });
        heat.draw_series(cells).map_err(|e| err(e.to_string()))?;
    }
    for m in markers.iter().filter(|m| m.x <= max_order) {
        let white = RGBColor(255, 255, 255);
        heat.draw_series(DashedLineSeries::new(
            [(m.x, t0), (m.x, t1)],
            5,
            5,
            ShapeStyle::from(&white).stroke_width(1),
        ))
        .map_err(|e| err(e.to_string()))?;
        heat.draw_series(std::iter::once(Text::new(
            m.label.clone(),
            (m.x, t1),
            ("sans-serif", 13).into_font().color(&white),
        )))
        .map_err(|e| err(e.to_string()))?;
    }

    let speeds: Vec<(f64, f64)> = map
        .rows
        .iter()
        .map(|r| (r.speed.mean_hz, 0.5 * (r.start_time_s + r.end_time_s)))
        .filter(|(s, _)| s.is_finite())
        .collect();
    let smax = map
        .rows
        .iter()
        .map(|r| r.speed.max_hz)
        .filter(|s| s.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-3)
        * 1.1;
    let mut sp = ChartBuilder::on(&speed_area)
        .margin(12)
        .x_label_area_size(50)
        .y_label_area_size(10)
        .build_cartesian_2d(0.0..smax, t0..t1)
        .map_err(|e| err(e.to_string()))?;
    sp.configure_mesh()
        .x_desc("speed [Hz] (line: mean, bar: min–max)")
        .y_labels(0)
        .x_labels(5)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(WHITE)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    for r in &map.rows {
        sp.draw_series(std::iter::once(PathElement::new(
            vec![
                (r.speed.min_hz, 0.5 * (r.start_time_s + r.end_time_s)),
                (r.speed.max_hz, 0.5 * (r.start_time_s + r.end_time_s)),
            ],
            ShapeStyle::from(&RGBColor(150, 150, 150)).stroke_width(3),
        )))
        .map_err(|e| err(e.to_string()))?;
    }
    sp.draw_series(LineSeries::new(
        speeds,
        ShapeStyle::from(&RGBColor(214, 39, 40)).stroke_width(2),
    ))
    .map_err(|e| err(e.to_string()))?;

    let mut bar = ChartBuilder::on(&bar_area)
        .margin(12)
        .margin_left(10)
        .x_label_area_size(50)
        .y_label_area_size(75)
        .build_cartesian_2d(0.0..1.0, -range_db..0.0)
        .map_err(|e| err(e.to_string()))?;
    bar.configure_mesh()
        .disable_mesh()
        .x_labels(0)
        .y_desc("dB re maximum")
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|e| err(e.to_string()))?;
    let steps = 100;
    bar.draw_series((0..steps).map(|i| {
        let a = -range_db + range_db * i as f64 / steps as f64;
        let b = -range_db + range_db * (i + 1) as f64 / steps as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            colour(i as f64 / steps as f64).filled(),
        )
    }))
    .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}
