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
use crate::drive::orders::{CharacteristicOrder, OrderOptions};
use crate::dsp::analysis::ChainSettings;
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
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AngleSource {
    /// `{prefix}/{machine}/encoder`, `AngleBatch`.
    Encoder,
    /// `{prefix}/{machine}/tacho`, `PulseBatch`.
    Tacho { pulses_per_rev: u32 },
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
    /// Commissioning in the daemon (`machines.ID.learn`; never with `calibration`), or none.
    pub learn: Option<crate::monitor::learning::LearnSettings>,
}

/// The settings of one machine's pipeline: the machine, and the analysis, threshold and
/// alarm sections it runs under.
#[derive(Debug, Clone)]
pub struct PipelineSettings {
    pub machine: MachineSettings,
    pub orders: Vec<CharacteristicOrder>,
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
        let orders = machine.drive.characteristic_orders(&OrderOptions {
            pin_fault_discs: machine.pin_fault_discs as u32,
            ..OrderOptions::default()
        });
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
        }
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
