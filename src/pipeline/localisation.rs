//! A whole record's synchronous averages per fault family and the located part
//! (`analyze`'s `localisation`; docs/localisation.md): time samples → angle domain (the
//! daemon's own [`OrderTracker`], one-revolution blocks) → one [`SyncAverager`] per
//! period → residual against a healthy average → [`locate`].
//!
//! Off the daemon's hot path: it runs on a record (or a healthy reference) as a whole.

use std::collections::BTreeMap;

use crate::drive::{DriveGeometry, FaultKind, FaultKinematics, RollerDefect};
use crate::dsp::DspError;
use crate::dsp::tracker::{OrderTracker, RevBlock, TrackerSettings};
use crate::dsp::tsa::{self, Healthy, MIN_AVERAGES, Residual, SyncAverage, SyncAverager};
use crate::monitor::localise::{
    DECAY_PER_REV, LocaliseSettings, Location, locate, locate_pulses, ring_order,
};

/// Which families to test and how their events are placed.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalisationSettings {
    pub samples_per_rev: usize,
    /// Lowest speed of the record [Hz] (the resampler's anti-aliasing holds down to it).
    pub min_speed_hz: f64,
    pub pin_offset_deg: f64,
    /// Discs a pin fault spans; discs a roller fault spans.
    pub pin_discs: u32,
    pub roller_discs: u32,
    pub kinematics: FaultKinematics,
    pub roller_defect: RollerDefect,
    /// False-alarm probability of each family's residual test.
    pub false_alarm: f64,
}

/// One family's result.
#[derive(Debug, Clone)]
pub struct FamilyResult {
    pub family: FaultKind,
    pub period_revs: usize,
    /// `reference` or `revolution_part`.
    pub healthy: &'static str,
    pub residual: Residual,
    /// The record's average (for plots).
    pub average: Vec<f64>,
    /// The residual of the deringed average (`None` without a resonance).
    pub deringed_residual: Option<Residual>,
    pub location: Option<Location>,
}

impl FamilyResult {
    /// Whether the located part's innovation statistic is over its limit
    /// ([`locate`]): the decision of the family's test.
    pub fn significant(&self) -> bool {
        self.location.as_ref().is_some_and(|l| l.significant)
    }
}

/// What was tested and what could not be, with the reason (naming the family and the
/// record length it needs).
#[derive(Debug, Clone, Default)]
pub struct LocalisationReport {
    pub families: Vec<FamilyResult>,
    pub skipped: Vec<(FaultKind, String)>,
    /// Forward revolutions averaged, and backward revolutions left out.
    pub revolutions: u64,
    pub backward_revolutions: u64,
}

/// Synchronous averages of a record for a set of periods [revolutions].
#[derive(Debug, Clone)]
pub struct RecordAverages {
    pub by_period: BTreeMap<usize, Option<SyncAverage>>,
    /// The same periods' averages of the record with its resonance's ringing cancelled
    /// ([`tsa::cancel_resonance`]): a pulse per impact at its angle, whatever the speed;
    /// empty when no resonance was found.
    pub deringed: BTreeMap<usize, Option<SyncAverage>>,
    /// The resonance [Hz] cancelled in `deringed`.
    pub resonance_hz: Option<f64>,
    pub revolutions: u64,
    pub backward_revolutions: u64,
}

/// Resamples `accel` (at `angle` [rad], `fs` Hz) to K samples per revolution and
/// averages every forward revolution over each period of `periods`; the same for the
/// record with its resonance's ringing cancelled ([`resonance_hz`]).
pub fn average_record(
    accel: &[f64],
    angle: &[f64],
    fs: f64,
    samples_per_rev: usize,
    min_speed_hz: f64,
    periods: &[usize],
) -> Result<RecordAverages, DspError> {
    let f_n = resonance_hz(accel, angle, fs);
    average_record_with_resonance(
        accel,
        angle,
        fs,
        samples_per_rev,
        min_speed_hz,
        periods,
        f_n,
    )
}

/// The resonance the drive's impacts ring [Hz]: the strongest peak of the record's
/// spectrum (smoothed over ±0.5 Hz) above 3 × its mean speed (the rotation lines below
/// it left out) and below 0.4·f_s. `None` for a record without one.
pub fn resonance_hz(accel: &[f64], angle: &[f64], fs: f64) -> Option<f64> {
    let n = accel.len().min(angle.len());
    if n < 16 {
        return None;
    }
    let speed_hz = (angle[n - 1] - angle[0]).abs() / std::f64::consts::TAU / (n as f64 / fs);
    let lo = (3.0 * speed_hz).max(1.0);
    tsa::spectral_peak_hz(&accel[..n], fs, lo, 0.4 * fs, 0.5)
}

/// [`average_record`] with a given resonance (`None`: no deringed averages), so that a
/// record and its healthy reference are treated alike.
pub fn average_record_with_resonance(
    accel: &[f64],
    angle: &[f64],
    fs: f64,
    samples_per_rev: usize,
    min_speed_hz: f64,
    periods: &[usize],
    resonance: Option<f64>,
) -> Result<RecordAverages, DspError> {
    let n = accel.len().min(angle.len());
    let plain = average_angle_domain(
        &accel[..n],
        &angle[..n],
        fs,
        samples_per_rev,
        min_speed_hz,
        periods,
    )?;
    let deringed = match resonance {
        Some(f_n) => {
            let y = tsa::cancel_resonance(&accel[..n], fs, f_n);
            average_angle_domain(&y, &angle[..n], fs, samples_per_rev, min_speed_hz, periods)?.0
        }
        None => BTreeMap::new(),
    };
    Ok(RecordAverages {
        by_period: plain.0,
        deringed,
        resonance_hz: resonance,
        revolutions: plain.1,
        backward_revolutions: plain.2,
    })
}

type Averages = (BTreeMap<usize, Option<SyncAverage>>, u64, u64);

fn average_angle_domain(
    accel: &[f64],
    angle: &[f64],
    fs: f64,
    samples_per_rev: usize,
    min_speed_hz: f64,
    periods: &[usize],
) -> Result<Averages, DspError> {
    let mut ts = TrackerSettings::new(fs, samples_per_rev, 1);
    ts.min_speed_hz = min_speed_hz;
    let mut tracker = OrderTracker::new(ts)?;
    let mut avgs: BTreeMap<usize, SyncAverager> = BTreeMap::new();
    for &p in periods {
        avgs.insert(p, SyncAverager::new(samples_per_rev, p)?);
    }
    let (mut forward, mut backward) = (0u64, 0u64);
    let mut blocks: Vec<RevBlock> = Vec::new();
    let chunk = 65_536;
    let n = accel.len().min(angle.len());
    let mut start = 0;
    while start < n {
        let end = (start + chunk).min(n);
        tracker.push(&accel[start..end], &angle[start..end], &mut blocks);
        for b in &blocks {
            if b.direction < 0 {
                backward += 1;
                continue;
            }
            forward += 1;
            for a in avgs.values_mut() {
                a.push_rev(b.first_rev, &b.samples);
            }
        }
        tracker.recycle(blocks.drain(..));
        start = end;
    }
    Ok((
        avgs.into_iter().map(|(p, a)| (p, a.finish())).collect(),
        forward,
        backward,
    ))
}

/// The families tested, with the discs each spans.
fn families(s: &LocalisationSettings) -> [(FaultKind, u32); 3] {
    [
        (FaultKind::HousingPin, s.pin_discs),
        (FaultKind::DiscLobe, 1),
        (FaultKind::OutputRoller, s.roller_discs),
    ]
}

/// The periods the families need (None: no whole period, e.g. a free sleeve).
pub fn periods(drive: &DriveGeometry, s: &LocalisationSettings) -> Vec<(FaultKind, Option<u64>)> {
    families(s)
        .iter()
        .map(|&(k, _)| (k, drive.fault_period_revs(k, s.kinematics, s.roller_defect)))
        .collect()
}

/// Averages, residuals and located parts of a record (and of a healthy reference at
/// the same speed profile, when given). `mean_speed_hz` turns the minimum length of a
/// skipped family into seconds.
pub fn localise_record(
    drive: &DriveGeometry,
    record: &RecordAverages,
    reference: Option<&RecordAverages>,
    s: &LocalisationSettings,
    mean_speed_hz: f64,
) -> LocalisationReport {
    localise_families(drive, record, reference, s, mean_speed_hz, &FaultKind::ALL)
}

/// [`localise_record`] for the families of `kinds` only (each family's fit is its own
/// cost: a pin's over K samples, a lobe's or a roller's over its period of P·K).
pub fn localise_families(
    drive: &DriveGeometry,
    record: &RecordAverages,
    reference: Option<&RecordAverages>,
    s: &LocalisationSettings,
    mean_speed_hz: f64,
    kinds: &[FaultKind],
) -> LocalisationReport {
    let mut report = LocalisationReport {
        revolutions: record.revolutions,
        backward_revolutions: record.backward_revolutions,
        ..LocalisationReport::default()
    };
    let need = |p: usize| {
        let revs = (MIN_AVERAGES * p + 1) as f64;
        format!(
            "at least {revs:.0} forward revolutions ({:.1} s at the record's {mean_speed_hz:.3} Hz)",
            revs / mean_speed_hz.max(1e-9)
        )
    };
    for (kind, discs) in families(s) {
        if !kinds.contains(&kind) {
            continue;
        }
        let Some(p) = drive.fault_period_revs(kind, s.kinematics, s.roller_defect) else {
            report.skipped.push((
                kind,
                format!(
                    "{kind}: a free sleeve's events recur at no whole number of revolutions: no \
                     synchronous average"
                ),
            ));
            continue;
        };
        let p = p as usize;
        let Some(Some(avg)) = record.by_period.get(&p) else {
            report.skipped.push((
                kind,
                format!(
                    "{kind}: too few averages of its {p}-revolution period in {} revolutions: \
                     the test needs {MIN_AVERAGES}, {}",
                    record.revolutions,
                    need(p)
                ),
            ));
            continue;
        };
        let href = match reference {
            Some(r) => match r.by_period.get(&p) {
                Some(Some(h)) => Some(h),
                _ => {
                    report.skipped.push((
                        kind,
                        format!(
                            "{kind}: the healthy reference holds too few averages of the \
                             {p}-revolution period ({} revolutions; it needs {})",
                            r.revolutions,
                            need(p)
                        ),
                    ));
                    continue;
                }
            },
            None => None,
        };
        let healthy = match href {
            Some(h) => Healthy::Reference(h),
            None if p > 1 => Healthy::RevolutionPart,
            None => {
                report.skipped.push((
                    kind,
                    format!(
                        "{kind}: its period is one revolution, the crank's: it needs a healthy \
                         reference recording at the same speed profile (--tsa-reference FILE)"
                    ),
                ));
                continue;
            }
        };
        let res = match tsa::residual(avg, healthy, s.false_alarm) {
            Ok(r) => r,
            Err(e) => {
                report
                    .skipped
                    .push((kind, format!("{kind}: {e}; {}", need(p))));
                continue;
            }
        };
        let ls = LocaliseSettings {
            pin_offset_deg: s.pin_offset_deg,
            discs,
            kinematics: s.kinematics,
            roller_defect: s.roller_defect,
            false_alarm: s.false_alarm,
        };
        let ring = locate(
            drive,
            kind,
            &res.samples,
            &res.noise,
            ring_order(&avg.mean, p),
            s.samples_per_rev,
            p,
            &ls,
        );
        let deringed_healthy = match healthy {
            Healthy::Reference(_) => reference
                .and_then(|r| r.deringed.get(&p))
                .and_then(Option::as_ref)
                .map(Healthy::Reference),
            Healthy::RevolutionPart => Some(Healthy::RevolutionPart),
        };
        let deringed_residual = match (
            record.deringed.get(&p).and_then(Option::as_ref),
            deringed_healthy,
        ) {
            (Some(e), Some(h)) => tsa::residual(e, h, s.false_alarm).ok(),
            _ => None,
        };
        let pulses = deringed_residual.as_ref().and_then(|r| {
            locate_pulses(drive, kind, &r.samples, &r.noise, s.samples_per_rev, p, &ls)
        });
        let location = best_of(ring, pulses);
        report.families.push(FamilyResult {
            family: kind,
            period_revs: p,
            healthy: healthy.as_str(),
            residual: res,
            average: avg.mean.clone(),
            deringed_residual,
            location,
        });
    }
    report
}

/// The better located part of the two fits, [`locate`]'s rings on the plain average
/// (G = 5 decays) and [`locate_pulses`]' pulses on the deringed one (one fit): the
/// higher statistic (both Exp(1) for noise alone), tested at ln(C·(G + 1)/p), the
/// Bonferroni limit over every fit of both. At a steady or slowly varying speed the
/// rings add coherently and the ring fit is the stronger; at a speed swinging within the
/// average the rings smear and the pulses, which stand at their angles whatever the
/// speed, are (docs/localisation.md, Measured).
fn best_of(ring: Option<Location>, pulses: Option<Location>) -> Option<Location> {
    let g = DECAY_PER_REV.len() as f64;
    let raise = |mut l: Location, by: f64| {
        l.limit += by.ln();
        l.significant = l.statistic > l.limit;
        l
    };
    match (ring, pulses) {
        (Some(r), Some(p)) => Some(if p.statistic > r.statistic {
            raise(p, g + 1.0)
        } else {
            raise(r, (g + 1.0) / g)
        }),
        (r, p) => r.or(p),
    }
}

/// Blocks of R revolutions a bin's healthy reference holds (at least
/// [`MIN_AVERAGES`] + 1 periods of every family).
pub const REFERENCE_BLOCKS: u64 = 4;
/// Blocks of R revolutions in each half of the recent window: an alarm is located on
/// the last one to two windows.
pub const WINDOW_BLOCKS: u64 = 4;
/// Operating-point bins whose healthy references a machine keeps (the oldest goes).
pub const MAX_REFERENCE_BINS: usize = 4;
/// The longest family period the daemon averages, P·K samples (8 MiB per average).
pub const MAX_STREAM_PERIOD_SAMPLES: usize = 1 << 20;

/// One set of synchronous averages: one averager per period.
#[derive(Debug, Clone)]
struct PeriodAverages {
    by_period: BTreeMap<usize, SyncAverager>,
    /// Forward revolutions added.
    revs: u64,
}

impl PeriodAverages {
    fn new(k: usize, periods: &[usize]) -> Self {
        Self {
            by_period: periods
                .iter()
                .filter_map(|&p| SyncAverager::new(k, p).ok().map(|a| (p, a)))
                .collect(),
            revs: 0,
        }
    }

    fn push(&mut self, rev: i64, samples: &[f64]) {
        let mut any = false;
        for a in self.by_period.values_mut() {
            any |= a.push_rev(rev, samples);
        }
        self.revs += u64::from(any);
    }

    fn finish(&self, backward: u64) -> RecordAverages {
        RecordAverages {
            by_period: self
                .by_period
                .iter()
                .map(|(&p, a)| (p, a.finish()))
                .collect(),
            // The daemon's blocks are not deringed: the ring fit alone (docs/localisation.md,
            // "In the daemon").
            deringed: BTreeMap::new(),
            resonance_hz: None,
            revolutions: self.revs,
            backward_revolutions: backward,
        }
    }
}

/// What [`StreamLocaliser::locate`] found.
#[derive(Debug, Clone, PartialEq)]
pub enum LocateOutcome {
    /// The family's test is significant: the part.
    Located(crate::pipeline::LocationRecord),
    /// Tested, not significant: the statistic and its limit.
    NotSignificant { statistic: f64, limit: f64 },
    /// Not tested, and why (too few revolutions, no reference, a period too long).
    NotTested(String),
}

/// A machine's synchronous averages, kept as its blocks stream in, so that a rising
/// pin, lobe or roller alarm can name the part (docs/localisation.md, "In the daemon").
///
/// Every forward revolution of the machine's first accelerometer channel (the daemon's
/// own angle-domain blocks, K samples per revolution; the revolutions a half-overlapping
/// block repeats are added once) goes into a recent window of two halves of
/// [`WINDOW_BLOCKS`]·R revolutions each, and — while the machine is judged healthy — into
/// the healthy reference of its operating-point bin until that holds
/// [`REFERENCE_BLOCKS`]·R revolutions. The recent window restarts when the bin changes
/// (another speed profile makes another synchronous average). A pin (period 1) needs
/// the reference; a lobe or a roller falls back to its own once-per-revolution part.
#[derive(Debug, Clone)]
pub struct StreamLocaliser {
    drive: DriveGeometry,
    settings: LocalisationSettings,
    periods: Vec<usize>,
    /// Families that cannot be averaged here, and why.
    untestable: Vec<(FaultKind, String)>,
    window_revs: u64,
    reference_revs: u64,
    current: PeriodAverages,
    previous: Option<PeriodAverages>,
    bin: String,
    /// Per bin, oldest first: its healthy reference (complete at `reference_revs`).
    references: Vec<(String, PeriodAverages)>,
    last_rev: Option<i64>,
    backward: u64,
}

impl StreamLocaliser {
    /// The averages of a drive's pin, lobe and roller families at K =
    /// `settings.samples_per_rev`, for blocks of `revs_per_block` revolutions.
    pub fn new(
        drive: &DriveGeometry,
        settings: LocalisationSettings,
        revs_per_block: usize,
    ) -> Self {
        let k = settings.samples_per_rev.max(2);
        let mut untestable = Vec::new();
        let mut periods = Vec::new();
        for (kind, _) in families(&settings) {
            if drive.part_count(kind) == 0 {
                continue;
            }
            match drive.fault_period_revs(kind, settings.kinematics, settings.roller_defect) {
                None => untestable.push((
                    kind,
                    format!(
                        "{kind}: a free sleeve's events recur at no whole number of \
                         revolutions: no synchronous average"
                    ),
                )),
                Some(p) if (p as usize).saturating_mul(k) > MAX_STREAM_PERIOD_SAMPLES => untestable
                    .push((
                        kind,
                        format!(
                            "{kind}: its period of {p} revolutions × {k} samples is longer than \
                             the {MAX_STREAM_PERIOD_SAMPLES} samples a machine's average may \
                             hold: not located (lower analysis.samples_per_rev, or use \
                             `cyclomon analyze --localise` on a recording)"
                        ),
                    )),
                Some(p) => {
                    if !periods.contains(&(p as usize)) {
                        periods.push(p as usize);
                    }
                }
            }
        }
        let r = revs_per_block.max(1) as u64;
        let longest = periods.iter().copied().max().unwrap_or(1) as u64;
        let need = (MIN_AVERAGES as u64 + 1) * longest;
        Self {
            drive: drive.clone(),
            current: PeriodAverages::new(k, &periods),
            window_revs: (WINDOW_BLOCKS * r).max(need),
            reference_revs: (REFERENCE_BLOCKS * r).max(need),
            settings,
            periods,
            untestable,
            previous: None,
            bin: String::new(),
            references: Vec::new(),
            last_rev: None,
            backward: 0,
        }
    }

    /// Families that will never be located on this machine, with the reason.
    pub fn untestable(&self) -> &[(FaultKind, String)] {
        &self.untestable
    }

    /// Revolutions in the bin's healthy reference (of `reference_revs` wanted).
    pub fn reference_progress(&self, bin: &str) -> (u64, u64) {
        let have = self
            .references
            .iter()
            .find(|(b, _)| b == bin)
            .map_or(0, |(_, a)| a.revs);
        (have, self.reference_revs)
    }

    /// The current bin's reference (revolutions learned, wanted) and the revolutions of
    /// the recent window.
    pub fn progress(&self) -> (u64, u64, u64) {
        let (have, want) = self.reference_progress(&self.bin);
        let recent = self.current.revs + self.previous.as_ref().map_or(0, |p| p.revs);
        (have, want, recent)
    }

    /// Adds a block's new forward revolutions; `healthy`: the machine is judged and no
    /// component alarm stands, so they may teach the bin's reference.
    pub fn push_block(&mut self, b: &RevBlock, bin: &str, healthy: bool) {
        let k = self.settings.samples_per_rev.max(2);
        let revs = b.samples.len() / k;
        if revs == 0 {
            return;
        }
        if b.direction < 0 {
            self.backward += revs as u64;
            return;
        }
        if bin != self.bin {
            self.bin = bin.to_owned();
            self.restart_window();
        }
        // An angle that starts again below what was averaged (a new encoder origin):
        // the phase of the old averages is lost.
        if self
            .last_rev
            .is_some_and(|l| b.first_rev + (revs as i64) <= l - revs as i64)
        {
            self.restart_window();
            self.references.clear();
            self.last_rev = None;
        }
        if healthy && !self.references.iter().any(|(x, _)| x == bin) {
            if self.references.len() >= MAX_REFERENCE_BINS {
                self.references.remove(0);
            }
            self.references
                .push((bin.to_owned(), PeriodAverages::new(k, &self.periods)));
        }
        for r in 0..revs {
            let rev = b.first_rev + r as i64;
            if self.last_rev.is_some_and(|l| rev <= l) {
                continue;
            }
            self.last_rev = Some(rev);
            let samples = &b.samples[r * k..(r + 1) * k];
            self.current.push(rev, samples);
            if healthy
                && let Some((_, a)) = self.references.iter_mut().find(|(x, _)| x == bin)
                && a.revs < self.reference_revs
            {
                a.push(rev, samples);
            }
            if self.current.revs >= self.window_revs {
                let full =
                    std::mem::replace(&mut self.current, PeriodAverages::new(k, &self.periods));
                self.previous = Some(full);
            }
        }
    }

    fn restart_window(&mut self) {
        self.current = PeriodAverages::new(self.settings.samples_per_rev.max(2), &self.periods);
        self.previous = None;
    }

    /// Locates a part of each of `kinds` on the recent window against the current bin's
    /// reference (`speed_hz` only words the lengths in a message), one outcome per kind;
    /// only those families are fitted.
    pub fn locate(&self, kinds: &[FaultKind], speed_hz: f64) -> Vec<(FaultKind, LocateOutcome)> {
        let mut recent = self.current.clone();
        if let Some(p) = &self.previous {
            for (period, a) in &mut recent.by_period {
                if let Some(b) = p.by_period.get(period) {
                    a.merge(b);
                }
            }
            recent.revs += p.revs;
        }
        let record = recent.finish(self.backward);
        let reference = self
            .references
            .iter()
            .find(|(b, a)| *b == self.bin && a.revs >= self.reference_revs)
            .map(|(_, a)| a.finish(0));
        let report = localise_families(
            &self.drive,
            &record,
            reference.as_ref(),
            &self.settings,
            speed_hz.abs(),
            kinds,
        );
        kinds
            .iter()
            .map(|&kind| (kind, self.outcome(kind, &report, reference.is_some())))
            .collect()
    }

    fn outcome(
        &self,
        kind: FaultKind,
        report: &LocalisationReport,
        referenced: bool,
    ) -> LocateOutcome {
        if let Some((_, why)) = self.untestable.iter().find(|(k, _)| *k == kind) {
            return LocateOutcome::NotTested(why.clone());
        }
        if let Some(f) = report.families.iter().find(|f| f.family == kind) {
            return match &f.location {
                Some(l) if l.significant => {
                    LocateOutcome::Located(crate::pipeline::LocationRecord {
                        family: kind.as_str().to_owned(),
                        index: l.index,
                        candidates: l.candidates.clone(),
                        angle_deg: l.angle_deg,
                        confidence: l.confidence,
                        statistic: l.statistic,
                        limit: l.limit,
                        false_alarm: self.settings.false_alarm,
                        averages: f.residual.averages,
                        period_revs: f.period_revs,
                        healthy: f.healthy.to_owned(),
                    })
                }
                Some(l) => LocateOutcome::NotSignificant {
                    statistic: l.statistic,
                    limit: l.limit,
                },
                None => LocateOutcome::NotTested(format!(
                    "{kind}: the residual is empty (nothing synchronous was averaged)"
                )),
            };
        }
        let why = report
            .skipped
            .iter()
            .find(|(k, _)| *k == kind)
            .map(|(_, w)| w.clone());
        LocateOutcome::NotTested(match why {
            Some(w) if !referenced => {
                let (have, want) = self.reference_progress(&self.bin);
                format!(
                    "{w} (the healthy reference of bin {:?} holds {have} of its {want} \
                     revolutions)",
                    self.bin
                )
            }
            Some(w) => w,
            None => format!("{kind}: not tested"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dsp::tracker::SpeedStats;

    const K: usize = 16;
    const R: usize = 8;

    fn settings() -> LocalisationSettings {
        LocalisationSettings {
            samples_per_rev: K,
            min_speed_hz: 0.5,
            pin_offset_deg: 0.0,
            pin_discs: 1,
            roller_discs: 1,
            kinematics: FaultKinematics::Kinematic,
            roller_defect: RollerDefect::Fixed,
            false_alarm: 1e-3,
        }
    }

    /// A block of R revolutions from `first_rev`, sample value = its revolution index.
    fn block(first_rev: i64, direction: i8) -> RevBlock {
        RevBlock {
            index: 0,
            samples: (0..R * K)
                .map(|q| (first_rev + (q / K) as i64) as f64)
                .collect(),
            first_rev,
            direction,
            start_time_s: 0.0,
            end_time_s: 1.0,
            speed: SpeedStats::default(),
            revs: Vec::new(),
        }
    }

    #[test]
    fn overlapping_blocks_add_each_revolution_once_and_backward_ones_not_at_all() {
        let drive = DriveGeometry::fca25g29();
        let mut l = StreamLocaliser::new(&drive, settings(), R);
        assert_eq!(
            l.periods,
            vec![1, 29],
            "pins 1, lobes and rollers 29 revolutions"
        );
        // Half-overlapping blocks: 0..8, 4..12, 8..16.
        for first in [0, 4, 8] {
            l.push_block(&block(first, 1), "s4", true);
        }
        assert_eq!(l.current.revs, 16);
        assert_eq!(l.reference_progress("s4").0, 16);
        l.push_block(&block(16, -1), "s4", true);
        assert_eq!((l.current.revs, l.backward), (16, R as u64));
        // Revolution r's samples hold r: the pin average (period 1) is their mean.
        let avg = l.current.by_period[&1].finish().expect("both parities");
        assert!((avg.mean[0] - 7.5).abs() < 1e-12, "{}", avg.mean[0]);
    }

    #[test]
    fn the_reference_learns_only_healthy_blocks_of_its_bin_and_the_window_restarts_per_bin() {
        let drive = DriveGeometry::fca25g29();
        let mut l = StreamLocaliser::new(&drive, settings(), R);
        // The longest period (29) sets the lengths: 5 periods at least.
        assert_eq!(l.reference_revs, 5 * 29);
        assert_eq!(l.window_revs, 5 * 29);
        l.push_block(&block(0, 1), "s4", false);
        assert_eq!(l.reference_progress("s4").0, 0, "not healthy: not learned");
        l.push_block(&block(8, 1), "s4", true);
        assert_eq!(l.reference_progress("s4").0, 8);
        l.push_block(&block(16, 1), "s5", true);
        assert_eq!(l.current.revs, 8, "another bin: the window restarts");
        assert_eq!(
            l.reference_progress("s4").0,
            8,
            "the old bin's reference stays"
        );
        assert_eq!(l.reference_progress("s5").0, 8);
        // The reference stops at its length; the window rolls over into `previous`.
        let mut first = 24;
        while first < 24 + 40 * R as i64 {
            l.push_block(&block(first, 1), "s5", true);
            first += R as i64;
        }
        assert_eq!(l.reference_progress("s5"), (5 * 29, 5 * 29));
        assert!(l.previous.as_ref().is_some_and(|p| p.revs == 5 * 29));
        // At most MAX_REFERENCE_BINS bins: the oldest goes.
        for (i, bin) in ["a", "b", "c", "d"].iter().enumerate() {
            l.push_block(&block(first + (i * R) as i64, 1), bin, true);
        }
        assert_eq!(l.references.len(), MAX_REFERENCE_BINS);
        assert_eq!(
            l.reference_progress("s4").0,
            0,
            "the oldest bin's reference went"
        );
    }

    #[test]
    fn an_angle_that_starts_again_below_drops_the_averages_and_the_references() {
        let drive = DriveGeometry::fca25g29();
        let mut l = StreamLocaliser::new(&drive, settings(), R);
        for first in [100, 108, 116] {
            l.push_block(&block(first, 1), "s4", true);
        }
        l.push_block(&block(0, 1), "s4", true);
        assert_eq!(l.current.revs, 8, "only the new origin's block");
        assert_eq!(l.reference_progress("s4").0, 8);
    }

    #[test]
    fn a_pin_needs_the_reference_and_says_how_far_it_is() {
        let drive = DriveGeometry::fca25g29();
        let mut l = StreamLocaliser::new(&drive, settings(), R);
        for i in 0..4 {
            l.push_block(&block(i * R as i64, 1), "s4", true);
        }
        let out = l.locate(&[FaultKind::HousingPin, FaultKind::DiscLobe], 4.0);
        let LocateOutcome::NotTested(why) = &out[0].1 else {
            panic!("{out:?}");
        };
        assert!(
            why.contains("healthy reference") && why.contains("32 of its 145"),
            "{why}"
        );
        let LocateOutcome::NotTested(why) = &out[1].1 else {
            panic!("{out:?}");
        };
        assert!(why.contains("too few averages"), "{why}");
    }

    #[test]
    fn a_period_longer_than_a_machine_may_average_is_said_and_never_tested() {
        // Coprime lobe and pin numbers make the lobe's period Z_L revolutions.
        let mut drive = DriveGeometry::fca25g29();
        drive.lobes = 59;
        let s = LocalisationSettings {
            samples_per_rev: MAX_STREAM_PERIOD_SAMPLES / 32,
            ..settings()
        };
        let l = StreamLocaliser::new(&drive, s, R);
        let kinds: Vec<FaultKind> = l.untestable().iter().map(|(k, _)| *k).collect();
        assert_eq!(kinds, vec![FaultKind::DiscLobe, FaultKind::OutputRoller]);
        assert!(
            l.untestable()[0].1.contains("59 revolutions"),
            "{:?}",
            l.untestable()
        );
        let out = l.locate(&[FaultKind::DiscLobe], 4.0);
        assert!(matches!(&out[0].1, LocateOutcome::NotTested(w) if w.contains("longer than")));
    }
}
