//! Encoder angle: radians or counts, wrapped or unwrapped, any resolution →
//! one continuous (unwrapped) angle in radians.
//!
//! Unwrapping assumes the shaft turns less than half a wrap period between two
//! samples (a wrap of 2π at 20 kHz allows up to 10 000 rev/s). Counts are scaled by
//! 2π/counts-per-revolution; a counter that wraps (e.g. a 16-bit register, or one
//! that resets every revolution) is unwrapped with its modulus.

use std::f64::consts::TAU;

use super::{DspError, out_of_range};

/// How the encoder stream encodes the angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AngleUnit {
    /// Radians, wrapped to any 2π interval or already unwrapped.
    Radians,
    /// Encoder counts: `per_rev` counts per revolution; the counter wraps every
    /// `modulus` counts (use `per_rev` for a counter that resets each turn; a huge
    /// value for one that never wraps).
    Counts { per_rev: f64, modulus: f64 },
}

impl AngleUnit {
    /// Validates the unit.
    pub fn validate(self) -> Result<Self, DspError> {
        if let AngleUnit::Counts { per_rev, modulus } = self {
            if !(per_rev.is_finite() && per_rev >= 1.0) {
                return Err(out_of_range(
                    "counts per revolution",
                    per_rev,
                    "must be a finite number ≥ 1",
                ));
            }
            if !(modulus.is_finite() && modulus >= 2.0) {
                return Err(out_of_range(
                    "counter modulus",
                    modulus,
                    "must be a finite number ≥ 2",
                ));
            }
        }
        Ok(self)
    }

    /// (scale to radians, wrap period in radians).
    fn scale_and_period(self) -> (f64, f64) {
        match self {
            AngleUnit::Radians => (1.0, TAU),
            AngleUnit::Counts { per_rev, modulus } => {
                let s = TAU / per_rev;
                (s, modulus * s)
            }
        }
    }
}

/// Streaming unwrapper: raw encoder values → continuous angle [rad].
#[derive(Debug, Clone)]
pub struct AngleUnwrapper {
    scale: f64,
    period: f64,
    prev_raw: f64,
    offset: f64,
    started: bool,
}

impl AngleUnwrapper {
    pub fn new(unit: AngleUnit) -> Result<Self, DspError> {
        let (scale, period) = unit.validate()?.scale_and_period();
        Ok(Self {
            scale,
            period,
            prev_raw: 0.0,
            offset: 0.0,
            started: false,
        })
    }

    /// An unwrapper of angles in radians (wrapped at 2π or already continuous).
    pub fn radians() -> Self {
        Self {
            scale: 1.0,
            period: TAU,
            prev_raw: 0.0,
            offset: 0.0,
            started: false,
        }
    }

    /// Forgets the history (after a gap the next value starts a new unwrap).
    pub fn reset(&mut self) {
        self.started = false;
        self.offset = 0.0;
    }

    /// The continuous angle [rad] of the next raw value.
    #[inline]
    pub fn next(&mut self, raw: f64) -> f64 {
        let r = raw * self.scale;
        if self.started {
            let d = r - self.prev_raw;
            if d.abs() > 0.5 * self.period {
                self.offset -= self.period * (d / self.period).round();
            }
        } else {
            self.started = true;
        }
        self.prev_raw = r;
        r + self.offset
    }
}

/// Unwraps a whole record (the batch form of [`AngleUnwrapper`]).
pub fn unwrap_all(raw: &[f64], unit: AngleUnit) -> Result<Vec<f64>, DspError> {
    let mut u = AngleUnwrapper::new(unit)?;
    Ok(raw.iter().map(|&r| u.next(r)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwraps_radians_and_counts() {
        let truth: Vec<f64> = (0..2000).map(|k| 0.01 * k as f64).collect();
        let wrapped: Vec<f64> = truth.iter().map(|t| t.rem_euclid(TAU) - 3.0).collect();
        let u = unwrap_all(&wrapped, AngleUnit::Radians).unwrap();
        for (a, b) in u.iter().zip(&truth) {
            assert!((a - (b - 3.0)).abs() < 1e-9);
        }
        // 16-bit counter, 1000 counts per revolution, running backwards.
        let counts: Vec<f64> = (0..5000)
            .map(|k| ((-(k as i64) * 37).rem_euclid(65536)) as f64)
            .collect();
        let u = unwrap_all(
            &counts,
            AngleUnit::Counts {
                per_rev: 1000.0,
                modulus: 65536.0,
            },
        )
        .unwrap();
        let last = u[4999] - u[0];
        assert!((last - (-4999.0 * 37.0 * TAU / 1000.0)).abs() < 1e-9);
    }

    #[test]
    fn rejects_bad_units() {
        assert!(
            AngleUnit::Counts {
                per_rev: 0.0,
                modulus: 10.0
            }
            .validate()
            .is_err()
        );
    }
}
