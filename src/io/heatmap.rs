//! Order-map PNG: a heat map of RMS amplitude (dB) over order × time, with the
//! shaft speed against the same time axis and a colour bar (paper Figure 10); and the
//! frequency × speed map (MATLAB's `rpmfreqmap`), with the characteristic orders' lines.

use std::path::Path;

use plotters::prelude::*;

use super::plot::{Marker, PlotError, ensure_font};
use crate::dsp::ordermap::OrderMap;
use crate::dsp::rpmmap::RpmMap;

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

type Heat<'a> = ChartContext<
    'a,
    BitMapBackend<'a>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The cells of one row from `y0` to `y1`: bins `b_lo..b_hi` of `amplitude` (bin b at
/// b·`resolution`), at most `cols` columns each showing the largest bin it covers, in dB
/// re `ref_db` over `range_db`.
#[allow(clippy::too_many_arguments)]
fn draw_row(
    heat: &mut Heat<'_>,
    amplitude: &[f64],
    resolution: f64,
    (b_lo, b_hi): (usize, usize),
    (y0, y1): (f64, f64),
    cols: usize,
    ref_db: f64,
    range_db: f64,
) -> Result<(), String> {
    let bins = b_hi - b_lo;
    let cols = bins.min(cols).max(1);
    let per = bins as f64 / cols as f64;
    let cells = (0..cols).map(|c| {
        let b0 = b_lo + (c as f64 * per) as usize;
        let b1 = (b_lo + ((c + 1) as f64 * per) as usize).clamp(b0 + 1, b_hi);
        let a = amplitude[b0..b1].iter().copied().fold(0.0f64, f64::max);
        let dbv = 20.0 * a.max(1e-300).log10() - ref_db;
        let x0 = b0 as f64 * resolution;
        let x1 = b1 as f64 * resolution;
        Rectangle::new([(x0, y0), (x1, y1)], colour(1.0 + dbv / range_db).filled())
    });
    heat.draw_series(cells).map_err(|e| e.to_string())?;
    Ok(())
}

/// The bins `lo..hi` of a spectrum of `bins` bins at `resolution` that fall in `range`.
fn bin_span(range: (f64, f64), resolution: f64, bins: usize) -> Option<(usize, usize)> {
    let lo = ((range.0.max(0.0) / resolution).ceil() as usize).min(bins);
    let hi = ((range.1 / resolution).floor() as usize + 1).min(bins);
    (hi > lo + 1).then_some((lo, hi))
}

/// The colour bar: `range_db` below the maximum.
fn colour_bar(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    range_db: f64,
) -> Result<(), String> {
    let mut bar = ChartBuilder::on(area)
        .margin(12)
        .margin_left(10)
        .x_label_area_size(50)
        .y_label_area_size(75)
        .build_cartesian_2d(0.0..1.0, -range_db..0.0)
        .map_err(|e| e.to_string())?;
    bar.configure_mesh()
        .disable_mesh()
        .x_labels(0)
        .y_desc("dB re maximum")
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .draw()
        .map_err(|e| e.to_string())?;
    let steps = 100;
    bar.draw_series((0..steps).map(|i| {
        let a = -range_db + range_db * i as f64 / steps as f64;
        let b = -range_db + range_db * (i + 1) as f64 / steps as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            colour(i as f64 / steps as f64).filled(),
        )
    }))
    .map_err(|e| e.to_string())?;
    Ok(())
}

/// The largest finite amplitude of `rows` over bins `lo..hi`, in dB re 1.
fn peak_db<'a>(rows: impl Iterator<Item = &'a [f64]>, (lo, hi): (usize, usize)) -> Option<f64> {
    let peak = rows
        .flat_map(|r| r[lo..hi].iter().copied())
        .filter(|a| a.is_finite())
        .fold(0.0f64, f64::max);
    (peak > 0.0).then(|| 20.0 * peak.log10())
}

/// Writes the order map over the orders `order_range` with vertical `markers`
/// (characteristic orders). Colours span `range_db` below the map's maximum. The speed
/// panel shows each block's signed mean speed (negative: backwards) and its min–max.
pub fn write_order_map(
    path: &Path,
    map: &OrderMap,
    order_range: (f64, f64),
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
    let span = bin_span(order_range, map.resolution, map.bins()).ok_or_else(|| {
        err(format!(
            "orders {}–{} hold no bins of the map (0 to {})",
            order_range.0,
            order_range.1,
            (map.bins() - 1) as f64 * map.resolution
        ))
    })?;
    let (x0, x1) = (
        span.0 as f64 * map.resolution,
        (span.1 - 1) as f64 * map.resolution,
    );
    let ref_db = peak_db(map.rows.iter().map(|r| r.amplitude_rms.as_slice()), span)
        .ok_or_else(|| err("the order map holds no positive amplitude".into()))?;
    let t0 = map.rows[0].start_time_s;
    let t1 = map
        .rows
        .iter()
        .map(|r| r.end_time_s)
        .fold(f64::NEG_INFINITY, f64::max);
    let (t0, t1) = if t1 > t0 { (t0, t1) } else { (t0, t0 + 1.0) };
    let draw = || -> Result<(), String> {
        let root = BitMapBackend::new(path, (1400, 800)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let root = root
            .titled(title, ("sans-serif", 26))
            .map_err(|e| e.to_string())?;
        let (heat_area, rest) = root.split_horizontally(1000);
        let (speed_area, bar_area) = rest.split_horizontally(260);

        let mut heat = ChartBuilder::on(&heat_area)
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, t0..t1)
            .map_err(|e| e.to_string())?;
        heat.configure_mesh()
            .disable_mesh()
            .x_desc("order [cycles per input revolution]")
            .y_desc("time [s]")
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, row) in map.rows.iter().enumerate() {
            let y0 = row.start_time_s;
            let y1 = map
                .rows
                .get(i + 1)
                .map_or(row.end_time_s, |n| n.start_time_s.min(row.end_time_s));
            draw_row(
                &mut heat,
                &row.amplitude_rms,
                map.resolution,
                span,
                (y0, y1),
                900,
                ref_db,
                range_db,
            )?;
        }
        let white = RGBColor(255, 255, 255);
        for m in markers.iter().filter(|m| m.x >= x0 && m.x <= x1) {
            heat.draw_series(DashedLineSeries::new(
                [(m.x, t0), (m.x, t1)],
                5,
                5,
                ShapeStyle::from(&white).stroke_width(1),
            ))
            .map_err(|e| e.to_string())?;
            heat.draw_series(std::iter::once(Text::new(
                m.label.clone(),
                (m.x, t1),
                ("sans-serif", 13).into_font().color(&white),
            )))
            .map_err(|e| e.to_string())?;
        }

        let signed = |r: &crate::dsp::ordermap::OrderMapRow, v: f64| {
            if r.direction < 0 { -v } else { v }
        };
        let mid = |r: &crate::dsp::ordermap::OrderMapRow| 0.5 * (r.start_time_s + r.end_time_s);
        let speeds: Vec<(f64, f64)> = map
            .rows
            .iter()
            .map(|r| (signed(r, r.speed.mean_hz), mid(r)))
            .filter(|(s, _)| s.is_finite())
            .collect();
        let ends = map
            .rows
            .iter()
            .flat_map(|r| [signed(r, r.speed.min_hz), signed(r, r.speed.max_hz)])
            .filter(|s| s.is_finite());
        let (slo, shi) = ends.fold((0.0f64, 0.0f64), |(lo, hi), s| (lo.min(s), hi.max(s)));
        let pad = 0.1 * (shi - slo).max(1e-3);
        let (slo, shi) = (if slo < 0.0 { slo - pad } else { 0.0 }, shi + pad);
        let mut sp = ChartBuilder::on(&speed_area)
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(10)
            .build_cartesian_2d(slo..shi, t0..t1)
            .map_err(|e| e.to_string())?;
        sp.configure_mesh()
            .x_desc("speed [Hz] (dot: mean, bar: min–max)")
            .y_labels(0)
            .x_labels(5)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 14))
            .light_line_style(WHITE)
            .draw()
            .map_err(|e| e.to_string())?;
        for r in &map.rows {
            sp.draw_series(std::iter::once(PathElement::new(
                vec![
                    (signed(r, r.speed.min_hz), mid(r)),
                    (signed(r, r.speed.max_hz), mid(r)),
                ],
                ShapeStyle::from(&RGBColor(150, 150, 150)).stroke_width(3),
            )))
            .map_err(|e| e.to_string())?;
        }
        let red = RGBColor(214, 39, 40);
        sp.draw_series(LineSeries::new(
            speeds.clone(),
            ShapeStyle::from(&red).stroke_width(2),
        ))
        .map_err(|e| e.to_string())?;
        // A dot per block: one block still shows its speed.
        sp.draw_series(speeds.iter().map(|&p| Circle::new(p, 3, red.filled())))
            .map_err(|e| e.to_string())?;
        colour_bar(&bar_area, range_db)?;
        root.present().map_err(|e| e.to_string())?;
        Ok(())
    };
    draw().map_err(err)
}

/// Writes the frequency × speed map over `freq_range` [Hz], with the line f = o × |speed|
/// of each of `orders` (characteristic orders, labelled at the top). Colours span
/// `range_db` below the map's maximum; a speed band without frames stays white.
pub fn write_rpm_map(
    path: &Path,
    map: &RpmMap,
    freq_range: (f64, f64),
    orders: &[Marker],
    title: &str,
    range_db: f64,
) -> Result<(), PlotError> {
    ensure_font();
    let err = |m: String| PlotError {
        path: path.to_owned(),
        message: m,
    };
    let bins = map.bins();
    if bins == 0 {
        return Err(err("the frequency × speed map is empty".into()));
    }
    let span = bin_span(freq_range, map.resolution_hz, bins).ok_or_else(|| {
        err(format!(
            "{}–{} Hz holds no bins of the map (0 to {} Hz)",
            freq_range.0,
            freq_range.1,
            (bins - 1) as f64 * map.resolution_hz
        ))
    })?;
    let (x0, x1) = (
        span.0 as f64 * map.resolution_hz,
        (span.1 - 1) as f64 * map.resolution_hz,
    );
    let ref_db = peak_db(
        map.rows.iter().filter_map(|r| r.amplitude_rms.as_deref()),
        span,
    )
    .ok_or_else(|| err("the frequency × speed map holds no positive amplitude".into()))?;
    let y0 = map.rows.first().map_or(0.0, |r| r.speed_lo_hz);
    let y1 = map.rows.last().map_or(1.0, |r| r.speed_hi_hz);
    let (y0, y1) = if y1 > y0 {
        (y0, y1)
    } else {
        (y0 - 0.05 * y0.abs().max(0.1), y0 + 0.05 * y0.abs().max(0.1))
    };
    let draw = || -> Result<(), String> {
        let root = BitMapBackend::new(path, (1300, 800)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let root = root
            .titled(title, ("sans-serif", 26))
            .map_err(|e| e.to_string())?;
        let (heat_area, bar_area) = root.split_horizontally(1130);
        let mut heat = ChartBuilder::on(&heat_area)
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?;
        heat.configure_mesh()
            .disable_mesh()
            .x_desc("frequency [Hz]")
            .y_desc("input-shaft speed [Hz] (× 60: rpm)")
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| e.to_string())?;
        for r in &map.rows {
            if let Some(a) = &r.amplitude_rms {
                let band = if r.speed_hi_hz > r.speed_lo_hz {
                    (r.speed_lo_hz, r.speed_hi_hz)
                } else {
                    (y0, y1)
                };
                draw_row(
                    &mut heat,
                    a,
                    map.resolution_hz,
                    span,
                    band,
                    1000,
                    ref_db,
                    range_db,
                )?;
            }
        }
        let white = RGBColor(255, 255, 255);
        let mut placed: Vec<(f64, f64)> = Vec::new();
        for m in orders {
            // f = o·|v| over the speed axis (a V where it crosses 0).
            let mut pts = vec![(m.x * y0.abs(), y0)];
            if y0 < 0.0 && y1 > 0.0 {
                pts.push((0.0, 0.0));
            }
            pts.push((m.x * y1.abs(), y1));
            heat.draw_series(DashedLineSeries::new(
                pts,
                5,
                5,
                ShapeStyle::from(&white).stroke_width(1),
            ))
            .map_err(|e| e.to_string())?;
            // The label at the top end, skipped where it would sit on another one.
            let at = m.x * y1.abs();
            let w = 7.0 * m.label.chars().count() as f64 * (x1 - x0) / 1000.0;
            if at >= x0 && at + w <= x1 && placed.iter().all(|&(a, b)| at > b || at + w < a) {
                placed.push((at, at + w));
                heat.draw_series(std::iter::once(Text::new(
                    m.label.clone(),
                    (at, y1),
                    ("sans-serif", 13).into_font().color(&white),
                )))
                .map_err(|e| e.to_string())?;
            }
        }
        colour_bar(&bar_area, range_db)?;
        root.present().map_err(|e| e.to_string())?;
        Ok(())
    };
    draw().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dsp::ordermap::OrderMapRow;
    use crate::dsp::rpmmap::RpmRow;
    use crate::dsp::tracker::SpeedStats;

    fn row(t: f64, dir: i8) -> OrderMapRow {
        OrderMapRow {
            start_time_s: t,
            end_time_s: t + 1.0,
            speed: SpeedStats {
                mean_hz: 4.0,
                min_hz: 3.5,
                max_hz: 4.5,
            },
            direction: dir,
            amplitude_rms: (0..200).map(|b| 1.0 + f64::from(b % 7)).collect(),
        }
    }

    #[test]
    fn order_map_takes_a_range_and_signed_speeds() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.png");
        let map = OrderMap {
            resolution: 0.5,
            rows: vec![row(0.0, 1), row(1.0, -1)],
        };
        let m = [Marker {
            x: 30.0,
            label: "disc".into(),
        }];
        write_order_map(&p, &map, (10.0, 60.0), &m, "t", 60.0).unwrap();
        assert_eq!(&std::fs::read(&p).unwrap()[1..4], b"PNG");
        // One block still draws.
        let one = OrderMap {
            resolution: 0.5,
            rows: vec![row(0.0, 1)],
        };
        write_order_map(&p, &one, (0.0, 100.0), &m, "t", 60.0).unwrap();
        let e = write_order_map(&p, &map, (500.0, 600.0), &m, "t", 60.0).unwrap_err();
        assert!(e.to_string().contains("hold no bins"), "{e}");
    }

    #[test]
    fn rpm_map_draws_bands_and_order_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.png");
        let map = RpmMap {
            resolution_hz: 2.0,
            rows: vec![
                RpmRow {
                    speed_lo_hz: -3.0,
                    speed_hi_hz: 0.0,
                    frames: 2,
                    amplitude_rms: Some(vec![1.0; 300]),
                },
                RpmRow {
                    speed_lo_hz: 0.0,
                    speed_hi_hz: 3.0,
                    frames: 0,
                    amplitude_rms: None,
                },
            ],
        };
        let m = [Marker {
            x: 60.0,
            label: "mesh_1".into(),
        }];
        write_rpm_map(&p, &map, (0.0, 400.0), &m, "t", 60.0).unwrap();
        assert_eq!(&std::fs::read(&p).unwrap()[1..4], b"PNG");
        let e = write_rpm_map(&p, &map, (900.0, 1000.0), &m, "t", 60.0).unwrap_err();
        assert!(e.to_string().contains("no bins"), "{e}");
    }
}
