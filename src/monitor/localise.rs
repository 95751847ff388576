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
//! **Method: a matched fit of the ring model over the parts** ([`locate`]). Each
//! candidate part c has a known set of event angles within the family's period
//! ([`event_angles`]: one per revolution per disc for a pin, 30 per 29 revolutions for a
//! lobe on the FCA 25, …), the same that the simulator places. Every impact starts a ring
//! of the structure's resonance; the residual is fitted with the periodic sum of c's
//! rings (unknown amplitude and phase, five decays), and c's score is the fitted energy
//! over its expectation for the noise alone. The part is the best score, significant
//! above ln(C·G/p). Candidates with the same event set cannot be told apart by any
//! angle-domain method — a pin spanning all three discs of the FCA 25 repeats every
//! 120° = 20 pins — and are all listed.
//!
//! **Under a swinging speed** the rings of an event run at an order f_n/v that changes
//! with the speed and smear in the average; [`locate_pulses`] fits the average of the
//! record with its resonance cancelled ([`crate::dsp::tsa::cancel_resonance`]), where
//! each impact is a pulse at its angle whatever the speed (docs/localisation.md, step 6).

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
    /// False-alarm probability of the test of the best candidate (0 < p < 0.5).
    pub false_alarm: f64,
}

impl Default for LocaliseSettings {
    fn default() -> Self {
        Self {
            pin_offset_deg: 0.0,
            discs: 1,
            kinematics: FaultKinematics::Kinematic,
            roller_defect: RollerDefect::Fixed,
            false_alarm: 1e-3,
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
    /// The statistic T of every index 1..=N (mean innovation energy over its windows,
    /// per sample, over the noise's).
    pub scores: Vec<f64>,
    /// T of the best candidate, its limit at the false-alarm rate, and whether it is over.
    pub statistic: f64,
    pub limit: f64,
    pub significant: bool,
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

/// Envelope energy |analytic(x)|² of a periodic signal (circular FFT), for plots.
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

/// Decay of the ring model per revolution (amplitude factor e^{−2πα}) that the fit tries:
/// from a lightly damped resonance at constant speed (the paper's ζ = 5e-4 at 4 Hz keeps
/// 90 % per revolution) to the fast loss of coherence of a ring averaged at a varying
/// speed.
pub const DECAY_PER_REV: [f64; 5] = [0.9, 0.5, 0.1, 1e-2, 1e-4];

/// The order [cycles per revolution] at which the structure rings: the strongest line of
/// a synchronous average of `period_revs` revolutions above order 2 (the record's own:
/// its crank and mesh impacts excite the resonance at every speed the record ran at),
/// by parabolic interpolation.
pub fn ring_order(average: &[f64], period_revs: usize) -> f64 {
    let n = average.len();
    if n < 4 || period_revs == 0 {
        return 0.0;
    }
    let mut z: Vec<Complex64> = average.iter().map(|&v| Complex64::new(v, 0.0)).collect();
    FftPlanner::new().plan_fft_forward(n).process(&mut z);
    let lo = (2 * period_revs).min(n / 2 - 1).max(1);
    let hi = (n / 2).max(lo + 1);
    let p: Vec<f64> = z.iter().map(|c| c.norm()).collect();
    let m = (lo..hi)
        .max_by(|&a, &b| p[a].total_cmp(&p[b]))
        .unwrap_or(lo);
    let (l, c, r) = (p[m - 1], p[m], p[(m + 1) % n]);
    let d = l - 2.0 * c + r;
    let frac = if d.abs() > 0.0 {
        (0.5 * (l - r) / d).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    (m as f64 + frac) / period_revs as f64
}

/// The spectra of the real and imaginary parts of the ring kernel h[j] = z^j, j = 0…n−1:
/// a candidate's model (Σ over its events e of z^((j − s_e) mod n), z = e^{p}, p = −α + iβ
/// per sample: the steady, periodic sum of every ring its impacts start, exact at constant
/// speed for a one-mode structure) is its event count circularly convolved with h, so its
/// spectrum is the count's spectrum times these. In closed form, with w = e^{−i2πf/n}:
/// H_f = (1 − zⁿ)/(1 − z·w) (|z| < 1, so never singular), and the spectra of Re h and
/// Im h are (H_f + conj H_{−f})/2 and (H_f − conj H_{−f})/2i; the first n/2 + 1 bins (the
/// rest are their conjugates).
fn ring_kernel_spectra(n: usize, z: Complex64) -> (Vec<Complex64>, Vec<Complex64>) {
    let one = Complex64::new(1.0, 0.0);
    let zn = z.powu(n as u32);
    let two_i = Complex64::new(0.0, 2.0);
    let half = n / 2 + 1;
    let mut re = Vec::with_capacity(half);
    let mut im = Vec::with_capacity(half);
    for f in 0..half {
        let w = Complex64::from_polar(1.0, -TAU * f as f64 / n as f64);
        let h = (one - zn) / (one - z * w);
        // H_{−f}: w's conjugate.
        let m = ((one - zn) / (one - z * w.conj())).conj();
        re.push((h + m) * 0.5);
        im.push((h - m) / two_i);
    }
    (re, im)
}

/// Half-width [bins] of the smoothing of the noise's periodogram.
const SPECTRUM_SMOOTHING_BINS: usize = 32;

/// The noise's spectrum λ_f (eigenvalues of its circulant covariance): its periodogram
/// |N_f|²/n averaged over ±[`SPECTRUM_SMOOTHING_BINS`] bins, so that one realisation
/// gives an expectation good to about 1/√65.
fn noise_spectrum(noise: &[f64]) -> Vec<f64> {
    let n = noise.len();
    let mut z: Vec<Complex64> = noise.iter().map(|&v| Complex64::new(v, 0.0)).collect();
    FftPlanner::new().plan_fft_forward(n).process(&mut z);
    let p: Vec<f64> = z.iter().map(|c| c.norm_sqr() / n as f64).collect();
    let w = SPECTRUM_SMOOTHING_BINS.min(n.saturating_sub(1) / 2);
    let mut pre = vec![0.0; 3 * n + 1];
    for i in 0..3 * n {
        pre[i + 1] = pre[i] + p[i % n];
    }
    (0..n)
        .map(|f| (pre[f + n + w + 1] - pre[f + n - w]) / (2 * w + 1) as f64)
        .collect()
}

/// The inner products of one candidate's model u = Re b, v = Im b with itself, with the
/// residual x, and under the noise's covariance Σ, all from spectra (Parseval:
/// ⟨a, b⟩ = Σ_f Re(conj A_f·B_f)/n; q^T·Σ·q = Σ_f λ_f·|Q_f|²/n).
#[derive(Debug, Clone, Copy, Default)]
struct Products {
    uu: f64,
    vv: f64,
    uv: f64,
    xu: f64,
    xv: f64,
    /// u^T·Σ·u, v^T·Σ·v, u^T·Σ·v.
    su: f64,
    sv: f64,
    suv: f64,
}

impl Products {
    /// Energy of the least-squares projection of x on span{u, v}.
    fn projected_energy(&self) -> f64 {
        let Self {
            uu, vv, uv, xu, xv, ..
        } = *self;
        let det = uu * vv - uv * uv;
        if det > 1e-9 * uu * vv && det > 0.0 {
            (vv * xu * xu - 2.0 * uv * xu * xv + uu * xv * xv) / det
        } else if uu > 0.0 {
            xu * xu / uu
        } else {
            0.0
        }
    }

    /// E[energy of the projection of the noise on span{u, v}] = tr(P·Σ): over the
    /// orthogonal basis u, v − (⟨u, v⟩/⟨u, u⟩)·u, each vector's q^T·Σ·q/|q|².
    fn expected_noise_energy(&self) -> f64 {
        let Self {
            uu,
            vv,
            uv,
            su,
            sv,
            suv,
            ..
        } = *self;
        let mut e = 0.0;
        let (mut ww, mut sw) = (vv, sv);
        if uu > 0.0 {
            e += su / uu;
            let r = uv / uu;
            ww = vv - r * uv;
            sw = sv - 2.0 * r * suv + r * r * su;
        }
        if ww > 1e-9 * uu.max(f64::MIN_POSITIVE) {
            e += sw / ww;
        }
        e
    }
}

/// [`Products`] of every candidate (its event count's spectrum `counts[c]`) for each ring
/// kernel of `kernels` (`(hu, hv)` of [`ring_kernel_spectra`]), given the residual's
/// spectrum `x` and the noise's `lambda`: O(n) per candidate and kernel, no transform.
/// Every summand is even in f (the signals are real and λ is even), so the sums run over
/// f = 0…n/2 with the bins in between counted twice. Result: `[candidate][kernel]`.
fn products(
    counts: &[Vec<Complex64>],
    x: &[Complex64],
    lambda: &[f64],
    kernels: &[(Vec<Complex64>, Vec<Complex64>)],
) -> Vec<Vec<Products>> {
    // Spectra may be given whole or as their first n/2 + 1 bins; λ whole.
    let n = lambda.len();
    let half = n / 2 + 1;
    let weight = |f: usize| if f == 0 || 2 * f == n { 1.0 } else { 2.0 };
    // The candidate-independent part of each bin, once per kernel: |Hu|², |Hv|²,
    // Re(conj Hu·Hv), the same times λ, and Hu, Hv — all with the bin's weight.
    let per_bin: Vec<Vec<([f64; 6], Complex64, Complex64)>> = kernels
        .iter()
        .map(|(hu, hv)| {
            (0..half)
                .map(|f| {
                    let w = weight(f);
                    let (a, b, c) = (
                        hu[f].norm_sqr(),
                        hv[f].norm_sqr(),
                        (hu[f].conj() * hv[f]).re,
                    );
                    let l = lambda[f];
                    (
                        [w * a, w * b, w * c, w * l * a, w * l * b, w * l * c],
                        hu[f] * w,
                        hv[f] * w,
                    )
                })
                .collect()
        })
        .collect();
    let m = 1.0 / n as f64;
    counts
        .iter()
        .map(|cf| {
            let mut acc = vec![Products::default(); kernels.len()];
            for f in 0..half {
                let s = cf[f].norm_sqr();
                let q = x[f].conj() * cf[f];
                for (p, bins) in acc.iter_mut().zip(&per_bin) {
                    let (k, hu, hv) = &bins[f];
                    p.uu += s * k[0];
                    p.vv += s * k[1];
                    p.uv += s * k[2];
                    p.su += s * k[3];
                    p.sv += s * k[4];
                    p.suv += s * k[5];
                    p.xu += q.re * hu.re - q.im * hu.im;
                    p.xv += q.re * hv.re - q.im * hv.im;
                }
            }
            acc.iter()
                .map(|p| Products {
                    uu: p.uu * m,
                    vv: p.vv * m,
                    uv: p.uv * m,
                    xu: p.xu * m,
                    xv: p.xv * m,
                    su: p.su * m,
                    sv: p.sv * m,
                    suv: p.suv * m,
                })
                .collect()
        })
        .collect()
}

/// Locates the damaged part of `kind` from a residual of K samples per revolution over
/// `period_revs` revolutions, and tests it. `noise` is a realisation of the residual's
/// noise alone (the same linear map applied to the half difference of the averages,
/// [`crate::dsp::tsa::Residual::noise`]), `ring_order` the order the structure rings at
/// ([`ring_order`] of the record's average). `None` when the residual is empty or zero.
///
/// **A matched fit of the ring model.** Each impact starts a ring of the structure's
/// resonance; their steady, periodic sum over candidate c's events is
/// `b_c[j] = Σ_e z^((j − s_e) mod n)`, z = e^{−α + iβ} per sample, β from `ring_order`,
/// α from [`DECAY_PER_REV`]. The residual is projected on span{Re b_c, Im b_c} (an
/// unknown amplitude and phase); c's score is the projected energy over its expectation
/// for the noise alone (tr(P_c·Σ), Σ from the noise realisation's smoothed spectrum). It uses the
/// whole period, not only the onset: at constant speed the rings of a lightly damped
/// resonance add up for many revolutions and each impact hides in them, but the shape
/// of their sum — where it steps, how it decays — still says where they start.
///
/// **Test.** For noise alone each score is about Exp(1) (a χ²₂/2); the best of C
/// distinct candidates × G decays is significant above ln(C·G/`false_alarm`)
/// (Bonferroni: P(max > x) ≤ C·G·e^{−x}).
#[allow(clippy::too_many_arguments)]
pub fn locate(
    drive: &DriveGeometry,
    kind: FaultKind,
    residual: &[f64],
    noise: &[f64],
    ring_order: f64,
    samples_per_rev: usize,
    period_revs: usize,
    s: &LocaliseSettings,
) -> Option<Location> {
    let n = residual.len();
    if n == 0
        || n != samples_per_rev * period_revs
        || noise.len() != n
        || residual.iter().all(|x| *x == 0.0)
    {
        return None;
    }
    let parts = drive.part_count(kind);
    let sets: Vec<Vec<f64>> = (1..=parts)
        .map(|c| event_angles(drive, kind, c, period_revs, s))
        .collect();
    let per_rad = samples_per_rev as f64 / TAU;
    let at = |x: f64| ((x * per_rad).round() as i64).rem_euclid(n as i64) as usize;
    let beta = TAU * ring_order.max(0.0) / samples_per_rev as f64;
    let lambda = noise_spectrum(noise);
    // Half spectra (the signals are real: f = 0…n/2 is all [`products`] reads), through
    // one transform buffer and its scratch, reused (a fresh buffer of K·P samples per
    // candidate cost more in page faults than its transform).
    let fft = FftPlanner::new().plan_fft_forward(n);
    let half = n / 2 + 1;
    let mut buf = vec![Complex64::new(0.0, 0.0); n];
    let mut scratch = vec![Complex64::new(0.0, 0.0); fft.get_inplace_scratch_len()];
    let mut half_spectrum = |fill: &mut dyn FnMut(&mut [Complex64])| -> Vec<Complex64> {
        buf.fill(Complex64::new(0.0, 0.0));
        fill(&mut buf);
        fft.process_with_scratch(&mut buf, &mut scratch);
        buf[..half].to_vec()
    };
    let x = half_spectrum(&mut |b| {
        for (z, &v) in b.iter_mut().zip(residual) {
            z.re = v;
        }
    });
    // Each candidate's event count and its spectrum, once for every decay.
    let counts: Vec<Vec<Complex64>> = sets
        .iter()
        .map(|set| {
            half_spectrum(&mut |b| {
                for &a in set {
                    b[at(a)].re += 1.0;
                }
            })
        })
        .collect();
    // An unknown amplitude and phase: the resampler's filters and the averaging at a
    // varying speed move the phase of the ring's start.
    let kernels: Vec<_> = DECAY_PER_REV
        .iter()
        .map(|&f| {
            let alpha = -f.ln() / samples_per_rev as f64;
            ring_kernel_spectra(n, Complex64::from_polar((-alpha).exp(), beta))
        })
        .collect();
    let fits = products(&counts, &x, &lambda, &kernels);
    let mut chosen: Option<(usize, Vec<f64>)> = None;
    let mut best_val = f64::NEG_INFINITY;
    for g in 0..kernels.len() {
        let scores: Vec<f64> = fits
            .iter()
            .map(|per_kernel| {
                let p = &per_kernel[g];
                let expected = p.expected_noise_energy();
                if expected > 0.0 {
                    p.projected_energy() / expected
                } else {
                    0.0
                }
            })
            .collect();
        let (c, v) = scores
            .iter()
            .copied()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(&b.1))?;
        if v > best_val {
            best_val = v;
            chosen = Some((c, scores));
        }
    }
    let (best, scores) = chosen?;
    Some(finish(
        kind,
        &sets,
        best,
        scores,
        DECAY_PER_REV.len(),
        s.false_alarm,
    ))
}

/// The located part from every candidate's score (Exp(1) for noise alone) and the best:
/// the candidates sharing its event set, the limit ln(C·G/p) over the C distinct sets
/// and G fits tried, the confidence.
fn finish(
    kind: FaultKind,
    sets: &[Vec<f64>],
    best: usize,
    scores: Vec<f64>,
    fits: usize,
    false_alarm: f64,
) -> Location {
    let parts = sets.len();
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
    let distinct = (parts / candidates.len().max(1)).max(1);
    let limit = ((distinct * fits) as f64 / false_alarm).ln();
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
    Location {
        family: kind,
        index: candidates[0],
        candidates,
        angle_deg: sets[best].first().copied().unwrap_or(0.0).to_degrees(),
        confidence,
        statistic: scores[best],
        limit,
        significant: scores[best] > limit,
        scores,
    }
}

/// Locates the damaged part of `kind` from the residual of a synchronous average of the
/// record **with its resonance's ringing cancelled** ([`crate::dsp::tsa::cancel_resonance`]:
/// a short pulse per impact at the impact's angle, whatever the speed), and tests it. The
/// arguments are [`locate`]'s without the ring order.
///
/// **A matched fit of pulses.** Candidate c's model is a pulse at each of its events s_e,
/// of an unknown two-sample shape (the structure's numerator and the first sample after
/// the event make the pulse two samples long, of either sign):
/// span{Σ_e δ(j − s_e), Σ_e δ(j − s_e − 1)}. The residual is fitted to it by generalised
/// least squares, weighted by the inverse of the noise's spectrum λ_f (the smoothed
/// periodogram of the noise realisation: the cancelled resonance leaves the noise
/// coloured, low near f_n/v, and the weights put the fit where the pulses stand out);
/// c's score is half the fit's χ²₂, about Exp(1) for noise alone as [`locate`]'s, and the best
/// of C distinct candidates is significant above ln(C/p) (one fit per candidate; the
/// caller adds the fits of another locator it compares it with).
#[allow(clippy::too_many_arguments)]
pub fn locate_pulses(
    drive: &DriveGeometry,
    kind: FaultKind,
    residual: &[f64],
    noise: &[f64],
    samples_per_rev: usize,
    period_revs: usize,
    s: &LocaliseSettings,
) -> Option<Location> {
    let n = residual.len();
    if n < 2
        || n != samples_per_rev * period_revs
        || noise.len() != n
        || residual.iter().all(|x| *x == 0.0)
    {
        return None;
    }
    // Generalised least squares in the frequency domain: weights 1/λ_f (the noise's
    // smoothed spectrum, floored at 1e-6 of its largest value).
    let lambda = noise_spectrum(noise);
    let top = lambda.iter().copied().fold(0.0, f64::max);
    if top.is_nan() || top <= 0.0 {
        return None;
    }
    let w: Vec<f64> = lambda.iter().map(|l| 1.0 / l.max(1e-6 * top)).collect();
    let mut planner = FftPlanner::new();
    let fft = planner.plan_fft_forward(n);
    let spectrum = |x: &[f64]| -> Vec<Complex64> {
        let mut z: Vec<Complex64> = x.iter().map(|&v| Complex64::new(v, 0.0)).collect();
        fft.process(&mut z);
        z
    };
    let r = spectrum(residual);
    let parts = drive.part_count(kind);
    let sets: Vec<Vec<f64>> = (1..=parts)
        .map(|c| event_angles(drive, kind, c, period_revs, s))
        .collect();
    let per_rad = samples_per_rev as f64 / TAU;
    let at = |a: f64| ((a * per_rad).round() as i64).rem_euclid(n as i64) as usize;
    // One sample later: ×e^{−i2πf/n}.
    let shift: Vec<Complex64> = (0..n)
        .map(|f| Complex64::from_polar(1.0, -TAU * f as f64 / n as f64))
        .collect();
    let scores: Vec<f64> = sets
        .iter()
        .map(|set| {
            let mut u = vec![0.0; n];
            for &a in set {
                u[at(a)] += 1.0;
            }
            let uf = spectrum(&u);
            // <a, b>_w = Σ_f Re(conj(A_f)·B_f)·w_f / n.
            let (mut uu, mut uv, mut ur, mut vr) = (0.0, 0.0, 0.0, 0.0);
            for f in 0..n {
                let (a, v) = (uf[f], uf[f] * shift[f]);
                uu += a.norm_sqr() * w[f];
                uv += (a.conj() * v).re * w[f];
                ur += (a.conj() * r[f]).re * w[f];
                vr += (v.conj() * r[f]).re * w[f];
            }
            let (uu, uv, ur, vr) = (uu / n as f64, uv / n as f64, ur / n as f64, vr / n as f64);
            // |V_f| = |U_f|: <v, v> = <u, u>.
            let det = uu * uu - uv * uv;
            let chi2 = if det > 1e-12 * uu * uu {
                (uu * ur * ur - 2.0 * uv * ur * vr + uu * vr * vr) / det
            } else if uu > 0.0 {
                ur * ur / uu
            } else {
                0.0
            };
            // χ²₂ for noise alone: half of it is Exp(1).
            0.5 * chi2
        })
        .collect();
    let (best, _) = scores
        .iter()
        .copied()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(&b.1))?;
    Some(finish(kind, &sets, best, scores, 1, s.false_alarm))
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: usize = 512;

    /// Deterministic white noise of standard deviation `sigma` (a 64-bit LCG, sums of
    /// uniforms), n samples.
    fn noise(n: usize, sigma: f64, seed: u64) -> Vec<f64> {
        let mut state = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                let mut acc = 0.0;
                for _ in 0..12 {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    acc += (state >> 11) as f64 / (1u64 << 53) as f64;
                }
                (acc - 6.0) * sigma
            })
            .collect()
    }

    /// `x` plus noise, and another realisation of the same noise.
    fn noisy(x: &[f64], sigma: f64, seed: u64) -> (Vec<f64>, Vec<f64>) {
        let a = noise(x.len(), sigma, seed);
        let y = x.iter().zip(&a).map(|(x, a)| x + a).collect();
        (y, noise(x.len(), sigma, seed + 1000))
    }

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
                let (x, nz) = noisy(&bursts(&ev, period, 35.0), 0.01, u64::from(c));
                let loc = locate(&d, kind, &x, &nz, 35.0, K, period, &s).unwrap();
                assert!(
                    loc.significant,
                    "{kind} {c}: {} ≤ {}",
                    loc.statistic, loc.limit
                );
                assert_eq!(loc.index, c, "{kind} {c} discs {discs}");
                assert_eq!(loc.candidates, vec![c]);
            }
        }
    }

    /// The time-domain form of the ring fit, the definition [`products`] computes from
    /// spectra: the model b_c[j] = Σ_e z^((j − s_e) mod n) built sample by sample, its
    /// projection and its expected noise energy by direct sums (Σ applied through the
    /// noise's spectrum).
    fn time_domain_score(events: &[usize], x: &[f64], lambda: &[f64], z: Complex64) -> f64 {
        let n = x.len();
        let b: Vec<Complex64> = (0..n)
            .map(|j| {
                events
                    .iter()
                    .map(|&e| z.powu(((j + n - e) % n) as u32))
                    .sum::<Complex64>()
            })
            .collect();
        let u: Vec<f64> = b.iter().map(|c| c.re).collect();
        let v: Vec<f64> = b.iter().map(|c| c.im).collect();
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let fft = FftPlanner::new().plan_fft_forward(n);
        // q^T·Σ·q by applying Σ (circulant, eigenvalues λ) to q.
        let quad = |q: &[f64]| {
            let mut z: Vec<Complex64> = q.iter().map(|&v| Complex64::new(v, 0.0)).collect();
            fft.process(&mut z);
            z.iter()
                .zip(lambda)
                .map(|(c, l)| l * c.norm_sqr())
                .sum::<f64>()
                / n as f64
        };
        let (uu, vv, uv, xu, xv) = (
            dot(&u, &u),
            dot(&v, &v),
            dot(&u, &v),
            dot(x, &u),
            dot(x, &v),
        );
        let det = uu * vv - uv * uv;
        let energy = if det > 1e-9 * uu * vv && det > 0.0 {
            (vv * xu * xu - 2.0 * uv * xu * xv + uu * xv * xv) / det
        } else {
            xu * xu / uu
        };
        let w: Vec<f64> = v.iter().zip(&u).map(|(v, u)| v - uv / uu * u).collect();
        let mut expected = quad(&u) / uu;
        let ww = dot(&w, &w);
        if ww > 1e-9 * uu {
            expected += quad(&w) / ww;
        }
        energy / expected
    }

    /// The fit from spectra gives every candidate the score of its definition, to
    /// rounding, for each decay: a lobe residual of 29 revolutions at K = 64 (bursts at
    /// lobe 11's events in coloured noise).
    #[test]
    fn the_fit_from_spectra_is_the_time_domain_fit() {
        let d = DriveGeometry::fca25g29();
        let (k, period) = (64usize, 29usize);
        let n = k * period;
        let s = LocaliseSettings::default();
        let ev = event_angles(&d, FaultKind::DiscLobe, 11, period, &s);
        let mut x = vec![0.0; n];
        for &a in &ev {
            let start = (a / TAU * k as f64).round() as usize;
            for q in 0..k / 2 {
                x[(start + q) % n] +=
                    (-(q as f64) / 6.0).exp() * (TAU * 9.3 * q as f64 / k as f64).sin();
            }
        }
        let white = noise(n, 0.3, 7);
        // Coloured: a two-tap moving sum.
        let nz: Vec<f64> = (0..n)
            .map(|j| white[j] + 0.7 * white[(j + n - 1) % n])
            .collect();
        let x: Vec<f64> = x.iter().zip(noise(n, 0.3, 8)).map(|(a, b)| a + b).collect();
        let lambda = noise_spectrum(&nz);
        let fft = FftPlanner::new().plan_fft_forward(n);
        let spec = |v: &[f64]| {
            let mut z: Vec<Complex64> = v.iter().map(|&v| Complex64::new(v, 0.0)).collect();
            fft.process(&mut z);
            z
        };
        let per_rad = k as f64 / TAU;
        let sets: Vec<Vec<usize>> = (1..=d.part_count(FaultKind::DiscLobe))
            .map(|c| {
                event_angles(&d, FaultKind::DiscLobe, c, period, &s)
                    .iter()
                    .map(|a| ((a * per_rad).round() as i64).rem_euclid(n as i64) as usize)
                    .collect()
            })
            .collect();
        let counts: Vec<Vec<Complex64>> = sets
            .iter()
            .map(|ev| {
                let mut c = vec![0.0; n];
                for &e in ev {
                    c[e] += 1.0;
                }
                spec(&c)
            })
            .collect();
        let xs = spec(&x);
        let beta = TAU * 9.3 / k as f64;
        let zs: Vec<Complex64> = DECAY_PER_REV
            .iter()
            .map(|decay| Complex64::from_polar((decay.ln() / k as f64).exp(), beta))
            .collect();
        let kernels: Vec<_> = zs.iter().map(|&z| ring_kernel_spectra(n, z)).collect();
        let fast = products(&counts, &xs, &lambda, &kernels);
        for (g, (&z, &decay)) in zs.iter().zip(&DECAY_PER_REV).enumerate() {
            for (c, (p, ev)) in fast.iter().zip(&sets).enumerate() {
                let p = &p[g];
                let a = p.projected_energy() / p.expected_noise_energy();
                let b = time_domain_score(ev, &x, &lambda, z);
                assert!(
                    (a - b).abs() <= 1e-7 * b.abs().max(1.0),
                    "decay {decay}, lobe {}: {a} from spectra, {b} by definition",
                    c + 1
                );
            }
        }
        // And the located lobe is the one the bursts were placed at.
        let loc = locate(&d, FaultKind::DiscLobe, &x, &nz, 9.3, k, period, &s).unwrap();
        assert_eq!(loc.index, 11);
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
        let (x, nz) = noisy(&bursts(&ev, 1, 35.0), 0.01, 3);
        let loc = locate(&d, FaultKind::HousingPin, &x, &nz, 35.0, K, 1, &s).unwrap();
        assert_eq!(loc.candidates, vec![7, 27, 47]);
        assert_eq!(loc.index, 7);
    }

    /// The offset moves the expected events: a burst at 50° is pin 1 when the encoder
    /// reads 50° with the eccentricity on pin 1, and pin 60 − … otherwise.
    #[test]
    fn the_pin_offset_shifts_the_index() {
        let d = DriveGeometry::fca25g29();
        let (x, nz) = noisy(&bursts(&[50f64.to_radians()], 1, 35.0), 0.01, 5);
        let mut s = LocaliseSettings {
            pin_offset_deg: 50.0,
            ..LocaliseSettings::default()
        };
        let loc = locate(&d, FaultKind::HousingPin, &x, &nz, 35.0, K, 1, &s).unwrap();
        assert_eq!(loc.index, 1);
        assert!((loc.angle_deg - 50.0).abs() < 1.5, "{}", loc.angle_deg);
        s.pin_offset_deg = -10.0;
        let loc = locate(&d, FaultKind::HousingPin, &x, &nz, 35.0, K, 1, &s).unwrap();
        assert_eq!(loc.index, 11); // 60° = 10 pitches after pin 1 at −10°.
        assert!(check_pin_offset(360.0).is_err());
        assert!(check_pin_offset(f64::NAN).is_err());
        assert_eq!(check_pin_offset(-359.0), Ok(-359.0));
        assert!(
            locate(
                &d,
                FaultKind::HousingPin,
                &vec![0.0; K],
                &nz,
                35.0,
                K,
                1,
                &s
            )
            .is_none()
        );
    }

    /// The steady-state response of a ring at order 35.4 (not a whole order: the rings
    /// of successive events interfere) to one impact per revolution at pin 17's angle,
    /// decaying by only 10 % per revolution: its envelope hardly steps at the event,
    /// but the ring model's fit finds where the rings start.
    #[test]
    fn a_long_ring_is_located_by_the_ring_model() {
        let n = K;
        let at = (96.0 / 360.0 * K as f64) as usize;
        let (w, decay) = (TAU * 35.4 / K as f64, 0.1f64 / K as f64);
        let x: Vec<f64> = (0..n)
            .map(|i| {
                let mut v = 0.0;
                for rev in 0..200 {
                    let d = ((i + n - at) % n + rev * n) as f64;
                    v += (-decay * d).exp() * (w * d).sin();
                }
                v
            })
            .collect();
        let d = DriveGeometry::fca25g29();
        let (y, nz) = noisy(&x, 0.05, 9);
        let order = ring_order(&x, 1);
        assert!((order - 35.4).abs() < 0.5, "{order}");
        let loc = locate(
            &d,
            FaultKind::HousingPin,
            &y,
            &nz,
            order,
            K,
            1,
            &LocaliseSettings::default(),
        )
        .unwrap();
        assert_eq!(loc.index, 17);
        assert!(loc.significant);
    }

    /// Noise alone: the best of 60 candidates stays under its limit (at 1e-3 over the
    /// candidates; 200 realisations see at most a few, not fitted to them).
    #[test]
    fn noise_alone_is_rarely_significant() {
        let d = DriveGeometry::fca25g29();
        let s = LocaliseSettings::default();
        let mut over = 0;
        for seed in 0..200 {
            let x = noise(K, 1.0, 2 * seed + 7);
            let nz = noise(K, 1.0, 2 * seed + 8);
            let l = locate(&d, FaultKind::HousingPin, &x, &nz, 35.0, K, 1, &s).unwrap();
            over += usize::from(l.significant);
        }
        assert!(over <= 3, "{over} of 200");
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

    /// Two-sample pulses (of either sign) at every part's events, in coloured noise
    /// (a moving average: its spectrum |1 + 0.5·e^{iω}|², 2.25 at order 0 to 0.25 at the
    /// top), are found at every pin, lobe and roller; the offset moves the index.
    #[test]
    fn pulses_at_every_part_are_found() {
        let d = DriveGeometry::fca25g29();
        for (kind, period, discs) in [
            (FaultKind::HousingPin, 1, 1),
            (FaultKind::HousingPin, 1, 2),
            (FaultKind::DiscLobe, 29, 1),
            (FaultKind::OutputRoller, 29, 1),
        ] {
            let s = LocaliseSettings {
                discs,
                ..LocaliseSettings::default()
            };
            for c in 1..=d.part_count(kind) {
                let n = K * period;
                let mut x = vec![0.0; n];
                for a in event_angles(&d, kind, c, period, &s) {
                    let e = (a / TAU * K as f64).round() as usize % n;
                    x[e] += 1.0;
                    x[(e + 1) % n] -= 0.5;
                }
                let diff = |v: Vec<f64>| -> Vec<f64> {
                    (0..n).map(|i| v[i] + 0.5 * v[(i + 1) % n]).collect()
                };
                let a = diff(noise(n, 0.05, u64::from(c) + 77));
                let nz = diff(noise(n, 0.05, u64::from(c) + 7777));
                let y: Vec<f64> = x.iter().zip(&a).map(|(x, a)| x + a).collect();
                let loc = locate_pulses(&d, kind, &y, &nz, K, period, &s).unwrap();
                assert!(
                    loc.significant,
                    "{kind} {c}: {} ≤ {}",
                    loc.statistic, loc.limit
                );
                assert_eq!(loc.index, c, "{kind} {c} discs {discs}");
            }
        }
        let mut x = vec![0.0; K];
        x[(50.0 / 360.0 * K as f64).round() as usize] = 1.0;
        let nz = noise(K, 0.01, 3);
        let y: Vec<f64> = x
            .iter()
            .zip(noise(K, 0.01, 4))
            .map(|(x, a)| x + a)
            .collect();
        let s = LocaliseSettings {
            pin_offset_deg: 50.0,
            ..LocaliseSettings::default()
        };
        let loc = locate_pulses(&d, FaultKind::HousingPin, &y, &nz, K, 1, &s).unwrap();
        assert_eq!(loc.index, 1);
        assert!(locate_pulses(&d, FaultKind::HousingPin, &vec![0.0; K], &nz, K, 1, &s).is_none());
    }

    /// Noise alone (the coloured noise above): the best of 60 pins and of 58 lobes stays
    /// under its limit at 1e-3 (400 realisations see at most a few), and each score is
    /// about Exp(1).
    #[test]
    fn noise_alone_is_rarely_significant_for_the_pulses() {
        let d = DriveGeometry::fca25g29();
        let s = LocaliseSettings::default();
        let diff = |v: Vec<f64>| -> Vec<f64> {
            let n = v.len();
            (0..n).map(|i| v[i] + 0.5 * v[(i + 1) % n]).collect()
        };
        let mut over = 0;
        let mut mean = 0.0;
        for seed in 0..400u64 {
            let (kind, period) = if seed % 4 == 0 {
                (FaultKind::DiscLobe, 29)
            } else {
                (FaultKind::HousingPin, 1)
            };
            let n = K * period;
            let x = diff(noise(n, 1.0, 2 * seed + 11));
            let nz = diff(noise(n, 1.0, 2 * seed + 12));
            let l = locate_pulses(&d, kind, &x, &nz, K, period, &s).unwrap();
            over += usize::from(l.significant);
            mean += l.scores.iter().sum::<f64>() / l.scores.len() as f64 / 400.0;
        }
        assert!(over <= 3, "{over} of 400");
        // Each score is about Exp(1): mean 1.
        assert!((mean - 1.0).abs() < 0.15, "{mean}");
    }
}
