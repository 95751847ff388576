//! Condition indicators: RMS amplitude in a band of bins around each
//! characteristic order of the drive, band RMS between two orders, overall RMS.
//!
//! A window spreads a tone's power over its main lobe; summing the power of the
//! bins in a band and dividing by the window's ENBW (in bins) gives back the tone's
//! RMS value when the band holds the main lobe, whatever the scalloping (a tone
//! between two bins). With ± b bins and a Hann window, b ≥ 2 holds the main lobe;
//! b = 1 holds 98.6 % of the power of a tone on a bin, 94 % half a bin off.

use serde::Serialize;

use crate::drive::orders::{CharacteristicOrder, FaultKind, IndicatorKind};

/// One indicator value (docs/reference.md §4 `indicators`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IndicatorValue {
    pub name: String,
    pub family: &'static str,
    pub order: f64,
    pub amplitude_rms: f64,
}

/// RMS in bins `lo ..= hi` of an RMS spectrum, corrected by the window's ENBW.
fn band_bins_rms(amplitude: &[f64], lo: usize, hi: usize, enbw_bins: f64) -> f64 {
    if amplitude.is_empty() {
        return f64::NAN;
    }
    let hi = hi.min(amplitude.len() - 1);
    if lo > hi {
        return 0.0;
    }
    let p: f64 = amplitude[lo..=hi].iter().map(|a| a * a).sum();
    (p / enbw_bins).sqrt()
}

/// Band RMS between orders `lo` and `hi` (bins whose order lies in [lo, hi]).
pub fn band_rms(amplitude: &[f64], resolution: f64, lo: f64, hi: f64, enbw_bins: f64) -> f64 {
    let b0 = (lo / resolution - 1e-9).ceil().max(0.0) as usize;
    let b1 = (hi / resolution + 1e-9).floor();
    if b1 < 0.0 {
        return 0.0;
    }
    band_bins_rms(amplitude, b0, b1 as usize, enbw_bins)
}

/// Overall RMS of the reported band, DC excluded.
pub fn overall_rms(amplitude: &[f64], enbw_bins: f64) -> f64 {
    band_bins_rms(amplitude, 1, amplitude.len().saturating_sub(1), enbw_bins)
}

/// The indicator bank of one drive: planned once, evaluated per spectrum.
#[derive(Debug, Clone)]
pub struct IndicatorBank {
    orders: Vec<CharacteristicOrder>,
    band_bins: usize,
    resolution: f64,
    enbw_bins: f64,
}

impl IndicatorBank {
    /// `band_bins` = b of the ± b band; `resolution` = 1/R; `enbw_bins` of the window.
    pub fn new(
        orders: Vec<CharacteristicOrder>,
        band_bins: usize,
        resolution: f64,
        enbw_bins: f64,
    ) -> Self {
        Self {
            orders,
            band_bins,
            resolution,
            enbw_bins,
        }
    }

    pub fn orders(&self) -> &[CharacteristicOrder] {
        &self.orders
    }

    /// Evaluates every indicator on `amplitude` into `out` (cleared first), without an
    /// envelope spectrum (envelope indicators read NaN). An order above the reported
    /// band reads NaN.
    pub fn compute(&self, amplitude: &[f64], out: &mut Vec<IndicatorValue>) {
        self.compute_with_envelope(amplitude, &[], out);
    }

    /// The band RMS of ± b bins around `order` (NaN above the spectrum).
    fn line(&self, amplitude: &[f64], order: f64) -> f64 {
        let centre = (order / self.resolution).round();
        if centre.is_nan() || centre < 0.0 || centre as usize >= amplitude.len() {
            return f64::NAN;
        }
        let c = centre as usize;
        band_bins_rms(
            amplitude,
            c.saturating_sub(self.band_bins),
            c + self.band_bins,
            self.enbw_bins,
        )
    }

    /// The power sum of the bands at `orders` (a comb): √Σ line². NaN when any
    /// harmonic lies above the spectrum, or for an empty spectrum.
    fn comb(&self, amplitude: &[f64], orders: &[f64]) -> f64 {
        self.comb_outside(amplitude, orders, None)
    }

    /// [`Self::comb`] over the harmonics outside `swept` (`[lo, hi]` orders, see
    /// [`Self::compute_outside`]); NaN when none is left.
    fn comb_outside(&self, amplitude: &[f64], orders: &[f64], swept: Option<(f64, f64)>) -> f64 {
        power_sum_outside(orders, swept, |o| self.line(amplitude, o))
    }

    /// Evaluates every indicator into `out` (cleared first): lines and combs on the
    /// order spectrum `amplitude`, envelope combs on the envelope order spectrum
    /// `envelope` (NaN when it is empty or NaN: no resonance band in this block).
    pub fn compute_with_envelope(
        &self,
        amplitude: &[f64],
        envelope: &[f64],
        out: &mut Vec<IndicatorValue>,
    ) {
        self.compute_outside(amplitude, envelope, None, out);
    }

    /// [`Self::compute_with_envelope`] for a block whose speed swung: the local fault
    /// families' combs of the order spectrum leave out their harmonics within `swept`
    /// (`[lo, hi]` orders, the band the resonance swept,
    /// [`crate::dsp::analysis::swept_orders`]). There a
    /// strike rings the resonance at a frequency, not at an order, and under a
    /// swinging speed its energy lands between every comb's lines alike; the lines
    /// outside stay lines. Line and envelope indicators are as without.
    pub fn compute_outside(
        &self,
        amplitude: &[f64],
        envelope: &[f64],
        swept: Option<(f64, f64)>,
        out: &mut Vec<IndicatorValue>,
    ) {
        out.clear();
        for o in &self.orders {
            let value = match &o.kind {
                IndicatorKind::Line => self.line(amplitude, o.order),
                IndicatorKind::Comb { harmonics } => {
                    self.comb_outside(amplitude, harmonics, local(o, swept))
                }
                IndicatorKind::Envelope { harmonics } => self.comb(envelope, harmonics),
            };
            out.push(IndicatorValue {
                name: o.name.clone(),
                family: o.family,
                order: o.order,
                amplitude_rms: value,
            });
        }
    }

    /// The band RMS that broadband noise alone would give at each characteristic
    /// order, estimated from the spectrum itself: the median power of the bins within
    /// ± `half_width_bins` of the order (robust to the few lines in that range),
    /// turned into a mean power (÷ ln 2, exact for the exponential power of a single
    /// block, conservative for averaged ones), then into the band RMS of the ± b band.
    /// A comb's floor is the power sum of its harmonics' floors; envelope indicators
    /// read NaN here (see [`Self::noise_floor_with_envelope`]).
    ///
    /// Why: the model baseline of an order the healthy drive leaves empty (a fault
    /// order between the lines) is ~0, while a real or noisy record always has
    /// noise in that band; a limit below the noise would alarm on a healthy drive.
    pub fn noise_floor(&self, amplitude: &[f64], half_width_bins: usize) -> Vec<f64> {
        self.noise_floor_with_envelope(amplitude, &[], half_width_bins)
    }

    /// [`Self::noise_floor`], envelope indicators from the envelope spectrum.
    pub fn noise_floor_with_envelope(
        &self,
        amplitude: &[f64],
        envelope: &[f64],
        half_width_bins: usize,
    ) -> Vec<f64> {
        self.noise_floor_outside(amplitude, envelope, half_width_bins, None)
    }

    /// [`Self::noise_floor_with_envelope`] with the combs' harmonics within `swept`
    /// left out, as [`Self::compute_outside`] leaves them out of the values.
    pub fn noise_floor_outside(
        &self,
        amplitude: &[f64],
        envelope: &[f64],
        half_width_bins: usize,
        swept: Option<(f64, f64)>,
    ) -> Vec<f64> {
        let mut powers = Vec::with_capacity(2 * half_width_bins + 1);
        let mut floor_at = |spectrum: &[f64], order: f64| -> f64 {
            let c = (order / self.resolution).round();
            if c.is_nan() || c < 0.0 || c as usize >= spectrum.len() {
                return f64::NAN;
            }
            let c = c as usize;
            let lo = c.saturating_sub(half_width_bins).max(1);
            let hi = (c + half_width_bins).min(spectrum.len() - 1);
            powers.clear();
            powers.extend(spectrum[lo..=hi.max(lo)].iter().map(|a| a * a));
            // The element a sort would put in the middle, without sorting the rest.
            let mid = powers.len() / 2;
            let median = *powers.select_nth_unstable_by(mid, f64::total_cmp).1;
            let mean_power = median / std::f64::consts::LN_2;
            let band = (2 * self.band_bins + 1) as f64;
            (band * mean_power / self.enbw_bins).sqrt()
        };
        self.orders
            .iter()
            .map(|o| match &o.kind {
                IndicatorKind::Line => floor_at(amplitude, o.order),
                IndicatorKind::Comb { harmonics } | IndicatorKind::Envelope { harmonics } => {
                    let spectrum = if matches!(o.kind, IndicatorKind::Comb { .. }) {
                        amplitude
                    } else {
                        envelope
                    };
                    let skip = if matches!(o.kind, IndicatorKind::Comb { .. }) {
                        local(o, swept)
                    } else {
                        None
                    };
                    power_sum_outside(harmonics, skip, |h| floor_at(spectrum, h))
                }
            })
            .collect()
    }
}

/// `swept` for the comb of a local fault family (a housing pin, a disc lobe, an output
/// roller), `None` for any other indicator: the healthy families' combs (the rotation
/// lines 1–3, the mesh harmonics) are lines of the drive's own motion, read whole.
fn local(o: &CharacteristicOrder, swept: Option<(f64, f64)>) -> Option<(f64, f64)> {
    swept.filter(|_| FaultKind::ALL.iter().any(|k| k.as_str() == o.suspect))
}

/// √Σ value(o)² over the `orders` outside `band` (`[lo, hi]`, inclusive; none left out
/// for `None`); NaN when no order is left.
fn power_sum_outside(
    orders: &[f64],
    band: Option<(f64, f64)>,
    mut value: impl FnMut(f64) -> f64,
) -> f64 {
    let kept = orders
        .iter()
        .filter(|&&o| !band.is_some_and(|(lo, hi)| o >= lo && o <= hi));
    let (mut n, mut p) = (0usize, 0.0);
    for &o in kept {
        n += 1;
        p += value(o).powi(2);
    }
    if n == 0 { f64::NAN } else { p.sqrt() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::DriveGeometry;
    use crate::drive::orders::OrderOptions;
    use crate::dsp::spectrum::OrderSpectrumAnalyzer;
    use crate::dsp::window::WindowKind;
    use std::f64::consts::TAU;

    #[test]
    fn noise_floor_reads_white_noise_and_ignores_lines() {
        use rand::{Rng, SeedableRng};
        use rand_chacha::ChaCha8Rng;
        // A spectrum of white noise, exponential powers of mean 1e-6 per bin (one
        // block), with strong lines at the orders themselves.
        let resolution = 1.0 / 64.0;
        let orders = DriveGeometry::fca25g29().characteristic_orders(&OrderOptions::default());
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut amp: Vec<f64> = (0..13_000)
            .map(|_| {
                let u: f64 = rng.random::<f64>().max(1e-300);
                (-(u.ln()) * 1e-6).sqrt()
            })
            .collect();
        for o in &orders {
            amp[(o.order / resolution).round() as usize] = 1.0;
        }
        let bank = IndicatorBank::new(orders, 2, resolution, 1.5);
        let floor = bank.noise_floor(&amp, 32);
        let want = (5.0 * 1e-6 / 1.5f64).sqrt();
        for f in floor {
            assert!(
                (f / want - 1.0).abs() < 0.35,
                "floor {f:e}, white noise gives {want:e}"
            );
        }
    }

    #[test]
    fn a_comb_is_the_power_sum_of_its_harmonics() {
        let resolution = 0.1;
        let mut amp = vec![0.0; 200];
        amp[10] = 3.0; // order 1
        amp[20] = 4.0; // order 2
        amp[30] = 100.0; // order 3, left out of the comb
        let comb = CharacteristicOrder {
            name: "comb_x".into(),
            family: "x",
            order: 1.0,
            suspect: "x",
            kind: IndicatorKind::Comb {
                harmonics: vec![1.0, 2.0],
            },
        };
        let env = CharacteristicOrder {
            name: "env_x".into(),
            kind: IndicatorKind::Envelope {
                harmonics: vec![1.0],
            },
            ..comb.clone()
        };
        let bank = IndicatorBank::new(vec![comb, env], 1, resolution, 1.0);
        let mut out = Vec::new();
        bank.compute(&amp, &mut out);
        assert!((out[0].amplitude_rms - 5.0).abs() < 1e-12);
        assert!(out[1].amplitude_rms.is_nan(), "no envelope spectrum");
        bank.compute_with_envelope(&amp, &[2.0; 20], &mut out);
        // Three bins of 2.0 at order 1: √(3·4).
        assert!((out[1].amplitude_rms - 12f64.sqrt()).abs() < 1e-12);
        let floor = bank.noise_floor(&vec![1.0; 200], 8);
        // Two harmonics, each √(3 · 1/ln 2): √2 × that.
        let one = (3.0 / std::f64::consts::LN_2).sqrt();
        assert!((floor[0] - 2f64.sqrt() * one).abs() < 1e-12);
        assert!(floor[1].is_nan());
    }

    #[test]
    fn band_rms_is_robust_to_scalloping() {
        let (k, r) = (32, 40);
        let mut a = OrderSpectrumAnalyzer::new(k, r, WindowKind::Hann).unwrap();
        let enbw = a.window().enbw_bins();
        let mut out = Vec::new();
        // A tone half a bin off: order 5.0125 with resolution 0.025.
        let x: Vec<f64> = (0..k * r)
            .map(|q| (TAU * 5.0125 * q as f64 / k as f64).cos())
            .collect();
        a.process(&x, &mut out);
        let peak = out[200].max(out[201]);
        assert!(
            20.0 * (peak * 2f64.sqrt()).log10() < -1.3,
            "scalloping expected"
        );
        let band = band_rms(&out, 0.025, 4.9, 5.1, enbw);
        assert!((band * 2f64.sqrt() - 1.0).abs() < 1e-3, "{band}");
        let all = overall_rms(&out, enbw);
        assert!((all * 2f64.sqrt() - 1.0).abs() < 1e-3, "{all}");
    }
}
