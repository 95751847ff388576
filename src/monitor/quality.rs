//! Data-quality checks on a block of raw samples (docs/reference.md §6: `not_ok`).
//!
//! Pure functions over one block of accelerometer samples (any type that widens
//! to `f64`: `f32` from the wire, `f64` from recordings) and, optionally, the
//! encoder angles of the same block. The verdict is [`QualityVerdict::Good`] or the
//! first problem found, in this order:
//!
//! 1. `nan`: a NaN or ±∞ sample or angle;
//! 2. `no_data`: an empty block;
//! 3. `clipping`: more than `max_clipped_fraction` of the samples at the rails,
//!    i.e. `|x| ≥ full_scale × (1 − rail_tolerance)` (only with a `full_scale`);
//! 4. `flat_line`: the standard deviation (the AC part: a stuck ADC or a broken
//!    cable reads a constant, possibly non-zero) below `flat_std_floor`;
//! 5. `encoder_missing`: no angles where they are required;
//! 6. `encoder_stalled`: the unwrapped angle advances by less than
//!    `stall_min_advance_rad` over some window of `stall_span_samples` samples
//!    while the accelerometer still shows a running drive (AC RMS ≥
//!    `stall_accel_rms_min`). A drive that really stopped has a still encoder *and*
//!    a quiet case; that is `inactive` (the speed leaves the monitored window), not
//!    a sensor fault.
//!
//! Angles may be wrapped (to `[0, 2π)` or `(−π, π]`) or unwrapped: steps are
//! unwrapped to `(−π, π]`, which is right as long as the encoder moves less than
//! half a turn between samples.
//!
//! `gap` (a sequence gap or time jump) and `no_data` for a silent stream are
//! found by the service from batch headers and clocks; the reasons live here so
//! that every `not_ok` speaks the same names.

use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};
use std::fmt;

use super::error::SettingsError;

/// Why a machine is `not_ok`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NotOkReason {
    /// No data for longer than allowed, or an empty block.
    NoData,
    /// A sequence gap or a time jump in a stream.
    Gap,
    /// A NaN or infinite sample.
    Nan,
    /// Samples at the converter's rails.
    Clipping,
    /// No variation: a stuck converter or a broken cable.
    FlatLine,
    /// The encoder angle does not advance while the drive runs.
    EncoderStalled,
    /// No encoder stream.
    EncoderMissing,
    /// A tacholess machine's estimator finds no reference line (or a speed outside its
    /// hint ± tolerance) for longer than allowed: no angle, so nothing is judged.
    SpeedLost,
    /// The machine's analysis failed (a panic in its pipeline): the daemon restarted it,
    /// or gave up on it after repeated failures.
    InternalError,
}

impl NotOkReason {
    pub const ALL: [NotOkReason; 9] = [
        NotOkReason::NoData,
        NotOkReason::Gap,
        NotOkReason::Nan,
        NotOkReason::Clipping,
        NotOkReason::FlatLine,
        NotOkReason::EncoderStalled,
        NotOkReason::EncoderMissing,
        NotOkReason::SpeedLost,
        NotOkReason::InternalError,
    ];

    /// The name used in JSON, logs and the `reason` metric label.
    pub fn as_str(self) -> &'static str {
        match self {
            NotOkReason::NoData => "no_data",
            NotOkReason::Gap => "gap",
            NotOkReason::Nan => "nan",
            NotOkReason::Clipping => "clipping",
            NotOkReason::FlatLine => "flat_line",
            NotOkReason::EncoderStalled => "encoder_stalled",
            NotOkReason::EncoderMissing => "encoder_missing",
            NotOkReason::SpeedLost => "speed_lost",
            NotOkReason::InternalError => "internal_error",
        }
    }
}

impl fmt::Display for NotOkReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A quality problem with what was measured and the limit it broke.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct QualityIssue {
    pub reason: NotOkReason,
    /// The measured quantity: count of bad samples (`nan`), fraction at the rails
    /// (`clipping`), standard deviation (`flat_line`), smallest advance in rad
    /// (`encoder_stalled`); 0 where there is none.
    pub measured: f64,
    /// The configured limit it is compared with (0 where there is none).
    pub limit: f64,
}

impl fmt::Display for QualityIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.reason {
            NotOkReason::Nan => write!(f, "nan: {} non-finite values", self.measured),
            NotOkReason::Clipping => write!(
                f,
                "clipping: {:.3} % of samples at the rails (limit {:.3} %)",
                100.0 * self.measured,
                100.0 * self.limit
            ),
            NotOkReason::FlatLine => write!(
                f,
                "flat_line: standard deviation {:.3e} below {:.3e}",
                self.measured, self.limit
            ),
            NotOkReason::EncoderStalled => write!(
                f,
                "encoder_stalled: angle advanced {:.3e} rad over a span (need {:.3e})",
                self.measured, self.limit
            ),
            r => f.write_str(r.as_str()),
        }
    }
}

/// The verdict on one block.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum QualityVerdict {
    Good,
    NotOk(QualityIssue),
}

impl QualityVerdict {
    /// A verdict with a reason and nothing measured (for `gap`, `no_data`, …).
    pub fn not_ok(reason: NotOkReason) -> Self {
        QualityVerdict::NotOk(QualityIssue {
            reason,
            measured: 0.0,
            limit: 0.0,
        })
    }

    pub fn is_good(&self) -> bool {
        matches!(self, QualityVerdict::Good)
    }

    /// The reason, unless good.
    pub fn reason(&self) -> Option<NotOkReason> {
        match self {
            QualityVerdict::Good => None,
            QualityVerdict::NotOk(i) => Some(i.reason),
        }
    }

    /// The first bad verdict of two (self first).
    pub fn and(self, other: QualityVerdict) -> QualityVerdict {
        if self.is_good() { other } else { self }
    }
}

/// Limits of the quality checks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QualityConfig {
    /// The converter's full scale in the samples' unit; `None` disables the clipping check.
    pub full_scale: Option<f64>,
    /// A sample is at a rail when `|x| ≥ full_scale × (1 − rail_tolerance)`, in `[0, 1)`.
    pub rail_tolerance: f64,
    /// Largest fraction of samples allowed at the rails, in `[0, 1)`.
    pub max_clipped_fraction: f64,
    /// A block whose standard deviation is below this is a flat line (≥ 0; 0 disables).
    pub flat_std_floor: f64,
    /// Window over which the encoder must advance [samples] (≥ 2).
    pub stall_span_samples: usize,
    /// Least advance over a window [rad of input shaft] (≥ 0; 0 disables).
    pub stall_min_advance_rad: f64,
    /// A still encoder is a fault only when the accelerometer's AC RMS is at least
    /// this (a running drive); below it the drive is taken as stopped (≥ 0).
    pub stall_accel_rms_min: f64,
    /// Whether angles are required (`encoder_missing` when absent).
    pub encoder_required: bool,
}

impl Default for QualityConfig {
    fn default() -> Self {
        Self {
            full_scale: None,
            rail_tolerance: 1e-3,
            max_clipped_fraction: 1e-3,
            flat_std_floor: 1e-9,
            stall_span_samples: 2048,
            stall_min_advance_rad: 1e-3,
            stall_accel_rms_min: 0.0,
            encoder_required: true,
        }
    }
}

impl QualityConfig {
    /// Checks every limit; keys are `quality.<field>`.
    pub fn validate(&self) -> Result<(), SettingsError> {
        if let Some(fs) = self.full_scale {
            if !(fs.is_finite() && fs > 0.0) {
                return Err(SettingsError::new(
                    "quality.full_scale",
                    fs,
                    "a finite value > 0",
                ));
            }
        }
        let frac = |key: &str, v: f64| {
            if (0.0..1.0).contains(&v) {
                Ok(())
            } else {
                Err(SettingsError::new(
                    format!("quality.{key}"),
                    v,
                    "a fraction in [0, 1)",
                ))
            }
        };
        frac("rail_tolerance", self.rail_tolerance)?;
        frac("max_clipped_fraction", self.max_clipped_fraction)?;
        let nonneg = |key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(SettingsError::new(
                    format!("quality.{key}"),
                    v,
                    "a finite value ≥ 0",
                ))
            }
        };
        nonneg("flat_std_floor", self.flat_std_floor)?;
        nonneg("stall_min_advance_rad", self.stall_min_advance_rad)?;
        nonneg("stall_accel_rms_min", self.stall_accel_rms_min)?;
        if self.stall_span_samples < 2 {
            return Err(SettingsError::new(
                "quality.stall_span_samples",
                self.stall_span_samples,
                "an integer ≥ 2",
            ));
        }
        Ok(())
    }
}

/// Count of non-finite values.
pub fn count_non_finite<T: Copy + Into<f64>>(x: &[T]) -> usize {
    x.iter().filter(|v| !(**v).into().is_finite()).count()
}

/// Fraction of samples with `|x| ≥ full_scale × (1 − rail_tolerance)`; 0 for an empty block.
pub fn clipped_fraction<T: Copy + Into<f64>>(x: &[T], full_scale: f64, rail_tolerance: f64) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    let rail = full_scale * (1.0 - rail_tolerance);
    let n = x.iter().filter(|v| (**v).into().abs() >= rail).count();
    n as f64 / x.len() as f64
}

/// Population standard deviation (two passes, so a large DC offset does not
/// swamp a small AC part); 0 for an empty block.
pub fn std_dev<T: Copy + Into<f64>>(x: &[T]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    let n = x.len() as f64;
    let mean = x.iter().map(|v| (*v).into()).sum::<f64>() / n;
    let var = x
        .iter()
        .map(|v| {
            let d = (*v).into() - mean;
            d * d
        })
        .sum::<f64>()
        / n;
    var.sqrt()
}

/// The smallest absolute advance of the unwrapped angle over any window of `span`
/// consecutive samples (`span − 1` steps); `None` when the block is shorter than `span`
/// (or `span < 2`).
pub fn min_advance_rad(angles: &[f64], span: usize) -> Option<f64> {
    if span < 2 || angles.len() < span {
        return None;
    }
    // Unwrapped angle relative to the first sample, built on the fly in a ring of
    // the last `span` values, so nothing is allocated beyond that window.
    let mut ring = vec![0.0f64; span];
    // `head` is where u[k] goes; it also holds u[k − span], the value it replaces,
    // so the window's first sample u[k − span + 1] sits one slot further on.
    let mut head = 1usize % span;
    let mut u = 0.0;
    let mut min = f64::INFINITY;
    for (k, w) in angles.windows(2).enumerate() {
        let mut d = w[1] - w[0];
        // Only a wrap (or a jump) needs the remainder; plain steps skip it.
        if !(-PI < d && d <= PI) {
            d %= TAU;
            if d > PI {
                d -= TAU;
            } else if d <= -PI {
                d += TAU;
            }
        }
        u += d;
        ring[head] = u;
        head += 1;
        if head == span {
            head = 0;
        }
        if k + 2 >= span {
            min = min.min((u - ring[head]).abs());
        }
    }
    Some(min)
}

/// Checks the accelerometer samples of one block: `nan`, `no_data`, `clipping`, `flat_line`.
pub fn check_samples<T: Copy + Into<f64>>(x: &[T], cfg: &QualityConfig) -> QualityVerdict {
    check_samples_sd(x, cfg).0
}

/// [`check_samples`] and the standard deviation it found (0 when it stopped before).
fn check_samples_sd<T: Copy + Into<f64>>(x: &[T], cfg: &QualityConfig) -> (QualityVerdict, f64) {
    let bad = count_non_finite(x);
    if bad > 0 {
        return (
            QualityVerdict::NotOk(QualityIssue {
                reason: NotOkReason::Nan,
                measured: bad as f64,
                limit: 0.0,
            }),
            0.0,
        );
    }
    if x.is_empty() {
        return (QualityVerdict::not_ok(NotOkReason::NoData), 0.0);
    }
    if let Some(fs) = cfg.full_scale {
        let f = clipped_fraction(x, fs, cfg.rail_tolerance);
        if f > cfg.max_clipped_fraction {
            return (
                QualityVerdict::NotOk(QualityIssue {
                    reason: NotOkReason::Clipping,
                    measured: f,
                    limit: cfg.max_clipped_fraction,
                }),
                0.0,
            );
        }
    }
    let sd = std_dev(x);
    if sd < cfg.flat_std_floor {
        return (
            QualityVerdict::NotOk(QualityIssue {
                reason: NotOkReason::FlatLine,
                measured: sd,
                limit: cfg.flat_std_floor,
            }),
            sd,
        );
    }
    (QualityVerdict::Good, sd)
}

/// Checks the encoder angles of one block: `nan`, `encoder_stalled` (see the module
/// docs; `accel_rms` is the accelerometer's AC RMS over the same block).
pub fn check_angles(angles: &[f64], accel_rms: f64, cfg: &QualityConfig) -> QualityVerdict {
    let bad = count_non_finite(angles);
    if bad > 0 {
        return QualityVerdict::NotOk(QualityIssue {
            reason: NotOkReason::Nan,
            measured: bad as f64,
            limit: 0.0,
        });
    }
    if cfg.stall_min_advance_rad > 0.0 && accel_rms >= cfg.stall_accel_rms_min {
        // A block shorter than the span is judged over its whole length.
        let span = cfg.stall_span_samples.min(angles.len());
        if let Some(adv) = min_advance_rad(angles, span) {
            if adv < cfg.stall_min_advance_rad {
                return QualityVerdict::NotOk(QualityIssue {
                    reason: NotOkReason::EncoderStalled,
                    measured: adv,
                    limit: cfg.stall_min_advance_rad,
                });
            }
        }
    }
    QualityVerdict::Good
}

/// The whole block: samples first, then the encoder (`encoder_missing` if required and absent).
pub fn check_block<T: Copy + Into<f64>>(
    accel: &[T],
    angles: Option<&[f64]>,
    cfg: &QualityConfig,
) -> QualityVerdict {
    let (v, sd) = check_samples_sd(accel, cfg);
    if !v.is_good() {
        return v;
    }
    match angles {
        None if cfg.encoder_required => QualityVerdict::not_ok(NotOkReason::EncoderMissing),
        None => QualityVerdict::Good,
        Some(a) => check_angles(a, sd, cfg),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn noise(n: usize, sd: f64, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let d = Normal::new(0.0, sd).unwrap();
        (0..n).map(|_| d.sample(&mut rng)).collect()
    }

    fn ramp(n: usize, step: f64) -> Vec<f64> {
        (0..n).map(|k| k as f64 * step).collect()
    }

    fn cfg() -> QualityConfig {
        QualityConfig {
            full_scale: Some(10.0),
            ..QualityConfig::default()
        }
    }

    #[test]
    fn good_block_is_good() {
        let x = noise(10_000, 1.0, 1);
        let a = ramp(10_000, 0.01);
        assert_eq!(check_block(&x, Some(&a), &cfg()), QualityVerdict::Good);
        let x32: Vec<f32> = x.iter().map(|v| *v as f32).collect();
        assert_eq!(check_block(&x32, Some(&a), &cfg()), QualityVerdict::Good);
    }

    #[test]
    fn nan_and_inf() {
        let mut x = noise(1000, 1.0, 2);
        x[17] = f64::NAN;
        x[400] = f64::NEG_INFINITY;
        let v = check_samples(&x, &cfg());
        assert_eq!(v.reason(), Some(NotOkReason::Nan));
        let QualityVerdict::NotOk(i) = v else {
            panic!()
        };
        assert_eq!(i.measured, 2.0);
        let mut a = ramp(1000, 0.01);
        a[3] = f64::INFINITY;
        let v = check_block(&noise(1000, 1.0, 2), Some(&a), &cfg());
        assert_eq!(v.reason(), Some(NotOkReason::Nan));
        let x32 = [0.0f32, f32::NAN];
        assert_eq!(check_samples(&x32, &cfg()).reason(), Some(NotOkReason::Nan));
    }

    #[test]
    fn empty_block_is_no_data() {
        let x: [f64; 0] = [];
        assert_eq!(
            check_samples(&x, &cfg()).reason(),
            Some(NotOkReason::NoData)
        );
    }

    #[test]
    fn clipping_by_fraction_at_the_rails() {
        // Noise of sd 4 against a rail at 10: clamp it like a converter would.
        let x: Vec<f64> = noise(100_000, 4.0, 3)
            .into_iter()
            .map(|v| v.clamp(-10.0, 10.0))
            .collect();
        let f = clipped_fraction(&x, 10.0, 1e-3);
        // P(|N(0,4)| ≥ 9.99) = 2·(1 − Φ(2.4975)) ≈ 0.0125.
        assert!((f - 0.0125).abs() < 0.002, "{f}");
        let v = check_samples(&x, &cfg());
        assert_eq!(v.reason(), Some(NotOkReason::Clipping));
        // A tolerant limit lets it pass.
        let lenient = QualityConfig {
            max_clipped_fraction: 0.05,
            ..cfg()
        };
        assert!(check_samples(&x, &lenient).is_good());
        // No full scale: no clipping check.
        let off = QualityConfig {
            full_scale: None,
            ..cfg()
        };
        assert!(check_samples(&x, &off).is_good());
        // Exactly at the limit passes ("more than" fails).
        let mut y = noise(1000, 1.0, 4);
        y[0] = 10.0;
        let at = QualityConfig {
            max_clipped_fraction: 0.001,
            ..cfg()
        };
        assert!(check_samples(&y, &at).is_good());
        y[1] = -10.0;
        assert_eq!(check_samples(&y, &at).reason(), Some(NotOkReason::Clipping));
    }

    #[test]
    fn flat_line_even_with_an_offset() {
        let x = vec![3.3f64; 5000];
        let v = check_samples(&x, &cfg());
        assert_eq!(v.reason(), Some(NotOkReason::FlatLine));
        // A big DC offset with a small but real AC part is not flat.
        let y: Vec<f64> = noise(5000, 1e-6, 5)
            .into_iter()
            .map(|v| v + 1000.0)
            .collect();
        assert!((std_dev(&y) - 1e-6).abs() < 1e-7);
        let c = QualityConfig {
            full_scale: None,
            flat_std_floor: 1e-7,
            ..cfg()
        };
        assert!(check_samples(&y, &c).is_good());
        let c = QualityConfig {
            flat_std_floor: 1e-5,
            ..c
        };
        assert_eq!(check_samples(&y, &c).reason(), Some(NotOkReason::FlatLine));
    }

    #[test]
    fn encoder_missing_and_optional() {
        let x = noise(1000, 1.0, 6);
        assert_eq!(
            check_block(&x, None, &cfg()).reason(),
            Some(NotOkReason::EncoderMissing)
        );
        let c = QualityConfig {
            encoder_required: false,
            ..cfg()
        };
        assert!(check_block(&x, None, &c).is_good());
    }

    #[test]
    fn stalled_encoder_over_a_span() {
        let x = noise(10_000, 1.0, 7);
        // Moving, then stuck for 3000 samples, then moving again.
        let mut a = ramp(10_000, 0.01);
        for k in 4000..7000 {
            a[k] = a[4000];
        }
        for k in 7000..10_000 {
            a[k] = a[4000] + (k - 7000) as f64 * 0.01;
        }
        let v = check_block(&x, Some(&a), &cfg());
        assert_eq!(v.reason(), Some(NotOkReason::EncoderStalled));
        // Stuck for less than a span: fine (the window always covers some motion).
        let mut b = ramp(10_000, 0.01);
        for k in 4000..5000 {
            b[k] = b[4000];
        }
        for k in 5000..10_000 {
            b[k] = b[4000] + (k - 5000) as f64 * 0.01;
        }
        assert!(check_block(&x, Some(&b), &cfg()).is_good());
        // A quiet case with a still encoder is a stopped drive, not a fault.
        let quiet = QualityConfig {
            stall_accel_rms_min: 0.5,
            ..cfg()
        };
        let still = vec![1.0; 10_000];
        assert_eq!(
            check_block(&x, Some(&still), &quiet).reason(),
            Some(NotOkReason::EncoderStalled)
        );
        let calm = noise(10_000, 0.1, 8);
        assert!(check_block(&calm, Some(&still), &quiet).is_good());
    }

    #[test]
    fn wrapped_angles_advance() {
        // 4 Hz at 25.6 kHz, wrapped to [0, 2π): 0.00098 rad a step.
        let step = TAU * 4.0 / 25_600.0;
        let a: Vec<f64> = (0..25_600).map(|k| (k as f64 * step) % TAU).collect();
        let adv = min_advance_rad(&a, 2048).unwrap();
        assert!((adv - 2047.0 * step).abs() < 1e-9, "{adv}");
        // Wrapped to (−π, π] and running backwards.
        let r: Vec<f64> = (0..25_600)
            .map(|k| {
                let v = (-(k as f64) * step) % TAU;
                if v <= -PI { v + TAU } else { v }
            })
            .collect();
        let adv = min_advance_rad(&r, 2048).unwrap();
        assert!((adv - 2047.0 * step).abs() < 1e-9, "{adv}");
        assert!(min_advance_rad(&a[..10], 2048).is_none());
        assert!(min_advance_rad(&a, 1).is_none());
    }

    #[test]
    fn min_advance_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let d = Normal::new(0.002, 0.01).unwrap();
        let mut a = vec![0.0f64];
        for _ in 0..3000 {
            let last = *a.last().unwrap();
            a.push(last + d.sample(&mut rng));
        }
        for span in [2usize, 3, 17, 500, 3001] {
            let brute = (0..=a.len() - span)
                .map(|s| (a[s + span - 1] - a[s]).abs())
                .fold(f64::INFINITY, f64::min);
            let fast = min_advance_rad(&a, span).unwrap();
            assert!(
                (fast - brute).abs() < 1e-9,
                "span {span}: {fast} vs {brute}"
            );
        }
    }

    #[test]
    fn config_validation() {
        assert!(QualityConfig::default().validate().is_ok());
        let bad = QualityConfig {
            full_scale: Some(0.0),
            ..QualityConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "quality.full_scale");
        let bad = QualityConfig {
            max_clipped_fraction: 1.0,
            ..QualityConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().key,
            "quality.max_clipped_fraction"
        );
        let bad = QualityConfig {
            stall_span_samples: 1,
            ..QualityConfig::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().key,
            "quality.stall_span_samples"
        );
        let bad = QualityConfig {
            flat_std_floor: f64::NAN,
            ..QualityConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "quality.flat_std_floor");
    }

    #[test]
    fn reasons_have_stable_names() {
        let names: Vec<_> = NotOkReason::ALL.iter().map(|r| r.as_str()).collect();
        assert_eq!(
            names,
            [
                "no_data",
                "gap",
                "nan",
                "clipping",
                "flat_line",
                "encoder_stalled",
                "encoder_missing",
                "speed_lost",
                "internal_error"
            ]
        );
        for r in NotOkReason::ALL {
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{r}\""));
        }
    }
}
