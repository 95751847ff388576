//! Envelope (demodulated) order spectrum of a band around the machine's resonance.
//!
//! A local fault (a pitted pin, lobe or roller) strikes once per contact; each strike
//! rings the structure's resonance f_n. The order spectrum then shows the fault's
//! harmonics mostly near f_n/speed, buried at low orders under the healthy lines; the
//! *envelope* of the band around the resonance, however, is modulated at the strike
//! rate itself, so its spectrum shows the fault's comb at k·f_o from k = 1 on
//! (docs/order-analysis.md §"Envelope order spectrum").
//!
//! Computed in the angle domain, from the resampled block of K·R samples (R whole
//! revolutions):
//!
//! 1. real FFT of the block (no window: the block holds whole revolutions, and a
//!    window would itself modulate the envelope);
//! 2. the **analytic signal of the band** `[lo, hi]` orders: the positive-order bins in
//!    the band doubled, every other bin zero, inverse FFT;
//! 3. its magnitude is the envelope; divided by its mean, less 1, it is the modulation
//!    depth (dimensionless);
//! 4. the envelope's RMS order spectrum with the block's window
//!    ([`OrderSpectrumAnalyzer`]), on the same bins and resolution 1/R as the order
//!    spectrum.
//!
//! Why from the resampled block rather than a band-pass in time before resampling:
//! the block already holds the band (orders up to 0.4·K, which covers f_n/speed over
//! the monitored speeds — checked by the caller, see
//! [`crate::drive::families::FamilyPlan`]), the FFT over whole revolutions is exact,
//! and no second resampler runs; the band in orders is placed from the block's mean
//! speed, so it follows the resonance as the speed changes.
//!
//! For an AM signal `A(1 + m·cos 2π f_m θ)·cos 2π f_c θ` (θ in revolutions) with the
//! band holding `f_c ± f_m`, the envelope is `A(1 + m·cos 2π f_m θ)`, its depth
//! `m·cos 2π f_m θ`, and the spectrum reads `m/√2` at order f_m (RMS convention of
//! [`super::spectrum`]); the unit tests check exactly that.

use std::sync::Arc;

use realfft::{RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use super::DspError;
use super::spectrum::OrderSpectrumAnalyzer;
use super::window::WindowKind;

/// The demodulation band around the resonance [orders], for one block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeBand {
    pub lo_order: f64,
    pub hi_order: f64,
}

impl EnvelopeBand {
    /// The band `centre ± half_width` orders (`centre` = f_n / speed).
    pub fn around(centre_order: f64, half_width_orders: f64) -> Self {
        Self {
            lo_order: centre_order - half_width_orders,
            hi_order: centre_order + half_width_orders,
        }
    }

    /// Whether the band lies inside `(0, top_order]` (the reported band, 0.4·K).
    pub fn fits(&self, top_order: f64) -> bool {
        self.lo_order > 0.0
            && self.hi_order <= top_order
            && self.lo_order < self.hi_order
            && self.hi_order.is_finite()
    }
}

/// Plans the FFTs of one block length and turns blocks into envelope order spectra.
pub struct EnvelopeAnalyzer {
    k: usize,
    r: usize,
    forward: Arc<dyn RealToComplex<f64>>,
    inverse: Arc<dyn Fft<f64>>,
    input: Vec<f64>,
    half: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
    full: Vec<Complex<f64>>,
    inv_scratch: Vec<Complex<f64>>,
    envelope: Vec<f64>,
    spectrum: OrderSpectrumAnalyzer,
}

impl std::fmt::Debug for EnvelopeAnalyzer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EnvelopeAnalyzer")
            .field("k", &self.k)
            .field("r", &self.r)
            .finish()
    }
}

impl EnvelopeAnalyzer {
    /// K samples per revolution, R revolutions, the window of the envelope's spectrum.
    pub fn new(k: usize, r: usize, window: WindowKind) -> Result<Self, DspError> {
        let spectrum = OrderSpectrumAnalyzer::new(k, r, window)?;
        let n = k * r;
        let forward = RealFftPlanner::<f64>::new().plan_fft_forward(n);
        let inverse = FftPlanner::<f64>::new().plan_fft_inverse(n);
        let inv_scratch = vec![Complex::new(0.0, 0.0); inverse.get_inplace_scratch_len()];
        Ok(Self {
            k,
            r,
            input: forward.make_input_vec(),
            half: forward.make_output_vec(),
            scratch: forward.make_scratch_vec(),
            full: vec![Complex::new(0.0, 0.0); n],
            inv_scratch,
            envelope: vec![0.0; n],
            forward,
            inverse,
            spectrum,
        })
    }

    /// Order resolution 1/R.
    pub fn resolution(&self) -> f64 {
        1.0 / self.r as f64
    }

    /// Bins written by [`Self::process`] (orders 0 to 0.4·K, as the order spectrum).
    pub fn bins(&self) -> usize {
        self.spectrum.bins()
    }

    /// The highest order a band may reach (0.4·K).
    pub fn top_order(&self) -> f64 {
        0.4 * self.k as f64
    }

    /// The envelope RMS order spectrum of `samples` (K·R values) demodulated over
    /// `band` into `out`. A block of the wrong length, or a band outside `(0, 0.4·K]`,
    /// gives NaNs (the caller reports why; see [`EnvelopeBand::fits`]).
    pub fn process(&mut self, samples: &[f64], band: EnvelopeBand, out: &mut Vec<f64>) {
        let n = self.k * self.r;
        if samples.len() != n || !band.fits(self.top_order()) {
            out.clear();
            out.resize(self.bins(), f64::NAN);
            return;
        }
        self.input.copy_from_slice(samples);
        if self
            .forward
            .process_with_scratch(&mut self.input, &mut self.half, &mut self.scratch)
            .is_err()
        {
            out.clear();
            out.resize(self.bins(), f64::NAN);
            return;
        }
        let r = self.r as f64;
        let lo = (band.lo_order * r).ceil().max(1.0) as usize;
        let hi = ((band.hi_order * r).floor() as usize).min(self.half.len() - 1);
        let zero = Complex::new(0.0, 0.0);
        self.full.iter_mut().for_each(|c| *c = zero);
        // Analytic signal of the band: z = (2/N)·Σ_{m∈band} X_m e^{+i2πmq/N}.
        let g = 2.0 / n as f64;
        for m in lo..=hi {
            self.full[m] = self.half[m] * g;
        }
        self.inverse
            .process_with_scratch(&mut self.full, &mut self.inv_scratch);
        let mut mean = 0.0;
        for (e, z) in self.envelope.iter_mut().zip(&self.full) {
            *e = z.norm_sqr().sqrt(); // as the order spectrum's magnitudes
            mean += *e;
        }
        mean /= n as f64;
        // The modulation depth: the envelope over its mean, less 1. A fault that only
        // scales what the healthy drive already does (a pin struck at the rotation's
        // angle) leaves it unchanged, as it leaves the noise's share; a new strike train
        // raises it.
        if mean > 0.0 {
            self.envelope.iter_mut().for_each(|e| *e = *e / mean - 1.0);
        } else {
            self.envelope.iter_mut().for_each(|e| *e = 0.0);
        }
        self.spectrum.process(&self.envelope, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{SQRT_2, TAU};

    /// A(1 + m cos 2π f_m θ) cos 2π f_c θ, θ = q/K revolutions.
    fn am(k: usize, r: usize, a: f64, m: f64, fm: f64, fc: f64) -> Vec<f64> {
        (0..k * r)
            .map(|q| {
                let th = q as f64 / k as f64;
                a * (1.0 + m * (TAU * fm * th).cos()) * (TAU * fc * th + 0.3).cos()
            })
            .collect()
    }

    #[test]
    fn am_signal_reads_its_modulation_depth() {
        // Whatever the carrier's amplitude.
        // The FCA 25 case: R = 87 (both 30/29 lines on bin 90), carrier at the
        // resonance order 35 (140 Hz at 4 Hz), modulated at the lobe order 30/29.
        let (k, r) = (128, 87);
        let mut e = EnvelopeAnalyzer::new(k, r, WindowKind::Hann).unwrap();
        let (a, m, fm) = (0.8, 0.5, 30.0 / 29.0);
        let x = am(k, r, a, m, fm, 35.0);
        let mut out = Vec::new();
        e.process(&x, EnvelopeBand::around(35.0, 5.0), &mut out);
        assert_eq!(out.len(), e.bins());
        let want = m / SQRT_2;
        assert!((out[90] / want - 1.0).abs() < 1e-6, "{} vs {want}", out[90]);
        // Nothing at the rotation order or at the carrier: the envelope is a pure tone.
        assert!(out[87] < 1e-3 * want, "{}", out[87]);
        assert!(out[35 * 87] < 1e-6 * want);
        // A second tone outside the band changes nothing.
        let y: Vec<f64> = x
            .iter()
            .enumerate()
            .map(|(q, v)| v + 3.0 * (TAU * 60.0 * q as f64 / k as f64).cos())
            .collect();
        let mut out2 = Vec::new();
        e.process(&y, EnvelopeBand::around(35.0, 5.0), &mut out2);
        assert!((out2[90] / want - 1.0).abs() < 1e-6, "{}", out2[90]);
    }

    #[test]
    fn impulse_train_through_a_resonance_shows_its_comb() {
        // Impacts once per 348° (order 60/58) ringing a resonance at order 35,
        // decaying within a revolution: the envelope shows lines at k·60/58.
        let (k, r) = (256, 58);
        let n = k * r;
        let spacing = 58.0 / 60.0; // revolutions
        let mut x = vec![0.0; n];
        let mut t0 = 0.0;
        while t0 < r as f64 {
            let q0 = (t0 * k as f64).round() as usize;
            for (j, xq) in x.iter_mut().skip(q0).enumerate() {
                let dt = j as f64 / k as f64;
                if dt > 0.6 {
                    break;
                }
                *xq += (-dt * 12.0).exp() * (TAU * 35.0 * dt).sin();
            }
            t0 += spacing;
        }
        let mut e = EnvelopeAnalyzer::new(k, r, WindowKind::Hann).unwrap();
        let mut out = Vec::new();
        e.process(&x, EnvelopeBand::around(35.0, 8.0), &mut out);
        let fo = 60.0 / 58.0;
        let line = |o: f64| out[(o * r as f64).round() as usize];
        let between = |o: f64| out[(o * r as f64).round() as usize + r / 2];
        for h in 1..=3 {
            let o = h as f64 * fo;
            assert!(
                line(o) > 30.0 * between(o),
                "h{h}: {} vs {}",
                line(o),
                between(o)
            );
        }
        // The integer orders carry nothing: the strikes are not once per revolution.
        assert!(line(1.0) < 0.05 * line(fo));
    }

    #[test]
    fn a_band_outside_the_spectrum_gives_nans() {
        let (k, r) = (32, 10);
        let mut e = EnvelopeAnalyzer::new(k, r, WindowKind::Hann).unwrap();
        let x = am(k, r, 1.0, 0.5, 1.0, 8.0);
        let mut out = Vec::new();
        // 0.4·K = 12.8: a band up to 14 does not fit.
        e.process(&x, EnvelopeBand::around(12.0, 2.0), &mut out);
        assert!(out.iter().all(|v| v.is_nan()));
        e.process(&x[..5], EnvelopeBand::around(8.0, 2.0), &mut out);
        assert!(out.iter().all(|v| v.is_nan()));
        assert!(!EnvelopeBand::around(1.0, 2.0).fits(12.8));
        assert!(EnvelopeBand::around(8.0, 2.0).fits(12.8));
    }
}
