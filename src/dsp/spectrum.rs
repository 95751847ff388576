//! Order spectrum of one block, and averaging over blocks (paper §4.2, Figure 11).
//!
//! A block holds R whole revolutions at K samples per revolution, so bin k of its
//! N = K·R point DFT is order k/R (resolution 1/R). Scaling is RMS: bin k reads
//! `√2·|X_k|/Σw` (DC: `|X_0|/Σw`), so a sinusoid of peak A at an order on a bin
//! reads A/√2 there (exactly, for every window). Bins are reported up to order
//! 0.4·K, the anti-aliased band of [`resample`](super::resample).
//!
//! Averaging is done on power (amplitude²): linear (the mean over blocks) or
//! exponential (`p ← (1−α)·p + α·a²`, the first block initialising).

use std::sync::Arc;

use realfft::{RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex;

use super::window::{Window, WindowKind};
use super::{DspError, out_of_range};

/// Number of reported bins for K samples per revolution and R revolutions:
/// orders 0 to 0.4·K inclusive, i.e. bins 0 ..= floor(0.4·K·R).
pub fn reported_bins(k: usize, r: usize) -> usize {
    (2 * k * r) / 5 + 1
}

/// Plans the FFT of one block and turns blocks into RMS order spectra.
pub struct OrderSpectrumAnalyzer {
    k: usize,
    r: usize,
    window: Window,
    fft: Arc<dyn RealToComplex<f64>>,
    input: Vec<f64>,
    output: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

impl std::fmt::Debug for OrderSpectrumAnalyzer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrderSpectrumAnalyzer")
            .field("k", &self.k)
            .field("r", &self.r)
            .field("window", &self.window.kind)
            .finish()
    }
}

impl OrderSpectrumAnalyzer {
    pub fn new(k: usize, r: usize, window: WindowKind) -> Result<Self, DspError> {
        if k < 2 || r < 1 || k.saturating_mul(r) > 1 << 26 {
            return Err(out_of_range(
                "block length K·R",
                k.saturating_mul(r),
                "allowed: 2 to 67108864 samples",
            ));
        }
        let n = k * r;
        let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
        Ok(Self {
            k,
            r,
            window: Window::new(window, n),
            input: fft.make_input_vec(),
            output: fft.make_output_vec(),
            scratch: fft.make_scratch_vec(),
            fft,
        })
    }

    /// Order resolution 1/R.
    pub fn resolution(&self) -> f64 {
        1.0 / self.r as f64
    }

    /// Bins written by [`process`](Self::process).
    pub fn bins(&self) -> usize {
        reported_bins(self.k, self.r)
    }

    pub fn window(&self) -> &Window {
        &self.window
    }

    /// RMS amplitudes of `samples` (K·R values) into `out` (resized to [`bins`](Self::bins);
    /// no allocation once `out` has the capacity). A block of the wrong length gives NaNs.
    pub fn process(&mut self, samples: &[f64], out: &mut Vec<f64>) {
        let bins = self.bins();
        out.clear();
        if samples.len() != self.input.len() {
            out.resize(bins, f64::NAN);
            return;
        }
        for ((d, &s), &w) in self.input.iter_mut().zip(samples).zip(&self.window.coeffs) {
            *d = s * w;
        }
        if self
            .fft
            .process_with_scratch(&mut self.input, &mut self.output, &mut self.scratch)
            .is_err()
        {
            out.resize(bins, f64::NAN);
            return;
        }
        let g = std::f64::consts::SQRT_2 / self.window.sum;
        // |X| as √(re² + im²): `norm`'s overflow-safe hypot costs several times more, and
        // no block of f32 or file samples (±3.4e38, ±1e12) can overflow the square.
        out.extend(self.output[..bins].iter().map(|c| c.norm_sqr().sqrt() * g));
        if let Some(dc) = out.first_mut() {
            *dc /= std::f64::consts::SQRT_2;
        }
    }
}

/// How spectra of successive blocks are combined.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Averaging {
    /// Mean power over all blocks.
    #[default]
    Linear,
    /// Exponential on power with weight `alpha` in (0, 1] for the newest block.
    Exponential { alpha: f64 },
}

/// Power averager of RMS spectra.
#[derive(Debug, Clone, Default)]
pub struct SpectrumAverager {
    mode: Averaging,
    power: Vec<f64>,
    count: u64,
}

impl SpectrumAverager {
    pub fn new(mode: Averaging) -> Result<Self, DspError> {
        if let Averaging::Exponential { alpha } = mode
            && !(alpha > 0.0 && alpha <= 1.0)
        {
            return Err(out_of_range(
                "exponential averaging weight",
                alpha,
                "allowed: 0 < alpha ≤ 1",
            ));
        }
        Ok(Self {
            mode,
            power: Vec::new(),
            count: 0,
        })
    }

    /// Blocks averaged so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn reset(&mut self) {
        self.count = 0;
        self.power.clear();
    }

    /// Adds one RMS spectrum (all spectra must have the same length; a spectrum of
    /// another length restarts the average).
    pub fn add(&mut self, amplitude_rms: &[f64]) {
        if self.count == 0 || self.power.len() != amplitude_rms.len() {
            self.power.clear();
            self.power.extend(amplitude_rms.iter().map(|a| a * a));
            self.count = 1;
            return;
        }
        self.count += 1;
        let w = match self.mode {
            Averaging::Linear => 1.0 / self.count as f64,
            Averaging::Exponential { alpha } => alpha,
        };
        for (p, a) in self.power.iter_mut().zip(amplitude_rms) {
            *p += w * (a * a - *p);
        }
    }

    /// The averaged RMS spectrum (empty before the first block).
    pub fn amplitude_rms(&self) -> Vec<f64> {
        self.power.iter().map(|p| p.sqrt()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    #[test]
    fn tone_on_a_bin_reads_its_rms_value() {
        let (k, r) = (64, 10);
        for w in [
            WindowKind::Hann,
            WindowKind::FlatTop,
            WindowKind::Rectangular,
        ] {
            let mut a = OrderSpectrumAnalyzer::new(k, r, w).unwrap();
            let x: Vec<f64> = (0..k * r)
                .map(|q| 0.3 + 2.0 * (TAU * 7.3 * q as f64 / k as f64 + 0.4).sin())
                .collect();
            let mut out = Vec::new();
            a.process(&x, &mut out);
            assert_eq!(out.len(), a.bins());
            assert!(
                (out[73] - 2.0 / 2f64.sqrt()).abs() < 1e-12,
                "{w}: {}",
                out[73]
            );
            assert!((out[0] - 0.3).abs() < 1e-12, "{w}");
        }
    }

    #[test]
    fn linear_and_exponential_averaging() {
        let mut lin = SpectrumAverager::new(Averaging::Linear).unwrap();
        lin.add(&[1.0, 3.0]);
        lin.add(&[1.0, 1.0]);
        let a = lin.amplitude_rms();
        assert!((a[1] - 5f64.sqrt()).abs() < 1e-12);
        let mut exp = SpectrumAverager::new(Averaging::Exponential { alpha: 0.5 }).unwrap();
        exp.add(&[2.0]);
        exp.add(&[0.0]);
        exp.add(&[0.0]);
        assert!((exp.amplitude_rms()[0] - 1.0).abs() < 1e-12);
        assert!(SpectrumAverager::new(Averaging::Exponential { alpha: 0.0 }).is_err());
    }
}
