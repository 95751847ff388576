//! Condition indicators: RMS amplitude in a band of bins around each
//! characteristic order of the drive, band RMS between two orders, overall RMS.
//!
//! A window spreads a tone's power over its main lobe; summing the power of the
//! bins in a band and dividing by the window's ENBW (in bins) gives back the tone's
//! RMS value when the band holds the main lobe, whatever the scalloping (a tone
//! between two bins). With ± b bins and a Hann window, b ≥ 2 holds the main lobe;
//! b = 1 holds 98.6 % of the power of a tone on a bin, 94 % half a bin off.

use serde::Serialize;

use crate::drive::orders::CharacteristicOrder;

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

    /// Evaluates every indicator on `amplitude` into `out` (cleared first). An order
    /// above the reported band reads NaN.
    pub fn compute(&self, amplitude: &[f64], out: &mut Vec<IndicatorValue>) {
        out.clear();
        for o in &self.orders {
            let centre = (o.order / self.resolution).round();
            let value = if centre as usize >= amplitude.len() {
                f64::NAN
            } else {
                let c = centre as usize;
                band_bins_rms(
                    amplitude,
                    c.saturating_sub(self.band_bins),
                    c + self.band_bins,
                    self.enbw_bins,
                )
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
    ///
    /// Why: the model baseline of an order the healthy drive leaves empty (a fault
    /// order between the lines) is ~0, while a real or noisy record always has
    /// noise in that band; a limit below the noise would alarm on a healthy drive.
    pub fn noise_floor(&self, amplitude: &[f64], half_width_bins: usize) -> Vec<f64> {
        let mut powers = Vec::with_capacity(2 * half_width_bins + 1);
        self.orders
            .iter()
            .map(|o| {
                let c = (o.order / self.resolution).round() as usize;
                if c >= amplitude.len() {
                    return f64::NAN;
                }
                let lo = c.saturating_sub(half_width_bins).max(1);
                let hi = (c + half_width_bins).min(amplitude.len() - 1);
                powers.clear();
                powers.extend(amplitude[lo..=hi.max(lo)].iter().map(|a| a * a));
                powers.sort_by(f64::total_cmp);
                let median = powers[powers.len() / 2];
                let mean_power = median / std::f64::consts::LN_2;
                let band = (2 * self.band_bins + 1) as f64;
                (band * mean_power / self.enbw_bins).sqrt()
            })
            .collect()
    }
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
