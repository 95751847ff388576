//! Motion profiles of the input shaft: speed f(t) [Hz = rev/s] and the shaft angle
//! θ(t) = 2π ∫₀ᵗ f dτ, integrated exactly (closed forms, no numerical quadrature).
//!
//! Paper §2.2 step 2 builds the signal on the angle θ(t_i), so any profile works
//! (model-spec §3). The profiles:
//!
//! * [`MotionProfile::Constant`] — Table 2's 4 Hz.
//! * [`MotionProfile::Piecewise`] — piecewise-linear speed through `(time_s, speed_hz)`
//!   points, held constant before the first and after the last point. A linear ramp is
//!   two points ([`MotionProfile::ramp`]); a CSV `time_s,speed_hz` reads into this
//!   ([`PiecewiseLinear::from_csv_str`]).
//! * [`MotionProfile::Pattern`] — an elementary speed pattern repeated every 1/N of a
//!   revolution of the input shaft (Table 3, model-spec §7): the shape is given as
//!   `(phase, speed_hz)` points over one period, phase in [0, 1]; the period in time
//!   follows from the shape, `T = 1/(N·f̄)` with f̄ the mean speed over the shape, so
//!   that each pattern advances exactly 2π/N.
//! * [`MotionProfile::Sine`] — a mean speed with a sinusoidal fluctuation.
//!
//! Speeds may be negative (reversal): the angle then decreases. All angles are in
//! radians of the input shaft and start at θ(0) = 0. Internally the profile works in
//! revolutions (`turns`), which keeps event angles such as k/Z_HP exact to rounding.

use super::moves::MoveCycle;
use std::f64::consts::TAU;

/// A piecewise-linear speed profile `(time_s, speed_hz)`, with the cumulative
/// revolutions at each knot precomputed for exact integration.
#[derive(Debug, Clone, PartialEq)]
pub struct PiecewiseLinear {
    times: Vec<f64>,
    speeds: Vec<f64>,
    /// Revolutions completed at each knot (relative to the first knot).
    turns: Vec<f64>,
}

/// Why a list of profile points is not a profile.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    #[error("line {line}: {message}")]
    Line { line: usize, message: String },
    #[error("{0}")]
    Invalid(String),
}

impl PiecewiseLinear {
    /// Builds the profile; times must be finite and strictly increasing, speeds finite.
    pub fn new(points: &[(f64, f64)]) -> Result<Self, ProfileError> {
        if points.is_empty() {
            return Err(ProfileError::Invalid(
                "a speed profile needs at least one (time_s, speed_hz) point".into(),
            ));
        }
        let mut turns = Vec::with_capacity(points.len());
        let mut acc = 0.0;
        for (k, &(t, f)) in points.iter().enumerate() {
            if !t.is_finite() || !f.is_finite() {
                return Err(ProfileError::Invalid(format!(
                    "point {}: time {t} s, speed {f} Hz: both must be finite numbers",
                    k + 1
                )));
            }
            if k > 0 {
                let (t0, f0) = points[k - 1];
                if t <= t0 {
                    return Err(ProfileError::Invalid(format!(
                        "point {}: time {t} s is not after the previous {t0} s (times must increase)",
                        k + 1
                    )));
                }
                acc += 0.5 * (f0 + f) * (t - t0);
            }
            turns.push(acc);
        }
        Ok(Self {
            times: points.iter().map(|p| p.0).collect(),
            speeds: points.iter().map(|p| p.1).collect(),
            turns,
        })
    }

    /// Parses a CSV with the header `time_s,speed_hz` (blank lines and `#` comments allowed).
    /// Errors name the line; the caller adds the file name.
    pub fn from_csv_str(text: &str) -> Result<Self, ProfileError> {
        let mut points = Vec::new();
        let mut header_seen = false;
        for (idx, raw) in text.lines().enumerate() {
            let line = idx + 1;
            let l = raw.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            let cols: Vec<&str> = l.split(',').map(str::trim).collect();
            if !header_seen {
                if cols != ["time_s", "speed_hz"] {
                    return Err(ProfileError::Line {
                        line,
                        message: format!("header `{l}`: expected `time_s,speed_hz`"),
                    });
                }
                header_seen = true;
                continue;
            }
            if cols.len() != 2 {
                return Err(ProfileError::Line {
                    line,
                    message: format!("expected 2 columns (time_s,speed_hz), found {}", cols.len()),
                });
            }
            let num = |col: usize, name: &str| -> Result<f64, ProfileError> {
                cols[col]
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| ProfileError::Line {
                        line,
                        message: format!(
                            "column {} ({name}): `{}` is not a finite number",
                            col + 1,
                            cols[col]
                        ),
                    })
            };
            points.push((num(0, "time_s")?, num(1, "speed_hz")?));
        }
        if !header_seen {
            return Err(ProfileError::Invalid(
                "empty profile: expected the header `time_s,speed_hz` and at least one row".into(),
            ));
        }
        Self::new(&points).map_err(|e| match e {
            ProfileError::Invalid(m) => {
                ProfileError::Invalid(format!("{m} (rows count from 1 after the header)"))
            }
            other => other,
        })
    }

    /// The knots `(time_s, speed_hz)`.
    pub fn points(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.times.iter().copied().zip(self.speeds.iter().copied())
    }

    fn segment(&self, t: f64) -> usize {
        // Index k of the knot at or before t (clamped to the first knot).
        self.times.partition_point(|&tk| tk <= t).saturating_sub(1)
    }

    /// Speed at `t` [Hz].
    pub fn speed_hz(&self, t: f64) -> f64 {
        let n = self.times.len();
        if t <= self.times[0] {
            return self.speeds[0];
        }
        if t >= self.times[n - 1] {
            return self.speeds[n - 1];
        }
        let k = self.segment(t);
        let (t0, t1) = (self.times[k], self.times[k + 1]);
        let (f0, f1) = (self.speeds[k], self.speeds[k + 1]);
        f0 + (f1 - f0) * (t - t0) / (t1 - t0)
    }

    /// Revolutions from time 0 to `t`.
    pub fn turns(&self, t: f64) -> f64 {
        self.turns_from_first_knot(t) - self.turns_from_first_knot(0.0)
    }

    fn turns_from_first_knot(&self, t: f64) -> f64 {
        let n = self.times.len();
        if t <= self.times[0] {
            return self.speeds[0] * (t - self.times[0]);
        }
        if t >= self.times[n - 1] {
            return self.turns[n - 1] + self.speeds[n - 1] * (t - self.times[n - 1]);
        }
        let k = self.segment(t);
        let (t0, t1) = (self.times[k], self.times[k + 1]);
        let (f0, f1) = (self.speeds[k], self.speeds[k + 1]);
        let tau = t - t0;
        self.turns[k] + f0 * tau + 0.5 * (f1 - f0) * tau * tau / (t1 - t0)
    }

    /// Mean speed over the knots' span [Hz] (the only speed for a single point).
    fn mean_hz(&self) -> f64 {
        let n = self.times.len();
        if n == 1 {
            self.speeds[0]
        } else {
            self.turns[n - 1] / (self.times[n - 1] - self.times[0])
        }
    }
}

/// The input shaft's motion.
#[derive(Debug, Clone, PartialEq)]
pub enum MotionProfile {
    /// Constant speed [Hz].
    Constant { speed_hz: f64 },
    /// Piecewise-linear speed in time.
    Piecewise(PiecewiseLinear),
    /// A speed shape over one period, in `(phase ∈ [0,1], speed_hz)` points, repeated
    /// `patterns_per_rev` times per revolution of the input shaft.
    Pattern {
        shape: PiecewiseLinear,
        patterns_per_rev: f64,
        /// Duration of one pattern [s] (derived: 1/(N·mean speed)).
        period_s: f64,
    },
    /// `f(t) = mean_hz + amplitude_hz·sin(2π·frequency_hz·t)`.
    Sine {
        mean_hz: f64,
        amplitude_hz: f64,
        frequency_hz: f64,
    },
    /// A robot joint's point-to-point moves with dwells ([`super::moves`]).
    Moves(MoveCycle),
}

impl MotionProfile {
    /// A linear ramp from `from_hz` to `to_hz`, starting at `start_s` and lasting
    /// `duration_s`; constant before and after.
    pub fn ramp(
        from_hz: f64,
        to_hz: f64,
        start_s: f64,
        duration_s: f64,
    ) -> Result<Self, ProfileError> {
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return Err(ProfileError::Invalid(format!(
                "ramp duration {duration_s} s: must be > 0"
            )));
        }
        Ok(Self::Piecewise(PiecewiseLinear::new(&[
            (start_s, from_hz),
            (start_s + duration_s, to_hz),
        ])?))
    }

    /// A pattern repeated `patterns_per_rev` times per revolution. The shape's phases
    /// must run from 0 to 1 and its mean speed must not be zero.
    pub fn pattern(shape: &[(f64, f64)], patterns_per_rev: f64) -> Result<Self, ProfileError> {
        if !(patterns_per_rev.is_finite() && patterns_per_rev > 0.0) {
            return Err(ProfileError::Invalid(format!(
                "patterns_per_rev = {patterns_per_rev}: must be > 0"
            )));
        }
        let shape = PiecewiseLinear::new(shape)?;
        let first = shape.times[0];
        let last = shape.times[shape.times.len() - 1];
        if first != 0.0 || last != 1.0 {
            return Err(ProfileError::Invalid(format!(
                "pattern phases run from {first} to {last}: they must run from 0 to 1"
            )));
        }
        let mean = shape.mean_hz();
        if !(mean.is_finite() && mean.abs() > 1e-12) {
            return Err(ProfileError::Invalid(
                "pattern mean speed is 0: the pattern would never advance 1/N revolution".into(),
            ));
        }
        let period_s = 1.0 / (patterns_per_rev * mean.abs());
        Ok(Self::Pattern {
            shape,
            patterns_per_rev,
            period_s,
        })
    }

    /// Table 3's elementary pattern (model-spec §7): ramp 1→5 Hz, hold 5 Hz, ramp back,
    /// hold 1 Hz, each a quarter of the period, 5 patterns per revolution (T = 66.67 ms).
    pub fn table3() -> Self {
        Self::pattern(
            &[(0.0, 1.0), (0.25, 5.0), (0.5, 5.0), (0.75, 1.0), (1.0, 1.0)],
            5.0,
        )
        .expect("the built-in pattern is valid")
    }

    /// Speed at `t` [Hz].
    pub fn speed_hz(&self, t: f64) -> f64 {
        match self {
            Self::Constant { speed_hz } => *speed_hz,
            Self::Piecewise(p) => p.speed_hz(t),
            Self::Pattern {
                shape, period_s, ..
            } => {
                let phase = (t / period_s).rem_euclid(1.0);
                shape.speed_hz(phase)
            }
            Self::Sine {
                mean_hz,
                amplitude_hz,
                frequency_hz,
            } => mean_hz + amplitude_hz * (TAU * frequency_hz * t).sin(),
            Self::Moves(m) => m.speed_hz(t),
        }
    }

    /// Revolutions of the input shaft from time 0 to `t` (exact integral of the speed).
    pub fn turns(&self, t: f64) -> f64 {
        match self {
            Self::Constant { speed_hz } => speed_hz * t,
            Self::Piecewise(p) => p.turns(t),
            Self::Pattern {
                shape,
                patterns_per_rev,
                period_s,
            } => {
                let x = t / period_s;
                let whole = x.floor();
                let frac = x - whole;
                let per = shape.mean_hz().signum() / patterns_per_rev;
                // Within a period, turns = T·∫₀^φ f(φ') dφ'.
                whole * per + period_s * shape.turns(frac)
            }
            Self::Sine {
                mean_hz,
                amplitude_hz,
                frequency_hz,
            } => {
                if *frequency_hz == 0.0 {
                    return mean_hz * t;
                }
                let w = TAU * frequency_hz;
                mean_hz * t + amplitude_hz * (1.0 - (w * t).cos()) / w
            }
            Self::Moves(m) => m.turns(t),
        }
    }

    /// `out[b] = turns((first + b)/fs_hz)`: the revolutions at consecutive sample times.
    pub fn fill_turns(&self, first: u64, fs_hz: f64, out: &mut [f64]) {
        self.fill_turns_at(first as i64, fs_hz, out);
    }

    /// [`MotionProfile::fill_turns`] from a sample index that may be negative (the time
    /// before t = 0, where the profile holds its first speed).
    pub fn fill_turns_at(&self, first: i64, fs_hz: f64, out: &mut [f64]) {
        match self {
            Self::Constant { speed_hz } => {
                for (b, o) in out.iter_mut().enumerate() {
                    *o = speed_hz * ((first + b as i64) as f64 / fs_hz);
                }
            }
            _ => {
                for (b, o) in out.iter_mut().enumerate() {
                    *o = self.turns((first + b as i64) as f64 / fs_hz);
                }
            }
        }
    }

    /// Shaft angle θ(t) = 2π·turns(t) [rad].
    pub fn angle_rad(&self, t: f64) -> f64 {
        TAU * self.turns(t)
    }

    /// The largest |speed| the profile reaches [Hz] (for sampling checks).
    pub fn max_abs_speed_hz(&self) -> f64 {
        match self {
            Self::Constant { speed_hz } => speed_hz.abs(),
            Self::Piecewise(p) => p.speeds.iter().fold(0.0, |m, f| m.max(f.abs())),
            Self::Pattern { shape, .. } => shape.speeds.iter().fold(0.0, |m, f| m.max(f.abs())),
            Self::Sine {
                mean_hz,
                amplitude_hz,
                ..
            } => mean_hz.abs() + amplitude_hz.abs(),
            Self::Moves(m) => m.peak_hz(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Trapezoidal reference integral of the speed, fine steps.
    fn numeric_turns(p: &MotionProfile, t: f64) -> f64 {
        let n = 200_000;
        let dt = t / n as f64;
        (0..n)
            .map(|k| 0.5 * (p.speed_hz(k as f64 * dt) + p.speed_hz((k + 1) as f64 * dt)) * dt)
            .sum()
    }

    #[test]
    fn constant_and_ramp_integrate_exactly() {
        let c = MotionProfile::Constant { speed_hz: 4.0 };
        assert_eq!(c.turns(20.0), 80.0);
        let r = MotionProfile::ramp(1.0, 3.0, 0.5, 2.0).unwrap();
        // 0.5 s at 1 Hz, 2 s averaging 2 Hz, then 0.5 s at 3 Hz.
        assert!((r.turns(3.0) - (0.5 + 4.0 + 1.5)).abs() < 1e-12);
        assert!((r.speed_hz(1.5) - 2.0).abs() < 1e-12);
        assert!((r.turns(1.7) - numeric_turns(&r, 1.7)).abs() < 1e-8);
    }

    #[test]
    fn reversal_decreases_the_angle() {
        let p = MotionProfile::Piecewise(
            PiecewiseLinear::new(&[(0.0, 2.0), (1.0, -2.0), (2.0, -2.0)]).unwrap(),
        );
        assert!(p.turns(0.5) > p.turns(0.25));
        assert!((p.turns(1.0)).abs() < 1e-12);
        assert!((p.turns(2.0) + 2.0).abs() < 1e-12);
    }

    #[test]
    fn table3_pattern_advances_72_degrees_per_period() {
        let p = MotionProfile::table3();
        let MotionProfile::Pattern { period_s, .. } = p else {
            unreachable!()
        };
        assert!((period_s - 1.0 / 15.0).abs() < 1e-15);
        for k in 1..=10 {
            let t = k as f64 * period_s;
            assert!((p.angle_rad(t).to_degrees() - 72.0 * k as f64).abs() < 1e-9);
        }
        assert!((p.turns(0.123) - numeric_turns(&p, 0.123)).abs() < 1e-8);
        assert!((p.speed_hz(period_s * 0.375) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn sine_integrates_exactly() {
        let p = MotionProfile::Sine {
            mean_hz: 4.0,
            amplitude_hz: 0.5,
            frequency_hz: 0.7,
        };
        assert!((p.turns(3.3) - numeric_turns(&p, 3.3)).abs() < 1e-8);
    }

    #[test]
    fn csv_profile() {
        let p = PiecewiseLinear::from_csv_str("# ramp\ntime_s,speed_hz\n0,1\n2,3\n").unwrap();
        assert!((p.turns(2.0) - 4.0).abs() < 1e-12);
        let e = PiecewiseLinear::from_csv_str("time_s,speed_hz\n0,1\n2,x\n").unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
        let e = PiecewiseLinear::from_csv_str("t,f\n0,1\n").unwrap_err();
        assert!(e.to_string().contains("time_s,speed_hz"), "{e}");
        let e = PiecewiseLinear::from_csv_str("time_s,speed_hz\n1,1\n0,2\n").unwrap_err();
        assert!(e.to_string().contains("increase"), "{e}");
    }
}
