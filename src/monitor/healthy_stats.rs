//! Healthy per-block statistics of one indicator in one operating-point bin, and the
//! limits they imply for a stated false-alarm probability (docs/calibration.md,
//! "Limits from healthy recordings").
//!
//! * **Distribution.** A block's indicator value is the band RMS of an exponentially
//!   averaged power spectrum. Its power is a sum of a (possibly absent) line and the
//!   noise in a few bins, averaged over a few blocks: a scaled non-central χ² with a
//!   handful of degrees of freedom. The fit is **log-normal**: `ln v ~ N(μ, σ²)`. For a
//!   line-dominated band the value is nearly normal with a small relative spread, which
//!   a log-normal matches; for a noise-only band (a fault order on a healthy drive) the
//!   log of a χ²/gamma variable is skewed to the *left*, so the log-normal's upper tail
//!   is heavier than the true one — the limits err on the side of fewer false alarms.
//! * **Correlation.** Overlapping blocks and the exponential average make consecutive
//!   values correlated. With the lag-1 autocorrelation ρ of `ln v` (pooled within each
//!   recording, clamped to [0, 0.95]) the AR(1) effective count is
//!   `n_eff = n (1 − ρ) / (1 + ρ)`.
//! * **Limit.** A one-sided prediction bound for a new block:
//!   `limit = exp(μ + t(1 − p; n_eff − 1) · σ · √(1 + 1/n_eff))` with Student's t, so
//!   that the uncertainty of μ and σ from few blocks widens the limit instead of
//!   raising the false-alarm rate. σ is at least [`MIN_SPREAD_DB`] (a noise-free
//!   simulation gives σ ≈ 0, and limits on the last digit would alarm on rounding).
//! * **Too few.** Below [`MIN_EFFECTIVE_BLOCKS`] effective blocks the spread itself is
//!   uncertain by more than ±16 % (`1/√(2 n_eff)`) and the t quantile at p = 1e-6 more
//!   than doubles; the caller then falls back to the identified model.
//!
//! Also here: the regularised incomplete beta function, Student's t quantile and the
//! Clopper–Pearson interval of a binomial rate (used to check a measured false-alarm
//! rate against its target).

/// Least spread of `ln v` that the limits assume [amplitude dB].
pub const MIN_SPREAD_DB: f64 = 0.5;

/// Fewest effective blocks whose statistics set limits.
pub const MIN_EFFECTIVE_BLOCKS: f64 = 20.0;

/// The log-normal fit of one indicator's healthy block values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthyFit {
    /// Blocks with a finite value > 0.
    pub blocks: usize,
    /// Lag-1 autocorrelation of `ln v` within recordings, in [0, 0.95].
    pub lag1: f64,
    /// `n (1 − ρ) / (1 + ρ)`.
    pub effective_blocks: f64,
    /// Mean of `ln v`.
    pub log_mean: f64,
    /// Standard deviation of `ln v` (as measured, before the floor of [`MIN_SPREAD_DB`]).
    pub log_sd: f64,
}

impl HealthyFit {
    /// Fits the values of several recordings (each in block order, so that the
    /// correlation is taken within a recording only). Values that are not finite or
    /// ≤ 0 are left out. `None` with fewer than 2 usable values.
    pub fn fit(runs: &[Vec<f64>]) -> Option<Self> {
        let logs: Vec<Vec<f64>> = runs
            .iter()
            .map(|r| {
                r.iter()
                    .filter(|v| v.is_finite() && **v > 0.0)
                    .map(|v| v.ln())
                    .collect()
            })
            .collect();
        let n: usize = logs.iter().map(Vec::len).sum();
        if n < 2 {
            return None;
        }
        let mean = logs.iter().flatten().sum::<f64>() / n as f64;
        let ss: f64 = logs.iter().flatten().map(|y| (y - mean).powi(2)).sum();
        let sd = (ss / (n - 1) as f64).sqrt();
        let cross: f64 = logs
            .iter()
            .flat_map(|r| r.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)))
            .sum();
        let lag1 = if ss > 0.0 {
            (cross / ss).clamp(0.0, 0.95)
        } else {
            0.0
        };
        Some(Self {
            blocks: n,
            lag1,
            effective_blocks: n as f64 * (1.0 - lag1) / (1.0 + lag1),
            log_mean: mean,
            log_sd: sd,
        })
    }

    /// The spread the limits use: σ, at least [`MIN_SPREAD_DB`].
    pub fn spread(&self) -> f64 {
        self.log_sd
            .max(MIN_SPREAD_DB * std::f64::consts::LN_10 / 20.0)
    }

    /// The median block value, `exp(μ)`.
    pub fn median(&self) -> f64 {
        self.log_mean.exp()
    }

    /// Enough effective blocks to set limits from (see the module docs).
    pub fn is_enough(&self) -> bool {
        self.effective_blocks >= MIN_EFFECTIVE_BLOCKS
    }

    /// The value a new healthy block exceeds with probability `p` (a prediction bound).
    pub fn limit(&self, p: f64) -> f64 {
        let n = self.effective_blocks.max(2.0);
        let t = student_t_quantile(1.0 - p, n - 1.0);
        (self.log_mean + t * self.spread() * (1.0 + 1.0 / n).sqrt()).exp()
    }
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; |error| < 1e-13 in the range used).
pub fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = G[0];
    let t = x + 7.5;
    for (i, g) in G.iter().enumerate().skip(1) {
        a += g / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The regularised incomplete beta function I_x(a, b) (continued fraction, Lentz).
pub fn incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x > (a + 1.0) / (a + b + 2.0) {
        return 1.0 - incomplete_beta(1.0 - x, b, a);
    }
    let tiny = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    if d.abs() < tiny {
        d = tiny;
    }
    d = 1.0 / d;
    let mut f = d;
    for m in 1..500 {
        let m = m as f64;
        let num = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        d = 1.0 + num * d;
        d = if d.abs() < tiny { tiny } else { d };
        c = 1.0 + num / c;
        c = if c.abs() < tiny { tiny } else { c };
        d = 1.0 / d;
        f *= d * c;
        let num = -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0));
        d = 1.0 + num * d;
        d = if d.abs() < tiny { tiny } else { d };
        c = 1.0 + num / c;
        c = if c.abs() < tiny { tiny } else { c };
        d = 1.0 / d;
        let delta = d * c;
        f *= delta;
        if (delta - 1.0).abs() < 1e-15 {
            break;
        }
    }
    ln_front.exp() * f / a
}

/// P(T ≤ t) for Student's t with `nu` > 0 degrees of freedom.
pub fn student_t_cdf(t: f64, nu: f64) -> f64 {
    let tail = 0.5 * incomplete_beta(nu / (nu + t * t), 0.5 * nu, 0.5);
    if t >= 0.0 { 1.0 - tail } else { tail }
}

/// Solves `f(x) = target` for an increasing `f` on `[lo, hi]` by bisection.
fn bisect(f: impl Fn(f64) -> f64, target: f64, mut lo: f64, mut hi: f64) -> f64 {
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-14 * hi.abs().max(1e-300) {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// The `q` quantile of Student's t with `nu` degrees of freedom (`0 < q < 1`).
pub fn student_t_quantile(q: f64, nu: f64) -> f64 {
    if q == 0.5 {
        return 0.0;
    }
    if q < 0.5 {
        return -student_t_quantile(1.0 - q, nu);
    }
    let mut hi = 1.0;
    while student_t_cdf(hi, nu) < q && hi < 1e12 {
        hi *= 2.0;
    }
    bisect(|t| student_t_cdf(t, nu), q, 0.0, hi)
}

/// The Clopper–Pearson interval `(lo, hi)` of a rate with `k` events in `n` trials, at
/// confidence `1 − alpha` (two-sided).
pub fn clopper_pearson(k: u64, n: u64, alpha: f64) -> (f64, f64) {
    let (k, n) = (k as f64, n as f64);
    let lo = if k == 0.0 {
        0.0
    } else {
        bisect(
            |x| incomplete_beta(x, k, n - k + 1.0),
            0.5 * alpha,
            0.0,
            1.0,
        )
    };
    let hi = if k >= n {
        1.0
    } else {
        bisect(
            |x| incomplete_beta(x, k + 1.0, n - k),
            1.0 - 0.5 * alpha,
            0.0,
            1.0,
        )
    };
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Gamma, Normal};

    #[test]
    fn special_functions_match_tabulated_values() {
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-12);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-12);
        // I_x(1, 1) = x; I_x(2, 3) = x²(6 − 8x + 3x²).
        assert!((incomplete_beta(0.3, 1.0, 1.0) - 0.3).abs() < 1e-12);
        let x: f64 = 0.4;
        let exact = x * x * (6.0 - 8.0 * x + 3.0 * x * x);
        assert!((incomplete_beta(x, 2.0, 3.0) - exact).abs() < 1e-12);
        // Tables: t(0.975; 10) = 2.228139, t(0.999; 5) = 5.893430, t(0.99; 1) = 31.82052.
        for (q, nu, t) in [
            (0.975, 10.0, 2.228_139),
            (0.999, 5.0, 5.893_430),
            (0.99, 1.0, 31.820_52),
        ] {
            let got = student_t_quantile(q, nu);
            assert!(
                (got / t - 1.0).abs() < 1e-5,
                "t({q}; {nu}) = {got}, not {t}"
            );
        }
        // Large ν: the normal quantile z(0.9999) = 3.719016.
        assert!((student_t_quantile(0.9999, 1e7) - 3.719_016).abs() < 1e-4);
    }

    #[test]
    fn clopper_pearson_brackets_the_rate() {
        // 0 of 100: upper bound 1 − 0.025^(1/100) = 0.036217.
        let (lo, hi) = clopper_pearson(0, 100, 0.05);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.036_217).abs() < 1e-5, "{hi}");
        // 5 of 100 at 95 %: (0.016432, 0.112835) (tables).
        let (lo, hi) = clopper_pearson(5, 100, 0.05);
        assert!((lo - 0.016_432).abs() < 1e-5, "{lo}");
        assert!((hi - 0.112_835).abs() < 1e-5, "{hi}");
    }

    #[test]
    fn the_fit_of_lognormal_values_recovers_its_parameters() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let d = Normal::new(-2.0f64, 0.2).unwrap();
        let runs: Vec<Vec<f64>> = (0..4)
            .map(|_| (0..500).map(|_| d.sample(&mut rng).exp()).collect())
            .collect();
        let f = HealthyFit::fit(&runs).unwrap();
        assert_eq!(f.blocks, 2000);
        assert!((f.log_mean + 2.0).abs() < 0.02, "{}", f.log_mean);
        assert!((f.log_sd / 0.2 - 1.0).abs() < 0.05, "{}", f.log_sd);
        assert!(f.lag1 < 0.1, "independent values: ρ = {}", f.lag1);
        // The 1e-3 bound of N(μ, σ) lies at μ + 3.09 σ.
        let l = f.limit(1e-3).ln();
        assert!((l - (-2.0 + 3.09 * 0.2)).abs() < 0.04, "{l}");
    }

    #[test]
    fn correlated_values_count_for_fewer_blocks() {
        // AR(1) with ρ = 0.6: n_eff ≈ n · 0.4 / 1.6 = n / 4.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let e = Normal::new(0.0f64, 1.0).unwrap();
        let mut y = 0.0f64;
        let run: Vec<f64> = (0..4000)
            .map(|_| {
                y = 0.6 * y + 0.8 * e.sample(&mut rng);
                (0.1 * y).exp()
            })
            .collect();
        let f = HealthyFit::fit(&[run]).unwrap();
        assert!((f.lag1 - 0.6).abs() < 0.05, "{}", f.lag1);
        assert!((f.effective_blocks / 1000.0 - 1.0).abs() < 0.2);
        let few = HealthyFit::fit(&[vec![1.0; 30]]).unwrap();
        assert!(few.is_enough());
        assert!(!HealthyFit::fit(&[vec![1.0; 19]]).unwrap().is_enough());
        assert!(HealthyFit::fit(&[vec![1.0]]).is_none());
        // No spread at all: the limits still stand MIN_SPREAD_DB-spreads apart.
        assert!(few.limit(1e-4) > few.limit(1e-2) && few.limit(1e-2) > 1.0);
    }

    /// The distribution check of docs/calibration.md: band power of noise alone (a χ² with
    /// 6 degrees of freedom, i.e. gamma with shape 3) fitted log-normal gives limits
    /// whose true exceedance probability is at or below the target.
    #[test]
    fn lognormal_limits_are_conservative_for_noise_only_bands() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let g = Gamma::new(3.0f64, 1.0).unwrap();
        let amp = |rng: &mut ChaCha8Rng| -> f64 { g.sample(rng).sqrt() };
        let fit = HealthyFit::fit(&[(0..2000).map(|_| amp(&mut rng)).collect()]).unwrap();
        let limit = fit.limit(1e-3);
        let n = 400_000u64;
        let over = (0..n).filter(|_| amp(&mut rng) > limit).count() as u64;
        let (lo, _) = clopper_pearson(over, n, 0.05);
        assert!(lo <= 1e-3, "{over} of {n} over the 1e-3 limit");
    }
}
