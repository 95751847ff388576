//! Measured diagnostic power (issue 11 item 4; docs/diagnostic-power.md): the simulator's
//! faulty and healthy drives judged block by block by the daemon's own pipeline, and
//! what came out counted.
//!
//! A **trial** is one run of the simulator at a variable speed profile: `warmup_blocks`
//! healthy blocks (the model calibrates the bin, the averaged spectrum settles), then a
//! fault of one family at one severity, one position (pin, lobe or roller, varied with
//! the seed) and one SNR, judged for `window_blocks` blocks after its onset. From the
//! alarms and blocks the [`MachinePipeline`] hands out it records
//!
//! * **detected**: a component alarm (`housing_pin`, `disc_lobe`, …, docs/alarms.md)
//!   raised to `alert` or `danger` in one of those blocks, and in which block;
//! * the **first suspect** of the first such alarm, and whether the right component is
//!   among its suspects at all;
//! * **the old rule**: whether the fault family's own per-order indicator (`housing_pin`,
//!   `disc_lobe`, `output_roller`: the band RMS at the fault order) reached `alert` under
//!   the same delays and hysteresis in the same blocks — what an alarm per order would have
//!   said on the same run;
//! * **the located part**: the record's synchronous averages as `analyze --localise`
//!   computes them ([`super::localisation`]), the fault's blocks against the same run's
//!   healthy warm-up as the reference; right when the family's test is significant and
//!   names the damaged part.
//!
//! A **healthy run** is the same drive without a fault for many blocks; every component
//! alarm it raises is a false alarm.
//!
//! The noise is fixed per SNR from the *healthy* drive's mean square at the profile
//! (the simulator's own `snr_db` would scale it with the fault), so a stronger fault is a
//! louder signal over the same noise. The severity that lifts the family's own order
//! 6 dB over its healthy level ([`six_db_severity`]) is found on the noise-free model:
//! the healthy level at an SNR is the per-order indicator's mean over healthy blocks,
//! the share of noise in it is that mean's power less the noise-free one, and the fault
//! lifts the noise-free value until the power sum is twice the healthy level. It is
//! found per damaged part ([`six_db_per_position`]): a pin fault's lines add to the
//! healthy rotation and mesh lines at a phase that depends on the pin.
//!
//! Plain synchronous Rust; [`run_parallel`] spreads independent runs over threads.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::feed::{Batcher, Block, DEFAULT_BATCH_S};
use super::localisation::{
    LocalisationSettings, average_record_with_resonance, localise_record, periods, resonance_hz,
};
use super::machine::{MachinePipeline, Outbox};
use super::record::BlockRecord;
use super::settings::{
    AlarmSettings, AnalysisSettings, MachineSettings, PipelineSettings, ThresholdSettings,
};
use crate::drive::DriveGeometry;
use crate::drive::orders::{FaultKind, OrderOptions};
use crate::model::profile::MotionProfile;
use crate::model::simulator::{FaultSpec, SimConfig, Simulator};
use crate::monitor::SettingsError;

/// The components that raise alarms (docs/alarms.md).
const COMPONENTS: [&str; 6] = [
    "housing_pin",
    "disc_lobe",
    "output_roller",
    "eccentric",
    "mesh",
    "efficiency",
];

/// A fault family as studied: the kind and how many discs it spans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Family {
    /// A housing pin worn where one disc runs (fault order 1).
    PinOneDisc,
    /// A housing pin worn across every disc (fault order Z_D; the machine is configured
    /// with `pin_fault_discs` = Z_D).
    PinAllDiscs,
    DiscLobe,
    OutputRoller,
}

impl Family {
    pub const ALL: [Family; 4] = [
        Family::PinOneDisc,
        Family::PinAllDiscs,
        Family::DiscLobe,
        Family::OutputRoller,
    ];

    /// Name in the outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::PinOneDisc => "housing_pin_1disc",
            Self::PinAllDiscs => "housing_pin_alldiscs",
            Self::DiscLobe => "disc_lobe",
            Self::OutputRoller => "output_roller",
        }
    }

    pub fn kind(self) -> FaultKind {
        match self {
            Self::PinOneDisc | Self::PinAllDiscs => FaultKind::HousingPin,
            Self::DiscLobe => FaultKind::DiscLobe,
            Self::OutputRoller => FaultKind::OutputRoller,
        }
    }

    /// The component the alarm should name first, which is also the name of the
    /// family's own per-order indicator.
    pub fn component(self) -> &'static str {
        self.kind().as_str()
    }

    /// Discs the simulated fault spans.
    pub fn discs(self, drive_discs: u32) -> u32 {
        match self {
            Self::PinAllDiscs => drive_discs,
            _ => 1,
        }
    }

    /// How many parts of this kind the drive has (positions 1..=n).
    fn parts(self, s: &MachineSettings) -> u32 {
        match self.kind() {
            FaultKind::HousingPin => s.drive.pins,
            FaultKind::DiscLobe => s.drive.lobes,
            FaultKind::OutputRoller => s.drive.rollers,
        }
    }
}

impl std::str::FromStr for Family {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|f| f.as_str() == s)
            .ok_or_else(|| {
                format!(
                    "unknown fault family `{s}`: use one of {}",
                    Self::ALL.map(Family::as_str).join(", ")
                )
            })
    }
}

/// What the study runs.
#[derive(Debug, Clone)]
pub struct PowerSettings {
    /// The configuration sections the daemon runs under (its embedded default).
    pub analysis: AnalysisSettings,
    pub thresholds: ThresholdSettings,
    pub alarms: AlarmSettings,
    pub machine: MachineSettings,
    /// Sample rate of the simulated streams [Hz].
    pub fs_hz: f64,
    /// The speed profile of every run (variable speed).
    pub profile: MotionProfile,
    /// The profile's mean speed [Hz] (turns blocks into seconds).
    pub mean_speed_hz: f64,
    /// Healthy blocks before the onset.
    pub warmup_blocks: usize,
    /// Blocks after the onset within which a detection counts.
    pub window_blocks: usize,
    /// Also run the synchronous-average localisation on every trial's record.
    pub localise: bool,
    /// False-alarm probability of each localisation test (`analyze --tsa-false-alarm`).
    pub localise_false_alarm: f64,
}

impl PowerSettings {
    /// The pipeline settings of `family`'s machine (a pin across every disc needs
    /// `pin_fault_discs` = Z_D to be read at its order).
    pub fn pipeline(&self, family: Option<Family>) -> Result<PipelineSettings, SettingsError> {
        let mut m = self.machine.clone();
        if family == Some(Family::PinAllDiscs) {
            m.pin_fault_discs = m.drive.discs as usize;
        }
        let mut ps = PipelineSettings::new(&self.analysis, &self.thresholds, &self.alarms, &m)?;
        ps.keep_spectra = false;
        ps.keep_block_spectra = false;
        Ok(ps)
    }

    /// Seconds of `blocks` blocks at the mean speed (R + (n−1)·hop revolutions).
    pub fn blocks_s(&self, blocks: usize) -> f64 {
        let r = self.analysis.revs_per_block as f64;
        let hop = r * (1.0 - self.analysis.overlap);
        (r + blocks.saturating_sub(1) as f64 * hop) / self.mean_speed_hz
    }

    /// Onset of a trial's fault [s]: just after the last warm-up block ends.
    pub fn onset_s(&self) -> f64 {
        self.blocks_s(self.warmup_blocks) + 1.0 / self.mean_speed_hz
    }

    fn sim_config(&self, ps: &PipelineSettings, faults: Vec<FaultSpec>, seed: u64) -> SimConfig {
        SimConfig {
            fs_hz: self.fs_hz,
            samples: (60.0 * self.fs_hz) as u64,
            profile: self.profile.clone(),
            torque_nm: self.machine.torque.initial_nm(),
            faults,
            snr_db: None,
            seed,
            ..ps.model.clone()
        }
    }

    /// σ of the noise that gives `snr_db` over the healthy drive's mean square at the
    /// profile (the first 120 s, noise-free).
    pub fn noise_sigma(&self, snr_db: f64) -> Result<f64, String> {
        let ps = self.pipeline(None).map_err(|e| e.to_string())?;
        let mut sim = Simulator::new_running(&ps.machine.drive, &self.sim_config(&ps, vec![], 0))
            .map_err(|e| e.to_string())?;
        let n = (120.0 * self.fs_hz) as usize;
        let (mut x, mut a) = (vec![0.0; n], vec![0.0; n]);
        sim.next_batch(n, &mut x, &mut a);
        let ms = x.iter().map(|v| v * v).sum::<f64>() / n as f64;
        Ok((ms / 10f64.powf(snr_db / 10.0)).sqrt())
    }
}

/// One simulated stream through one pipeline, batch by batch as the sensors send it,
/// calibration jobs run inline (as `analyze` does; the daemon runs them on a thread).
struct Stream {
    pipeline: MachinePipeline,
    sim: Simulator,
    batcher: Batcher,
    batch: usize,
    sequence: u64,
    index: u64,
    x: Vec<f64>,
    a: Vec<f64>,
    /// Every sample fed, when kept (localisation).
    kept: Option<(Vec<f64>, Vec<f64>)>,
}

impl Stream {
    fn new(ps: PipelineSettings, sim: Simulator, fs: f64, keep: bool) -> Result<Self, String> {
        let channels = ps.machine.accel_channels.clone();
        let pipeline = MachinePipeline::new(ps).map_err(|e| e.to_string())?;
        let batch = ((DEFAULT_BATCH_S * fs).round() as usize).max(1);
        Ok(Self {
            pipeline,
            sim,
            batcher: Batcher::new(&channels[..1], "power", false, fs, 0),
            batch,
            sequence: 0,
            index: 0,
            x: vec![0.0; batch],
            a: vec![0.0; batch],
            kept: keep.then(|| (Vec::new(), Vec::new())),
        })
    }

    /// Feeds one batch; what came out is appended to `out`.
    fn step(&mut self, out: &mut Outbox) -> Result<(), String> {
        self.sim.next_batch(self.batch, &mut self.x, &mut self.a);
        if let Some((kx, ka)) = &mut self.kept {
            kx.extend_from_slice(&self.x);
            ka.extend_from_slice(&self.a);
        }
        let block = Block {
            accel: vec![self.x.clone()],
            angle_rad: Some(self.a.clone()),
            torque_nm: None,
            pulses: None,
        };
        let end = self.index + self.batch as u64;
        let now = self.batcher.sample_ns(end);
        for ev in self.batcher.into_batches(self.sequence, self.index, block) {
            self.pipeline.handle(ev, now, out);
            for (job, src) in out.jobs.drain(..) {
                let outcome = job.run(src.as_ref());
                if let Err(e) = &outcome.result {
                    return Err(format!("the model calibration failed: {e}"));
                }
                self.pipeline
                    .complete(outcome)
                    .map_err(|e| format!("the model calibration was not used: {e}"))?;
            }
            out.notes.clear();
        }
        self.pipeline.tick(now, out);
        self.sequence += 1;
        self.index = end;
        Ok(())
    }
}

/// A judged block: a calibration in force and good data.
fn judged(b: &BlockRecord) -> bool {
    b.quality.is_none() && !b.calibration_id.is_empty()
}

/// One trial's point: family, SNR, severity, seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialSpec {
    pub family: Family,
    pub snr_db: f64,
    /// Noise σ for `snr_db` ([`PowerSettings::noise_sigma`]).
    pub sigma: f64,
    pub severity: f64,
    pub seed: u64,
    /// Run the localisation on this trial's record (and [`PowerSettings::localise`]).
    pub localise: bool,
}

/// What one trial gave.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub spec: TrialSpec,
    /// The damaged part (1-based).
    pub position: u32,
    /// Block after the onset (1-based) in which the first component alarm rose.
    pub detected_block: Option<usize>,
    /// Suspects of that alarm, ranked.
    pub suspects: Vec<String>,
    /// Block after the onset in which the family's own per-order indicator reached alert.
    pub old_detected_block: Option<usize>,
    /// A component alarm raised before the onset (a false alarm of the warm-up).
    pub alarm_before_onset: bool,
    /// The family's per-order indicator in the last block over its mean in the judged
    /// warm-up blocks [dB].
    pub order_rise_db: f64,
    /// The localisation's verdict for the family: `None` when it did not run or could not
    /// test the family; else (significant, located index).
    pub location: Option<(bool, u32)>,
    /// Every index the localisation could not tell from the located one (a pin on all
    /// three discs of the FCA 25: the pin and the pins 20 and 40 on); the damaged part
    /// among them is a right index.
    pub location_candidates: Vec<u32>,
    /// The family indicator (`comb_*`, `env_*`: the evidence of the component alarms)
    /// that came closest to its alert limit in the window's blocks, its largest
    /// 20·log10(value/alert) [dB], and its longest run of consecutive blocks over alert
    /// (an alarm needs `on_delay` of them); empty, −∞ and 0 without such a reading.
    pub closest_indicator: String,
    pub closest_db: f64,
    pub closest_blocks_over: usize,
    /// The family's own comb (`comb_housing_pin`, `comb_disc_lobe`, `comb_output_roller`):
    /// its largest 20·log10(value/alert) in the window [dB], and its last block's value over
    /// its mean in the judged warm-up blocks [dB]; NaN without a reading.
    pub comb_peak_db: f64,
    pub comb_rise_db: f64,
}

impl Trial {
    pub fn detected(&self) -> bool {
        self.detected_block.is_some()
    }
    pub fn right_first(&self) -> bool {
        self.detected()
            && self.suspects.first().map(String::as_str) == Some(self.spec.family.component())
    }
    pub fn right_named(&self) -> bool {
        self.detected()
            && self
                .suspects
                .iter()
                .any(|s| s == self.spec.family.component())
    }
    pub fn old_detected(&self) -> bool {
        self.old_detected_block.is_some()
    }
    /// The localisation named the damaged part, significantly.
    pub fn located_right(&self) -> Option<bool> {
        self.location.map(|(sig, i)| {
            sig && (i == self.position || self.location_candidates.contains(&self.position))
        })
    }
}

/// The part a trial damages: drawn from its seed, the same for every severity and SNR.
fn position_of(seed: u64, parts: u32) -> u32 {
    let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    r.random_range(1..=parts.max(1))
}

/// The part (1-based pin, lobe or roller) the trial of `family` with `seed` damages:
/// what [`run_trial`] and [`run_localisation_trial`] draw, so that its own +6 dB
/// severity ([`six_db_per_position`]) can be found before the run.
pub fn trial_position(s: &PowerSettings, family: Family, seed: u64) -> u32 {
    position_of(seed, family.parts(&s.machine))
}

/// Runs one trial.
pub fn run_trial(s: &PowerSettings, spec: TrialSpec) -> Result<Trial, String> {
    let ps = s.pipeline(Some(spec.family)).map_err(|e| e.to_string())?;
    let family = spec.family;
    let position = position_of(spec.seed, family.parts(&s.machine));
    let onset_s = s.onset_s();
    let fault = FaultSpec {
        kind: family.kind(),
        discs: family.discs(s.machine.drive.discs),
        severity: spec.severity,
        onset_s,
        position,
    };
    let drive = ps.machine.drive.clone();
    let cfg = s.sim_config(&ps, vec![fault], spec.seed);
    let mut sim = Simulator::new_running(&drive, &cfg).map_err(|e| e.to_string())?;
    sim.set_noise_sigma(spec.sigma);
    let pin_discs = ps.machine.pin_fault_discs as u32;
    let samples_per_rev = ps.samples_per_rev;
    let min_speed_hz = ps.machine.speed_min_hz;
    let mut stream = Stream::new(ps, sim, s.fs_hz, s.localise && spec.localise)?;
    let onset_ns = (onset_s * 1e9).round() as i64;
    let component = family.component();
    let mut out = Outbox::default();
    let mut after = 0usize;
    let mut trial = Trial {
        spec,
        position,
        detected_block: None,
        suspects: Vec::new(),
        old_detected_block: None,
        alarm_before_onset: false,
        order_rise_db: f64::NAN,
        location: None,
        location_candidates: Vec::new(),
        closest_indicator: String::new(),
        closest_db: f64::NEG_INFINITY,
        closest_blocks_over: 0,
        comb_peak_db: f64::NAN,
        comb_rise_db: f64::NAN,
    };
    let (mut warm_sum, mut warm_n, mut last_value) = (0.0, 0usize, f64::NAN);
    let comb = format!("comb_{component}");
    let (mut comb_warm_sum, mut comb_warm_n, mut comb_last) = (0.0, 0usize, f64::NAN);
    // Per family indicator over the window: (largest dB re alert, run over alert, longest run).
    let mut evidence: Vec<(String, f64, usize, usize)> = Vec::new();
    // Bounded: the window's blocks take about `blocks_s` of the stream; a stream that
    // stops giving blocks (it should not) ends after three times that.
    let limit_s = 3.0 * s.blocks_s(s.warmup_blocks + s.window_blocks + 1);
    while after < s.window_blocks {
        if stream.index as f64 / s.fs_hz > limit_s {
            return Err(format!(
                "{}: only {after} blocks after the onset in {limit_s:.0} s of stream",
                family.as_str()
            ));
        }
        stream.step(&mut out)?;
        for b in out.blocks.drain(..) {
            let own = b.indicators.iter().find(|i| i.name == component);
            let own_comb = b.indicators.iter().find(|i| i.name == comb);
            if b.block_end_ns <= onset_ns {
                if judged(&b)
                    && let Some(i) = own
                {
                    warm_sum += i.value;
                    warm_n += 1;
                }
                if judged(&b)
                    && let Some(i) = own_comb
                {
                    comb_warm_sum += i.value;
                    comb_warm_n += 1;
                }
                continue;
            }
            after += 1;
            if after > s.window_blocks {
                continue;
            }
            for i in b
                .indicators
                .iter()
                .filter(|i| i.name.starts_with("comb_") || i.name.starts_with("env_"))
            {
                let db = 20.0 * (i.value / i.alert).log10();
                if !db.is_finite() {
                    continue;
                }
                let e = match evidence.iter_mut().find(|e| e.0 == i.name) {
                    Some(e) => e,
                    None => {
                        evidence.push((i.name.clone(), f64::NEG_INFINITY, 0, 0));
                        evidence.last_mut().expect("pushed")
                    }
                };
                e.1 = e.1.max(db);
                e.2 = if i.value > i.alert { e.2 + 1 } else { 0 };
                e.3 = e.3.max(e.2);
            }
            if let Some(i) = own_comb {
                comb_last = i.value;
                let db = 20.0 * (i.value / i.alert).log10();
                if db.is_finite() {
                    // NaN.max(db) is db: the first reading starts the peak.
                    trial.comb_peak_db = trial.comb_peak_db.max(db);
                }
            }
            if let Some(i) = own {
                last_value = i.value;
                if trial.old_detected_block.is_none() && i.level.is_raised() {
                    trial.old_detected_block = Some(after);
                }
            }
            let raised = out.alarms.iter().find(|a| {
                a.block_end_ns == b.block_end_ns
                    && a.level.is_raised()
                    && COMPONENTS.contains(&a.indicator.as_str())
            });
            if trial.detected_block.is_none()
                && let Some(a) = raised
            {
                trial.detected_block = Some(after);
                trial.suspects = a.suspects.clone();
            }
        }
        for a in out.alarms.drain(..) {
            if a.level.is_raised()
                && a.block_end_ns <= onset_ns
                && COMPONENTS.contains(&a.indicator.as_str())
            {
                trial.alarm_before_onset = true;
            }
        }
    }
    if warm_n > 0 {
        trial.order_rise_db = 20.0 * (last_value / (warm_sum / warm_n as f64)).log10();
    }
    if comb_warm_n > 0 {
        trial.comb_rise_db = 20.0 * (comb_last / (comb_warm_sum / comb_warm_n as f64)).log10();
    }
    if let Some(e) = evidence.into_iter().max_by(|a, b| a.1.total_cmp(&b.1)) {
        (
            trial.closest_indicator,
            trial.closest_db,
            trial.closest_blocks_over,
        ) = (e.0, e.1, e.3);
    }
    if let Some((x, a)) = stream.kept.take() {
        let pin_offset_deg = stream.pipeline.settings().machine.pin_offset_deg;
        let r = RecordSettings {
            samples_per_rev,
            min_speed_hz,
            pin_offset_deg,
            pin_discs,
        };
        let (location, candidates) = locate_in_record(s, &drive, family, &r, &x, &a, onset_s)?;
        trial.location = location;
        trial.location_candidates = candidates;
    }
    Ok(trial)
}

/// What the localisation of a trial's record needs of its pipeline's settings.
struct RecordSettings {
    samples_per_rev: usize,
    min_speed_hz: f64,
    pin_offset_deg: f64,
    pin_discs: u32,
}

/// A trial's localisation: (significant, located index), and the candidates.
type Located = (Option<(bool, u32)>, Vec<u32>);

/// The localisation of a trial's record: the samples after the onset averaged against
/// those before it (the run's healthy warm-up), the family's verdict.
fn locate_in_record(
    s: &PowerSettings,
    drive: &DriveGeometry,
    family: Family,
    r: &RecordSettings,
    x: &[f64],
    a: &[f64],
    onset_s: f64,
) -> Result<Located, String> {
    let cut = ((onset_s * s.fs_hz).round() as usize).min(x.len());
    let ls = LocalisationSettings {
        samples_per_rev: r.samples_per_rev,
        min_speed_hz: r.min_speed_hz,
        pin_offset_deg: r.pin_offset_deg,
        pin_discs: r.pin_discs,
        roller_discs: OrderOptions::default().roller_fault_discs,
        kinematics: OrderOptions::default().kinematics,
        roller_defect: OrderOptions::default().roller_defect,
        false_alarm: s.localise_false_alarm,
    };
    let mut ps: Vec<usize> = periods(drive, &ls)
        .into_iter()
        .filter_map(|(_, p)| p.map(|p| p as usize))
        .collect();
    ps.sort_unstable();
    ps.dedup();
    // The reference's resonance for both: a record and its reference treated alike.
    let f_n = resonance_hz(&x[..cut], &a[..cut], s.fs_hz);
    let avg = |from: usize, to: usize| {
        average_record_with_resonance(
            &x[from..to],
            &a[from..to],
            s.fs_hz,
            r.samples_per_rev,
            r.min_speed_hz,
            &ps,
            f_n,
        )
        .map_err(|e| format!("synchronous averages: {e}"))
    };
    let reference = avg(0, cut)?;
    let record = avg(cut, x.len())?;
    let report = localise_record(drive, &record, Some(&reference), &ls, s.mean_speed_hz);
    let l = report
        .families
        .iter()
        .find(|f| f.family == family.kind())
        .and_then(|f| f.location.as_ref());
    Ok((
        l.map(|l| (l.significant, l.index)),
        l.map_or_else(Vec::new, |l| l.candidates.clone()),
    ))
}

/// The localisation alone of one trial (`diagnostic_power --localise-only`): the same
/// simulated stream as [`run_trial`]'s (the same seed, batches and length: the warm-up
/// and the window's blocks), averaged as there, without the block pipeline, so its
/// detection fields are empty. A severity of 0 is a healthy run: then `location` says
/// whether the family's test was (falsely) significant.
pub fn run_localisation_trial(s: &PowerSettings, spec: TrialSpec) -> Result<Trial, String> {
    let ps = s.pipeline(Some(spec.family)).map_err(|e| e.to_string())?;
    let family = spec.family;
    let position = position_of(spec.seed, family.parts(&s.machine));
    let onset_s = s.onset_s();
    let faults = if spec.severity > 0.0 {
        vec![FaultSpec {
            kind: family.kind(),
            discs: family.discs(s.machine.drive.discs),
            severity: spec.severity,
            onset_s,
            position,
        }]
    } else {
        Vec::new()
    };
    let drive = ps.machine.drive.clone();
    let cfg = s.sim_config(&ps, faults, spec.seed);
    let mut sim = Simulator::new_running(&drive, &cfg).map_err(|e| e.to_string())?;
    sim.set_noise_sigma(spec.sigma);
    // The trial's stream ends with the batch that completes the window's last block.
    let batch = ((DEFAULT_BATCH_S * s.fs_hz).round() as usize).max(1);
    let total_s = s.blocks_s(s.warmup_blocks + s.window_blocks);
    let batches = ((total_s * s.fs_hz) / batch as f64).ceil() as usize;
    let (mut x, mut a) = (vec![0.0; batches * batch], vec![0.0; batches * batch]);
    for (xb, ab) in x.chunks_mut(batch).zip(a.chunks_mut(batch)) {
        sim.next_batch(batch, xb, ab);
    }
    let r = RecordSettings {
        samples_per_rev: ps.samples_per_rev,
        min_speed_hz: ps.machine.speed_min_hz,
        pin_offset_deg: ps.machine.pin_offset_deg,
        pin_discs: ps.machine.pin_fault_discs as u32,
    };
    let (location, location_candidates) = locate_in_record(s, &drive, family, &r, &x, &a, onset_s)?;
    Ok(Trial {
        spec,
        position,
        detected_block: None,
        suspects: Vec::new(),
        old_detected_block: None,
        alarm_before_onset: false,
        order_rise_db: f64::NAN,
        location,
        location_candidates,
        closest_indicator: String::new(),
        closest_db: f64::NEG_INFINITY,
        closest_blocks_over: 0,
        comb_peak_db: f64::NAN,
        comb_rise_db: f64::NAN,
    })
}

/// What a long healthy run gave.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HealthyRun {
    pub seed: u64,
    /// Blocks judged (a calibration in force, good data).
    pub judged_blocks: u64,
    /// Component alarms raised (a transition to alert or danger), and the blocks in
    /// which one was raised.
    pub alarms: u64,
    pub alarm_blocks: u64,
    /// The components those alarms named first.
    pub alarm_components: Vec<String>,
    /// Rises to alert of the three fault-order indicators (`housing_pin`, `disc_lobe`,
    /// `output_roller`): the old per-order rule's false alarms.
    pub old_alarms: u64,
    /// Closest approach of any family indicator (`comb_*`, `env_*`) to its alert limit
    /// over the run: the largest 20·log10(value/alert) [dB].
    pub closest_family_db: f64,
    /// The same for the three fault-order indicators.
    pub closest_order_db: f64,
}

/// `blocks` judged blocks of the healthy drive at `sigma`, with `seed`.
pub fn run_healthy(
    s: &PowerSettings,
    sigma: f64,
    seed: u64,
    blocks: u64,
) -> Result<HealthyRun, String> {
    let ps = s.pipeline(None).map_err(|e| e.to_string())?;
    let cfg = s.sim_config(&ps, vec![], seed);
    let mut sim = Simulator::new_running(&ps.machine.drive, &cfg).map_err(|e| e.to_string())?;
    sim.set_noise_sigma(sigma);
    let mut stream = Stream::new(ps, sim, s.fs_hz, false)?;
    let mut run = HealthyRun {
        seed,
        closest_family_db: f64::NEG_INFINITY,
        closest_order_db: f64::NEG_INFINITY,
        ..HealthyRun::default()
    };
    let fault_orders = ["housing_pin", "disc_lobe", "output_roller"];
    let mut out = Outbox::default();
    let mut old_levels = [false; 3];
    let limit_s = 3.0 * s.blocks_s(blocks as usize + 2);
    while run.judged_blocks < blocks {
        if stream.index as f64 / s.fs_hz > limit_s {
            return Err(format!(
                "healthy run {seed}: only {} judged blocks in {limit_s:.0} s of stream",
                run.judged_blocks
            ));
        }
        stream.step(&mut out)?;
        for b in out.blocks.drain(..) {
            if !judged(&b) {
                continue;
            }
            run.judged_blocks += 1;
            for i in &b.indicators {
                let db = 20.0 * (i.value / i.alert).log10();
                if !db.is_finite() {
                    continue;
                }
                if i.name.starts_with("comb_") || i.name.starts_with("env_") {
                    run.closest_family_db = run.closest_family_db.max(db);
                }
                if let Some(k) = fault_orders.iter().position(|n| *n == i.name) {
                    run.closest_order_db = run.closest_order_db.max(db);
                    let up = i.level.is_raised();
                    if up && !old_levels[k] {
                        run.old_alarms += 1;
                    }
                    old_levels[k] = up;
                }
            }
            let raised: Vec<_> = out
                .alarms
                .iter()
                .filter(|a| {
                    a.block_end_ns == b.block_end_ns
                        && a.level.is_raised()
                        && COMPONENTS.contains(&a.indicator.as_str())
                })
                .collect();
            if !raised.is_empty() {
                run.alarm_blocks += 1;
            }
            for a in raised {
                if a.previous_level.is_raised() {
                    continue;
                }
                run.alarms += 1;
                run.alarm_components.push(a.indicator.clone());
            }
        }
        out.alarms.clear();
    }
    Ok(run)
}

/// The family's per-order indicator, noise-free at `severity` (from the onset at 0 s) on
/// part `position`: its value in the last of `blocks` blocks after the first
/// (uncalibrated) one.
pub fn noise_free_value(
    s: &PowerSettings,
    family: Family,
    severity: f64,
    position: u32,
    blocks: usize,
) -> Result<f64, String> {
    let ps = s.pipeline(Some(family)).map_err(|e| e.to_string())?;
    let faults = if severity > 0.0 {
        vec![FaultSpec {
            kind: family.kind(),
            discs: family.discs(s.machine.drive.discs),
            severity,
            onset_s: 0.0,
            position,
        }]
    } else {
        Vec::new()
    };
    let cfg = s.sim_config(&ps, faults, 1);
    let sim = Simulator::new_running(&ps.machine.drive, &cfg).map_err(|e| e.to_string())?;
    let mut stream = Stream::new(ps, sim, s.fs_hz, false)?;
    let mut out = Outbox::default();
    let mut n = 0;
    let mut v = f64::NAN;
    let limit_s = 3.0 * s.blocks_s(blocks + 1);
    while n < blocks {
        if stream.index as f64 / s.fs_hz > limit_s {
            return Err(format!(
                "{}: the noise-free run gave no blocks",
                family.as_str()
            ));
        }
        stream.step(&mut out)?;
        for b in out.blocks.drain(..) {
            if let Some(i) = b.indicators.iter().find(|i| i.name == family.component()) {
                v = i.value;
                n += 1;
            }
        }
        out.alarms.clear();
    }
    Ok(v)
}

/// The healthy level of `family`'s per-order indicator at noise σ: its mean over the
/// judged blocks of a healthy run of `blocks` blocks (seed 1).
pub fn healthy_level(
    s: &PowerSettings,
    family: Family,
    sigma: f64,
    blocks: usize,
) -> Result<f64, String> {
    let ps = s.pipeline(Some(family)).map_err(|e| e.to_string())?;
    let cfg = s.sim_config(&ps, vec![], 1);
    let mut sim = Simulator::new_running(&ps.machine.drive, &cfg).map_err(|e| e.to_string())?;
    sim.set_noise_sigma(sigma);
    let mut stream = Stream::new(ps, sim, s.fs_hz, false)?;
    let mut out = Outbox::default();
    let (mut sum, mut n) = (0.0, 0usize);
    let limit_s = 3.0 * s.blocks_s(blocks + 2);
    while n < blocks {
        if stream.index as f64 / s.fs_hz > limit_s {
            return Err(format!(
                "{}: the healthy run gave no judged blocks",
                family.as_str()
            ));
        }
        stream.step(&mut out)?;
        for b in out.blocks.drain(..) {
            if !judged(&b) {
                continue;
            }
            if let Some(i) = b.indicators.iter().find(|i| i.name == family.component()) {
                sum += i.value;
                n += 1;
            }
        }
        out.alarms.clear();
    }
    Ok(sum / n as f64)
}

/// The +6 dB severity of a family at one SNR, and how it was found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SixDb {
    /// The per-order indicator's healthy level: noise-free, and at the SNR (with noise).
    pub healthy_noise_free: f64,
    pub healthy: f64,
    /// The noise-free value the fault must reach: √(3·healthy² + healthy_noise_free²).
    pub target: f64,
    pub severity: f64,
}

/// Relative tolerance on the noise-free value at a +6 dB root.
pub const SIX_DB_TOLERANCE: f64 = 1e-3;

/// The first probe severity of [`six_db_severity`] on the simulator (the study's +6 dB
/// severities are 1 to 30).
pub const SIX_DB_PROBE: f64 = 10.0;

/// The smallest positive s with c0 + c1·s + c2·s² = w, the quadratic through (0, c0) and
/// the two points `p` and `q` (severity, value²); `None` when it has no positive root.
fn quadratic_root(c0: f64, p: (f64, f64), q: (f64, f64), w: f64) -> Option<f64> {
    let (d1, d2) = ((p.1 - c0) / p.0, (q.1 - c0) / q.0); // c1 + c2·s at p and q
    let c2 = (d2 - d1) / (q.0 - p.0);
    let c1 = d1 - c2 * p.0;
    let k = c0 - w;
    if !(c1.is_finite() && c2.is_finite()) {
        return None;
    }
    if c2.abs() <= 1e-12 * c1.abs() {
        return Some(-k / c1).filter(|r| *r > 0.0 && r.is_finite());
    }
    let disc = c1 * c1 - 4.0 * c2 * k;
    if disc < 0.0 {
        return None;
    }
    // The stable pair of roots: q/c2 and k/q.
    let qq = -0.5 * (c1 + c1.signum() * disc.sqrt());
    [qq / c2, if qq != 0.0 { k / qq } else { f64::NAN }]
        .into_iter()
        .filter(|r| *r > 0.0 && r.is_finite())
        .min_by(f64::total_cmp)
}

/// The smallest severity whose noise-free per-order value reaches the +6 dB target of
/// each healthy level in `healthy` (one per SNR); `value(severity)` is the noise-free
/// indicator.
///
/// The fault's lines add as phasors to the healthy lines in the indicator's band, so its
/// power is a quadratic in the severity: value² = v0² + 2·v0·a·s·cos φ + a²·s² (exactly,
/// for a model linear in the severity read through a power spectrum). Three values — at
/// 0, `probe` and 2·`probe` — fix it; its positive root at each target is then checked
/// with one more value, and accepted within [`SIX_DB_TOLERANCE`] of the target; if not, the
/// quadratic through the two values nearest the target is solved again (at most six
/// times), and as a last resort a log grid from 1e-3 to 1e5 is refined by bisection.
/// The values at 0 and `probe` are asked for first, so a caller can serve them from a cache.
pub fn six_db_severity(
    value: &mut dyn FnMut(f64) -> Result<f64, String>,
    healthy: &[f64],
    probe: f64,
) -> Result<Vec<SixDb>, String> {
    if !(probe > 0.0 && probe.is_finite()) {
        return Err(format!("the probe severity {probe} must be > 0"));
    }
    let v0 = value(0.0)?;
    let c0 = v0 * v0;
    let mut points = vec![(probe, value(probe)?.powi(2))];
    points.push((2.0 * probe, value(2.0 * probe)?.powi(2)));
    let mut out = Vec::with_capacity(healthy.len());
    for &h in healthy {
        let target = (3.0 * h * h + v0 * v0).sqrt();
        let w = target * target;
        let mut found = None;
        for _ in 0..6 {
            // The two values nearest the target (distinct severities).
            points.sort_by(|a, b| (a.1 / w).ln().abs().total_cmp(&(b.1 / w).ln().abs()));
            let p = points[0];
            let Some(&q) = points.iter().find(|q| q.0 != p.0) else {
                break;
            };
            let Some(r) = quadratic_root(c0, p, q, w) else {
                break;
            };
            let v = value(r)?;
            points.push((r, v * v));
            if (v / target - 1.0).abs() <= SIX_DB_TOLERANCE {
                found = Some(r);
                break;
            }
        }
        let severity = match found {
            Some(r) => r,
            None => six_db_on_grid(value, target, h)?,
        };
        out.push(SixDb {
            healthy_noise_free: v0,
            healthy: h,
            target,
            severity,
        });
    }
    Ok(out)
}

/// The last resort of [`six_db_severity`]: the first point of a log grid from 1e-3 to
/// 1e5 whose value reaches `target`, refined by bisection to 0.2 % of severity.
fn six_db_on_grid(
    value: &mut dyn FnMut(f64) -> Result<f64, String>,
    target: f64,
    healthy: f64,
) -> Result<f64, String> {
    let grid: Vec<f64> = (0..=32)
        .map(|k| 10f64.powf(-3.0 + k as f64 * 0.25))
        .collect();
    let mut k = None;
    for (i, &g) in grid.iter().enumerate() {
        if value(g)? >= target {
            k = Some(i);
            break;
        }
    }
    let Some(k) = k else {
        return Err(format!(
            "no severity up to {:.0e} lifts the order to {target:.3e} (healthy {healthy:.3e})",
            grid[grid.len() - 1]
        ));
    };
    let (mut lo, mut hi) = (if k == 0 { 0.0 } else { grid[k - 1] }, grid[k]);
    for _ in 0..8 {
        let mid = if lo > 0.0 { (lo * hi).sqrt() } else { hi / 2.0 };
        if value(mid)? >= target {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Ok(hi)
}

/// The +6 dB severities of one family, per damaged part.
#[derive(Debug, Clone, PartialEq)]
pub struct SixDbFamily {
    pub family: Family,
    /// Whether the noise-free value at the probe severity differed between the parts
    /// (by more than 10⁻⁶): if not, one search served them all.
    pub position_dependent: bool,
    /// Per part (1-based), one [`SixDb`] per healthy level given.
    pub positions: Vec<(u32, Vec<SixDb>)>,
}

impl SixDbFamily {
    /// The +6 dB severities of `position` (one per healthy level).
    pub fn at(&self, position: u32) -> Option<&[SixDb]> {
        self.positions
            .iter()
            .find(|(p, _)| *p == position)
            .map(|(_, x)| x.as_slice())
    }

    /// The smallest and largest +6 dB severity over the parts at healthy level `k`.
    pub fn range(&self, k: usize) -> (f64, f64) {
        self.positions
            .iter()
            .map(|(_, x)| x[k].severity)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            })
    }
}

/// [`six_db_severity`] on the simulator for each part in `positions` (the damaged pin,
/// lobe or roller; [`trial_position`] gives a trial's): `family`'s per-order indicator,
/// noise-free, the last of 5 blocks. A pin fault's lines add to the healthy rotation and
/// mesh lines at a phase that depends on the pin, so each part has its own +6 dB severity.
/// The healthy value is computed once; each part's value at [`SIX_DB_PROBE`] first (in
/// parallel on `threads`); if they all agree the part does not matter and one search
/// serves them all, else each part is searched (about four more values each).
pub fn six_db_per_position(
    s: &PowerSettings,
    family: Family,
    healthy: &[f64],
    positions: &[u32],
    threads: usize,
) -> Result<SixDbFamily, String> {
    const BLOCKS: usize = 5;
    let mut parts: Vec<u32> = positions.to_vec();
    parts.sort_unstable();
    parts.dedup();
    if parts.is_empty() {
        return Err(format!("{}: no part to search", family.as_str()));
    }
    let v0 = noise_free_value(s, family, 0.0, parts[0], BLOCKS)?;
    let probes: Vec<f64> = run_parallel(
        &parts,
        threads,
        &|&p| noise_free_value(s, family, SIX_DB_PROBE, p, BLOCKS),
        &|_, _| {},
    )
    .into_iter()
    .collect::<Result<_, _>>()?;
    let (lo, hi) = probes
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let position_dependent = hi > lo * (1.0 + 1e-6);
    let search = |k: usize| -> Result<Vec<SixDb>, String> {
        let (p, vp) = (parts[k], probes[k]);
        six_db_severity(
            &mut |sev| {
                if sev == 0.0 {
                    Ok(v0)
                } else if sev == SIX_DB_PROBE {
                    Ok(vp)
                } else {
                    noise_free_value(s, family, sev, p, BLOCKS)
                }
            },
            healthy,
            SIX_DB_PROBE,
        )
        .map_err(|e| format!("{} at part {p}: {e}", family.as_str()))
    };
    let found: Vec<Vec<SixDb>> = if position_dependent {
        let ks: Vec<usize> = (0..parts.len()).collect();
        run_parallel(&ks, threads, &|&k| search(k), &|_, _| {})
            .into_iter()
            .collect::<Result<_, _>>()?
    } else {
        vec![search(0)?; parts.len()]
    };
    Ok(SixDbFamily {
        family,
        position_dependent,
        positions: parts.into_iter().zip(found).collect(),
    })
}

/// `f` over `items` on `threads` threads, results in the order of `items`;
/// `progress(done, total)` after each.
pub fn run_parallel<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: &(dyn Fn(&T) -> R + Sync),
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let r = f(item);
                    results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, items.len());
                }
            });
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map(|r| r.expect("every item ran"))
        .collect()
}

/// The rate of `k` in `n` with its 95 % Clopper–Pearson interval.
pub fn rate(k: u64, n: u64) -> (f64, f64, f64) {
    let (lo, hi) = crate::monitor::healthy_stats::clopper_pearson(k, n, 0.05);
    (if n > 0 { k as f64 / n as f64 } else { f64::NAN }, lo, hi)
}
