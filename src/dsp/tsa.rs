//! Synchronous averaging in the angle domain (time-synchronous averages, TSA) and the
//! residual test that says whether an average departs from a healthy one.
//!
//! The input is the angle-domain signal of [`super::tracker`]: K samples per input
//! revolution, sample q of revolution r at angle r + q/K revolutions of the encoder's
//! absolute angle. A family's period is P whole revolutions
//! ([`crate::drive::DriveGeometry::fault_period_revs`]: 1 for a pin, Z_L/gcd(Z_L, Z_HP)
//! = 29 for a lobe or a roller on the FCA 25); revolution r lands on slot r mod P, so the
//! average's sample j·K + q sits at angle j + q/K within the period, and gaps (a reversal,
//! a dropped stretch) do not shift the phase. Every component synchronous with the
//! period is kept; the rest falls as 1/√n with n averages.
//!
//! **Noise of the average.** Periods are split by parity (period index even or odd);
//! the difference of the two half averages, scaled to the variance of the average's
//! noise (σ²/n), holds no synchronous part at all (`half_diff`). Whatever linear map
//! makes the residual from the average, the same map applied to the half difference
//! gives noise with the residual's own variance and spectrum — and with a reference at
//! the same speed profile the non-synchronous ringing that both records share cancels
//! in it as it does in the residual. Its mean square is the residual's noise variance,
//! its spectrum the effective number of independent samples of a period
//! (`dof = 2(ΣP_f)²/ΣP_f²`, the length for white noise; fewer for coloured).
//!
//! **Residual.** The average minus a healthy one: either the average of a healthy
//! reference at the same speed profile ([`Healthy::Reference`], the calibrated healthy
//! average) or, without one, the part of the average that repeats every revolution
//! ([`Healthy::RevolutionPart`]: the fold of the P-revolution average onto one
//! revolution, replicated). The latter removes the crank, the mesh and any pin fault
//! exactly and keeps what is periodic in P revolutions only — a lobe or a roller —, so
//! it needs P > 1; a pin (P = 1) needs a reference, since its once-per-revolution
//! impulse shares its period with the crank's.
//!
//! **Test.** (The decision of analyze's localisation is the located part's ring-model
//! statistic, [`crate::monitor::localise::locate`], on [`Residual::noise`]; the energy
//! ratio here is a description.) The energy ratio ER = mean over the period of r²/var(r) is 1 on average
//! for a healthy machine and follows an F(d, d) distribution (d the effective samples
//! of residual and noise estimate alike, which are independent); the limit is the upper
//! `1 − false_alarm` point of ln ER ≈ N(0, 4/d). It depends on the number of
//! averages through var(r) = σ²/n: more averages, a lower noise, a smaller fault seen.
//! The residual's kurtosis is reported beside it as a description of its shape; it is
//! not the decision, because the paper's lightly damped resonance (ζ = 5e-4, decay time
//! 2.3 s) rings for many revolutions after each impact and a ringing residual has a
//! kurtosis near 1.5, below a Gaussian's 3, however strong the fault.
//!
//! Plain synchronous code: no I/O, no allocation in [`SyncAverager::push_rev`].

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;

use super::{DspError, out_of_range};

/// The longest period [revolutions] an averager accepts.
pub const MAX_PERIOD_REVS: usize = 100_000;
/// The fewest averages of every slot a residual is tested with.
pub const MIN_AVERAGES: usize = 4;

/// Accumulates revolutions into the synchronous average of a P-revolution period.
#[derive(Debug, Clone)]
pub struct SyncAverager {
    k: usize,
    period: usize,
    /// Sums per parity of the period index, P·K each.
    sum: [Vec<f64>; 2],
    /// Revolutions added per parity and slot.
    count: [Vec<u64>; 2],
}

/// A finished synchronous average.
#[derive(Debug, Clone, PartialEq)]
pub struct SyncAverage {
    pub samples_per_rev: usize,
    pub period_revs: usize,
    /// P·K samples; sample j·K + q at angle j + q/K revolutions within the period.
    pub mean: Vec<f64>,
    /// The half difference: (even-period average − odd-period average) scaled so that
    /// its variance is that of `mean`'s noise (σ²/n); it holds no synchronous part.
    pub half_diff: Vec<f64>,
    /// Averages per slot (revolution of the period).
    pub counts: Vec<u64>,
    /// σ²: variance of one revolution's non-synchronous part, per sample.
    pub noise_var: f64,
}

impl SyncAverage {
    /// The fewest averages of any slot: the number of whole periods averaged.
    pub fn averages(&self) -> u64 {
        self.counts.iter().copied().min().unwrap_or(0)
    }
}

impl SyncAverager {
    /// An averager of K samples per revolution over a period of `period_revs`.
    pub fn new(samples_per_rev: usize, period_revs: usize) -> Result<Self, DspError> {
        if samples_per_rev < 2 {
            return Err(out_of_range(
                "samples per revolution K",
                samples_per_rev,
                "allowed: 2 or more",
            ));
        }
        if !(1..=MAX_PERIOD_REVS).contains(&period_revs) {
            return Err(out_of_range(
                "synchronous-average period [revolutions]",
                period_revs,
                format!("allowed: 1 to {MAX_PERIOD_REVS}"),
            ));
        }
        if samples_per_rev.saturating_mul(period_revs) > 1 << 26 {
            return Err(out_of_range(
                "synchronous-average length P·K",
                samples_per_rev * period_revs,
                "allowed: at most 67108864 samples; lower K",
            ));
        }
        let n = samples_per_rev * period_revs;
        Ok(Self {
            k: samples_per_rev,
            period: period_revs,
            sum: [vec![0.0; n], vec![0.0; n]],
            count: [vec![0; period_revs], vec![0; period_revs]],
        })
    }

    pub fn period_revs(&self) -> usize {
        self.period
    }

    /// Adds revolution `rev` (absolute index of the encoder angle) of K samples;
    /// a slice of another length is ignored and `false` returned.
    pub fn push_rev(&mut self, rev: i64, samples: &[f64]) -> bool {
        if samples.len() != self.k || samples.iter().any(|x| !x.is_finite()) {
            return false;
        }
        let p = self.period as i64;
        let slot = rev.rem_euclid(p) as usize;
        let parity = rev.div_euclid(p).rem_euclid(2) as usize;
        let dst = &mut self.sum[parity][slot * self.k..(slot + 1) * self.k];
        for (d, &x) in dst.iter_mut().zip(samples) {
            *d += x;
        }
        self.count[parity][slot] += 1;
        true
    }

    /// Revolutions added so far (every slot and parity).
    pub fn revolutions(&self) -> u64 {
        self.count.iter().flatten().sum()
    }

    /// Adds everything `other` holds (same K and P; otherwise nothing and `false`): the
    /// average of both sets of revolutions.
    pub fn merge(&mut self, other: &SyncAverager) -> bool {
        if other.k != self.k || other.period != self.period {
            return false;
        }
        for parity in 0..2 {
            for (d, s) in self.sum[parity].iter_mut().zip(&other.sum[parity]) {
                *d += s;
            }
            for (d, s) in self.count[parity].iter_mut().zip(&other.count[parity]) {
                *d += s;
            }
        }
        true
    }

    /// The average, or `None` while a slot lacks an average of either parity (the
    /// noise cannot be estimated from fewer than two periods).
    pub fn finish(&self) -> Option<SyncAverage> {
        let (k, p) = (self.k, self.period);
        let n = k * p;
        if (0..p).any(|j| self.count[0][j] == 0 || self.count[1][j] == 0) {
            return None;
        }
        let mut mean = vec![0.0; n];
        let mut half_diff = vec![0.0; n];
        let counts: Vec<u64> = (0..p)
            .map(|j| self.count[0][j] + self.count[1][j])
            .collect();
        let mut sigma2 = 0.0;
        for j in 0..p {
            let (ne, no) = (self.count[0][j] as f64, self.count[1][j] as f64);
            // Var(m_e − m_o) = σ²(ne + no)/(ne·no); × √(ne·no)/(ne + no) → σ²/(ne + no).
            let scale = (ne * no).sqrt() / (ne + no);
            for q in j * k..(j + 1) * k {
                let (se, so) = (self.sum[0][q], self.sum[1][q]);
                mean[q] = (se + so) / (ne + no);
                let d = (se / ne - so / no) * scale;
                half_diff[q] = d;
                sigma2 += d * d * (ne + no);
            }
        }
        Some(SyncAverage {
            samples_per_rev: k,
            period_revs: p,
            mean,
            half_diff,
            counts,
            noise_var: sigma2 / n as f64,
        })
    }
}

/// `2(ΣP_f)²/ΣP_f²` of the periodogram of `x`, at most its length: the number of
/// independent Gaussian samples with the same χ² spread of Σx².
pub fn effective_dof(x: &[f64]) -> f64 {
    let n = x.len();
    if n < 2 {
        return n as f64;
    }
    let mut z: Vec<Complex64> = x.iter().map(|&v| Complex64::new(v, 0.0)).collect();
    FftPlanner::new().plan_fft_forward(n).process(&mut z);
    let (mut s1, mut s2) = (0.0, 0.0);
    for c in &z {
        let p = c.norm_sqr();
        s1 += p;
        s2 += p * p;
    }
    if s2 <= 0.0 {
        return n as f64;
    }
    (2.0 * s1 * s1 / s2).clamp(1.0, n as f64)
}

/// What the average is compared with.
#[derive(Debug, Clone, Copy)]
pub enum Healthy<'a> {
    /// A healthy average of the same K and P (a healthy recording at the same speed
    /// profile, or the calibration's).
    Reference(&'a SyncAverage),
    /// The part of the average itself that repeats every revolution (needs P > 1).
    RevolutionPart,
}

impl Healthy<'_> {
    pub fn as_str(&self) -> &'static str {
        match self {
            Healthy::Reference(_) => "reference",
            Healthy::RevolutionPart => "revolution_part",
        }
    }
}

/// The residual of an average and its test.
#[derive(Debug, Clone, PartialEq)]
pub struct Residual {
    /// Average minus healthy, P·K samples.
    pub samples: Vec<f64>,
    /// The same map applied to the half difference: a realisation of the residual's
    /// noise alone (its variance and spectrum), P·K samples.
    pub noise: Vec<f64>,
    /// Noise variance of the residual per sample, per slot (pooled over the period).
    pub var: Vec<f64>,
    /// Mean of r²/var(r) over the period (1 on average when healthy).
    pub energy_ratio: f64,
    /// The energy ratio's limit at the false-alarm rate.
    pub limit: f64,
    pub false_alarm: f64,
    /// Effective samples of the residual (d₁) and of the noise estimate (d₂): equal.
    pub dof: (f64, f64),
    /// L·Σr⁴/(Σr²)²: 3 for Gaussian noise, 1.5 for a sinusoid, large for isolated impulses.
    pub kurtosis: f64,
    /// Averages of the tested average (its fewest per slot).
    pub averages: u64,
}

impl Residual {
    pub fn significant(&self) -> bool {
        self.energy_ratio > self.limit
    }
}

/// The residual of `avg` against `healthy` and its energy-ratio test at `false_alarm`
/// (0 < p < 0.5). Errors: a reference of another shape, `RevolutionPart` with P = 1,
/// fewer than [`MIN_AVERAGES`] averages.
pub fn residual(
    avg: &SyncAverage,
    healthy: Healthy<'_>,
    false_alarm: f64,
) -> Result<Residual, DspError> {
    if !(false_alarm > 0.0 && false_alarm < 0.5) {
        return Err(out_of_range(
            "false-alarm probability",
            false_alarm,
            "allowed: 0 < p < 0.5",
        ));
    }
    let (k, p) = (avg.samples_per_rev, avg.period_revs);
    if avg.averages() < MIN_AVERAGES as u64 {
        return Err(DspError::Data(format!(
            "{} averages of the {p}-revolution period, fewer than {MIN_AVERAGES}: needs at \
             least {} revolutions",
            avg.averages(),
            MIN_AVERAGES * p
        )));
    }
    // The residual is a linear map L of the average; L applied to the half difference
    // gives noise of exactly the residual's variance and spectrum (and with a reference
    // at the same profile, the non-synchronous ringing the two share cancels in both).
    let (samples, noise) = match healthy {
        Healthy::Reference(h) => {
            if h.samples_per_rev != k || h.period_revs != p {
                return Err(DspError::Data(format!(
                    "the healthy reference averages {} samples/rev over {} revolutions, the \
                     record {k} over {p}",
                    h.samples_per_rev, h.period_revs
                )));
            }
            if h.averages() < MIN_AVERAGES as u64 {
                return Err(DspError::Data(format!(
                    "the healthy reference holds {} averages of the {p}-revolution period, \
                     fewer than {MIN_AVERAGES}",
                    h.averages()
                )));
            }
            let sub = |a: &[f64], b: &[f64]| -> Vec<f64> {
                a.iter().zip(b).map(|(x, y)| x - y).collect()
            };
            (sub(&avg.mean, &h.mean), sub(&avg.half_diff, &h.half_diff))
        }
        Healthy::RevolutionPart => {
            if p < 2 {
                return Err(DspError::Data(
                    "the part repeating every revolution is the whole of a 1-revolution \
                     average: give a healthy reference"
                        .into(),
                ));
            }
            let fold_out = |x: &[f64]| -> Vec<f64> {
                let mut fold = vec![0.0; k];
                for j in 0..p {
                    for q in 0..k {
                        fold[q] += x[j * k + q] / p as f64;
                    }
                }
                (0..p * k).map(|s| x[s] - fold[s % k]).collect()
            };
            (fold_out(&avg.mean), fold_out(&avg.half_diff))
        }
    };
    let v = noise.iter().map(|x| x * x).sum::<f64>() / noise.len() as f64;
    let dof = effective_dof(&noise);
    let var = vec![v; p];
    let (d1, d2) = (dof, dof);
    let n = samples.len() as f64;
    let mut er = 0.0;
    let (mut m2, mut m4) = (0.0, 0.0);
    for &x in &samples {
        m2 += x * x;
        m4 += x * x * x * x;
    }
    er += if v > 0.0 { m2 / v } else { 0.0 };
    let energy_ratio = er / n;
    let kurtosis = if m2 > 0.0 { n * m4 / (m2 * m2) } else { 0.0 };
    let z = normal_quantile(1.0 - false_alarm);
    let limit = (z * (2.0 / d1.max(1.0) + 2.0 / d2.max(1.0)).sqrt()).exp();
    Ok(Residual {
        samples,
        noise,
        var,
        energy_ratio,
        limit,
        false_alarm,
        dof: (d1, d2),
        kurtosis,
        averages: avg.averages(),
    })
}

/// The record with its resonance's ringing cancelled: the two poles of a one-mode
/// structure at `f_n_hz` met by two zeros at e^{±iω_n/f_s},
/// `y[t] = x[t] − 2·cos(ω_n/f_s)·x[t−1] + x[t−2]` (the first two outputs are 0): an
/// impulse at sample t comes back at t and t + 1.
///
/// Why: an impact rings the resonance at a fixed *frequency* f_n, so in the angle domain
/// at a varying speed its ring runs at an order f_n/v that changes from one event to the
/// next, and the synchronous average of the rings smears. A structure with one mode
/// turns an impulse train Σ a_e·δ(t − t_e) into Σ a_e·h(t − t_e) with
/// h = Re(g·ρ^t), ρ = e^{(−ζ + i√(1−ζ²))ω_n/f_s}; the filter (1 − ρz⁻¹)(1 − ρ̄z⁻¹)
/// returns a two-sample pulse per impact, at the impact, whatever the speed. With the
/// zeros on the unit circle (ζ taken as 0) a true ζ leaves a ring of relative energy
/// about (ζω_n/f_s)²/(2ζω_n/f_s) = ζω_n/(2f_s): 4e-5 for the paper's ζ = 5e-4 at
/// 140 Hz and 5120 Hz, 4e-3 for ζ = 0.05; an f_n off by δ leaves (2πδ/f_s)²/(2ζω_n/f_s),
/// 1e-3 for δ = 0.5 Hz. The gain is 2|cos ω − cos ω_n| (0 at f_n, small below it: the
/// rotation lines fall; under 1 up to f_s/6).
pub fn cancel_resonance(x: &[f64], fs_hz: f64, f_n_hz: f64) -> Vec<f64> {
    let n = x.len();
    if n < 3 || fs_hz.is_nan() || fs_hz <= 0.0 {
        return vec![0.0; n];
    }
    let c = 2.0 * (std::f64::consts::TAU * f_n_hz / fs_hz).cos();
    let mut y = vec![0.0; n];
    for t in 2..n {
        y[t] = x[t] - c * x[t - 1] + x[t - 2];
    }
    y
}

/// The frequency [Hz] of the strongest peak of the record's spectrum between `lo_hz` and
/// `hi_hz`: its periodogram smoothed over ±`smooth_hz`, the peak refined by a parabola.
/// `None` for an empty range or a zero record. For the resonance a record's impacts ring.
pub fn spectral_peak_hz(
    x: &[f64],
    fs_hz: f64,
    lo_hz: f64,
    hi_hz: f64,
    smooth_hz: f64,
) -> Option<f64> {
    let n = x.len();
    if n < 16 || fs_hz.is_nan() || fs_hz <= 0.0 {
        return None;
    }
    let m = n.next_power_of_two();
    let mut z: Vec<Complex64> = Vec::with_capacity(m);
    z.extend(x.iter().map(|&v| Complex64::new(v, 0.0)));
    z.resize(m, Complex64::new(0.0, 0.0));
    FftPlanner::new().plan_fft_forward(m).process(&mut z);
    let df = fs_hz / m as f64;
    let half = m / 2;
    let lo = ((lo_hz / df).ceil().max(1.0) as usize).min(half);
    let hi = ((hi_hz / df).floor().max(0.0) as usize).min(half - 1);
    if hi <= lo + 2 {
        return None;
    }
    let w = (smooth_hz / df).round() as usize;
    let mut pre = vec![0.0; half + 1];
    for f in 0..half {
        pre[f + 1] = pre[f] + z[f].norm_sqr();
    }
    let smooth = |f: usize| {
        let (a, b) = (f.saturating_sub(w), (f + w + 1).min(half));
        (pre[b] - pre[a]) / (b - a) as f64
    };
    let p: Vec<f64> = (lo..=hi).map(smooth).collect();
    let (i, &top) = p.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    if top.is_nan() || top <= 0.0 {
        return None;
    }
    let frac = if i > 0 && i + 1 < p.len() {
        let (l, c, r) = (p[i - 1], p[i], p[i + 1]);
        let d = l - 2.0 * c + r;
        if d.abs() > 0.0 {
            (0.5 * (l - r) / d).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    } else {
        0.0
    };
    Some((lo as f64 + i as f64 + frac) * df)
}

/// The standard normal quantile Φ⁻¹(q), 0 < q < 1 (Acklam's rational approximation,
/// relative error below 1.2e-9).
pub fn normal_quantile(q: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let q = q.clamp(1e-300, 1.0 - 1e-16);
    let lo = 0.02425;
    if q < lo {
        let t = (-2.0 * q.ln()).sqrt();
        (((((C[0] * t + C[1]) * t + C[2]) * t + C[3]) * t + C[4]) * t + C[5])
            / ((((D[0] * t + D[1]) * t + D[2]) * t + D[3]) * t + 1.0)
    } else if q <= 1.0 - lo {
        let t = q - 0.5;
        let r = t * t;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * t
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -normal_quantile(1.0 - q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    const K: usize = 64;

    /// `revs` revolutions of white noise (σ) plus `f(angle in revolutions)`.
    fn average(
        revs: i64,
        period: usize,
        sigma: f64,
        seed: u64,
        f: impl Fn(f64) -> f64,
    ) -> SyncAverage {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut a = SyncAverager::new(K, period).unwrap();
        let mut buf = vec![0.0; K];
        for r in 0..revs {
            for (q, b) in buf.iter_mut().enumerate() {
                let n: f64 = StandardNormal.sample(&mut rng);
                *b = f(r as f64 + q as f64 / K as f64) + sigma * n;
            }
            assert!(a.push_rev(r, &buf));
        }
        a.finish().unwrap()
    }

    #[test]
    fn quantiles() {
        assert!((normal_quantile(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((normal_quantile(1.0 - 1e-3) - 3.090_232_306).abs() < 1e-8);
        assert!((normal_quantile(1e-6) + 4.753_424_309).abs() < 1e-7);
        assert_eq!(normal_quantile(0.5), 0.0);
    }

    /// A periodic impulse at a known angle: the average holds it exactly (noise free),
    /// whatever the revolution it started in; other angles are zero.
    #[test]
    fn a_periodic_impulse_is_kept_at_its_angle() {
        // One impulse every 3 revolutions at 1.25 revolutions into the period.
        let impulse = |a: f64| {
            let pos = (a.rem_euclid(3.0) * K as f64).round() as usize;
            if pos == K + K / 4 { 1.0 } else { 0.0 }
        };
        let avg = average(30, 3, 0.0, 1, impulse);
        assert_eq!(avg.averages(), 10);
        for (s, &m) in avg.mean.iter().enumerate() {
            let want = if s == K + K / 4 { 1.0 } else { 0.0 };
            assert!((m - want).abs() < 1e-12, "{s}: {m}");
        }
        assert_eq!(avg.noise_var, 0.0);
        // Revolutions pushed out of order and with a gap land on the same slots.
        let mut a = SyncAverager::new(K, 3).unwrap();
        let mut buf = vec![0.0; K];
        for r in [7i64, 3, 4, 100, 101, 102, -3, -2, -1, 8, 6] {
            for (q, b) in buf.iter_mut().enumerate() {
                *b = impulse(r as f64 + q as f64 / K as f64);
            }
            a.push_rev(r, &buf);
        }
        let avg = a.finish().unwrap();
        assert!((avg.mean[K + K / 4] - 1.0).abs() < 1e-12);
        assert!(!a.push_rev(0, &buf[..K - 1]));
    }

    /// White noise of σ: σ² is estimated from the parity halves, the average's noise
    /// falls as σ²/n and the dof is the period's length.
    #[test]
    fn noise_only_gives_its_variance_and_dof() {
        // 16 × 64 samples: the estimates' relative spread is √(2/1024) = 4.4 %.
        let avg = average(3200, 16, 2.0, 7, |_| 0.0);
        assert_eq!(avg.averages(), 200);
        assert!(
            (avg.noise_var / 4.0 - 1.0).abs() < 0.15,
            "{}",
            avg.noise_var
        );
        let msq = avg.mean.iter().map(|x| x * x).sum::<f64>() / avg.mean.len() as f64;
        assert!((msq / (4.0 / 200.0) - 1.0).abs() < 0.15, "{msq}");
        let hd = avg.half_diff.iter().map(|x| x * x).sum::<f64>() / avg.half_diff.len() as f64;
        assert!((hd / (4.0 / 200.0) - 1.0).abs() < 0.15, "{hd}");
        let l = (16 * K) as f64;
        let dof = effective_dof(&avg.half_diff);
        assert!(dof > 0.6 * l && dof <= l, "{dof}");
    }

    /// The false-alarm rate holds on noise it was not fitted to: residuals of
    /// independent healthy records against a healthy reference, and the
    /// revolution-part residual, exceed the 1 % limit about 1 % of the time.
    #[test]
    fn healthy_residuals_stay_under_the_limit_at_the_stated_rate() {
        let line = |a: f64| (std::f64::consts::TAU * 3.0 * a).sin();
        let reference = average(64, 1, 1.0, 1000, line);
        let (mut over_ref, mut over_rev) = (0, 0);
        let mut kurtosis = 0.0;
        let trials = 300;
        for seed in 0..trials {
            let a = average(64, 1, 1.0, seed, line);
            let r = residual(&a, Healthy::Reference(&reference), 0.01).unwrap();
            over_ref += usize::from(r.significant());
            let b = average(96, 4, 1.0, seed + 5000, line);
            let r = residual(&b, Healthy::RevolutionPart, 0.01).unwrap();
            over_rev += usize::from(r.significant());
            kurtosis += r.kurtosis / trials as f64;
        }
        // A Gaussian residual: 3 on average (256 samples: each within ±0.3 or so).
        assert!((kurtosis - 3.0).abs() < 0.15, "{kurtosis}");
        // Binomial(300, 0.01): mean 3; 12 or more has probability < 1e-4.
        assert!(over_ref < 12, "{over_ref} of {trials}");
        assert!(over_rev < 12, "{over_rev} of {trials}");
        // The limit tightens towards 1 as the period holds more samples.
        // 4 × 64 samples (dof ≈ 192 after the fold): exp(2.33·√(4/192)) ≈ 1.40;
        // 32 × 64: ≈ 1.11.
        let short = residual(
            &average(16, 4, 1.0, 9, |_| 0.0),
            Healthy::RevolutionPart,
            0.01,
        );
        let long = residual(
            &average(128, 32, 1.0, 9, |_| 0.0),
            Healthy::RevolutionPart,
            0.01,
        );
        let (short, long) = (short.unwrap().limit, long.unwrap().limit);
        assert!((short - 1.40).abs() < 0.05, "{short}");
        assert!((long - 1.11).abs() < 0.02, "{long}");
    }

    /// An impulse every 4 revolutions that the revolution part cannot hold is found;
    /// a once-per-revolution line is removed exactly.
    #[test]
    fn a_period_impulse_stands_out_of_the_revolution_part() {
        let impulse = |a: f64| {
            let pos = (a.rem_euclid(4.0) * K as f64).round() as usize;
            let line = 5.0 * (std::f64::consts::TAU * 2.0 * a).cos();
            line + if pos == 2 * K + 10 { 3.0 } else { 0.0 }
        };
        let avg = average(200, 4, 1.0, 3, impulse);
        let r = residual(&avg, Healthy::RevolutionPart, 1e-3).unwrap();
        assert!(r.significant(), "{} ≤ {}", r.energy_ratio, r.limit);
        let peak = r
            .samples
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!(peak, 2 * K + 10);
        // Impulsive: far above a Gaussian's 3.
        assert!(r.kurtosis > 10.0, "{}", r.kurtosis);
        // Errors name the fix.
        let short = average(8, 4, 1.0, 3, impulse);
        let e = residual(&short, Healthy::RevolutionPart, 1e-3).unwrap_err();
        assert!(e.to_string().contains("at least 16 revolutions"), "{e}");
        let one = average(10, 1, 1.0, 3, impulse);
        let e = residual(&one, Healthy::RevolutionPart, 1e-3).unwrap_err();
        assert!(e.to_string().contains("healthy reference"), "{e}");
        let e = residual(&avg, Healthy::Reference(&one), 1e-3).unwrap_err();
        assert!(e.to_string().contains("over 1 revolutions"), "{e}");
        assert!(SyncAverager::new(K, 0).is_err());
    }

    #[test]
    fn merged_averagers_equal_one_fed_every_revolution() {
        let (k, p) = (8, 3);
        let rev = |r: i64| -> Vec<f64> {
            (0..k)
                .map(|q| (r * 31 + q as i64 * 7) as f64 % 13.0)
                .collect()
        };
        let mut whole = SyncAverager::new(k, p).expect("averager");
        let mut a = SyncAverager::new(k, p).expect("averager");
        let mut b = SyncAverager::new(k, p).expect("averager");
        for r in 0..24 {
            whole.push_rev(r, &rev(r));
            if r < 10 {
                a.push_rev(r, &rev(r));
            } else {
                b.push_rev(r, &rev(r));
            }
        }
        assert!(a.merge(&b));
        assert_eq!(a.revolutions(), 24);
        assert_eq!(a.finish(), whole.finish());
        assert!(
            !a.merge(&SyncAverager::new(k, p + 1).expect("averager")),
            "another period"
        );
    }

    /// An impulse train through a one-mode structure (ζ = 5e-4 at 140 Hz, f_s 5120 Hz:
    /// rings of 2.3 s) comes back as a two-sample pulse per impulse, at the impulse: the
    /// rest holds under 1e-3 of the energy (the analytic ζω_n/(2f_s) = 4e-5, and the
    /// ring started before the record's first sample).
    #[test]
    fn cancelling_the_resonance_returns_the_impulses() {
        let (fs, f_n, zeta) = (5120.0, 140.0, 5e-4);
        let w = std::f64::consts::TAU * f_n / fs;
        let rho = Complex64::from_polar((-zeta * w).exp(), w * (1.0 - zeta * zeta).sqrt());
        let g = Complex64::new(0.3, -0.8);
        let n = 20_000;
        let at = [1000usize, 4321, 9000, 15_555];
        let mut z = Complex64::new(0.0, 0.0);
        let x: Vec<f64> = (0..n)
            .map(|t| {
                z = rho * z
                    + if at.contains(&t) {
                        g
                    } else {
                        Complex64::new(0.0, 0.0)
                    };
                z.re
            })
            .collect();
        let y = cancel_resonance(&x, fs, f_n);
        let total: f64 = y.iter().map(|v| v * v).sum();
        let near: f64 = at.iter().map(|&t| y[t] * y[t] + y[t + 1] * y[t + 1]).sum();
        assert!(1.0 - near / total < 1e-3, "{}", 1.0 - near / total);
        // The pulse is at the impulse and the one sample after it.
        let e = |t: usize| y[t] * y[t];
        assert!(
            e(1000) + e(1001) > 1e6 * (e(999) + e(1002)),
            "{} {}",
            e(999),
            e(1002)
        );
        // The strongest peak above 12 Hz is the resonance.
        let f = spectral_peak_hz(&x, fs, 12.0, 0.4 * fs, 0.5).unwrap();
        assert!((f - f_n).abs() < 0.3, "{f}");
        assert!(spectral_peak_hz(&x[..8], fs, 12.0, 100.0, 0.5).is_none());
        assert_eq!(cancel_resonance(&[1.0, 2.0], fs, f_n), vec![0.0, 0.0]);
    }
}
