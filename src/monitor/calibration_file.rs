//! A calibration file: limits per operating-point bin made by `cyclomon calibrate` from
//! healthy recordings of one machine (docs/reference.md §7.1, docs/calibration.md).
//!
//! The file is TOML, versioned ([`FORMAT_VERSION`]), with an `id` that every alarm
//! cites (as `{id}-{bin label}`), the drive it is for (a fingerprint of the geometry:
//! a file made for another drive is refused), the analysis settings the statistics
//! hold for (refused under others), the identified SDOF and the scale from model units
//! to the sensor's unit, the source recordings (name, length, SHA-256) and its creation
//! time. Per bin and indicator it holds the healthy statistics
//! ([`super::healthy_stats::HealthyFit`]) and the alert and danger limits, and says
//! where each limit came from: `data` (the healthy blocks, at the stated false-alarm
//! probability) or `model` (too few blocks: the identified model's baseline × the
//! configured factors).
//!
//! [`CalibrationFile::calibration`] turns one bin into the [`Calibration`] the alarm
//! state judges against, through the same [`super::CalibrationCache`] as the model
//! calibrations (its `file` setting): there is one judging path.
//!
//! Without a torque the file spans speed alone (`torque = "none"`): its bins are keyed
//! at torque 0, and a block's torque is not looked at.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::calibration::{Calibration, CalibrationState, LimitSource, ScaleSource};
use super::error::CalibrationError;
use super::healthy_stats::{HealthyFit, MIN_EFFECTIVE_BLOCKS, MIN_SPREAD_DB};
use super::operating_point::{BinKey, BinSpec, OperatingPoint};
use super::threshold::{ThresholdFactors, ThresholdSet, Thresholds};
use crate::error::{Classify, ExitCode};

/// The version this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// Danger is set at this fraction of the alert false-alarm probability.
pub const DANGER_PFA_RATIO: f64 = 0.01;

/// A calibration file that cannot be used (exit code 64: a bad configuration value).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationFileError {
    #[error("calibration file {path}: cannot read it: {message}")]
    Read { path: String, message: String },
    #[error("calibration file {path}: not a calibration: {message}")]
    Malformed { path: String, message: String },
    #[error(
        "calibration file {path}: version {found} is unknown (this cyclomon reads version {FORMAT_VERSION}; make it again with `cyclomon calibrate`)"
    )]
    Version { path: String, found: i64 },
    #[error(
        "calibration file {path}: made for drive `{file_drive}` (fingerprint {file_fp}), but the machine's drive is `{drive}` (fingerprint {fp}): calibrate this drive"
    )]
    Drive {
        path: String,
        file_drive: String,
        file_fp: String,
        drive: String,
        fp: String,
    },
    #[error(
        "calibration file {path}: made with {key} = {file_value}, but the analysis runs with {value}: its statistics do not hold (use the same setting or calibrate again)"
    )]
    Analysis {
        path: String,
        key: String,
        file_value: String,
        value: String,
    },
    #[error(
        "calibration file {path}: made for machine `{file_machine}`, not `{machine}`: its limits are another machine's (calibrate this machine, or give the file to machine `{file_machine}`)"
    )]
    Machine {
        path: String,
        file_machine: String,
        machine: String,
    },
}

impl Classify for CalibrationFileError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::Usage
    }
}

/// What the bins span.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TorqueCoverage {
    /// Speed × torque bins.
    Binned,
    /// Speed alone (the recordings had no torque).
    None,
}

/// How the limits were made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Statistics {
    /// `lognormal`.
    pub distribution: String,
    /// Per-block false-alarm probability of the machine's alert (any indicator).
    pub pfa_alert: f64,
    /// The same for danger (`DANGER_PFA_RATIO × pfa_alert`).
    pub pfa_danger: f64,
    /// Per indicator: `pfa / indicators` (Bonferroni).
    pub pfa_alert_per_indicator: f64,
    pub pfa_danger_per_indicator: f64,
    pub min_effective_blocks: f64,
    pub min_spread_db: f64,
    /// The model's factors (for limits from the model).
    pub alert_factor: f64,
    pub danger_factor: f64,
}

/// The analysis the statistics hold for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalysisInfo {
    pub samples_per_rev: usize,
    pub revs_per_block: usize,
    pub overlap: f64,
    pub window: String,
    pub band_bins: usize,
    pub average_alpha: f64,
}

/// The identified model and the scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelInfo {
    pub fn_hz: f64,
    pub zeta: f64,
    pub stiffness_n_per_m: f64,
    /// Sensor units per model unit.
    pub scale: f64,
    /// How the SDOF was found: `identified` or `configured` (identification failed).
    pub sdof_source: String,
    /// The torque the model ran at when the recordings had none [N·m].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nominal_torque_nm: Option<f64>,
}

/// One source recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceInfo {
    pub name: String,
    pub samples: u64,
    pub duration_s: f64,
    pub sha256: String,
    /// Blocks it gave.
    pub blocks: u64,
}

/// One indicator in one bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IndicatorLimits {
    pub name: String,
    /// `data` or `model`.
    pub source: LimitSource,
    pub blocks: u64,
    pub effective_blocks: f64,
    pub lag1_correlation: f64,
    /// Mean and standard deviation of ln(value).
    pub log_mean: f64,
    pub log_sd: f64,
    /// exp(log_mean).
    pub median: f64,
    /// The model's healthy amplitude at the bin centre × scale.
    pub model_baseline: f64,
    pub alert: f64,
    pub danger: f64,
}

/// One operating-point bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinLimits {
    pub label: String,
    pub reverse: bool,
    pub speed_index: u32,
    pub torque_index: i32,
    pub speed_hz: f64,
    pub torque_nm: f64,
    pub blocks: u64,
    pub indicator: Vec<IndicatorLimits>,
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub version: u32,
    pub id: String,
    pub machine: String,
    pub drive: String,
    pub drive_fingerprint: String,
    /// RFC 3339, UTC.
    pub created: String,
    pub torque: TorqueCoverage,
    pub statistics: Statistics,
    pub analysis: AnalysisInfo,
    pub bins: BinSpec,
    pub model: ModelInfo,
    pub sources: Vec<SourceInfo>,
    pub bin: Vec<BinLimits>,
}

/// The fingerprint of a drive: the first 16 hex digits of the SHA-256 of its geometry.
pub fn drive_fingerprint(drive: &crate::drive::DriveGeometry) -> String {
    use sha2::Digest;
    let d = sha2::Sha256::digest(format!("{drive:?}").as_bytes());
    d.iter().take(8).map(|b| format!("{b:02x}")).collect()
}

/// The SHA-256 of some bytes, in hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl CalibrationFile {
    /// Reads and checks a file (syntax, version, limits in order).
    pub fn read(path: &Path) -> Result<Self, CalibrationFileError> {
        let text = std::fs::read_to_string(path).map_err(|e| CalibrationFileError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a file's text; `path` names it in errors.
    pub fn parse(text: &str, path: &str) -> Result<Self, CalibrationFileError> {
        let malformed = |message: String| CalibrationFileError::Malformed {
            path: path.to_string(),
            message,
        };
        // The version first, so that a file of another version is refused as such.
        let value: toml::Table =
            toml::from_str(text).map_err(|e| malformed(e.to_string().trim_end().to_string()))?;
        match value.get("version").and_then(toml::Value::as_integer) {
            Some(v) if v == i64::from(FORMAT_VERSION) => {}
            Some(found) => {
                return Err(CalibrationFileError::Version {
                    path: path.to_string(),
                    found,
                });
            }
            None => return Err(malformed("no integer `version`".into())),
        }
        let file: CalibrationFile =
            toml::from_str(text).map_err(|e| malformed(e.to_string().trim_end().to_string()))?;
        file.bins
            .validate()
            .map_err(|e| malformed(format!("[bins]: {e}")))?;
        if !(file.model.scale.is_finite() && file.model.scale > 0.0) {
            return Err(malformed(format!(
                "model.scale = {}: allowed a finite scale > 0",
                file.model.scale
            )));
        }
        for b in &file.bin {
            for i in &b.indicator {
                if Thresholds::new(i.alert, i.danger).is_none() {
                    return Err(malformed(format!(
                        "bin {} indicator {}: alert {} and danger {} must satisfy 0 < alert < danger",
                        b.label, i.name, i.alert, i.danger
                    )));
                }
            }
        }
        Ok(file)
    }

    /// The file as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Refuses the file for another drive (by fingerprint).
    pub fn check_drive(
        &self,
        path: &str,
        drive: &crate::drive::DriveGeometry,
    ) -> Result<(), CalibrationFileError> {
        let fp = drive_fingerprint(drive);
        if fp != self.drive_fingerprint {
            return Err(CalibrationFileError::Drive {
                path: path.to_string(),
                file_drive: self.drive.clone(),
                file_fp: self.drive_fingerprint.clone(),
                drive: drive.name.clone(),
                fp,
            });
        }
        Ok(())
    }

    /// Refuses the file for another machine than the one it was made of (its healthy
    /// statistics are that machine's, whatever the drive type).
    pub fn check_machine(&self, path: &str, machine: &str) -> Result<(), CalibrationFileError> {
        if self.machine != machine {
            return Err(CalibrationFileError::Machine {
                path: path.to_string(),
                file_machine: self.machine.clone(),
                machine: machine.to_string(),
            });
        }
        Ok(())
    }

    /// Refuses the file under other analysis settings than it was made with.
    pub fn check_analysis(
        &self,
        path: &str,
        now: &AnalysisInfo,
    ) -> Result<(), CalibrationFileError> {
        let f = &self.analysis;
        let pairs = [
            (
                "analysis.samples_per_rev",
                f.samples_per_rev.to_string(),
                now.samples_per_rev.to_string(),
            ),
            (
                "analysis.revs_per_block",
                f.revs_per_block.to_string(),
                now.revs_per_block.to_string(),
            ),
            (
                "analysis.overlap",
                f.overlap.to_string(),
                now.overlap.to_string(),
            ),
            ("analysis.window", f.window.clone(), now.window.clone()),
            (
                "analysis.band_bins",
                f.band_bins.to_string(),
                now.band_bins.to_string(),
            ),
            (
                "analysis.average_alpha",
                f.average_alpha.to_string(),
                now.average_alpha.to_string(),
            ),
        ];
        for (key, file_value, value) in pairs {
            if file_value != value {
                return Err(CalibrationFileError::Analysis {
                    path: path.to_string(),
                    key: key.to_string(),
                    file_value,
                    value,
                });
            }
        }
        Ok(())
    }

    /// The bins span speed alone.
    pub fn speed_only(&self) -> bool {
        self.torque == TorqueCoverage::None
    }

    /// The bin of an operating point in this file's terms (torque ignored for a
    /// speed-only file).
    pub fn bin_of(&self, p: &OperatingPoint) -> Option<BinKey> {
        let p = if self.speed_only() {
            OperatingPoint::new(p.speed_hz, 0.0)
        } else {
            *p
        };
        self.bins.bin_of(&p)
    }

    /// The label of a bin: `s4.0-t10.0`, or `s4.0` for a speed-only file.
    pub fn label(&self, key: &BinKey) -> String {
        let l = self.bins.label(key);
        if self.speed_only() {
            l.split("-t").next().unwrap_or(&l).to_string()
        } else {
            l
        }
    }

    /// The labels of the bins the file covers, for messages.
    pub fn covered(&self) -> String {
        let v: Vec<&str> = self.bin.iter().map(|b| b.label.as_str()).collect();
        v.join(", ")
    }

    /// The calibration of a bin; an error naming the covered bins when the file has none.
    pub fn calibration(&self, key: &BinKey, path: &str) -> Result<Calibration, CalibrationError> {
        let b = self
            .bin
            .iter()
            .find(|b| {
                b.reverse == key.reverse
                    && b.speed_index == key.speed_index
                    && b.torque_index == key.torque_index
            })
            .ok_or_else(|| CalibrationError::NotCovered {
                file: path.to_string(),
                bin: self.label(key),
                covered: self.covered(),
            })?;
        let mut thresholds = ThresholdSet::new();
        let mut sources = Vec::new();
        for i in &b.indicator {
            let t = Thresholds::new(i.alert, i.danger).ok_or_else(|| {
                CalibrationError::BadBaseline {
                    id: self.id.clone(),
                    indicator: i.name.clone(),
                    value: i.alert,
                }
            })?;
            thresholds.insert(&i.name, t);
            sources.push((i.name.clone(), i.source));
        }
        let baseline = |i: &IndicatorLimits| match i.source {
            LimitSource::Data => i.median,
            LimitSource::Model => i.model_baseline,
        };
        Ok(Calibration {
            id: format!("{}-{}", self.id, b.label),
            bin: *key,
            centre: OperatingPoint::new(b.speed_hz, b.torque_nm),
            model_speed_hz: b.speed_hz,
            model_traced: false,
            model_baselines: b
                .indicator
                .iter()
                .map(|i| (i.name.clone(), i.model_baseline / self.model.scale))
                .collect(),
            baselines: b
                .indicator
                .iter()
                .map(|i| (i.name.clone(), baseline(i)))
                .collect(),
            scale: ScaleSource::File {
                path: path.to_string(),
            },
            scale_factor: self.model.scale,
            state: CalibrationState::Ready,
            thresholds,
            limit_sources: sources,
            noise_floors: Vec::new(),
        })
    }
}

/// One healthy block: its operating point and the value of every indicator (in the
/// order of [`BuildInput::indicators`]).
#[derive(Debug, Clone, PartialEq)]
pub struct HealthyBlock {
    pub point: OperatingPoint,
    pub values: Vec<f64>,
}

/// Everything [`build`] needs besides the model.
#[derive(Debug, Clone)]
pub struct BuildInput {
    pub machine: String,
    pub drive: crate::drive::DriveGeometry,
    pub created: String,
    pub torque: TorqueCoverage,
    pub bins: BinSpec,
    pub analysis: AnalysisInfo,
    pub indicators: Vec<String>,
    /// Per-block false-alarm probability of the machine's alert.
    pub pfa: f64,
    pub factors: ThresholdFactors,
    /// Least model baseline as a fraction of the largest (as the model calibration).
    pub baseline_floor_ratio: f64,
    /// The SDOF the model runs with.
    pub model: ModelInfo,
    /// Per recording: what it is and its blocks in order.
    pub runs: Vec<(SourceInfo, Vec<HealthyBlock>)>,
}

/// Builds the file: per bin the data cover, the log-normal statistics of every indicator
/// and its limits — from the data where there are enough effective blocks, else from
/// `model(bin centre)` (healthy amplitudes in model units, the indicators' order) × the
/// scale × the factors. The scale (sensor units per model unit) is the median over bins
/// of `√(Σ median² / Σ model²)`.
pub fn build(
    input: BuildInput,
    model: &dyn Fn(&OperatingPoint) -> Result<Vec<f64>, CalibrationError>,
) -> Result<CalibrationFile, CalibrationError> {
    let m = input.indicators.len().max(1) as f64;
    let pfa_a = input.pfa / m;
    let pfa_d = input.pfa * DANGER_PFA_RATIO / m;
    let key_of = |p: &OperatingPoint| {
        let p = match input.torque {
            TorqueCoverage::None => OperatingPoint::new(p.speed_hz, 0.0),
            TorqueCoverage::Binned => *p,
        };
        input.bins.bin_of(&p)
    };
    // bin → per recording → per indicator → values.
    let mut by_bin: std::collections::BTreeMap<BinKey, Vec<Vec<Vec<f64>>>> = Default::default();
    let runs = input.runs.len();
    for (r, (_, blocks)) in input.runs.iter().enumerate() {
        for b in blocks {
            let Some(key) = key_of(&b.point) else {
                continue;
            };
            let slot = by_bin
                .entry(key)
                .or_insert_with(|| vec![vec![Vec::new(); input.indicators.len()]; runs]);
            for (j, v) in b.values.iter().enumerate().take(input.indicators.len()) {
                slot[r][j].push(*v);
            }
        }
    }
    let mut fits = Vec::new();
    let mut ratios = Vec::new();
    for (key, per_run) in &by_bin {
        let centre = input.bins.centre(key);
        let raw = model(&centre)?;
        let max = raw.iter().copied().fold(0.0, f64::max);
        let floor = input.baseline_floor_ratio * max;
        let model_b: Vec<f64> = raw.iter().map(|b| b.max(floor)).collect();
        let ind_fits: Vec<Option<HealthyFit>> = (0..input.indicators.len())
            .map(|j| {
                let runs: Vec<Vec<f64>> = per_run.iter().map(|r| r[j].clone()).collect();
                HealthyFit::fit(&runs)
            })
            .collect();
        let (num, den) = ind_fits
            .iter()
            .zip(&model_b)
            .filter_map(|(f, b)| f.map(|f| (f.median().powi(2), b * b)))
            .fold((0.0, 0.0), |(a, c), (x, y)| (a + x, c + y));
        if num > 0.0 && den > 0.0 {
            ratios.push((num / den).sqrt());
        }
        fits.push((*key, centre, model_b, ind_fits));
    }
    ratios.sort_by(f64::total_cmp);
    let scale = match ratios.len() {
        0 => 1.0,
        n if n % 2 == 1 => ratios[n / 2],
        n => 0.5 * (ratios[n / 2 - 1] + ratios[n / 2]),
    };
    let mut file = CalibrationFile {
        version: FORMAT_VERSION,
        id: String::new(),
        machine: input.machine.clone(),
        drive: input.drive.name.clone(),
        drive_fingerprint: drive_fingerprint(&input.drive),
        created: input.created.clone(),
        torque: input.torque,
        statistics: Statistics {
            distribution: "lognormal".into(),
            pfa_alert: input.pfa,
            pfa_danger: input.pfa * DANGER_PFA_RATIO,
            pfa_alert_per_indicator: pfa_a,
            pfa_danger_per_indicator: pfa_d,
            min_effective_blocks: MIN_EFFECTIVE_BLOCKS,
            min_spread_db: MIN_SPREAD_DB,
            alert_factor: input.factors.alert(),
            danger_factor: input.factors.danger(),
        },
        analysis: input.analysis.clone(),
        bins: input.bins,
        model: ModelInfo {
            scale,
            ..input.model.clone()
        },
        sources: input.runs.iter().map(|(s, _)| s.clone()).collect(),
        bin: Vec::new(),
    };
    for (key, centre, model_b, ind_fits) in fits {
        let label = file.label(&key);
        let mut indicator = Vec::new();
        for ((name, fit), mb) in input.indicators.iter().zip(&ind_fits).zip(&model_b) {
            let model_baseline = mb * scale;
            let (source, alert, danger) = match fit {
                Some(f) if f.is_enough() => (LimitSource::Data, f.limit(pfa_a), f.limit(pfa_d)),
                _ => (
                    LimitSource::Model,
                    model_baseline * input.factors.alert(),
                    model_baseline * input.factors.danger(),
                ),
            };
            if Thresholds::new(alert, danger).is_none() {
                return Err(CalibrationError::BadBaseline {
                    id: label.clone(),
                    indicator: name.clone(),
                    value: alert,
                });
            }
            let nan = f64::NAN;
            indicator.push(IndicatorLimits {
                name: name.clone(),
                source,
                blocks: fit.map_or(0, |f| f.blocks as u64),
                effective_blocks: fit.map_or(0.0, |f| f.effective_blocks),
                lag1_correlation: fit.map_or(nan, |f| f.lag1),
                log_mean: fit.map_or(nan, |f| f.log_mean),
                log_sd: fit.map_or(nan, |f| f.log_sd),
                median: fit.map_or(nan, |f| f.median()),
                model_baseline,
                alert,
                danger,
            });
        }
        let blocks = indicator.iter().map(|i| i.blocks).max().unwrap_or(0);
        file.bin.push(BinLimits {
            label,
            reverse: key.reverse,
            speed_index: key.speed_index,
            torque_index: key.torque_index,
            speed_hz: centre.speed_hz,
            torque_nm: centre.torque_nm,
            blocks,
            indicator,
        });
    }
    // The id: machine, creation time, and the sources' hashes.
    let hashes: String = file.sources.iter().map(|s| s.sha256.as_str()).collect();
    let stamp: String = input
        .created
        .chars()
        .filter(char::is_ascii_alphanumeric)
        .collect::<String>()
        .to_ascii_lowercase();
    file.id = format!(
        "{}-{}-{}",
        input.machine,
        stamp,
        &sha256_hex(hashes.as_bytes())[..8]
    );
    Ok(file)
}

/// `YYYY-MM-DDTHH:MM:SSZ` of a time in seconds since the Unix epoch.
pub fn rfc3339_utc(unix_s: i64) -> String {
    let days = unix_s.div_euclid(86_400);
    let secs = unix_s.rem_euclid(86_400);
    // Civil from days (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(mo <= 2);
    format!(
        "{y:04}-{mo:02}-{d:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// Inputs shared by the unit tests of the monitor.
#[cfg(test)]
pub(crate) mod tests_support {
    use super::*;
    use crate::drive::DriveGeometry;
    use crate::monitor::threshold::Factor;

    /// 40 blocks at 4 Hz of two indicators, `a` near 1 and `b` at 0.5.
    pub(crate) fn input(torque: TorqueCoverage) -> BuildInput {
        let blocks: Vec<HealthyBlock> = (0..40)
            .map(|i| HealthyBlock {
                point: OperatingPoint::new(4.0, f64::NAN),
                values: vec![1.0 + 0.01 * (i % 5) as f64, 0.5],
            })
            .collect();
        let source = SourceInfo {
            name: "h".into(),
            samples: 1,
            duration_s: 1.0,
            sha256: sha256_hex(b"h"),
            blocks: 40,
        };
        input_of(vec![(source, blocks)], torque, Some(9.0))
    }

    /// The inputs of a build of indicators `a` and `b` from `runs`, with the model run at
    /// `nominal_torque_nm`.
    pub(crate) fn input_of(
        runs: Vec<(SourceInfo, Vec<HealthyBlock>)>,
        torque: TorqueCoverage,
        nominal_torque_nm: Option<f64>,
    ) -> BuildInput {
        BuildInput {
            machine: "m1".into(),
            drive: DriveGeometry::fca25g29(),
            created: "2026-12-18T03:00:00Z".into(),
            torque,
            bins: BinSpec::default(),
            analysis: AnalysisInfo {
                samples_per_rev: 512,
                revs_per_block: 87,
                overlap: 0.5,
                window: "hann".into(),
                band_bins: 1,
                average_alpha: 0.5,
            },
            indicators: vec!["a".into(), "b".into()],
            pfa: 1e-4,
            factors: ThresholdFactors::new(Factor::Ratio(2.0), Factor::Ratio(4.0)).unwrap(),
            baseline_floor_ratio: 1e-3,
            model: ModelInfo {
                fn_hz: 140.0,
                zeta: 5e-4,
                stiffness_n_per_m: 2e13,
                scale: 1.0,
                sdof_source: "identified".into(),
                nominal_torque_nm,
            },
            runs,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::DriveGeometry;

    fn input(runs: Vec<(SourceInfo, Vec<HealthyBlock>)>, torque: TorqueCoverage) -> BuildInput {
        super::tests_support::input_of(runs, torque, None)
    }

    fn source(name: &str, blocks: u64) -> SourceInfo {
        SourceInfo {
            name: name.into(),
            samples: 1000,
            duration_s: 1.0,
            sha256: sha256_hex(name.as_bytes()),
            blocks,
        }
    }

    /// 4 Hz with many blocks (data limits), 6 Hz with 5 (model limits); the sensor reads
    /// 10× the model.
    fn example() -> CalibrationFile {
        let blocks = |speed: f64, n: usize| -> Vec<HealthyBlock> {
            (0..n)
                .map(|i| HealthyBlock {
                    point: OperatingPoint::new(speed, 9.0),
                    values: vec![10.0 * (1.0 + 0.05 * ((i * 7 % 11) as f64 - 5.0) / 5.0), 0.1],
                })
                .collect()
        };
        let mut b = blocks(4.0, 60);
        b.extend(blocks(6.0, 5));
        build(
            input(vec![(source("h1", 65), b)], TorqueCoverage::Binned),
            &|_| Ok(vec![1.0, 0.0]),
        )
        .unwrap()
    }

    #[test]
    fn limits_come_from_data_where_there_are_enough_blocks() {
        let f = example();
        assert!((f.model.scale - 10.0).abs() < 0.2, "{}", f.model.scale);
        assert_eq!(f.bin.len(), 2);
        let at4 = &f.bin[0];
        assert_eq!(at4.label, "s4.0-t10.0");
        assert_eq!(at4.indicator[0].source, LimitSource::Data);
        let a = &at4.indicator[0];
        assert!(a.alert > a.median && a.danger > a.alert && a.alert < 2.0 * a.median);
        let at6 = &f.bin[1];
        assert_eq!(at6.indicator[0].source, LimitSource::Model);
        // Model: scale × 1 × factor 2; the empty order: floored at 1e-3 of the largest.
        let s = f.model.scale;
        assert!((at6.indicator[0].alert - 2.0 * s).abs() < 1e-9);
        assert!((at6.indicator[1].alert - 2.0 * s * 1e-3).abs() < 1e-9);
        assert!(f.id.starts_with("m1-20261218t030000z-"), "{}", f.id);
    }

    #[test]
    fn the_file_round_trips_and_gives_the_bins_calibration() {
        let f = example();
        let text = f.to_toml();
        let back = CalibrationFile::parse(&text, "cal.toml").unwrap();
        assert_eq!(back.bin[0].indicator[0].alert, f.bin[0].indicator[0].alert);
        let key = back.bin_of(&OperatingPoint::new(4.1, 8.0)).unwrap();
        let cal = back.calibration(&key, "cal.toml").unwrap();
        assert_eq!(cal.id, format!("{}-s4.0-t10.0", f.id));
        assert_eq!(cal.limit_source("a"), LimitSource::Data);
        // Data limits are not raised by the block's noise floor; model ones are.
        let t = cal.thresholds_for("a").unwrap();
        assert_eq!(cal.limits_with_floor("a", 1e3), Some(t));
        let m = cal.limits_with_floor("b", 1e3).unwrap();
        assert!(m.alert > cal.thresholds_for("b").unwrap().alert);
        let far = back.bin_of(&OperatingPoint::new(9.0, 9.0)).unwrap();
        let e = back.calibration(&far, "cal.toml").unwrap_err();
        assert!(e.to_string().contains("s9.0-t10.0"), "{e}");
        assert!(e.to_string().contains("s4.0-t10.0, s6.0-t10.0"), "{e}");
    }

    #[test]
    fn bad_files_are_refused_with_the_reason() {
        let f = example();
        let text = f.to_toml();
        let v2 = text.replace("version = 1", "version = 2");
        assert!(matches!(
            CalibrationFile::parse(&v2, "c.toml"),
            Err(CalibrationFileError::Version { found: 2, .. })
        ));
        let e = CalibrationFile::parse("bin = 3", "c.toml").unwrap_err();
        assert!(e.to_string().contains("version"), "{e}");
        let e = CalibrationFile::parse(&format!("{text}\nextra = 1\n"), "c.toml").unwrap_err();
        assert!(matches!(e, CalibrationFileError::Malformed { .. }), "{e}");
        let mut other = DriveGeometry::fca25g29();
        other.lobes += 1;
        let e = f.check_drive("c.toml", &other).unwrap_err();
        assert!(e.to_string().contains("calibrate this drive"), "{e}");
        assert!(f.check_drive("c.toml", &DriveGeometry::fca25g29()).is_ok());
        let mut a = f.analysis.clone();
        a.revs_per_block = 40;
        let e = f.check_analysis("c.toml", &a).unwrap_err();
        assert!(e.to_string().contains("analysis.revs_per_block"), "{e}");
        assert!(f.check_machine("c.toml", "m1").is_ok());
        let e = f.check_machine("c.toml", "press2").unwrap_err();
        assert_eq!(e.exit_code(), ExitCode::Usage);
        assert!(
            e.to_string()
                .contains("made for machine `m1`, not `press2`"),
            "{e}"
        );
    }

    #[test]
    fn a_file_without_torque_spans_speed_alone() {
        let blocks: Vec<HealthyBlock> = (0..40)
            .map(|i| HealthyBlock {
                point: OperatingPoint::new(4.0, f64::NAN),
                values: vec![1.0 + 0.01 * (i % 5) as f64, 0.5],
            })
            .collect();
        let f = build(
            input(vec![(source("h", 40), blocks)], TorqueCoverage::None),
            &|_| Ok(vec![1.0, 0.5]),
        )
        .unwrap();
        assert_eq!(f.bin.len(), 1);
        assert_eq!(f.bin[0].label, "s4.0");
        let key = f.bin_of(&OperatingPoint::new(4.0, f64::NAN)).unwrap();
        assert!(f.calibration(&key, "c").is_ok());
    }

    #[test]
    fn utc_times_are_civil() {
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339_utc(1_798_000_000), "2026-12-23T04:26:40Z");
        assert_eq!(rfc3339_utc(951_782_400), "2000-02-29T00:00:00Z");
    }
}
