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
