//! How a block's shaft moved, as the model calibration needs it (docs/calibration.md,
//! "The model follows the measured speed"; issue 11).
//!
//! The healthy model's amplitudes at the orders near the SDOF resonance depend on the
//! speed far more than its bins resolve: with the table-2 SDOF (f_n = 140 Hz, ζ = 5·10⁻⁴,
//! a half-power bandwidth of 0.14 Hz) harmonic 35 of 4.00 Hz sits on the resonance and
//! builds up over a thousand cycles, while at 4.05 Hz it lies 1.75 Hz off it; a drive
//! whose speed swings ±20 % sweeps the resonance across orders 29 to 44 and never builds
//! it up. So a calibration is made for the *motion* of the block that asked for it:
//!
//! * [`BlockMotion`]: a judged block's signed mean speed, its relative speed spread
//!   `(max − min) / (2·|mean|)` over its revolutions (a revolution at standstill counts
//!   as speed 0, a backward one as negative), and its revolutions one by one;
//! * the **swing class** of the spread ([`SwingSpec`]): classes [`SWING_BAND_PERCENT`]
//!   wide centred on whole multiples (class 0: steady, spread below 2.5 %; class 20: 17.5
//!   to 22.5 %), held with a hysteresis of [`SWING_HYSTERESIS`] of a class, as the speed
//!   bins are ([`super::operating_point`]); the class is part of the bin key;
//! * [`ModelRun`]: where the model of a calibration runs — a steady block's measured mean
//!   speed (to 1 mHz), or a varying block's own [`SpeedTrace`].
//!
//! Pure and synchronous.

use std::sync::Arc;

use super::operating_point::OperatingPoint;
use crate::dsp::tracker::RevMotion;

/// Width of a swing class [% of the mean speed].
pub const SWING_BAND_PERCENT: u32 = 5;
/// Fraction of a swing class by which the current class is widened on each side.
pub const SWING_HYSTERESIS: f64 = 0.2;
/// Highest swing class [%]: a block that reverses around a mean near zero has an
/// unbounded spread; every spread from here up is one class.
pub const MAX_SWING_PERCENT: u32 = 1000;
/// The grid a steady block's speed is rounded to for the model [Hz]: a model speed off by
/// at most 0.5 mHz moves harmonic 35 by 0.02 Hz, a seventh of the resonance's bandwidth,
/// and blocks of a steady drive then ask for the same model.
pub const MODEL_SPEED_GRID_HZ: f64 = 1e-3;

/// The swing classes (fixed: [`SWING_BAND_PERCENT`], [`SWING_HYSTERESIS`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwingSpec;

impl SwingSpec {
    /// The class [%] of a relative spread (a fraction); `None` when not finite.
    pub fn class_of(spread: f64) -> Option<u32> {
        if !(spread.is_finite() && spread >= 0.0) {
            return None;
        }
        let band = f64::from(SWING_BAND_PERCENT) / 100.0;
        let c = (spread / band + 0.5)
            .floor()
            .min(f64::from(MAX_SWING_PERCENT));
        Some((c as u32 * SWING_BAND_PERCENT).min(MAX_SWING_PERCENT))
    }

    /// True while `spread` stays within class `percent` widened by the hysteresis.
    pub fn holds(percent: u32, spread: f64) -> bool {
        if !spread.is_finite() {
            return false;
        }
        if percent >= MAX_SWING_PERCENT {
            return spread * 100.0 >= f64::from(MAX_SWING_PERCENT - SWING_BAND_PERCENT / 2);
        }
        let band = f64::from(SWING_BAND_PERCENT);
        let c = f64::from(percent) / band;
        let lo = (c - 0.5 - SWING_HYSTERESIS) * band;
        let hi = (c + 0.5 + SWING_HYSTERESIS) * band;
        let s = spread * 100.0;
        s >= lo && s <= hi
    }
}

/// A shaft's speed in time: `(time_s, speed_hz)` knots from 0 s, linear between them,
/// signed (negative: backward). What a varying block's model turns along.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedTrace {
    points: Vec<(f64, f64)>,
}

impl SpeedTrace {
    /// From knots (shifted so that the first is at 0 s); at least two, times strictly
    /// increasing, speeds finite, not all zero.
    pub fn new(points: Vec<(f64, f64)>) -> Result<Self, String> {
        if points.len() < 2 {
            return Err("a speed trace needs at least two (time, speed) points".into());
        }
        let t0 = points[0].0;
        let mut out = Vec::with_capacity(points.len());
        for (k, &(t, v)) in points.iter().enumerate() {
            if !(t.is_finite() && v.is_finite()) {
                return Err(format!(
                    "speed trace point {}: time {t} s, speed {v} Hz: both must be finite",
                    k + 1
                ));
            }
            if k > 0 && t <= points[k - 1].0 {
                return Err(format!(
                    "speed trace point {}: time {t} s is not after the previous one",
                    k + 1
                ));
            }
            out.push((t - t0, v));
        }
        if out.iter().all(|p| p.1 == 0.0) {
            return Err("the speed trace never moves".into());
        }
        Ok(Self { points: out })
    }

    /// A block's trace from its revolutions: one knot at the middle of each revolution's
    /// moving time at `direction / moving time`, and a revolution with standstill holds
    /// 0 Hz over its standstill time at its end. `None` for fewer than two revolutions or
    /// revolutions without a finite, positive moving time.
    pub fn from_revs(revs: &[RevMotion]) -> Option<Self> {
        let first = revs.first()?.start_time_s;
        let mut points = Vec::with_capacity(revs.len() + 4);
        let mut push = |t: f64, v: f64| {
            if points.last().is_none_or(|&(tl, _): &(f64, f64)| t > tl) {
                points.push((t, v));
            }
        };
        for r in revs {
            if !(r.moving_s.is_finite() && r.moving_s > 0.0 && r.start_time_s.is_finite()) {
                return None;
            }
            let t0 = r.start_time_s - first;
            push(
                t0 + 0.5 * r.moving_s,
                f64::from(r.direction.signum()) / r.moving_s,
            );
            if r.standstill_s.is_finite() && r.standstill_s > 0.0 {
                push(t0 + r.moving_s, 0.0);
                push(t0 + r.moving_s + r.standstill_s, 0.0);
            }
        }
        Self::new(points).ok()
    }

    /// The knots `(time_s from 0, speed_hz)`.
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// Time from the first to the last knot [s].
    pub fn span_s(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.0)
    }

    /// Mean of |speed| over the span [Hz] (revolutions travelled per second).
    pub fn mean_abs_hz(&self) -> f64 {
        let mut acc = 0.0;
        for w in self.points.windows(2) {
            let ((t0, v0), (t1, v1)) = (w[0], w[1]);
            let dt = t1 - t0;
            acc += if v0 * v1 >= 0.0 {
                0.5 * (v0.abs() + v1.abs()) * dt
            } else {
                // Through zero: two triangles.
                0.5 * (v0 * v0 + v1 * v1) / (v0.abs() + v1.abs()) * dt
            };
        }
        acc / self.span_s()
    }

    /// Smallest |speed| of a knot that moves [Hz].
    pub fn min_moving_hz(&self) -> f64 {
        self.points
            .iter()
            .map(|p| p.1.abs())
            .filter(|v| *v > 0.0)
            .fold(f64::INFINITY, f64::min)
    }

    /// The same trace with every speed negated (a backward block's model runs forward:
    /// the healthy amplitudes do not depend on the direction in the model).
    pub fn mirrored(&self) -> Self {
        Self {
            points: self.points.iter().map(|&(t, v)| (t, -v)).collect(),
        }
    }
}

/// How a judged block's shaft moved (from the order tracker's block report).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockMotion<'a> {
    /// Signed mean speed [Hz].
    pub speed_hz: f64,
    /// `(max − min) / (2·|mean|)` over the revolutions' signed speeds.
    pub spread: f64,
    /// The revolutions one by one.
    pub revs: &'a [RevMotion],
}

impl<'a> BlockMotion<'a> {
    /// From a block's signed mean speed and its revolutions.
    pub fn new(speed_hz: f64, revs: &'a [RevMotion]) -> Self {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for r in revs {
            let v = f64::from(r.direction.signum()) / r.moving_s;
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
            if r.standstill_s > 0.0 {
                lo = lo.min(0.0);
                hi = hi.max(0.0);
            }
        }
        let spread = if hi >= lo && speed_hz.is_finite() && speed_hz != 0.0 {
            (hi - lo) / (2.0 * speed_hz.abs())
        } else {
            f64::NAN
        };
        Self {
            speed_hz,
            spread,
            revs,
        }
    }
}

/// Where and how the model of a calibration runs: healthy, at the bin's torque, either at
/// a constant speed or along a block's speed trace.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelRun {
    /// The constant speed, or the mean speed of the block whose trace is followed [Hz, signed].
    pub speed_hz: f64,
    pub torque_nm: f64,
    /// The swing class the calibration serves [%]; 0: steady.
    pub swing_percent: u32,
    /// The trace to follow (varying blocks); `None`: constant `speed_hz`.
    pub trace: Option<Arc<SpeedTrace>>,
}

impl ModelRun {
    /// Constant speed at a point (the bin centre when no block says better).
    pub fn steady(point: OperatingPoint) -> Self {
        Self {
            speed_hz: point.speed_hz,
            torque_nm: point.torque_nm,
            swing_percent: 0,
            trace: None,
        }
    }

    /// The model for a block in swing class `swing_percent` at the bin torque `torque_nm`:
    /// steady: the block's mean speed on [`MODEL_SPEED_GRID_HZ`]; varying: its trace
    /// (falls back to the steady model when the block has no usable trace).
    pub fn for_block(motion: &BlockMotion<'_>, swing_percent: u32, torque_nm: f64) -> Self {
        let steady = Self::steady(OperatingPoint::new(
            round_model_speed(motion.speed_hz),
            torque_nm,
        ));
        if swing_percent == 0 {
            return steady;
        }
        match SpeedTrace::from_revs(motion.revs) {
            Some(t) => Self {
                speed_hz: motion.speed_hz,
                torque_nm,
                swing_percent,
                trace: Some(Arc::new(t)),
            },
            None => Self {
                swing_percent,
                ..steady
            },
        }
    }

    /// The operating point the model stands for (its mean speed, its torque).
    pub fn point(&self) -> OperatingPoint {
        OperatingPoint::new(self.speed_hz, self.torque_nm)
    }
}

/// A steady block's speed on the model's grid ([`MODEL_SPEED_GRID_HZ`]).
pub fn round_model_speed(speed_hz: f64) -> f64 {
    (speed_hz / MODEL_SPEED_GRID_HZ).round() * MODEL_SPEED_GRID_HZ
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rev(t: f64, dt: f64, dir: i8) -> RevMotion {
        RevMotion {
            start_time_s: t,
            moving_s: dt,
            standstill_s: 0.0,
            direction: dir,
        }
    }

    #[test]
    fn swing_classes_and_their_hysteresis() {
        assert_eq!(SwingSpec::class_of(0.0), Some(0));
        assert_eq!(SwingSpec::class_of(0.0249), Some(0));
        assert_eq!(SwingSpec::class_of(0.0251), Some(5));
        assert_eq!(SwingSpec::class_of(0.199), Some(20));
        assert_eq!(SwingSpec::class_of(55.0), Some(MAX_SWING_PERCENT));
        assert_eq!(SwingSpec::class_of(f64::NAN), None);
        // Class 20 holds 16.5 to 23.5 %.
        assert!(SwingSpec::holds(20, 0.166));
        assert!(SwingSpec::holds(20, 0.234));
        assert!(!SwingSpec::holds(20, 0.164));
        assert!(!SwingSpec::holds(20, 0.236));
        assert!(SwingSpec::holds(0, 0.034) && !SwingSpec::holds(0, 0.036));
        assert!(SwingSpec::holds(MAX_SWING_PERCENT, 30.0));
    }

    #[test]
    fn a_blocks_trace_and_spread_from_its_revolutions() {
        // 3.2, 4.0, 4.8 Hz revolutions.
        let revs = [
            rev(10.0, 1.0 / 3.2, 1),
            rev(10.0 + 1.0 / 3.2, 0.25, 1),
            rev(10.0 + 1.0 / 3.2 + 0.25, 1.0 / 4.8, 1),
        ];
        let m = BlockMotion::new(4.0, &revs);
        assert!((m.spread - 0.2).abs() < 1e-12, "{}", m.spread);
        let t = SpeedTrace::from_revs(&revs).unwrap();
        assert_eq!(t.points()[0].0, 0.0);
        assert!((t.points()[0].1 - 3.2).abs() < 1e-12);
        assert!((t.points()[2].1 - 4.8).abs() < 1e-12);
        let run = ModelRun::for_block(&m, 20, 20.0);
        assert_eq!(run.swing_percent, 20);
        assert!(run.trace.is_some());
        // A steady block's model runs at its own speed on the 1 mHz grid.
        let s = ModelRun::for_block(&BlockMotion::new(4.01234, &revs), 0, 20.0);
        assert!(s.trace.is_none());
        assert!((s.speed_hz - 4.012).abs() < 1e-9);
        // A reversal and a standstill widen the spread through zero.
        let mut back = revs;
        back[1].direction = -1;
        back[2].standstill_s = 0.5;
        let b = BlockMotion::new(1.0, &back);
        assert!((b.spread - (4.8 + 4.0) / 2.0).abs() < 1e-12, "{}", b.spread);
        let tb = SpeedTrace::from_revs(&back).unwrap();
        assert!(tb.points().iter().any(|p| p.1 < 0.0));
        assert_eq!(tb.points().last().unwrap().1, 0.0);
        assert!(tb.mean_abs_hz() > 0.0 && tb.min_moving_hz() > 3.0);
    }
}
