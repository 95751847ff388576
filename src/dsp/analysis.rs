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
        self.each_block(accel, angle, |b, spectrum, averager, bank, env| {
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
            bank.compute_with_envelope(&averaged, &envelope_rms, &mut indicators);
            let noise_floor =
                bank.noise_floor_with_envelope(&averaged, &envelope_rms, floor_half_width_bins);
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
        for b in &self.blocks {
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
        self.bank
            .noise_floor_with_envelope(amplitude_rms, &self.envelope_rms(), half_width_bins)
    }

    /// The averaged envelope RMS order spectrum (empty without envelope indicators,
    /// before the first block, or after a block whose resonance band did not fit).
    pub fn envelope_rms(&self) -> Vec<f64> {
        self.envelope
            .as_ref()
            .map_or_else(Vec::new, |(_, _, a)| a.amplitude_rms())
    }

    /// The indicators of an averaged spectrum, in the order of the characteristic
    /// orders; envelope indicators from the envelope average as it is now.
    pub fn indicators_of(&self, amplitude_rms: &[f64]) -> Vec<IndicatorValue> {
        let mut out = Vec::new();
        self.bank
            .compute_with_envelope(amplitude_rms, &self.envelope_rms(), &mut out);
        out
    }
}
