//! Model-calibrated baselines and thresholds, cached per operating-point bin
//! (docs/reference.md §7).
//!
//! For each bin of [`BinSpec`], a [`BaselineSource`] (the caller's: the simulator
//! plus the same analysis as the daemon) gives the healthy drive's amplitude of every
//! indicator at the bin's centre. That *model baseline* sets the shape: which orders
//! matter and their ratios. Its absolute scale depends on k and the transfer path,
//! which a site does not know, so the scale is always explicit ([`ScaleSource`]):
//!
//! * `model_units`: the model's amplitudes as they are (simulated streams, the demo);
//! * `file`: a scale identified beforehand from healthy recordings;
//! * `learned`: the first `N` healthy blocks seen at the bin give the scale. Per
//!   block the scale estimate is the energy ratio `√(Σ vᵢ² / Σ bᵢ²)` over the
//!   indicators (dominated by the strong, well-measured mesh and rotation lines);
//!   the scale is the median of the `N` per-block estimates (robust to a few odd
//!   blocks). Until then the calibration is `learning { have, need }` and nothing is
//!   judged against it — never a silent guess.
//!
//! Then `alert = baseline × alert_factor`, `danger = baseline × danger_factor`.
//! An order that the healthy model leaves (almost) empty, e.g. a fault order with
//! a noise-free model, would get limits at numerical noise; so every baseline is
//! raised to at least `baseline_floor_ratio × max(baseline)` (default −60 dB).
//!
//! ## Never stalling ingestion
//!
//! [`CalibrationCache::request`] answers at once: `Ready`/`Learning` with the
//! calibration, `Pending` while a job runs, `Failed`, or — the first time a bin is
//! asked for — `Start(job)`. The caller runs [`CalibrationJob::run`] on a worker
//! thread (it only needs the job and the source) and hands the result back with
//! [`CalibrationCache::complete`]. Results of jobs started before a
//! [`CalibrationCache::reload`] are dropped (their version is stale).
//!
//! Calibration ids are stable: `{drive}-{bin label}-v{version}`, e.g.
//! `fca25g29-s4.0-t10.0-v1`; the version counts reloads. The scale source is a
//! separate field of the calibration and is cited beside the id.

use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;

use super::calibration_file::CalibrationFile;

use super::error::{CalibrationError, SettingsError};
use super::motion::ModelRun;
use super::operating_point::{BinKey, BinSpec, OperatingPoint};
use super::threshold::{ThresholdFactors, ThresholdSet, Thresholds};

/// The healthy baseline of every indicator at an operating point (the caller's model + analysis).
///
/// Called from a worker thread: share an implementation there as
/// `Arc<dyn BaselineSource + Send + Sync>`.
pub trait BaselineSource {
    /// `(indicator name, healthy RMS amplitude)` for every indicator, at `bin_centre`.
    fn baseline(&self, bin_centre: &OperatingPoint)
    -> Result<Vec<(String, f64)>, CalibrationError>;

    /// The same for a model that runs as `run` says (a block's measured speed, or its
    /// speed trace: [`ModelRun`]). By default: constant speed at `run`'s point.
    fn baseline_along(&self, run: &ModelRun) -> Result<Vec<(String, f64)>, CalibrationError> {
        self.baseline(&run.point())
    }
}

/// The drive part of a calibration id: the drive's name in lower case, keeping
/// `[a-z0-9_-]` (`FCA25 G29` → `fca25g29`), or `drive` if nothing is left.
pub fn drive_slug(name: &str) -> String {
    let s: String = name
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
        .map(|c| c.to_ascii_lowercase())
        .collect();
    if s.is_empty() { "drive".to_owned() } else { s }
}

/// Where the amplitude scale of a calibration comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ScaleSource {
    /// The model's own units (simulated data).
    ModelUnits,
    /// Learned from the first `blocks` healthy blocks at the bin.
    Learned { blocks: u32 },
    /// Read from a calibration file.
    File { path: String },
}

impl ScaleSource {
    /// `model_units`, `learned` or `file`.
    pub fn as_str(&self) -> &'static str {
        match self {
            ScaleSource::ModelUnits => "model_units",
            ScaleSource::Learned { .. } => "learned",
            ScaleSource::File { .. } => "file",
        }
    }
}

/// How the cache scales model baselines: the configured choice.
#[derive(Debug, Clone, PartialEq)]
pub enum ScaleMode {
    /// Use model units.
    ModelUnits,
    /// Learn the scale from the first `blocks` healthy blocks at each bin (≥ 1).
    Learned { blocks: u32 },
    /// A known scale, read from a calibration file at `path` by the caller.
    File { path: String, scale: f64 },
}

/// Where an indicator's limits come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LimitSource {
    /// The model baseline × the configured factors (on the power sum with the noise floor).
    Model,
    /// The healthy blocks of a calibration file at its false-alarm probability (the
    /// measured noise floor is already in them).
    Data,
}

impl LimitSource {
    pub fn as_str(self) -> &'static str {
        match self {
            LimitSource::Model => "model",
            LimitSource::Data => "data",
        }
    }
}

/// Whether a calibration can be judged against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "state")]
pub enum CalibrationState {
    Ready,
    /// The scale is being learned: `have` of `need` healthy blocks seen.
    Learning {
        have: u32,
        need: u32,
    },
}

/// Baselines and thresholds for one operating-point bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Calibration {
    /// Stable id, cited in every alarm: `fca25g29-s4.0-t10.0-v1`.
    pub id: String,
    pub bin: BinKey,
    /// The bin's centre.
    pub centre: OperatingPoint,
    /// Where the model was run: its (mean) speed [Hz] — the triggering block's measured
    /// speed, or the bin centre's when no block said — and whether it followed that
    /// block's speed trace (a varying bin, `bin.swing_percent` > 0).
    pub model_speed_hz: f64,
    pub model_traced: bool,
    /// The model's healthy amplitudes (after the floor), in model units.
    pub model_baselines: Vec<(String, f64)>,
    /// The baselines the thresholds are made from: `scale × model_baselines`.
    pub baselines: Vec<(String, f64)>,
    pub scale: ScaleSource,
    /// Sensor units per model unit (1 for model units; 0 while learning).
    pub scale_factor: f64,
    pub state: CalibrationState,
    /// Empty while learning.
    pub thresholds: ThresholdSet,
    /// Indicators whose limits come from data (a calibration file); any other is `model`.
    pub limit_sources: Vec<(String, LimitSource)>,
    /// The healthy noise floor of each indicator, frozen: per indicator the median of
    /// the measured floors of the bin's first [`CacheConfig::floor_blocks`] healthy
    /// blocks ([`CalibrationCache::observe_floor`]). Empty until then, and with
    /// `floor_blocks = 0`: each block's own floor is used ([`Self::limits_with_floor`]).
    pub noise_floors: Vec<(String, f64)>,
}

impl Calibration {
    /// The limits of an indicator, only when the calibration is ready.
    pub fn thresholds_for(&self, indicator: &str) -> Option<Thresholds> {
        match self.state {
            CalibrationState::Ready => self.thresholds.get(indicator),
            CalibrationState::Learning { .. } => None,
        }
    }

    pub fn is_ready(&self) -> bool {
        self.state == CalibrationState::Ready
    }

    /// Where an indicator's limits come from.
    pub fn limit_source(&self, indicator: &str) -> LimitSource {
        self.limit_sources
            .iter()
            .find(|(n, _)| n == indicator)
            .map_or(LimitSource::Model, |(_, s)| *s)
    }

    /// The baseline of an indicator (scaled).
    pub fn baseline(&self, indicator: &str) -> Option<f64> {
        self.baselines
            .iter()
            .find(|(n, _)| n == indicator)
            .map(|(_, b)| *b)
    }

    /// The frozen healthy noise floor of an indicator, once the bin has learned it.
    pub fn frozen_floor(&self, indicator: &str) -> Option<f64> {
        self.noise_floors
            .iter()
            .find(|(n, _)| n == indicator)
            .map(|(_, f)| *f)
    }

    /// The limits of an indicator measured with the noise floor `floor` in its band: the
    /// limits stand on the power sum of the model baseline and the floor (both raised by
    /// the same factor), so that an order the healthy model leaves empty is not judged
    /// against limits below the measurement's own noise (docs/calibration.md). Once the
    /// bin's healthy floor is frozen ([`Self::frozen_floor`]) the limits stand on the
    /// lower of the two: a fault that lifts the noise around its own orders (the smeared
    /// comb of impacts ringing the resonance under a swinging speed) must not lift its
    /// own limits with it, while a quieter measurement still gets its lower limits. A floor
    /// that is not finite and > 0 leaves the limits as calibrated. `None` while learning
    /// or for an unknown indicator.
    pub fn limits_with_floor(&self, indicator: &str, floor: f64) -> Option<Thresholds> {
        let t = self.thresholds_for(indicator)?;
        if self.limit_source(indicator) == LimitSource::Data {
            return Some(t);
        }
        let floor = match self.frozen_floor(indicator) {
            Some(f) if !(floor.is_finite() && floor > 0.0 && floor < f) => f,
            _ => floor,
        };
        match self.baseline(indicator) {
            Some(b) if floor.is_finite() && floor > 0.0 && b > 0.0 => {
                let s = b.hypot(floor) / b;
                Some(Thresholds {
                    alert: t.alert * s,
                    danger: t.danger * s,
                })
            }
            _ => Some(t),
        }
    }
}

/// Cache settings.
#[derive(Debug, Clone, PartialEq)]
pub struct CacheConfig {
    /// The drive's name, first part of every calibration id.
    pub drive: String,
    pub bins: BinSpec,
    pub factors: ThresholdFactors,
    pub scale: ScaleMode,
    /// Least baseline as a fraction of the largest one, in `[0, 1)`.
    pub baseline_floor_ratio: f64,
    /// The indicators every calibration must cover (empty: whatever the source gives).
    pub indicators: Vec<String>,
    /// A calibration file (`cyclomon calibrate`): its bins give the calibrations, no
    /// model runs; a bin it does not cover fails with the reason. Its path is in
    /// `scale` (`ScaleMode::File`).
    pub file: Option<Arc<CalibrationFile>>,
    /// Healthy blocks whose measured noise floors are frozen as the bin's reference
    /// (`thresholds.noise_floor_blocks`; 0, the default: every block's own floor).
    pub floor_blocks: u32,
}

impl CacheConfig {
    /// Model units, default bins and factors, a −60 dB floor.
    pub fn new(drive: impl Into<String>, indicators: Vec<String>) -> Self {
        Self {
            drive: drive.into(),
            bins: BinSpec::default(),
            factors: ThresholdFactors::default(),
            scale: ScaleMode::ModelUnits,
            baseline_floor_ratio: 1e-3,
            indicators,
            file: None,
            floor_blocks: 0,
        }
    }

    /// Keys: `bins.*`, `calibration.learn_blocks`, `calibration.scale`,
    /// `calibration.baseline_floor_ratio`.
    pub fn validate(&self) -> Result<(), SettingsError> {
        self.bins.validate()?;
        match &self.scale {
            ScaleMode::Learned { blocks } if *blocks == 0 => {
                return Err(SettingsError::new(
                    "calibration.learn_blocks",
                    blocks,
                    "an integer ≥ 1",
                ));
            }
            ScaleMode::File { scale, .. } if !(scale.is_finite() && *scale > 0.0) => {
                return Err(SettingsError::new(
                    "calibration.scale",
                    scale,
                    "a finite scale > 0",
                ));
            }
            _ => {}
        }
        if !(self.baseline_floor_ratio >= 0.0 && self.baseline_floor_ratio < 1.0) {
            return Err(SettingsError::new(
                "calibration.baseline_floor_ratio",
                self.baseline_floor_ratio,
                "a fraction in [0, 1)",
            ));
        }
        Ok(())
    }
}

/// A calibration to run off the ingestion path.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationJob {
    pub id: String,
    pub bin: BinKey,
    /// The bin's centre.
    pub centre: OperatingPoint,
    /// How the model runs: the triggering block's speed or trace at the bin's torque.
    pub model: ModelRun,
    version: u32,
}

impl CalibrationJob {
    /// Runs the model (slow: call it on a worker thread).
    pub fn run(&self, source: &dyn BaselineSource) -> CalibrationOutcome {
        CalibrationOutcome {
            job: self.clone(),
            result: source.baseline_along(&self.model),
        }
    }
}

/// The result of a job, to give back to [`CalibrationCache::complete`].
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationOutcome {
    pub job: CalibrationJob,
    pub result: Result<Vec<(String, f64)>, CalibrationError>,
}

/// The cache's answer for a bin.
#[derive(Debug, PartialEq)]
pub enum Lookup<'a> {
    /// First request: run this job and give the outcome back.
    Start(CalibrationJob),
    /// A job for this bin is running.
    Pending,
    /// The calibration exists; judge only when [`Calibration::is_ready`].
    Found(&'a Calibration),
    /// The calibration failed (kept until [`CalibrationCache::reload`] or
    /// [`CalibrationCache::retry`]).
    Failed(&'a CalibrationError),
}

#[derive(Debug)]
enum Entry {
    Pending,
    Found(Calibration, Learner),
    Failed(CalibrationError),
}

/// Per-block scale estimates while learning, and the healthy floors until frozen.
#[derive(Debug, Default)]
struct Learner {
    estimates: Vec<f64>,
    /// Blocks whose floors were taken, and per indicator the finite floors seen.
    floor_blocks: u32,
    floors: Vec<(String, Vec<f64>)>,
}

/// Calibrations per bin of one machine (the learned scale is a property of the
/// machine's sensor, so each machine has its own cache).
#[derive(Debug)]
pub struct CalibrationCache {
    cfg: CacheConfig,
    version: u32,
    entries: HashMap<BinKey, Entry>,
}

impl CalibrationCache {
    /// An empty cache; fails on invalid settings.
    pub fn new(cfg: CacheConfig) -> Result<Self, SettingsError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            version: 1,
            entries: HashMap::new(),
        })
    }

    pub fn config(&self) -> &CacheConfig {
        &self.cfg
    }

    /// The bin spec the keys come from.
    pub fn bins(&self) -> &BinSpec {
        &self.cfg.bins
    }

    /// The id a calibration of `bin` has in the current version.
    pub fn id_of(&self, bin: &BinKey) -> String {
        format!(
            "{}-{}-v{}",
            self.cfg.drive,
            self.cfg.bins.label(bin),
            self.version
        )
    }

    /// The bins span speed alone (a calibration file made without torque).
    pub fn speed_only(&self) -> bool {
        self.cfg.file.as_ref().is_some_and(|f| f.speed_only())
    }

    /// Answers at once; the first request for a bin returns the job to run (with a
    /// calibration file: the file's calibration, or why the file does not cover the bin).
    /// The model runs at the bin centre, at constant speed.
    pub fn request(&mut self, bin: BinKey) -> Lookup<'_> {
        self.request_with(bin, None)
    }

    /// [`Self::request`] with the model of a new bin's job: `model` (the triggering
    /// block's speed or trace, [`ModelRun::for_block`]), or the bin centre when `None`.
    pub fn request_with(&mut self, bin: BinKey, model: Option<ModelRun>) -> Lookup<'_> {
        if let Some(file) = &self.cfg.file
            && !self.entries.contains_key(&bin)
        {
            let path = match &self.cfg.scale {
                ScaleMode::File { path, .. } => path.as_str(),
                _ => "",
            };
            let entry = match file.calibration(&bin, path) {
                Ok(cal) => Entry::Found(cal, Learner::default()),
                Err(e) => Entry::Failed(e),
            };
            self.entries.insert(bin, entry);
        }
        if let std::collections::hash_map::Entry::Vacant(slot) = self.entries.entry(bin) {
            slot.insert(Entry::Pending);
            let centre = self.cfg.bins.centre(&bin);
            return Lookup::Start(CalibrationJob {
                id: self.id_of(&bin),
                bin,
                centre,
                model: model.unwrap_or_else(|| ModelRun::steady(centre)),
                version: self.version,
            });
        }
        match self.entries.get(&bin) {
            Some(Entry::Found(c, _)) => Lookup::Found(c),
            Some(Entry::Failed(e)) => Lookup::Failed(e),
            _ => Lookup::Pending,
        }
    }

    /// Whether the bin has an entry (pending, found or failed).
    pub fn knows(&self, bin: &BinKey) -> bool {
        self.entries.contains_key(bin)
    }

    /// The calibration of a bin, if there is one (ready or learning).
    pub fn get(&self, bin: &BinKey) -> Option<&Calibration> {
        match self.entries.get(bin) {
            Some(Entry::Found(c, _)) => Some(c),
            _ => None,
        }
    }

    /// Why the calibration of a bin failed, if it did.
    pub fn failure(&self, bin: &BinKey) -> Option<&CalibrationError> {
        match self.entries.get(bin) {
            Some(Entry::Failed(e)) => Some(e),
            _ => None,
        }
    }

    /// Stores a job's result. Returns the calibration's state, `Ok(None)` for a
    /// stale result (from before a reload, or for a bin no longer pending), or the
    /// error (which is also kept for the bin).
    pub fn complete(
        &mut self,
        outcome: CalibrationOutcome,
    ) -> Result<Option<CalibrationState>, CalibrationError> {
        let job = outcome.job;
        if job.version != self.version
            || !matches!(self.entries.get(&job.bin), Some(Entry::Pending))
        {
            return Ok(None);
        }
        match outcome.result.and_then(|b| self.build(&job, b)) {
            Ok(cal) => {
                let state = cal.state;
                self.entries
                    .insert(job.bin, Entry::Found(cal, Learner::default()));
                Ok(Some(state))
            }
            Err(e) => {
                self.entries.insert(job.bin, Entry::Failed(e.clone()));
                Err(e)
            }
        }
    }

    fn build(
        &self,
        job: &CalibrationJob,
        raw: Vec<(String, f64)>,
    ) -> Result<Calibration, CalibrationError> {
        let id = job.id.clone();
        // Keep the configured indicators' order; every one must be there.
        let picked: Vec<(String, f64)> = if self.cfg.indicators.is_empty() {
            raw
        } else {
            self.cfg
                .indicators
                .iter()
                .map(|name| {
                    raw.iter()
                        .find(|(n, _)| n == name)
                        .map(|(n, b)| (n.clone(), *b))
                        .ok_or_else(|| CalibrationError::MissingIndicator {
                            id: id.clone(),
                            indicator: name.clone(),
                        })
                })
                .collect::<Result<_, _>>()?
        };
        for (n, b) in &picked {
            if !(b.is_finite() && *b >= 0.0) {
                return Err(CalibrationError::BadBaseline {
                    id: id.clone(),
                    indicator: n.clone(),
                    value: *b,
                });
            }
        }
        let max = picked.iter().map(|(_, b)| *b).fold(0.0, f64::max);
        if max <= 0.0 {
            let indicator = picked.first().map(|(n, _)| n.clone()).unwrap_or_default();
            return Err(CalibrationError::BadBaseline {
                id,
                indicator,
                value: 0.0,
            });
        }
        let floor = self.cfg.baseline_floor_ratio * max;
        let model: Vec<(String, f64)> =
            picked.into_iter().map(|(n, b)| (n, b.max(floor))).collect();
        let (scale, scale_factor, state) = match &self.cfg.scale {
            ScaleMode::ModelUnits => (ScaleSource::ModelUnits, 1.0, CalibrationState::Ready),
            ScaleMode::File { path, scale } => (
                ScaleSource::File { path: path.clone() },
                *scale,
                CalibrationState::Ready,
            ),
            ScaleMode::Learned { blocks } => (
                ScaleSource::Learned { blocks: *blocks },
                0.0,
                CalibrationState::Learning {
                    have: 0,
                    need: *blocks,
                },
            ),
        };
        let mut cal = Calibration {
            id,
            bin: job.bin,
            centre: job.centre,
            model_speed_hz: job.model.speed_hz,
            model_traced: job.model.trace.is_some(),
            model_baselines: model,
            baselines: Vec::new(),
            scale,
            scale_factor,
            state,
            thresholds: ThresholdSet::new(),
            limit_sources: Vec::new(),
            noise_floors: Vec::new(),
        };
        if state == CalibrationState::Ready {
            apply_scale(&mut cal, scale_factor, &self.cfg.factors)?;
        }
        Ok(cal)
    }

    /// Feeds one healthy block's indicator values to a bin that is learning its
    /// scale. Blocks whose values give no usable estimate (non-finite, all zero) are
    /// skipped. Returns the state after the block, `None` when the bin is not
    /// learning (ready, pending, failed or unknown).
    pub fn observe(&mut self, bin: &BinKey, values: &[(&str, f64)]) -> Option<CalibrationState> {
        let factors = self.cfg.factors;
        let Some(Entry::Found(cal, learner)) = self.entries.get_mut(bin) else {
            return None;
        };
        let CalibrationState::Learning { need, .. } = cal.state else {
            return None;
        };
        let (mut num, mut den) = (0.0, 0.0);
        for (name, v) in values {
            let Some((_, b)) = cal.model_baselines.iter().find(|(n, _)| n == name) else {
                continue;
            };
            if v.is_finite() && *v >= 0.0 {
                num += v * v;
                den += b * b;
            }
        }
        if den > 0.0 && num > 0.0 {
            learner.estimates.push((num / den).sqrt());
        }
        let have = learner.estimates.len() as u32;
        if have < need {
            cal.state = CalibrationState::Learning { have, need };
            return Some(cal.state);
        }
        let scale = median(&mut learner.estimates);
        if apply_scale(cal, scale, &factors).is_err() {
            // Cannot happen for a finite scale > 0; keep learning rather than judge badly.
            learner.estimates.clear();
            cal.state = CalibrationState::Learning { have: 0, need };
            return Some(cal.state);
        }
        cal.state = CalibrationState::Ready;
        Some(cal.state)
    }

    /// Feeds one healthy block's measured noise floors (`(indicator, floor)`, the
    /// block's own, [`crate::dsp::IndicatorBank::noise_floor`]) to a bin whose floor is
    /// not frozen yet. After [`CacheConfig::floor_blocks`] blocks the median of each
    /// indicator's finite floors is frozen as [`Calibration::noise_floors`] (an
    /// indicator with none keeps the block's own). Returns true when this block froze
    /// them; false otherwise (frozen already, `floor_blocks = 0`, or no calibration).
    pub fn observe_floor(&mut self, bin: &BinKey, floors: &[(&str, f64)]) -> bool {
        let need = self.cfg.floor_blocks;
        let Some(Entry::Found(cal, learner)) = self.entries.get_mut(bin) else {
            return false;
        };
        if need == 0 || !cal.noise_floors.is_empty() || learner.floor_blocks >= need {
            return false;
        }
        for (name, f) in floors {
            let slot = match learner.floors.iter().position(|(n, _)| n == name) {
                Some(i) => i,
                None => {
                    learner.floors.push(((*name).to_string(), Vec::new()));
                    learner.floors.len() - 1
                }
            };
            if f.is_finite() && *f > 0.0 {
                learner.floors[slot].1.push(*f);
            }
        }
        learner.floor_blocks += 1;
        if learner.floor_blocks < need {
            return false;
        }
        cal.noise_floors = learner
            .floors
            .iter_mut()
            .filter(|(_, v)| !v.is_empty())
            .map(|(n, v)| (n.clone(), median(v)))
            .collect();
        learner.floors.clear();
        true
    }

    /// Lets a failed bin be tried again at its next request.
    pub fn retry(&mut self, bin: &BinKey) {
        if matches!(self.entries.get(bin), Some(Entry::Failed(_))) {
            self.entries.remove(bin);
        }
    }

    /// Drops every calibration and bumps the version (settings or model reloaded):
    /// the next requests start new jobs with new ids, and late results of old jobs
    /// are ignored.
    pub fn reload(&mut self, cfg: Option<CacheConfig>) -> Result<(), SettingsError> {
        if let Some(c) = cfg {
            c.validate()?;
            self.cfg = c;
        }
        self.version += 1;
        self.entries.clear();
        Ok(())
    }

    /// The current version (1 at start, +1 per reload).
    pub fn version(&self) -> u32 {
        self.version
    }

    /// Number of bins known (any state).
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

fn apply_scale(
    cal: &mut Calibration,
    scale: f64,
    factors: &ThresholdFactors,
) -> Result<(), CalibrationError> {
    let scaled: Vec<(String, f64)> = cal
        .model_baselines
        .iter()
        .map(|(n, b)| (n.clone(), b * scale))
        .collect();
    let set = ThresholdSet::from_baselines(scaled.iter().map(|(n, b)| (n.as_str(), *b)), factors)
        .map_err(|(indicator, value)| CalibrationError::BadBaseline {
        id: cal.id.clone(),
        indicator,
        value,
    })?;
    cal.baselines = scaled;
    cal.thresholds = set;
    cal.scale_factor = scale;
    Ok(())
}

/// Median (mean of the middle two for an even count); the slice is sorted in place.
fn median(x: &mut [f64]) -> f64 {
    x.sort_by(f64::total_cmp);
    let n = x.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        x[n / 2]
    } else {
        0.5 * (x[n / 2 - 1] + x[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::monitor::threshold::Factor;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// A model whose mesh amplitude grows with speed², rotation with speed.
    struct Toy {
        calls: AtomicUsize,
    }

    impl BaselineSource for Toy {
        fn baseline(&self, c: &OperatingPoint) -> Result<Vec<(String, f64)>, CalibrationError> {
            self.calls.fetch_add(1, Ordering::SeqCst);
            if c.torque_nm > 100.0 {
                return Err(CalibrationError::Source {
                    speed_hz: c.speed_hz,
                    torque_nm: c.torque_nm,
                    message: "torque beyond the model's range".into(),
                });
            }
            let s = c.speed_hz.abs();
            Ok(vec![
                ("rotation_1".into(), 0.01 * s),
                ("mesh_1".into(), 0.02 * s * s),
                ("housing_pin".into(), 0.0),
            ])
        }
    }

    fn toy() -> Toy {
        Toy {
            calls: AtomicUsize::new(0),
        }
    }

    fn names() -> Vec<String> {
        vec!["rotation_1".into(), "mesh_1".into(), "housing_pin".into()]
    }

    fn cache(scale: ScaleMode) -> CalibrationCache {
        let mut cfg = CacheConfig::new("fca25g29", names());
        cfg.factors = ThresholdFactors::new(Factor::Ratio(2.0), Factor::Ratio(4.0)).unwrap();
        cfg.scale = scale;
        CalibrationCache::new(cfg).unwrap()
    }

    fn bin(c: &CalibrationCache, s: f64, t: f64) -> BinKey {
        c.bins().bin_of(&OperatingPoint::new(s, t)).unwrap()
    }

    #[test]
    fn pending_then_ready() {
        let src = toy();
        let mut c = cache(ScaleMode::ModelUnits);
        let b = bin(&c, 4.0, 9.0);
        let Lookup::Start(job) = c.request(b) else {
            panic!("first request starts a job")
        };
        assert_eq!(job.id, "fca25g29-s4.0-t10.0-v1");
        assert_eq!(job.centre, OperatingPoint::new(4.0, 10.0));
        // Asked again while the job runs: pending, and no second job.
        assert_eq!(c.request(b), Lookup::Pending);
        assert_eq!(c.request(b), Lookup::Pending);
        // The job runs elsewhere (here: another thread), the cache does not wait.
        let outcome = std::thread::scope(|s| s.spawn(|| job.run(&src)).join().unwrap());
        assert_eq!(c.complete(outcome).unwrap(), Some(CalibrationState::Ready));
        let Lookup::Found(cal) = c.request(b) else {
            panic!()
        };
        assert!(cal.is_ready());
        assert_eq!(cal.scale, ScaleSource::ModelUnits);
        let t = cal.thresholds_for("mesh_1").unwrap();
        assert!((t.alert - 2.0 * 0.32).abs() < 1e-12);
        assert!((t.danger - 4.0 * 0.32).abs() < 1e-12);
        // The empty housing-pin order got the −60 dB floor, not zero limits.
        let hp = cal.baseline("housing_pin").unwrap();
        assert!((hp - 1e-3 * 0.32).abs() < 1e-15, "{hp}");
        assert_eq!(src.calls.load(Ordering::SeqCst), 1);
    }

    /// A job runs the model the block asked for (its speed, its trace) and the id and the
    /// calibration say which variation it serves; without a block, the bin centre.
    #[test]
    fn a_job_runs_the_model_of_the_block_that_opened_the_bin() {
        use crate::monitor::motion::{ModelRun, SpeedTrace};
        /// Remembers the speed and whether a trace came.
        struct Seen(std::sync::Mutex<Vec<(f64, bool)>>);
        impl BaselineSource for Seen {
            fn baseline(&self, _: &OperatingPoint) -> Result<Vec<(String, f64)>, CalibrationError> {
                unreachable!("the cache asks for the model run")
            }
            fn baseline_along(
                &self,
                run: &ModelRun,
            ) -> Result<Vec<(String, f64)>, CalibrationError> {
                self.0
                    .lock()
                    .unwrap()
                    .push((run.speed_hz, run.trace.is_some()));
                Ok(vec![
                    ("rotation_1".into(), 0.1),
                    ("mesh_1".into(), 0.2),
                    ("housing_pin".into(), 0.0),
                ])
            }
        }
        let src = Seen(std::sync::Mutex::new(Vec::new()));
        let mut c = cache(ScaleMode::ModelUnits);
        let steady = bin(&c, 4.05, 20.0);
        let Lookup::Start(j) = c.request_with(
            steady,
            Some(ModelRun::steady(OperatingPoint::new(4.05, 20.0))),
        ) else {
            panic!()
        };
        assert_eq!(j.id, "fca25g29-s4.0-t20.0-v1");
        c.complete(j.run(&src)).unwrap();
        let cal = c.get(&steady).unwrap();
        assert_eq!((cal.model_speed_hz, cal.model_traced), (4.05, false));
        assert_eq!(cal.centre, OperatingPoint::new(4.0, 20.0));
        let swinging = BinKey {
            swing_percent: 20,
            ..steady
        };
        let trace = SpeedTrace::new(vec![(0.0, 3.2), (4.0, 4.8), (8.0, 3.2)]).unwrap();
        let run = ModelRun {
            speed_hz: 4.0,
            torque_nm: 20.0,
            swing_percent: 20,
            trace: Some(Arc::new(trace)),
        };
        let Lookup::Start(j) = c.request_with(swinging, Some(run)) else {
            panic!("a swinging bin is a bin of its own")
        };
        assert_eq!(j.id, "fca25g29-s4.0-t20.0-w20-v1");
        c.complete(j.run(&src)).unwrap();
        assert!(c.get(&swinging).unwrap().model_traced);
        // No block: the bin centre, steady.
        let other = bin(&c, 6.0, 20.0);
        let Lookup::Start(j) = c.request(other) else {
            panic!()
        };
        c.complete(j.run(&src)).unwrap();
        assert_eq!(
            *src.0.lock().unwrap(),
            vec![(4.05, false), (4.0, true), (6.0, false)]
        );
    }

    #[test]
    fn each_bin_its_own_calibration_and_reload_changes_ids() {
        let src = toy();
        let mut c = cache(ScaleMode::ModelUnits);
        let slow = bin(&c, 2.0, 0.0);
        let fast = bin(&c, -8.0, 0.0);
        let Lookup::Start(j1) = c.request(slow) else {
            panic!()
        };
        let Lookup::Start(j2) = c.request(fast) else {
            panic!()
        };
        assert_eq!(j2.id, "fca25g29-s-8.0-t0.0-v1");
        c.complete(j2.run(&src)).unwrap();
        c.complete(j1.run(&src)).unwrap();
        let a = c.get(&slow).unwrap().thresholds_for("mesh_1").unwrap();
        let b = c.get(&fast).unwrap().thresholds_for("mesh_1").unwrap();
        assert!((b.alert / a.alert - 16.0).abs() < 1e-9);
        // Reload: new version, old results dropped, new ids.
        let Lookup::Start(stale) = c.request(bin(&c, 6.0, 0.0)) else {
            panic!()
        };
        c.reload(None).unwrap();
        assert!(c.is_empty());
        assert_eq!(c.complete(stale.run(&src)).unwrap(), None);
        let Lookup::Start(j) = c.request(slow) else {
            panic!()
        };
        assert_eq!(j.id, "fca25g29-s2.0-t0.0-v2");
    }

    #[test]
    fn the_healthy_floor_is_frozen_and_a_risen_floor_does_not_lift_the_limits() {
        let src = toy();
        let mut cfg = CacheConfig::new("fca25g29", names());
        cfg.factors = ThresholdFactors::new(Factor::Ratio(2.0), Factor::Ratio(4.0)).unwrap();
        cfg.floor_blocks = 3;
        let mut c = CalibrationCache::new(cfg).unwrap();
        let b = bin(&c, 4.0, 0.0);
        let Lookup::Start(j) = c.request(b) else {
            panic!()
        };
        c.complete(j.run(&src)).unwrap();
        let cal = c.get(&b).unwrap();
        // housing_pin: the model leaves it empty, its baseline is the −60 dB floor.
        let base = cal.baseline("housing_pin").unwrap();
        let t = cal.thresholds_for("housing_pin").unwrap();
        let at =
            |cal: &Calibration, floor: f64| cal.limits_with_floor("housing_pin", floor).unwrap();
        // Before freezing, each block's floor: power sum with the baseline.
        let s = base.hypot(0.05) / base;
        assert!((at(cal, 0.05).alert / (t.alert * s) - 1.0).abs() < 1e-12);
        assert!(
            (at(cal, 5.0).alert / at(cal, 0.05).alert - 5.0f64.hypot(base) / 0.05f64.hypot(base))
                .abs()
                < 1e-9
        );
        // Three healthy blocks, one odd: the median is frozen.
        for (k, f) in [0.05, 0.07, 0.06].into_iter().enumerate() {
            let froze = c.observe_floor(&b, &[("rotation_1", f64::NAN), ("housing_pin", f)]);
            assert_eq!(froze, k == 2, "block {k}");
        }
        assert!(!c.observe_floor(&b, &[("housing_pin", 9.0)]), "frozen once");
        let cal = c.get(&b).unwrap();
        assert_eq!(cal.frozen_floor("housing_pin"), Some(0.06));
        assert_eq!(
            cal.frozen_floor("rotation_1"),
            None,
            "no finite floor: none frozen"
        );
        let frozen = at(cal, 0.06);
        // A fault that lifts the block's floor 20 dB does not lift the limits...
        assert_eq!(at(cal, 0.6), frozen);
        assert_eq!(at(cal, f64::NAN), frozen);
        // ...a quieter block still gets its lower limits.
        assert!(at(cal, 0.03).alert < frozen.alert);
        assert_eq!(at(cal, 0.03), {
            let s = base.hypot(0.03) / base;
            Thresholds {
                alert: t.alert * s,
                danger: t.danger * s,
            }
        });
        // Indicators without a frozen floor keep the block's own.
        let r = cal.thresholds_for("rotation_1").unwrap();
        let rb = cal.baseline("rotation_1").unwrap();
        let got = cal.limits_with_floor("rotation_1", 1.0).unwrap();
        assert!((got.alert / (r.alert * rb.hypot(1.0) / rb) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_zero_floor_blocks_setting_keeps_each_blocks_own_floor() {
        let src = toy();
        let mut cfg = CacheConfig::new("fca25g29", names());
        cfg.floor_blocks = 0;
        let mut c = CalibrationCache::new(cfg).unwrap();
        let b = bin(&c, 4.0, 0.0);
        let Lookup::Start(j) = c.request(b) else {
            panic!()
        };
        c.complete(j.run(&src)).unwrap();
        for _ in 0..10 {
            assert!(!c.observe_floor(&b, &[("housing_pin", 0.05)]));
        }
        let cal = c.get(&b).unwrap();
        assert!(cal.noise_floors.is_empty());
        let lo = cal.limits_with_floor("housing_pin", 0.05).unwrap();
        let hi = cal.limits_with_floor("housing_pin", 0.5).unwrap();
        assert!(hi.alert > 9.0 * lo.alert);
    }

    #[test]
    fn failures_are_kept_and_can_be_retried() {
        let src = toy();
        let mut c = cache(ScaleMode::ModelUnits);
        let b = bin(&c, 4.0, 200.0);
        let Lookup::Start(j) = c.request(b) else {
            panic!()
        };
        let e = c.complete(j.run(&src)).unwrap_err();
        assert!(e.to_string().contains("torque beyond"));
        assert!(matches!(c.request(b), Lookup::Failed(_)));
        assert_eq!(c.failure(&b), Some(&e));
        c.retry(&b);
        assert!(matches!(c.request(b), Lookup::Start(_)));
    }

    #[test]
    fn bad_baselines_are_errors() {
        struct Bad(f64, bool);
        impl BaselineSource for Bad {
            fn baseline(&self, _: &OperatingPoint) -> Result<Vec<(String, f64)>, CalibrationError> {
                let mut v = vec![("rotation_1".into(), 0.1), ("mesh_1".into(), self.0)];
                if self.1 {
                    v.push(("housing_pin".into(), 0.0));
                }
                Ok(v)
            }
        }
        let mut c = cache(ScaleMode::ModelUnits);
        let b = bin(&c, 4.0, 0.0);
        let Lookup::Start(j) = c.request(b) else {
            panic!()
        };
        let e = c.complete(j.run(&Bad(0.1, false))).unwrap_err();
        assert!(
            matches!(e, CalibrationError::MissingIndicator { ref indicator, .. } if indicator == "housing_pin")
        );
        c.retry(&b);
        let Lookup::Start(j) = c.request(b) else {
            panic!()
        };
        let e = c.complete(j.run(&Bad(f64::NAN, true))).unwrap_err();
        assert!(
            matches!(e, CalibrationError::BadBaseline { ref indicator, .. } if indicator == "mesh_1")
        );
        assert!(e.to_string().contains("mesh_1"));
    }

    #[test]
    fn learned_scale_from_healthy_blocks() {
        let src = toy();
        let mut c = cache(ScaleMode::Learned { blocks: 20 });
        let b = bin(&c, 4.0, 0.0);
        let Lookup::Start(j) = c.request(b) else {
            panic!()
        };
        assert_eq!(
            c.complete(j.run(&src)).unwrap(),
            Some(CalibrationState::Learning { have: 0, need: 20 })
        );
        let cal = c.get(&b).unwrap();
        assert!(
            cal.thresholds_for("mesh_1").is_none(),
            "nothing is judged while learning"
        );
        // The real sensor reads 37× the model, with 10 % noise on each line.
        let k = 37.0;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(1.0, 0.1).unwrap();
        for blk in 0..20u32 {
            let v = [
                ("rotation_1", k * 0.04 * noise.sample(&mut rng)),
                ("mesh_1", k * 0.32 * noise.sample(&mut rng)),
                ("housing_pin", k * 0.00032 * noise.sample(&mut rng)),
            ];
            let st = c.observe(&b, &v).unwrap();
            if blk < 19 {
                assert_eq!(
                    st,
                    CalibrationState::Learning {
                        have: blk + 1,
                        need: 20
                    }
                );
            } else {
                assert_eq!(st, CalibrationState::Ready);
            }
        }
        let cal = c.get(&b).unwrap();
        assert_eq!(cal.scale, ScaleSource::Learned { blocks: 20 });
        assert!(
            (cal.scale_factor / k - 1.0).abs() < 0.05,
            "{}",
            cal.scale_factor
        );
        let t = cal.thresholds_for("mesh_1").unwrap();
        assert!((t.alert / (2.0 * k * 0.32) - 1.0).abs() < 0.05);
        // Once ready, more blocks change nothing.
        assert_eq!(c.observe(&b, &[("mesh_1", 1e6)]), None);
    }

    #[test]
    fn learning_skips_useless_blocks_and_a_file_scale_is_ready_at_once() {
        let src = toy();
        let mut c = cache(ScaleMode::Learned { blocks: 2 });
        let b = bin(&c, 4.0, 0.0);
        let Lookup::Start(j) = c.request(b) else {
            panic!()
        };
        c.complete(j.run(&src)).unwrap();
        let st = c
            .observe(&b, &[("mesh_1", f64::NAN), ("other", 3.0)])
            .unwrap();
        assert_eq!(st, CalibrationState::Learning { have: 0, need: 2 });
        let mut f = cache(ScaleMode::File {
            path: "site.toml".into(),
            scale: 5.0,
        });
        let Lookup::Start(j) = f.request(b) else {
            panic!()
        };
        assert_eq!(
            f.complete(j.run(&src)).unwrap(),
            Some(CalibrationState::Ready)
        );
        let cal = f.get(&b).unwrap();
        assert_eq!(
            cal.scale,
            ScaleSource::File {
                path: "site.toml".into()
            }
        );
        assert!((cal.thresholds_for("mesh_1").unwrap().alert - 2.0 * 5.0 * 0.32).abs() < 1e-12);
    }

    #[test]
    fn settings_are_validated() {
        let mut cfg = CacheConfig::new("d", vec![]);
        cfg.scale = ScaleMode::Learned { blocks: 0 };
        assert_eq!(
            CalibrationCache::new(cfg.clone()).unwrap_err().key,
            "calibration.learn_blocks"
        );
        cfg.scale = ScaleMode::File {
            path: "x".into(),
            scale: -1.0,
        };
        assert_eq!(
            CalibrationCache::new(cfg.clone()).unwrap_err().key,
            "calibration.scale"
        );
        cfg.scale = ScaleMode::ModelUnits;
        cfg.baseline_floor_ratio = 1.0;
        assert_eq!(
            CalibrationCache::new(cfg).unwrap_err().key,
            "calibration.baseline_floor_ratio"
        );
    }

    /// A calibration file gives the calibrations of the bins it covers at once (no model
    /// job), refuses the others with the reason, and a speed-only file bins by speed alone.
    #[test]
    fn a_calibration_file_answers_without_a_model_run() {
        use crate::monitor::calibration_file::{TorqueCoverage, build, tests_support};
        let file = build(tests_support::input(TorqueCoverage::None), &|_| {
            Ok(vec![1.0, 0.5])
        })
        .unwrap();
        let mut cfg = CacheConfig::new("d", vec!["a".into(), "b".into()]);
        cfg.scale = ScaleMode::File {
            path: "cal.toml".into(),
            scale: file.model.scale,
        };
        cfg.bins = file.bins;
        cfg.file = Some(Arc::new(file.clone()));
        let mut c = CalibrationCache::new(cfg).unwrap();
        assert!(c.speed_only());
        let at4 = file.bin_of(&OperatingPoint::new(4.0, f64::NAN)).unwrap();
        let Lookup::Found(cal) = c.request(at4) else {
            panic!("the file covers 4 Hz")
        };
        assert_eq!(cal.id, format!("{}-s4.0", file.id));
        assert_eq!(
            cal.scale,
            ScaleSource::File {
                path: "cal.toml".into()
            }
        );
        assert_eq!(cal.limit_source("a"), LimitSource::Data);
        let at8 = file.bin_of(&OperatingPoint::new(8.0, 3.0)).unwrap();
        let Lookup::Failed(e) = c.request(at8) else {
            panic!("the file does not cover 8 Hz")
        };
        assert!(
            e.to_string()
                .contains("does not cover the operating point s8.0"),
            "{e}"
        );
    }

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&mut []).is_nan());
    }
}
