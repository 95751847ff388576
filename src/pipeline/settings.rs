//! The validated settings of one machine's pipeline: the analysis, threshold and alarm
//! sections of the configuration and the machine itself, as the daemon and `cyclomon
//! analyze` both run them.
//!
//! The configuration file (`configs/cyclomon.toml`, loaded and validated by
//! `service::config`) is one way to make them; `analyze` takes the same sections from the
//! same file (the embedded default unless `--config` is given) and overrides single values
//! from its flags. [`PipelineSettings`] is what a [`super::MachinePipeline`] is built from.
//!
//! Units: speeds in Hz of the input shaft, torques in N·m, times in s unless a name says
//! otherwise; threshold factors are amplitude ratios over the healthy baseline.

use crate::drive::DriveGeometry;
use crate::drive::families::FamilyPlan;
use crate::drive::orders::{CharacteristicOrder, OrderOptions};
use crate::dsp::analysis::{ChainSettings, EnvelopeSettings};
use crate::dsp::spectrum::Averaging;
use crate::dsp::tracker::TrackerSettings;
use crate::dsp::window::WindowKind;
use crate::model::simulator::SimConfig;
use crate::monitor::alarm::{AlarmConfig, Hysteresis, SpeedWindow};
use crate::monitor::calibration::{CacheConfig, ScaleMode, drive_slug};
use crate::monitor::diagnosis::DEFAULT_TOLERANCE;
use crate::monitor::efficiency::EfficiencySettings;
use crate::monitor::quality::QualityConfig;
use crate::monitor::{
    BinSpec, Calibration, CalibrationCache, CalibrationError, Factor, Lookup, ModelBaseline,
    OperatingPoint, SettingsError, ThresholdFactors,
};

/// `[analysis]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct AnalysisSettings {
    pub samples_per_rev: usize,
    pub revs_per_block: usize,
    pub overlap: f64,
    pub window: WindowKind,
    pub band_bins: usize,
    /// Weight of the newest block in the exponential average of the power spectrum (1: none).
    pub average_alpha: f64,
}

/// `[thresholds]`, validated: factors on the healthy baseline (amplitude ratios).
#[derive(Debug, Clone, PartialEq)]
pub struct ThresholdSettings {
    pub alert_factor: f64,
    pub danger_factor: f64,
    pub speed_bin_hz: f64,
    pub torque_bin_nm: f64,
    /// Healthy blocks per bin whose noise floors are frozen as its reference (0: none).
    pub noise_floor_blocks: u32,
}

/// `[alarms]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct AlarmSettings {
    pub on_delay_blocks: u32,
    pub off_delay_blocks: u32,
    pub hysteresis: f64,
    pub latching: bool,
    pub no_data_timeout_s: f64,
    pub history_len: usize,
}

/// Where a machine's shaft angle comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AngleSource {
    /// `{prefix}/{machine}/encoder`, `AngleBatch`.
    Encoder,
    /// `{prefix}/{machine}/tacho`, `PulseBatch`.
    Tacho { pulses_per_rev: u32 },
    /// No angle stream: estimated from one accelerometer channel
    /// ([`MachineSettings::tacholess_channel`]; `machines.ID.tacholess`,
    /// [`crate::dsp::tacholess`]).
    Tacholess(crate::dsp::tacholess::TacholessSettings),
}

impl AngleSource {
    /// The name in the configuration (`machines.ID.angle_source`) and in status.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Encoder => "encoder",
            Self::Tacho { .. } => "tacho",
            Self::Tacholess(_) => "tacholess",
        }
    }
}

/// Where a machine's torque comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TorqueSource {
    /// `{prefix}/{machine}/torque`; `initial_nm` until the first batch.
    Stream { initial_nm: f64 },
    /// A configured constant [N·m].
    Fixed { nm: f64 },
}

impl TorqueSource {
    /// The torque to assume before any measurement [N·m].
    pub fn initial_nm(&self) -> f64 {
        match *self {
            Self::Stream { initial_nm } => initial_nm,
            Self::Fixed { nm } => nm,
        }
    }
}

/// One monitored machine, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct MachineSettings {
    pub id: String,
    /// `fca25g29` or the drive file's path as written.
    pub drive_name: String,
    pub drive: DriveGeometry,
    pub accel_channels: Vec<String>,
    pub angle_source: AngleSource,
    /// The index in `accel_channels` of the channel a tacholess angle is estimated from
    /// (`machines.ID.tacholess.channel`; 0, the first, otherwise).
    pub tacholess_channel: usize,
    pub torque: TorqueSource,
    pub speed_min_hz: f64,
    pub speed_max_hz: f64,
    /// Discs whose lobes strike a damaged housing pin (1 to the drive's discs): the
    /// housing-pin fault order is this × 1 per input revolution.
    pub pin_fault_discs: usize,
    /// Encoder angle [deg] at which disc 1's eccentricity points at pin 1
    /// (`machines.ID.pin_offset_deg`; `analyze`'s localisation), |x| < 360.
    pub pin_offset_deg: f64,
    /// How the model's amplitudes are scaled to the sensor's.
    pub amplitude_scale: ScaleMode,
    /// The calibration file judged against (`machines.ID.calibration`), if any.
    pub calibration: Option<std::sync::Arc<crate::monitor::CalibrationFile>>,
    /// Efficiency monitoring (`machines.ID.efficiency`; needs the torque stream), or none.
    pub efficiency: Option<EfficiencySettings>,
    /// The resonance the envelope indicators demodulate around (`machines.ID.resonance_hz`)
    /// [Hz]; `None`: the model's f_n.
    pub resonance_hz: Option<f64>,
    /// Commissioning in the daemon (`machines.ID.learn`; never with `calibration`), or none.
    pub learn: Option<crate::monitor::learning::LearnSettings>,
}

/// The settings of one machine's pipeline: the machine, and the analysis, threshold and
/// alarm sections it runs under.
#[derive(Debug, Clone)]
pub struct PipelineSettings {
    pub machine: MachineSettings,
    /// The indicators: the per-order lines, then the family combs of `families`.
    pub orders: Vec<CharacteristicOrder>,
    /// Each family's comb and envelope harmonics, derived from the drive
    /// ([`crate::drive::families`]).
    pub families: FamilyPlan,
    pub samples_per_rev: usize,
    pub revs_per_block: usize,
    pub overlap: f64,
    pub window: WindowKind,
    pub averaging: Averaging,
    pub band_bins: usize,
    pub alarm: AlarmConfig,
    pub cache: CacheConfig,
    pub quality: QualityConfig,
    /// The model the calibration runs (its sample rate is set from the stream).
    pub model: SimConfig,
    pub no_data_timeout_ns: i64,
    /// Copy each channel's averaged spectrum into the block output.
    pub keep_spectra: bool,
    /// Copy each channel's own (unaveraged) block spectrum into the block output
    /// (`analyze`: the record's linear average and the order map are made of them).
    pub keep_block_spectra: bool,
}

impl PipelineSettings {
    /// The pipeline of `machine` under these sections of the configuration.
    pub fn new(
        a: &AnalysisSettings,
        t: &ThresholdSettings,
        al: &AlarmSettings,
        machine: &MachineSettings,
    ) -> Result<Self, SettingsError> {
        let opts = OrderOptions {
            pin_fault_discs: machine.pin_fault_discs as u32,
            ..OrderOptions::default()
        };
        let mut orders = machine.drive.characteristic_orders(&opts);
        let families = FamilyPlan::new(
            &machine.drive,
            &opts,
            a.samples_per_rev,
            a.revs_per_block,
            a.window.main_lobe_half_width_bins(),
            a.band_bins,
        );
        orders.extend(families.indicators());
        let averaging = if a.average_alpha >= 1.0 {
            Averaging::Exponential { alpha: 1.0 }
        } else {
            Averaging::Exponential {
                alpha: a.average_alpha,
            }
        };
        let alarm = AlarmConfig {
            on_delay: al.on_delay_blocks,
            off_delay: al.off_delay_blocks,
            hysteresis: Hysteresis::Fraction(al.hysteresis),
            latching: al.latching,
            window: SpeedWindow {
                min_hz: machine.speed_min_hz,
                max_hz: machine.speed_max_hz,
                hysteresis_hz: (0.1f64).min(machine.speed_min_hz),
            },
            ..AlarmConfig::default()
        };
        alarm.validate()?;
        let factors = ThresholdFactors::new(
            Factor::Ratio(t.alert_factor),
            Factor::Ratio(t.danger_factor),
        )?;
        let cache = CacheConfig {
            bins: BinSpec {
                speed_band_hz: t.speed_bin_hz,
                torque_band_nm: t.torque_bin_nm,
                ..BinSpec::default()
            },
            factors,
            scale: machine.amplitude_scale.clone(),
            file: machine.calibration.clone(),
            floor_blocks: t.noise_floor_blocks,
            ..CacheConfig::new(
                drive_slug(&machine.drive.name),
                orders.iter().map(|o| o.name.clone()).collect(),
            )
        };
        let mut cache = cache;
        if let Some(f) = &machine.calibration {
            cache.bins = f.bins;
        }
        cache.validate()?;
        Ok(Self {
            machine: machine.clone(),
            orders,
            families,
            samples_per_rev: a.samples_per_rev,
            revs_per_block: a.revs_per_block,
            overlap: a.overlap,
            window: a.window,
            averaging,
            band_bins: a.band_bins,
            alarm,
            cache,
            quality: QualityConfig {
                // The daemon reports a missing encoder from its timeout, not per block.
                encoder_required: false,
                ..QualityConfig::default()
            },
            model: SimConfig {
                snr_db: None,
                ..SimConfig::table2()
            },
            no_data_timeout_ns: (al.no_data_timeout_s * 1e9) as i64,
            keep_spectra: true,
            keep_block_spectra: false,
        })
    }

    /// These settings judging against calibration file `file` (read from `path`), as
    /// `machines.ID.calibration = "FILE"` would: its bins and its scale.
    pub fn with_calibration_file(
        &self,
        file: std::sync::Arc<crate::monitor::CalibrationFile>,
        path: &str,
    ) -> Result<Self, SettingsError> {
        let mut s = self.clone();
        let scale = ScaleMode::File {
            path: path.to_string(),
            scale: file.model.scale,
        };
        s.machine.amplitude_scale = scale.clone();
        s.cache.scale = scale;
        s.cache.bins = file.bins;
        s.cache.file = Some(std::sync::Arc::clone(&file));
        s.machine.calibration = Some(file);
        s.cache.validate()?;
        Ok(s)
    }

    /// The order-analysis chain of a channel sampled at `fs` whose first sample is at
    /// `start_time_s` on the pipeline's clock.
    pub fn chain(&self, fs: f64, start_time_s: f64) -> ChainSettings {
        ChainSettings {
            tracker: TrackerSettings {
                min_speed_hz: self.machine.speed_min_hz,
                start_time_s,
                // A robot joint's short moves and reversals keep their data.
                span_reversals: true,
                ..TrackerSettings::new(fs, self.samples_per_rev, self.revs_per_block)
                    .with_overlap(self.overlap)
            },
            window: self.window,
            averaging: self.averaging,
            band_bins: self.band_bins,
            envelope: Some(EnvelopeSettings {
                resonance_hz: self.resonance_hz(),
                half_width_orders: self.families.envelope_half_width,
            }),
        }
    }

    /// The resonance the envelope indicators demodulate [Hz]: `machines.ID.resonance_hz`
    /// (`analyze --resonance-hz`) when set, else the model's f_n (the one `cyclomon
    /// calibrate` identified, or the default model's).
    pub fn resonance_hz(&self) -> f64 {
        self.machine
            .resonance_hz
            .unwrap_or(self.model.sdof.natural_hz)
    }

    /// What this configuration cannot judge, one sentence each (a warning at start and
    /// in status): families the block length does not resolve, and a resonance band
    /// outside the order spectrum at the monitored speeds (then the envelope
    /// indicators are not judged there), or above the sample rate's band `fs`
    /// (`None`: not known yet).
    pub fn unresolved(&self, fs: Option<f64>) -> Vec<String> {
        let mut out: Vec<String> = self
            .families
            .unresolved
            .iter()
            .map(|u| u.to_string())
            .collect();
        // A calibration file made before the family indicators: they are not judged.
        if let Some(f) = &self.cache.file {
            let missing: Vec<&str> = self
                .orders
                .iter()
                .map(|o| o.name.as_str())
                .filter(|n| {
                    !f.bin
                        .iter()
                        .any(|b| b.indicator.iter().any(|i| i.name == *n))
                })
                .collect();
            if !missing.is_empty() {
                out.push(format!(
                    "calibration file `{}` has no limits for {}: those indicators are not \
                     judged and no component alarm can rise from them; make the file again \
                     with `cyclomon calibrate`",
                    f.id,
                    missing.join(", ")
                ));
            }
        }
        let f_n = self.resonance_hz();
        let half = self.families.envelope_half_width;
        let top = self.families.top_order;
        let (lo, hi) = (self.machine.speed_min_hz, self.machine.speed_max_hz);
        let env = EnvelopeSettings {
            resonance_hz: f_n,
            half_width_orders: half,
        };
        if lo > 0.0 && !(env.fits(lo, top) && env.fits(hi, top)) {
            let (a, b) = env.speed_range_hz(top);
            // The window of `analyze` is the record's own speed range: four digits say it.
            let (lo, hi) = (round_sig(lo, 4), round_sig(hi, 4));
            out.push(format!(
                "the envelope indicators are judged only between {a:.2} and {b:.2} Hz of the \
                 monitored {lo} to {hi} Hz: their band around the resonance ({f_n} Hz, ± {half} \
                 orders) must lie above order {half} and within the order spectrum (up to order \
                 {top}); set machines.ID.resonance_hz, raise analysis.samples_per_rev or narrow \
                 the speed window"
            ));
        }
        if let Some(fs) = fs
            && f_n + half * hi >= 0.5 * fs
        {
            out.push(format!(
                "the sample rate {fs} Hz is below the resonance band ({f_n} Hz + {half}                  orders at {hi} Hz needs more than {} Hz): the envelope indicators see no                  resonance",
                2.0 * (f_n + half * hi)
            ));
        }
        out
    }

    /// The model baseline of this machine for a stream sampled at `fs`: the healthy model
    /// analysed by the same chain as the data (what the calibration runs).
    pub fn baseline(&self, fs: f64) -> ModelBaseline {
        ModelBaseline::new(
            self.machine.drive.clone(),
            SimConfig {
                fs_hz: fs,
                ..self.model.clone()
            },
            self.chain(fs, 0.0),
            self.orders.clone(),
        )
    }

    /// The calibration of the operating-point bin of `point` for a stream sampled at `fs`,
    /// made as the daemon's calibration thread makes it (the same id and numbers as the
    /// calibration a [`super::MachinePipeline`] judges that bin's blocks against). `Ok(None)`
    /// for a point outside every bin (not finite, or at standstill).
    pub fn calibrate_at(
        &self,
        fs: f64,
        point: &OperatingPoint,
    ) -> Result<Option<Calibration>, CalibrationError> {
        let Some(bin) = self.cache.bins.bin_of(point) else {
            return Ok(None);
        };
        let mut cache = CalibrationCache::new(self.cache.clone()).map_err(|source| {
            CalibrationError::Settings {
                id: self.cache.drive.clone(),
                source,
            }
        })?;
        // A new cache starts every bin it is asked for.
        if let Lookup::Start(job) = cache.request(bin) {
            cache.complete(job.run(&self.baseline(fs)))?;
        }
        Ok(cache.get(&bin).cloned())
    }

    /// Shared-order tolerance of the diagnosis: half a bin, at least 0.01 orders.
    pub fn tolerance(&self) -> f64 {
        DEFAULT_TOLERANCE.max(0.5 / self.revs_per_block.max(1) as f64)
    }
}

/// `x` rounded to `digits` significant digits (for messages: `3.999999833` → `4`).
fn round_sig(x: f64, digits: i32) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(digits - 1 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

#[cfg(test)]
mod tests {
    use super::round_sig;

    #[test]
    fn a_record_speed_reads_with_four_digits() {
        assert_eq!(round_sig(3.999999833034393, 4), 4.0);
        assert_eq!(round_sig(3.9999999999994795, 4), 4.0);
        assert_eq!(round_sig(0.5, 4), 0.5);
        assert_eq!(round_sig(12.3456, 4), 12.35);
        assert_eq!(round_sig(0.0123456, 4), 0.01235);
        assert_eq!(round_sig(0.0, 4), 0.0);
        assert!(round_sig(f64::NAN, 4).is_nan());
    }
}
