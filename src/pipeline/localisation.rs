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
use crate::monitor::localise::{LocaliseSettings, Location, locate, ring_order};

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
    pub revolutions: u64,
    pub backward_revolutions: u64,
}

/// Resamples `accel` (at `angle` [rad], `fs` Hz) to K samples per revolution and
/// averages every forward revolution over each period of `periods`.
pub fn average_record(
    accel: &[f64],
    angle: &[f64],
    fs: f64,
    samples_per_rev: usize,
    min_speed_hz: f64,
    periods: &[usize],
) -> Result<RecordAverages, DspError> {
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
    Ok(RecordAverages {
        by_period: avgs.into_iter().map(|(p, a)| (p, a.finish())).collect(),
        revolutions: forward,
        backward_revolutions: backward,
    })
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
        let location = locate(
            drive,
            kind,
            &res.samples,
            &res.noise,
            ring_order(&avg.mean, p),
            s.samples_per_rev,
            p,
            &ls,
        );
        report.families.push(FamilyResult {
            family: kind,
            period_revs: p,
            healthy: healthy.as_str(),
            residual: res,
            average: avg.mean.clone(),
            location,
        });
    }
    report
}
