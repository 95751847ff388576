//! Frequency spectrum for records at (nearly) constant speed (paper Figure 8).
//!
//! Welch's method: segments of `segment_len` samples with 50 % overlap, each
//! windowed and scaled to RMS (a sinusoid of peak A on a bin reads A/√2), power
//! averaged linearly. Resolution fs/segment_len.

use realfft::RealFftPlanner;

use super::window::{Window, WindowKind};

/// An RMS amplitude spectrum in Hz.
#[derive(Debug, Clone, PartialEq)]
pub struct FrequencySpectrum {
    pub resolution_hz: f64,
    /// Bin b at b·resolution_hz, from 0 to fs/2.
    pub amplitude_rms: Vec<f64>,
    /// Segments averaged.
    pub segments: usize,
}

/// Welch spectrum of `x` sampled at `fs`; segments of `segment_len` samples
/// (shortened to `x.len()` when the record is shorter). None for fewer than 2 samples.
pub fn frequency_spectrum(
    x: &[f64],
    fs: f64,
    segment_len: usize,
    window: WindowKind,
) -> Option<FrequencySpectrum> {
    let n = segment_len.min(x.len());
    if n < 2 || fs.is_nan() || fs <= 0.0 {
        return None;
    }
    let w = Window::new(window, n);
    let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
    let mut input = fft.make_input_vec();
    let mut output = fft.make_output_vec();
    let mut scratch = fft.make_scratch_vec();
    let mut power = vec![0.0; output.len()];
    let hop = (n / 2).max(1);
    let mut segments = 0usize;
    let mut start = 0usize;
    while start + n <= x.len() {
        for ((d, &s), &c) in input.iter_mut().zip(&x[start..start + n]).zip(&w.coeffs) {
            *d = s * c;
        }
        if fft
            .process_with_scratch(&mut input, &mut output, &mut scratch)
            .is_err()
        {
            return None;
        }
        for (p, c) in power.iter_mut().zip(&output) {
            *p += c.norm_sqr();
        }
        segments += 1;
        start += hop;
    }
    let g = 2.0 / (w.sum * w.sum * segments as f64);
    let mut amplitude_rms: Vec<f64> = power.iter().map(|p| (p * g).sqrt()).collect();
    if let Some(dc) = amplitude_rms.first_mut() {
        *dc /= std::f64::consts::SQRT_2;
    }
    Some(FrequencySpectrum {
        resolution_hz: fs / n as f64,
        amplitude_rms,
        segments,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    #[test]
    fn tone_reads_rms() {
        let fs = 1000.0;
        let x: Vec<f64> = (0..10_000)
            .map(|i| 3.0 * (TAU * 125.0 * i as f64 / fs).sin())
            .collect();
        let s = frequency_spectrum(&x, fs, 1000, WindowKind::Hann).unwrap();
        assert_eq!(s.resolution_hz, 1.0);
        assert_eq!(s.segments, 19);
        assert!((s.amplitude_rms[125] - 3.0 / 2f64.sqrt()).abs() < 1e-9);
    }
}
