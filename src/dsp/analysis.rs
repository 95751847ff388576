//! The one "stream → averaged order spectrum → indicators" chain, shared by
//! `cyclomon analyze` and the model baseline of the monitor
//! ([`crate::monitor::model_baseline`]), so that thresholds are calibrated with
//! exactly the analysis the measured data get.
//!
//! [`OrderTracker`] (angular resampling into blocks of R whole revolutions) →
//! [`OrderSpectrumAnalyzer`] (windowed FFT, RMS amplitude per order bin) →
//! [`SpectrumAverager`] → [`IndicatorBank`] (band RMS at the characteristic orders).
//!
//! Conventions: amplitudes are RMS (a sinusoid of peak A shows A/√2) in the input's
//! unit; orders are events per input revolution; the order resolution is 1/R.
//! The paper (§3) resamples the whole record at once; this chain is streaming, which
//! gives the same spectra block by block (see [`crate::dsp::tracker`]).

use super::DspError;
use super::envelope::{EnvelopeAnalyzer, EnvelopeBand};
use super::indicators::{IndicatorBank, IndicatorValue};
use super::spectrum::{Averaging, OrderSpectrumAnalyzer, SpectrumAverager};
use super::tracker::{OrderTracker, RevBlock, RevMotion, SpeedStats, TrackerSettings};
use super::window::WindowKind;
use crate::drive::orders::{CharacteristicOrder, IndicatorKind};

/// The analysis settings besides the tracker's.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainSettings {
    pub tracker: TrackerSettings,
    pub window: WindowKind,
    pub averaging: Averaging,
    /// Indicator band: ± this many bins around each order.
    pub band_bins: usize,
    /// The envelope order spectrum of the band around the resonance (for the
    /// envelope indicators), or none.
    pub envelope: Option<EnvelopeSettings>,
}

/// Where the demodulation band sits: `resonance_hz / speed ± half_width_orders`
/// orders, placed per block from its mean speed ([`crate::dsp::envelope`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeSettings {
    pub resonance_hz: f64,
    pub half_width_orders: f64,
}

impl EnvelopeSettings {
    /// The band at `speed_hz` (|speed|).
    pub fn band(&self, speed_hz: f64) -> EnvelopeBand {
        EnvelopeBand::around(self.resonance_hz / speed_hz.abs(), self.half_width_orders)
    }

    /// Whether the band at `speed_hz` lies within the order spectrum (up to
    /// `top_order`) and above the envelope's own orders (lower edge ≥ the half-band), so
    /// that the strong low lines are not in it.
    pub fn fits(&self, speed_hz: f64, top_order: f64) -> bool {
        let b = self.band(speed_hz);
        b.fits(top_order) && b.lo_order >= self.half_width_orders
    }

    /// The speeds [Hz] at which [`Self::fits`] holds: `(lowest, highest)`.
    pub fn speed_range_hz(&self, top_order: f64) -> (f64, f64) {
        let h = self.half_width_orders;
        (
            self.resonance_hz / (top_order - h),
            self.resonance_hz / (2.0 * h),
        )
    }
}

/// One finished block as a monitor sees it ([`OrderAnalysis::push_reports`]).
#[derive(Debug, Clone, PartialEq)]
pub struct BlockReport {
    /// Blocks emitted since the chain was made.
    pub index: u64,
    /// When the shaft passed the block's first and end angle [s, the tracker's clock].
    pub start_time_s: f64,
    pub end_time_s: f64,
    /// +1 forward, −1 backward.
    pub direction: i8,
    pub speed: SpeedStats,
    /// The averaged RMS order spectrum as of this block.
    pub averaged_rms: Vec<f64>,
    /// This block's own RMS order spectrum, unaveraged (empty unless asked for).
    pub block_rms: Vec<f64>,
    /// The indicators of `averaged_rms`, in the order of the characteristic orders.
    pub indicators: Vec<IndicatorValue>,
    /// The noise-only band RMS at each characteristic order ([`IndicatorBank::noise_floor`]).
    pub noise_floor: Vec<f64>,
    /// The averaged envelope RMS order spectrum as of this block (empty without
    /// envelope indicators, or when the block's resonance band does not fit the
    /// spectrum: the envelope indicators then read NaN and are not judged).
    pub envelope_rms: Vec<f64>,
    /// This block's own envelope spectrum (empty unless asked for, as `block_rms`).
    pub block_envelope: Vec<f64>,
    /// The block's revolutions one by one: its speed trace ([`RevMotion`]).
    pub revs: Vec<RevMotion>,
    /// The orders the resonance swept in this block, left out of its combs
    /// ([`swept_orders`]); `None` for a steady block or without a resonance.
    pub swept: Option<(f64, f64)>,
}

/// The least relative speed spread `(max − min) / (2·|mean|)` over a block's revolutions
/// at which [`swept_orders`] leaves the swept band out of the combs: the lowest spread a
/// block of a swinging calibration bin can have (class 5 % less its hysteresis,
/// [`crate::monitor::motion`]), so that every block judged against a swinging bin's
/// calibration reads its combs as that calibration's model did.
pub const SWEPT_MIN_SPREAD: f64 = 0.015;

/// Relative margin each side of the swept band, for the resonance's own width and the
/// window's main lobe.
pub const SWEPT_MARGIN: f64 = 0.1;

/// The orders a swinging block's combs leave out: from the lowest order the resonance
/// `resonance_hz` reached in a block of mean speed `mean_hz` whose revolutions are `revs`,
/// less a margin, up: `[f_n / (v_max·(1 + m)), ∞)`; `None` for a block steadier than
/// [`SWEPT_MIN_SPREAD`] (at a steady speed the harmonics at the resonance are lines, and
/// the strongest evidence of a local fault). Within the swept band the strikes' ringing
/// lands between the lines of every comb alike; above it a local fault's lines are
/// attenuated (the SDOF is mass-controlled there) and add mostly noise to a comb: with
/// them the pin comb of a ±20 % pin fault rose less than the rotation lines
/// (docs/diagnostic-power.md).
pub fn swept_orders(resonance_hz: f64, mean_hz: f64, revs: &[RevMotion]) -> Option<(f64, f64)> {
    let mean = mean_hz.abs();
    if !(resonance_hz.is_finite() && resonance_hz > 0.0 && mean.is_finite() && mean > 0.0) {
        return None;
    }
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for r in revs {
        let v = 1.0 / r.moving_s;
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        // A stop or a reversal within the block sweeps the resonance to any order.
        if r.standstill_s > 0.0 || r.direction != revs[0].direction {
            lo = 0.0;
        }
    }
    if !(hi > 0.0 && hi >= lo) || (hi - lo) / (2.0 * mean) < SWEPT_MIN_SPREAD {
        return None;
    }
    Some((resonance_hz / (hi * (1.0 + SWEPT_MARGIN)), f64::INFINITY))
}

/// Half-width [bins] of the neighbourhood the noise floor is read over: ± half an
/// order, at least 8 bins (what `cyclomon analyze` and the daemon both use).
pub fn floor_half_width_bins(resolution: f64) -> usize {
    ((0.5 / resolution).round() as usize).max(8)
}

/// The running chain: push samples, then read the averaged spectrum and indicators.
#[derive(Debug)]
pub struct OrderAnalysis {
    tracker: OrderTracker,
    analyzer: OrderSpectrumAnalyzer,
    averager: SpectrumAverager,
    bank: IndicatorBank,
    /// The envelope analysis, when an indicator reads it.
    envelope: Option<(EnvelopeSettings, EnvelopeAnalyzer, SpectrumAverager)>,
    blocks: Vec<RevBlock>,
    spectrum: Vec<f64>,
    envelope_spectrum: Vec<f64>,
    speed_min_hz: f64,
    speed_max_hz: f64,
    /// The swept band of the latest block ([`swept_orders`]): what
    /// [`Self::indicators_of`] and [`Self::noise_floor_of`] leave out of the combs.
    swept: Option<(f64, f64)>,
}

impl OrderAnalysis {
    /// Fails on settings out of range (K, R, overlap, averaging weight).
    pub fn new(settings: &ChainSettings, orders: &[CharacteristicOrder]) -> Result<Self, DspError> {
        let t = &settings.tracker;
        let tracker = OrderTracker::new(*t)?;
        let analyzer =
            OrderSpectrumAnalyzer::new(t.samples_per_rev, t.revs_per_block, settings.window)?;
        let averager = SpectrumAverager::new(settings.averaging)?;
        let bank = IndicatorBank::new(
            orders.to_vec(),
            settings.band_bins,
            analyzer.resolution(),
            analyzer.window().enbw_bins(),
        );
        let wants_envelope = orders
            .iter()
            .any(|o| matches!(o.kind, IndicatorKind::Envelope { .. }));
        let envelope = match settings.envelope {
            Some(e) if wants_envelope => Some((
                e,
                EnvelopeAnalyzer::new(t.samples_per_rev, t.revs_per_block, settings.window)?,
                SpectrumAverager::new(settings.averaging)?,
            )),
            _ => None,
        };
        Ok(Self {
            tracker,
            analyzer,
            averager,
            bank,
            envelope,
            blocks: Vec::new(),
            spectrum: Vec::new(),
            envelope_spectrum: Vec::new(),
            speed_min_hz: f64::INFINITY,
            speed_max_hz: 0.0,
            swept: None,
        })
    }

    /// Feeds acceleration and unwrapped angle samples (equally long); `on_block` sees
    /// every finished block with its (unaveraged) RMS order spectrum.
    pub fn push(
        &mut self,
        accel: &[f64],
        angle: &[f64],
        mut on_block: impl FnMut(&RevBlock, &[f64]),
    ) {
        self.each_block(accel, angle, |b, spectrum, _, _, _| on_block(b, spectrum));
    }

    /// Like [`OrderAnalysis::push`], for a monitor that judges every block: appends one
    /// [`BlockReport`] per finished block, with the running average as of that block,
    /// its indicators and the noise floor at each order (over ± `floor_half_width_bins`);
    /// with `keep_block`, the block's own spectrum too.
    pub fn push_reports(
        &mut self,
        accel: &[f64],
        angle: &[f64],
        floor_half_width_bins: usize,
        keep_block: bool,
        out: &mut Vec<BlockReport>,
    ) {
        self.push_reports_with(accel, angle, floor_half_width_bins, keep_block, out, |_| {});
    }

    /// [`OrderAnalysis::push_reports`], and `on_block` sees each finished block's
    /// angle-domain samples (the synchronous averages of the daemon's localisation).
    pub fn push_reports_with(
        &mut self,
        accel: &[f64],
        angle: &[f64],
        floor_half_width_bins: usize,
        keep_block: bool,
        out: &mut Vec<BlockReport>,
        mut on_block: impl FnMut(&RevBlock),
    ) {
        let resonance_hz = self.envelope.as_ref().map(|(e, _, _)| e.resonance_hz);
        self.each_block(accel, angle, |b, spectrum, averager, bank, env| {
            on_block(b);
            let swept = resonance_hz.and_then(|f| swept_orders(f, b.speed.mean_hz, &b.revs));
            let averaged = averager.amplitude_rms();
            let (envelope_rms, block_envelope) = match env {
                Some((avg, block)) => (
                    avg.amplitude_rms(),
                    if keep_block {
                        block.to_vec()
                    } else {
                        Vec::new()
                    },
                ),
                None => (Vec::new(), Vec::new()),
            };
            let mut indicators = Vec::with_capacity(bank.orders().len());
            bank.compute_outside(&averaged, &envelope_rms, swept, &mut indicators);
            let noise_floor =
                bank.noise_floor_outside(&averaged, &envelope_rms, floor_half_width_bins, swept);
            out.push(BlockReport {
                index: b.index,
                start_time_s: b.start_time_s,
                end_time_s: b.end_time_s,
                direction: b.direction,
                speed: b.speed,
                averaged_rms: averaged,
                block_rms: if keep_block {
                    spectrum.to_vec()
                } else {
                    Vec::new()
                },
                indicators,
                noise_floor,
                envelope_rms,
                block_envelope,
                revs: b.revs.clone(),
                swept,
            });
        });
    }

    /// Tracks, analyses and averages; `f` sees each finished block, its spectrum, the
    /// averager after it, the indicator bank, and the envelope averager and block
    /// envelope spectrum (none without envelope indicators or when the block's
    /// resonance band does not fit: the envelope average then restarts).
    #[allow(clippy::type_complexity)]
    fn each_block(
        &mut self,
        accel: &[f64],
        angle: &[f64],
        mut f: impl FnMut(
            &RevBlock,
            &[f64],
            &SpectrumAverager,
            &IndicatorBank,
            Option<(&SpectrumAverager, &[f64])>,
        ),
    ) {
        self.tracker.push(accel, angle, &mut self.blocks);
        let resonance_hz = self.envelope.as_ref().map(|(e, _, _)| e.resonance_hz);
        for b in &self.blocks {
            self.swept = resonance_hz.and_then(|f| swept_orders(f, b.speed.mean_hz, &b.revs));
            self.analyzer.process(&b.samples, &mut self.spectrum);
            self.averager.add(&self.spectrum);
            self.speed_min_hz = self.speed_min_hz.min(b.speed.min_hz);
            self.speed_max_hz = self.speed_max_hz.max(b.speed.max_hz);
            let env = match self.envelope.as_mut() {
                Some((s, analyzer, averager)) => {
                    if s.fits(b.speed.mean_hz, analyzer.top_order()) {
                        let band = s.band(b.speed.mean_hz);
                        analyzer.process(&b.samples, band, &mut self.envelope_spectrum);
                        averager.add(&self.envelope_spectrum);
                        Some((&*averager, self.envelope_spectrum.as_slice()))
                    } else {
                        averager.reset();
                        None
                    }
                }
                None => None,
            };
            f(b, &self.spectrum, &self.averager, &self.bank, env);
        }
        self.tracker.recycle(self.blocks.drain(..));
    }

    /// Starts afresh after a gap: drops the partial block and the average; the next
    /// pushed sample is at `next_time_s`.
    pub fn reset(&mut self, next_time_s: f64) {
        self.tracker.reset(next_time_s);
        self.averager.reset();
        if let Some((_, _, a)) = self.envelope.as_mut() {
            a.reset();
        }
    }

    /// Blocks averaged so far.
    pub fn blocks(&self) -> u64 {
        self.averager.count()
    }

    /// Order resolution [orders per bin] = 1/R.
    pub fn resolution(&self) -> f64 {
        self.analyzer.resolution()
    }

    /// Equivalent noise bandwidth of the window [bins].
    pub fn enbw_bins(&self) -> f64 {
        self.analyzer.window().enbw_bins()
    }

    /// Lowest and highest speed seen in the blocks [Hz] (∞, 0 before the first block).
    pub fn speed_range_hz(&self) -> (f64, f64) {
        (self.speed_min_hz, self.speed_max_hz)
    }

    /// The averaged RMS order spectrum (empty before the first block).
    pub fn amplitude_rms(&self) -> Vec<f64> {
        self.averager.amplitude_rms()
    }

    /// The noise-only band RMS at each characteristic order, estimated from the
    /// spectrum over ± `half_width_bins` ([`IndicatorBank::noise_floor`]).
    pub fn noise_floor_of(&self, amplitude_rms: &[f64], half_width_bins: usize) -> Vec<f64> {
        self.bank.noise_floor_outside(
            amplitude_rms,
            &self.envelope_rms(),
            half_width_bins,
            self.swept,
        )
    }

    /// The averaged envelope RMS order spectrum (empty without envelope indicators,
    /// before the first block, or after a block whose resonance band did not fit).
    pub fn envelope_rms(&self) -> Vec<f64> {
        self.envelope
            .as_ref()
            .map_or_else(Vec::new, |(_, _, a)| a.amplitude_rms())
    }

    /// The indicators of an averaged spectrum, in the order of the characteristic
    /// orders; envelope indicators from the envelope average as it is now; the combs
    /// without the latest block's swept band ([`swept_orders`]).
    pub fn indicators_of(&self, amplitude_rms: &[f64]) -> Vec<IndicatorValue> {
        let mut out = Vec::new();
        self.bank
            .compute_outside(amplitude_rms, &self.envelope_rms(), self.swept, &mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::orders::IndicatorKind;

    fn revs(speeds: &[f64]) -> Vec<RevMotion> {
        speeds
            .iter()
            .map(|&v| RevMotion {
                start_time_s: 0.0,
                moving_s: 1.0 / v,
                standstill_s: 0.0,
                direction: 1,
            })
            .collect()
    }

    #[test]
    fn the_swept_band_starts_under_the_resonance_at_the_highest_speed() {
        // ±20 % around 4 Hz: the resonance at 140 Hz reaches order 140/4.8 = 29.17.
        let r = revs(&[3.2, 4.0, 4.8, 4.0]);
        let (lo, hi) = swept_orders(140.0, 4.0, &r).expect("a swinging block");
        assert!((lo - 140.0 / (4.8 * 1.1)).abs() < 1e-12, "{lo}");
        assert_eq!(hi, f64::INFINITY);
        // A steady block (±1 %) keeps its combs whole, as does a block with no
        // resonance or no speed.
        let steady = revs(&[3.96, 4.0, 4.04]);
        assert_eq!(swept_orders(140.0, 4.0, &steady), None);
        assert_eq!(swept_orders(f64::NAN, 4.0, &r), None);
        assert_eq!(swept_orders(140.0, 0.0, &r), None);
        assert_eq!(swept_orders(140.0, 4.0, &[]), None);
        // 1.5 % is the least spread that a swinging bin's block can have.
        let edge = revs(&[4.0 * (1.0 - 0.0151), 4.0 * (1.0 + 0.0151)]);
        assert!(swept_orders(140.0, 4.0, &edge).is_some());
        let under = revs(&[4.0 * (1.0 - 0.0149), 4.0 * (1.0 + 0.0149)]);
        assert_eq!(swept_orders(140.0, 4.0, &under), None);
        // A stop within the block: swept down from the top speed, whatever the spread.
        let mut stop = revs(&[4.0, 4.01]);
        stop[1].standstill_s = 0.5;
        assert!(swept_orders(140.0, 4.0, &stop).is_some());
    }

    #[test]
    fn local_combs_leave_the_swept_band_out_healthy_ones_do_not() {
        let comb = |name: &str, suspect: &'static str, harmonics: Vec<f64>| CharacteristicOrder {
            name: name.into(),
            family: suspect,
            order: harmonics[0],
            suspect,
            kind: IndicatorKind::Comb { harmonics },
        };
        let orders = vec![
            comb("comb_housing_pin", "housing_pin", vec![4.0, 5.0, 40.0]),
            comb("comb_mesh", "mesh", vec![60.0]),
            comb("comb_disc_lobe", "disc_lobe", vec![40.0]),
        ];
        // Resolution 1 order per bin, ± 0 bins, ENBW 1: each line reads its own bin.
        let bank = IndicatorBank::new(orders, 0, 1.0, 1.0);
        let mut amp = vec![0.0; 100];
        amp[4] = 3.0;
        amp[5] = 4.0;
        amp[40] = 12.0;
        amp[60] = 7.0;
        let mut whole = Vec::new();
        bank.compute_outside(&amp, &[], None, &mut whole);
        assert_eq!(whole[0].amplitude_rms, 13.0);
        let mut cut = Vec::new();
        bank.compute_outside(&amp, &[], Some((26.5, f64::INFINITY)), &mut cut);
        assert_eq!(cut[0].amplitude_rms, 5.0, "harmonic 40 left out");
        assert_eq!(cut[1].amplitude_rms, 7.0, "the mesh comb is whole");
        assert!(
            cut[2].amplitude_rms.is_nan(),
            "no harmonic left: not judged"
        );
        let floors = bank.noise_floor_outside(&amp, &[], 2, Some((26.5, f64::INFINITY)));
        assert!(floors[2].is_nan());
        assert!(floors[0].is_finite() && floors[1].is_finite());
    }
}
