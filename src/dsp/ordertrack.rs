//! Order tracks: the amplitude of chosen orders against time and speed (what MATLAB's
//! `ordertrack` shows), for any motion, reversals and dwells included.
//!
//! Each order o is demodulated sample by sample against the shaft angle θ:
//! z_i = x_i · e^{−i·o·θ_i}. A frame spans `revs_per_frame` revolutions of the
//! *distance the shaft travels*, s = ∫|dθ|/2π (so a frame covers the same angle whatever
//! the speed, a dwell adds nothing and a reversal does not break it), and its amplitude is
//! the Fourier coefficient of x over that stretch of angle, Hann-weighted in distance:
//!
//! c_o = Σ w_i z_i / Σ w_i,   w_i = hann((s_i − s₀)/L) · |dθ|_i,   RMS = √2 · |c_o|.
//!
//! A sinusoid a·cos(o·θ + φ) reads a/√2 exactly (its conjugate term, at −2o, falls in the
//! window's far side lobes). No resampling is needed: each order's coefficient is
//! evaluated directly at the samples' own angles, so nothing aliases in angle; what the
//! *time* sampling cannot hold (o × |speed| ≥ 0.45·fs anywhere in a frame) is not
//! reported (`NaN`). Two orders closer than 2/L (the Hann main lobe) are not separated.
//!
//! Frames hop by half their length. The frame's time is its weighted mean time, its speed
//! the distance-weighted mean of the signed speed (negative: the shaft turns backwards;
//! near 0 for a frame centred on a reversal, which is also flagged).

use std::f64::consts::TAU;

use super::{DspError, out_of_range};

/// The fraction of fs up to which an order's line is reported (the rest is too close to
/// Nyquist to be trusted).
pub const MAX_FRACTION_OF_FS: f64 = 0.45;

/// One frame of the tracks.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackFrame {
    /// Weighted mean time of the frame [s].
    pub time_s: f64,
    /// First and last sample's time [s].
    pub start_s: f64,
    pub end_s: f64,
    /// Distance-weighted mean signed speed [Hz].
    pub speed_hz: f64,
    /// The frame holds travel in both directions (each at least 10 % of it).
    pub reversing: bool,
    /// RMS amplitude per requested order (NaN where the sampling cannot hold it).
    pub amplitude_rms: Vec<f64>,
}

/// Order tracks of one record.
#[derive(Debug, Clone, PartialEq)]
pub struct OrderTracks {
    pub orders: Vec<f64>,
    /// L, revolutions of travel per frame.
    pub revs_per_frame: f64,
    pub frames: Vec<TrackFrame>,
}

impl OrderTracks {
    /// The smallest order spacing the frames separate (the Hann main lobe, 2/L).
    pub fn resolution(&self) -> f64 {
        2.0 / self.revs_per_frame
    }
}

/// Pairs of requested orders closer than `2/revs_per_frame`.
pub fn unresolved_pairs(orders: &[f64], revs_per_frame: f64) -> Vec<(f64, f64)> {
    let mut sorted: Vec<f64> = orders.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted
        .windows(2)
        .filter(|w| w[1] - w[0] < 2.0 / revs_per_frame)
        .map(|w| (w[0], w[1]))
        .collect()
}

/// Tracks `orders` of `x` (sampled at `fs`, first sample at `start_s`) against the
/// unwrapped shaft angle `angle` [rad], one value per sample.
pub fn order_tracks(
    x: &[f64],
    angle: &[f64],
    fs: f64,
    start_s: f64,
    orders: &[f64],
    revs_per_frame: f64,
) -> Result<OrderTracks, DspError> {
    if !(fs.is_finite() && fs > 0.0) {
        return Err(out_of_range("fs", fs, "a positive sample rate"));
    }
    if !(revs_per_frame.is_finite() && revs_per_frame >= 1.0) {
        return Err(out_of_range(
            "revs_per_frame",
            revs_per_frame,
            "at least 1 revolution",
        ));
    }
    if orders.is_empty() {
        return Err(out_of_range("orders", "none", "at least one order"));
    }
    if let Some(o) = orders.iter().find(|o| !(o.is_finite() && **o > 0.0)) {
        return Err(out_of_range("order", o, "a positive finite order"));
    }
    if x.len() != angle.len() {
        return Err(DspError::Data(format!(
            "{} samples of vibration but {} of angle",
            x.len(),
            angle.len()
        )));
    }
    let n = x.len();
    if n < 2 {
        return Err(DspError::Data("fewer than 2 samples".into()));
    }
    if let Some(i) = x.iter().chain(angle).position(|v| !v.is_finite()) {
        return Err(DspError::Data(format!("sample {} is not finite", i % n)));
    }
    // |dθ| per sample (midpoint rule) and the travelled distance in revolutions.
    let step = |i: usize| (angle[i + 1] - angle[i]).abs();
    let mut dtheta = vec![0.0; n];
    for (i, d) in dtheta.iter_mut().enumerate() {
        let left = if i > 0 { step(i - 1) } else { 0.0 };
        let right = if i + 1 < n { step(i) } else { 0.0 };
        *d = 0.5 * (left + right);
    }
    let mut dist = vec![0.0; n];
    for i in 1..n {
        dist[i] = dist[i - 1] + step(i - 1) / TAU;
    }
    let total = dist[n - 1];
    if total < revs_per_frame {
        return Err(DspError::Data(format!(
            "the shaft travels {total:.2} revolutions in all, one order-track frame needs \
             {revs_per_frame} (give fewer revolutions per frame)"
        )));
    }
    // Signed speed per sample [Hz], central differences.
    let speed = |i: usize| {
        let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
        (angle[b] - angle[a]) / TAU * fs / (b - a) as f64
    };
    let mut z: Vec<Vec<(f64, f64)>> = Vec::with_capacity(orders.len());
    for &o in orders {
        z.push(
            x.iter()
                .zip(angle)
                .map(|(&v, &th)| {
                    let (s, c) = (o * th).sin_cos();
                    (v * c, -v * s)
                })
                .collect(),
        );
    }
    let hop = 0.5 * revs_per_frame;
    let frames_n = ((total - revs_per_frame) / hop).floor() as usize + 1;
    let mut frames = Vec::with_capacity(frames_n);
    for j in 0..frames_n {
        let s0 = j as f64 * hop;
        let s1 = s0 + revs_per_frame;
        let a = dist.partition_point(|&d| d < s0);
        let b = dist.partition_point(|&d| d <= s1).min(n);
        if b <= a + 1 {
            continue;
        }
        let (mut wsum, mut tsum, mut vsum, mut fwd, mut back) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let mut vmax = 0.0f64;
        let mut acc = vec![(0.0, 0.0); orders.len()];
        for i in a..b {
            let u = (dist[i] - s0) / revs_per_frame;
            let w = (std::f64::consts::PI * u).sin().powi(2) * dtheta[i];
            if w == 0.0 {
                continue;
            }
            let v = speed(i);
            wsum += w;
            tsum += w * i as f64;
            vsum += w * v;
            vmax = vmax.max(v.abs());
            if v >= 0.0 {
                fwd += dtheta[i];
            } else {
                back += dtheta[i];
            }
            for (acc, z) in acc.iter_mut().zip(&z) {
                acc.0 += w * z[i].0;
                acc.1 += w * z[i].1;
            }
        }
        if wsum <= 0.0 {
            continue;
        }
        let travel = fwd + back;
        let amplitude_rms = acc
            .iter()
            .zip(orders)
            .map(|(&(re, im), &o)| {
                if o * vmax >= MAX_FRACTION_OF_FS * fs {
                    f64::NAN
                } else {
                    std::f64::consts::SQRT_2 * (re * re + im * im).sqrt() / wsum
                }
            })
            .collect();
        frames.push(TrackFrame {
            time_s: start_s + tsum / wsum / fs,
            start_s: start_s + a as f64 / fs,
            end_s: start_s + (b - 1) as f64 / fs,
            speed_hz: vsum / wsum,
            reversing: fwd.min(back) >= 0.1 * travel,
            amplitude_rms,
        });
    }
    Ok(OrderTracks {
        orders: orders.to_vec(),
        revs_per_frame,
        frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn db(a: f64, b: f64) -> f64 {
        20.0 * (a / b).log10()
    }

    /// A tone at order 30 (peak 1) and one at order 7 (peak 0.25) on a constant speed.
    #[test]
    fn a_tone_reads_its_rms_at_constant_speed() {
        let fs = 10_000.0;
        let f = 4.0;
        let n = 100_000;
        let angle: Vec<f64> = (0..n).map(|i| TAU * f * i as f64 / fs).collect();
        let x: Vec<f64> = angle
            .iter()
            .map(|th| (30.0 * th + 0.3).cos() + 0.25 * (7.0 * th).sin())
            .collect();
        let t = order_tracks(&x, &angle, fs, 0.0, &[30.0, 7.0, 12.0], 8.0).unwrap();
        // 39.9996 revolutions of travel: frames at 0, 4, …, 28 (the one at 32 would end past it).
        assert_eq!(t.frames.len(), 8);
        for fr in &t.frames {
            assert!(
                db(fr.amplitude_rms[0], 1.0 / 2f64.sqrt()).abs() < 0.01,
                "{fr:?}"
            );
            assert!(
                db(fr.amplitude_rms[1], 0.25 / 2f64.sqrt()).abs() < 0.01,
                "{fr:?}"
            );
            assert!(fr.amplitude_rms[2] < 1e-3, "{fr:?}");
            assert!((fr.speed_hz - f).abs() < 1e-9);
            assert!(!fr.reversing);
        }
    }

    /// Back and forth with dwells: a tone at a fixed order keeps its level in every frame
    /// away from the turning points, and the speed has its sign.
    #[test]
    fn reversal_and_dwell_keep_the_level_and_the_sign() {
        let fs = 5_000.0;
        let n = 200_000;
        // 0–10 s forward at 3 Hz, 10–12 s dwell, 12–22 s back at 3 Hz, 22–40 s ... forward.
        let mut angle = Vec::with_capacity(n);
        let mut th = 0.0f64;
        for i in 0..n {
            let t = i as f64 / fs;
            let v = match t {
                t if t < 10.0 => 3.0,
                t if t < 12.0 => 0.0,
                t if t < 22.0 => -3.0,
                t if t < 24.0 => 0.0,
                _ => 3.0,
            };
            angle.push(th);
            th += TAU * v / fs;
        }
        let x: Vec<f64> = angle.iter().map(|th| 2.0 * (25.0 * th).cos()).collect();
        let t = order_tracks(&x, &angle, fs, 0.0, &[25.0], 6.0).unwrap();
        let mut back = 0;
        for fr in t.frames.iter().filter(|f| !f.reversing) {
            assert!(
                db(fr.amplitude_rms[0], 2.0 / 2f64.sqrt()).abs() < 0.05,
                "{fr:?}"
            );
            let one_way =
                fr.end_s < 10.0 || (fr.start_s > 12.0 && fr.end_s < 22.0) || fr.start_s > 24.0;
            if one_way {
                assert!((fr.speed_hz.abs() - 3.0).abs() < 1e-6, "{fr:?}");
                if fr.speed_hz < 0.0 {
                    back += 1;
                }
            }
        }
        assert!(back >= 7, "{back} backward frames");
        assert!(t.frames.iter().any(|f| f.reversing));
        // No frame lies in a dwell only: each frame's span holds travel.
        assert!(t.frames.iter().all(|f| f.end_s > f.start_s));
    }

    /// A tone whose order × speed approaches Nyquist is not reported.
    #[test]
    fn orders_beyond_the_sampling_are_nan() {
        let fs = 1_000.0;
        let angle: Vec<f64> = (0..20_000).map(|i| TAU * 10.0 * i as f64 / fs).collect();
        let x = vec![0.0; angle.len()];
        let t = order_tracks(&x, &angle, fs, 0.0, &[5.0, 46.0], 4.0).unwrap();
        assert!(t.frames.iter().all(|f| f.amplitude_rms[0] == 0.0));
        assert!(t.frames.iter().all(|f| f.amplitude_rms[1].is_nan()));
    }

    #[test]
    fn bad_input_is_an_error() {
        let a: Vec<f64> = (0..100).map(|i| i as f64 * 0.01).collect();
        let x = vec![0.0; 100];
        assert!(order_tracks(&x, &a, 100.0, 0.0, &[1.0], 8.0).is_err()); // 0.16 rev
        assert!(order_tracks(&x, &a, 100.0, 0.0, &[], 1.0).is_err());
        assert!(order_tracks(&x, &a, 100.0, 0.0, &[-1.0], 1.0).is_err());
        assert!(order_tracks(&x[..50], &a, 100.0, 0.0, &[1.0], 1.0).is_err());
        let mut bad = x.clone();
        bad[3] = f64::NAN;
        let e = order_tracks(&bad, &a, 100.0, 0.0, &[1.0], 0.1);
        assert!(e.is_err());
        assert_eq!(
            unresolved_pairs(&[30.0, 29.0, 1.0], 1.0),
            vec![(29.0, 30.0)]
        );
        assert!(unresolved_pairs(&[30.0, 29.0], 4.0).is_empty());
    }
}
