//! Frequency × speed map (what MATLAB's `rpmfreqmap` shows): short-time frequency
//! spectra, each filed under the shaft speed it was recorded at.
//!
//! Frames of `segment_len` samples, hop half a frame, Hann-windowed and scaled to RMS as
//! in [`frequency`](super::frequency) (a sinusoid of peak A on a bin reads A/√2). A
//! frame's speed is its mean signed speed, (θ_end − θ_start)/(2π·T). The speed range of
//! the frames is cut into `rows` equal bands; each band holds the power average of its
//! frames (a band no frame fell in is `None`). Lines at fixed *orders* run diagonally
//! (f = o × speed), resonances stay vertical: the map tells one from the other.

use std::f64::consts::TAU;

use realfft::RealFftPlanner;

use super::window::{Window, WindowKind};
use super::{DspError, out_of_range};

/// One speed band.
#[derive(Debug, Clone, PartialEq)]
pub struct RpmRow {
    /// The band's edges [Hz] (signed: negative is backwards).
    pub speed_lo_hz: f64,
    pub speed_hi_hz: f64,
    /// Frames averaged.
    pub frames: usize,
    /// RMS per frequency bin (bin b at b·resolution_hz), `None` without frames.
    pub amplitude_rms: Option<Vec<f64>>,
}

/// The map: rows from the slowest band to the fastest.
#[derive(Debug, Clone, PartialEq)]
pub struct RpmMap {
    pub resolution_hz: f64,
    pub rows: Vec<RpmRow>,
}

impl RpmMap {
    /// Bins per spectrum.
    pub fn bins(&self) -> usize {
        self.rows
            .iter()
            .find_map(|r| r.amplitude_rms.as_ref().map(Vec::len))
            .unwrap_or(0)
    }
}

/// The map of `x` (sampled at `fs`) against the unwrapped angle `angle` [rad].
pub fn rpm_freq_map(
    x: &[f64],
    angle: &[f64],
    fs: f64,
    segment_len: usize,
    rows: usize,
) -> Result<RpmMap, DspError> {
    if !(fs.is_finite() && fs > 0.0) {
        return Err(out_of_range("fs", fs, "a positive sample rate"));
    }
    if segment_len < 16 {
        return Err(out_of_range(
            "segment_len",
            segment_len,
            "at least 16 samples",
        ));
    }
    if rows == 0 {
        return Err(out_of_range("rows", rows, "at least 1"));
    }
    if x.len() != angle.len() {
        return Err(DspError::Data(format!(
            "{} samples of vibration but {} of angle",
            x.len(),
            angle.len()
        )));
    }
    if x.len() < segment_len {
        return Err(DspError::Data(format!(
            "{} samples, fewer than one frame of {segment_len}",
            x.len()
        )));
    }
    let n = segment_len;
    let w = Window::new(WindowKind::Hann, n);
    let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
    let mut input = fft.make_input_vec();
    let mut output = fft.make_output_vec();
    let mut scratch = fft.make_scratch_vec();
    let g = 2.0 / (w.sum * w.sum);
    let hop = n / 2;
    let mut frames: Vec<(f64, Vec<f64>)> = Vec::new();
    let mut start = 0;
    while start + n <= x.len() {
        let seg = &x[start..start + n];
        if seg.iter().any(|v| !v.is_finite()) {
            return Err(DspError::Data(format!(
                "a sample between {start} and {} is not finite",
                start + n
            )));
        }
        for ((d, &s), &c) in input.iter_mut().zip(seg).zip(&w.coeffs) {
            *d = s * c;
        }
        fft.process_with_scratch(&mut input, &mut output, &mut scratch)
            .map_err(|e| DspError::Data(format!("FFT: {e}")))?;
        let mut p: Vec<f64> = output.iter().map(|c| c.norm_sqr() * g).collect();
        // DC and Nyquist are not doubled.
        p[0] *= 0.5;
        if n % 2 == 0 {
            let last = p.len() - 1;
            p[last] *= 0.5;
        }
        let speed = (angle[start + n - 1] - angle[start]) / TAU * fs / (n - 1) as f64;
        frames.push((speed, p));
        start += hop;
    }
    let lo = frames.iter().map(|f| f.0).fold(f64::INFINITY, f64::min);
    let hi = frames.iter().map(|f| f.0).fold(f64::NEG_INFINITY, f64::max);
    let (rows, width) = if hi - lo > 1e-9 * hi.abs().max(1.0) {
        (rows, (hi - lo) / rows as f64)
    } else {
        (1, 0.0)
    };
    let mut sums: Vec<(usize, Vec<f64>)> = vec![(0, Vec::new()); rows];
    for (speed, p) in frames {
        let r = if width > 0.0 {
            (((speed - lo) / width) as usize).min(rows - 1)
        } else {
            0
        };
        let (count, sum) = &mut sums[r];
        if sum.is_empty() {
            *sum = p;
        } else {
            sum.iter_mut().zip(&p).for_each(|(s, v)| *s += v);
        }
        *count += 1;
    }
    let rows = sums
        .into_iter()
        .enumerate()
        .map(|(i, (count, sum))| RpmRow {
            speed_lo_hz: lo + i as f64 * width,
            speed_hi_hz: if width > 0.0 {
                lo + (i + 1) as f64 * width
            } else {
                hi
            },
            frames: count,
            amplitude_rms: (count > 0)
                .then(|| sum.iter().map(|s| (s / count as f64).sqrt()).collect()),
        })
        .collect();
    Ok(RpmMap {
        resolution_hz: fs / n as f64,
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sweep from 2 to 6 Hz with a tone at order 20: each speed band's peak sits at
    /// 20 × its speed, at RMS 1/√2 within the Hann scalloping, and a fixed 700 Hz tone
    /// stays at 700 Hz in every band.
    #[test]
    fn an_order_runs_diagonally_and_a_resonance_stays() {
        let fs = 8192.0;
        let secs = 40.0;
        let n = (fs * secs) as usize;
        let mut angle = Vec::with_capacity(n);
        let mut th = 0.0;
        for i in 0..n {
            let t = i as f64 / fs;
            angle.push(th);
            th += TAU * (2.0 + 4.0 * t / secs) / fs;
        }
        let x: Vec<f64> = angle
            .iter()
            .enumerate()
            .map(|(i, th)| (20.0 * th).cos() + 0.5 * (TAU * 700.0 * i as f64 / fs).sin())
            .collect();
        let map = rpm_freq_map(&x, &angle, fs, 4096, 8).unwrap();
        assert_eq!(map.rows.len(), 8);
        assert!((map.resolution_hz - 2.0).abs() < 1e-12);
        for r in &map.rows {
            let a = r.amplitude_rms.as_ref().unwrap();
            let mid = 0.5 * (r.speed_lo_hz + r.speed_hi_hz);
            let expect = (20.0 * mid / map.resolution_hz).round() as usize;
            // The order line is the largest below 600 Hz, within a band's spread.
            let (peak, _) = a[..300]
                .iter()
                .enumerate()
                .fold((0, 0.0), |m, (i, &v)| if v > m.1 { (i, v) } else { m });
            assert!(
                peak.abs_diff(expect) <= 3,
                "{mid} Hz: peak bin {peak}, expected {expect}"
            );
            let res = 700.0 / map.resolution_hz;
            let v = a[res as usize];
            assert!((v / (0.5 / 2f64.sqrt()) - 1.0).abs() < 0.02, "{v}");
        }
        assert!(map.rows[0].speed_lo_hz < 2.1 && map.rows[7].speed_hi_hz > 5.9);
    }

    #[test]
    fn constant_speed_is_one_row_and_reverse_is_negative() {
        let fs = 1000.0;
        let angle: Vec<f64> = (0..10_000).map(|i| -TAU * 3.0 * i as f64 / fs).collect();
        let x = vec![1.0; angle.len()];
        let map = rpm_freq_map(&x, &angle, fs, 256, 10).unwrap();
        assert_eq!(map.rows.len(), 1);
        assert!((map.rows[0].speed_lo_hz + 3.0).abs() < 1e-9);
        // A constant 1 reads 1 at DC.
        let a = map.rows[0].amplitude_rms.as_ref().unwrap();
        assert!((a[0] - 1.0).abs() < 1e-9, "{}", a[0]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let a = vec![0.0; 100];
        assert!(rpm_freq_map(&a, &a, 100.0, 256, 4).is_err());
        assert!(rpm_freq_map(&a, &a, 100.0, 8, 4).is_err());
        assert!(rpm_freq_map(&a, &a, 100.0, 32, 0).is_err());
        assert!(rpm_freq_map(&a, &a[..50], 100.0, 32, 1).is_err());
        let mut b = a.clone();
        b[40] = f64::INFINITY;
        assert!(rpm_freq_map(&b, &a, 100.0, 32, 1).is_err());
    }
}
