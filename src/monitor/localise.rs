//! Which part: from a synchronous-average residual ([`crate::dsp::tsa`]) to the index of
//! the damaged housing pin, disc lobe or output roller (docs/localisation.md).
//!
//! **Reference.** Input (encoder) angle 0 is where disc 1's eccentricity points at
//! pin 1; pins are numbered in the direction the input turns, lobe n is the lobe that
//! meets pin n first, at (n−1)·360°/Z_HP, and roller n the one the contact direction
//! of disc 1 passes at (n−1)·360°·i/((i+1)·Z_OR)
//! ([`DriveGeometry::part_angle_rad`]). On a real machine the encoder's zero is
//! somewhere else: `pin_offset_deg` is the encoder angle at which disc 1's eccentricity
//! points at pin 1, and every expected event angle moves by it.
//!
//! **Method: a matched filter over the parts.** Each candidate part c has a known set of
//! event angles within the family's period ([`event_angles`]: one per revolution per
//! disc for a pin, 30 per 29 revolutions for a lobe on the FCA 25, …), the same that the
//! simulator places. An impact starts a burst of the structure's response, so the
//! residual's envelope energy e (|analytic signal|²) rises at each of c's events:
//! `edge(a) = mean e[a, a+w) − mean e[a−w, a)`, with w the smallest angle between two
//! candidates' events, and the candidate's score is Σ edge over its events. The part is
//! the best score; the confidence is `(best − median)/(second − median)` over the
//! candidates whose event sets differ from the best one's (∞ reads as a large number).
//! Candidates with the same event set cannot be told apart by any angle-domain method —
//! a pin spanning all three discs of the FCA 25 repeats every 120° = 20 pins — and are
//! all listed.

use std::f64::consts::TAU;

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;

use crate::drive::{DriveGeometry, FaultKind, FaultKinematics, RollerDefect};

/// The largest |pin_offset_deg| accepted (exclusive).
pub const MAX_PIN_OFFSET_DEG: f64 = 360.0;

/// How the fault's events are placed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocaliseSettings {
    /// Encoder angle [deg] at which disc 1's eccentricity points at pin 1, |x| < 360.
    pub pin_offset_deg: f64,
    /// Discs a pin or roller fault is assumed to span (1..=Z_D).
    pub discs: u32,
    pub kinematics: FaultKinematics,
    pub roller_defect: RollerDefect,
}

impl Default for LocaliseSettings {
    fn default() -> Self {
        Self {
            pin_offset_deg: 0.0,
            discs: 1,
            kinematics: FaultKinematics::Kinematic,
            roller_defect: RollerDefect::Fixed,
        }
    }
}

/// Checks a pin offset; the error says the range.
pub fn check_pin_offset(deg: f64) -> Result<f64, String> {
    if deg.is_finite() && deg.abs() < MAX_PIN_OFFSET_DEG {
        Ok(deg)
    } else {
        Err(format!(
            "{deg}: allowed −360 < offset < 360 degrees (the encoder angle at which disc 1's \
             eccentricity points at pin 1)"
        ))
    }
}

/// The located part.
#[derive(Debug, Clone, PartialEq)]
pub struct Location {
    pub family: FaultKind,
    /// 1-based index of the best candidate (the lowest of `candidates`).
    pub index: u32,
    /// Every index whose event set equals the best one's (the best alone when unique).
    pub candidates: Vec<u32>,
    /// The measured impact angle [deg of input] within the period, at the strongest
    /// event of the best candidate (encoder angle, modulo 360·P).
    pub angle_deg: f64,
    /// (best − median)/(second − median) of the scores, capped at 1e6.
    pub confidence: f64,
    /// The score of every index 1..=N.
    pub scores: Vec<f64>,
}

/// Event angles [rad] of part `position` within a period of `period_revs` revolutions,
/// sorted, in [0, 2π·P).
pub fn event_angles(
    drive: &DriveGeometry,
    kind: FaultKind,
    position: u32,
    period_revs: usize,
    s: &LocaliseSettings,
) -> Vec<f64> {
    let span = TAU * period_revs as f64;
    let off = s.pin_offset_deg.to_radians();
    let mut out = Vec::new();
    for t in drive.fault_trains_at(kind, s.discs, s.kinematics, s.roller_defect, position) {
        let mut a = t.offset_rad;
        while a < span - 1e-9 {
            out.push((a + off).rem_euclid(span));
            a += t.spacing_rad;
        }
    }
    out.sort_by(f64::total_cmp);
    out
}

/// Envelope energy |analytic(x)|² of a periodic signal (circular FFT).
pub fn envelope_energy(x: &[f64]) -> Vec<f64> {
    let n = x.len();
    if n < 2 {
        return x.iter().map(|v| v * v).collect();
    }
    let mut planner = FftPlanner::new();
    let mut z: Vec<Complex64> = x.iter().map(|&v| Complex64::new(v, 0.0)).collect();
    planner.plan_fft_forward(n).process(&mut z);
    // Analytic signal: keep DC and Nyquist, double the positive frequencies.
    for (f, c) in z.iter_mut().enumerate() {
        if f == 0 || (n % 2 == 0 && f == n / 2) {
            continue;
        }
        if f < n.div_ceil(2) {
            *c *= 2.0;
        } else {
            *c = Complex64::new(0.0, 0.0);
        }
    }
    planner.plan_fft_inverse(n).process(&mut z);
    let scale = 1.0 / n as f64;
    z.iter().map(|c| (c * scale).norm_sqr()).collect()
}

/// `mean e[s, s+w) − mean e[s−w, s)` at every sample, circularly.
fn edges(e: &[f64], w: usize) -> Vec<f64> {
    let n = e.len();
    let w = w.clamp(1, (n / 2).max(1));
    // Circular prefix sums over three copies' worth of indices.
    let mut pre = vec![0.0; 2 * n + 1];
    for i in 0..2 * n {
        pre[i + 1] = pre[i] + e[i % n];
    }
    let sum = |from: usize, len: usize| pre[from + len] - pre[from];
    (0..n)
        .map(|s| {
            let after = sum(s, w);
            let before = sum(s + n - w, w);
            (after - before) / w as f64
        })
        .collect()
}

/// The smallest angle [rad] between events of different candidates (the edge width).
fn candidate_spacing(sets: &[Vec<f64>], span: f64) -> f64 {
    let mut all: Vec<f64> = sets.iter().flatten().copied().collect();
    all.sort_by(f64::total_cmp);
    all.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    let mut best = span;
    for w in all.windows(2) {
        best = best.min(w[1] - w[0]);
    }
    if let (Some(f), Some(l)) = (all.first(), all.last()) {
        best = best.min(f + span - l);
    }
    best
}

/// Locates the damaged part of `kind` from a residual of K samples per revolution over
/// `period_revs` revolutions. `None` when the residual is empty or all zero.
pub fn locate(
    drive: &DriveGeometry,
    kind: FaultKind,
    residual: &[f64],
    samples_per_rev: usize,
    period_revs: usize,
    s: &LocaliseSettings,
) -> Option<Location> {
    let n = residual.len();
    if n == 0 || n != samples_per_rev * period_revs || residual.iter().all(|x| *x == 0.0) {
        return None;
    }
    let span = TAU * period_revs as f64;
    let parts = drive.part_count(kind);
    let sets: Vec<Vec<f64>> = (1..=parts)
        .map(|c| event_angles(drive, kind, c, period_revs, s))
        .collect();
    let per_rad = samples_per_rev as f64 / TAU;
    let w = ((candidate_spacing(&sets, span) * per_rad).round() as usize).max(1);
    let edge = edges(&envelope_energy(residual), w);
    let at = |a: f64| ((a * per_rad).round() as usize) % n;
    let scores: Vec<f64> = sets
        .iter()
        .map(|set| set.iter().map(|&a| edge[at(a)]).sum())
        .collect();
    let best = (0..scores.len()).max_by(|&a, &b| scores[a].total_cmp(&scores[b]))?;
    let same = |c: usize| {
        sets[c].len() == sets[best].len()
            && sets[c]
                .iter()
                .zip(&sets[best])
                .all(|(x, y)| (x - y).abs() < 1e-6)
    };
    let candidates: Vec<u32> = (0..scores.len())
        .filter(|&c| same(c))
        .map(|c| c as u32 + 1)
        .collect();
    let mut sorted = scores.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let second = (0..scores.len())
        .filter(|&c| !same(c))
        .map(|c| scores[c])
        .fold(f64::NEG_INFINITY, f64::max);
    let confidence = if second.is_finite() && second - median > 0.0 {
        ((scores[best] - median) / (second - median)).min(1e6)
    } else {
        1e6
    };
    // The measured angle: the largest edge within ±w/2 of the best's strongest event.
    let strongest = sets[best]
        .iter()
        .copied()
        .max_by(|a, b| edge[at(*a)].total_cmp(&edge[at(*b)]))?;
    let centre = at(strongest);
    let half = (w / 2) as i64;
    let peak = (-half..=half)
        .map(|d| (centre as i64 + d).rem_euclid(n as i64) as usize)
        .max_by(|a, b| edge[*a].total_cmp(&edge[*b]))
        .unwrap_or(centre);
    Some(Location {
        family: kind,
        index: candidates[0],
        candidates,
        angle_deg: (peak as f64 / per_rad).to_degrees(),
        confidence,
        scores,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: usize = 512;

    /// A decaying burst at order `ring` after each of the given angles [rad].
    fn bursts(angles: &[f64], period: usize, ring: f64) -> Vec<f64> {
        let n = K * period;
        let mut x = vec![0.0; n];
        for &a in angles {
            let start = (a / TAU * K as f64).round() as usize;
            for d in 0..K / 4 {
                let t = d as f64 / K as f64;
                x[(start + d) % n] += (-t * 20.0).exp() * (TAU * ring * t).sin();
            }
        }
        x
    }

    #[test]
    fn every_pin_lobe_and_roller_is_found_from_its_own_events() {
        let d = DriveGeometry::fca25g29();
        for (kind, period, discs) in [
            (FaultKind::HousingPin, 1, 1),
            (FaultKind::HousingPin, 1, 2),
            (FaultKind::DiscLobe, 29, 1),
            (FaultKind::OutputRoller, 29, 1),
        ] {
            let s = LocaliseSettings {
                discs,
                pin_offset_deg: 0.0,
                ..LocaliseSettings::default()
            };
            for c in 1..=d.part_count(kind) {
                let ev = event_angles(&d, kind, c, period, &s);
                let loc = locate(&d, kind, &bursts(&ev, period, 35.0), K, period, &s).unwrap();
                assert_eq!(loc.index, c, "{kind} {c} discs {discs}");
                assert_eq!(loc.candidates, vec![c]);
                assert!(loc.confidence > 1.5, "{kind} {c}: {}", loc.confidence);
            }
        }
    }

    #[test]
    fn three_discs_leave_pins_twenty_apart_equal() {
        let d = DriveGeometry::fca25g29();
        let s = LocaliseSettings {
            discs: 3,
            ..LocaliseSettings::default()
        };
        let ev = event_angles(&d, FaultKind::HousingPin, 27, 1, &s);
        assert_eq!(ev.len(), 3);
        let loc = locate(&d, FaultKind::HousingPin, &bursts(&ev, 1, 35.0), K, 1, &s).unwrap();
        assert_eq!(loc.candidates, vec![7, 27, 47]);
        assert_eq!(loc.index, 7);
    }

    /// The offset moves the expected events: a burst at 50° is pin 1 when the encoder
    /// reads 50° with the eccentricity on pin 1, and pin 60 − … otherwise.
    #[test]
    fn the_pin_offset_shifts_the_index() {
        let d = DriveGeometry::fca25g29();
        let x = bursts(&[50f64.to_radians()], 1, 35.0);
        let mut s = LocaliseSettings {
            pin_offset_deg: 50.0,
            ..LocaliseSettings::default()
        };
        let loc = locate(&d, FaultKind::HousingPin, &x, K, 1, &s).unwrap();
        assert_eq!(loc.index, 1);
        assert!((loc.angle_deg - 50.0).abs() < 1.5, "{}", loc.angle_deg);
        s.pin_offset_deg = -10.0;
        let loc = locate(&d, FaultKind::HousingPin, &x, K, 1, &s).unwrap();
        assert_eq!(loc.index, 11); // 60° = 10 pitches after pin 1 at −10°.
        assert!(check_pin_offset(360.0).is_err());
        assert!(check_pin_offset(f64::NAN).is_err());
        assert_eq!(check_pin_offset(-359.0), Ok(-359.0));
        assert!(locate(&d, FaultKind::HousingPin, &vec![0.0; K], K, 1, &s).is_none());
    }

    #[test]
    fn the_envelope_of_a_sinusoid_is_flat() {
        let n = 256;
        let x: Vec<f64> = (0..n)
            .map(|i| 2.0 * (TAU * 10.0 * i as f64 / n as f64).cos())
            .collect();
        for e in envelope_energy(&x) {
            assert!((e - 4.0).abs() < 1e-9, "{e}");
        }
    }
}
