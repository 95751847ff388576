//! The torques of a drive under a constant output load, with friction that may rise
//! (paper §3.3; docs/loads-and-efficiency.md "Efficiency monitoring").
//!
//! A drive that delivers the load `T_out` on its output flange needs, at crank angle φ,
//! the input torque `T_in(φ) = T_out / (i·η_i(φ))` (Eq. 34: η_i is the instantaneous
//! efficiency). Worn parts or a degraded lubricant raise the friction coefficients;
//! every loss of Eq. 33 is linear in its coefficient, so with all of them scaled by `s`
//! the efficiency is `η_i(φ, s) = 1 − s·L(φ)`, L the total loss fraction with the
//! drive's own coefficients. [`TorqueModel`] tabulates L(φ) once (0.5° grid, linear in
//! between) and writes, per sample, the input torque at the sample's shaft angle
//! (the crank turns with the input shaft) and friction scale, with seeded Gaussian noise
//! of a relative σ.
//!
//! The friction scale over time: 1 before `onset_s`, then a linear ramp to `scale`
//! over `ramp_s` (a step when `ramp_s` = 0).
//!
//! The load defaults to what the healthy drive delivers at the nominal input torque,
//! `T_out = η_o·i·M_in`, so a healthy drive's input torque averages M_in. The vibration
//! model is not changed by the friction (its weights stay those of the nominal torque).
//!
//! Units: N·m, s, rad of the input shaft.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;
use std::f64::consts::TAU;

use super::simulator::InvalidValue;
use crate::drive::DriveGeometry;
use crate::drive::efficiency::instantaneous_efficiency;
use crate::drive::loads::LoadForm;

/// Crank angles of the loss table (0.5°).
const TABLE_STEPS: usize = 720;

/// Rising friction and the torque streams, as a scenario's `[friction]` table gives them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionSpec {
    /// Factor on every friction coefficient after the ramp (1: healthy).
    pub scale: f64,
    /// When the rise starts [s].
    pub onset_s: f64,
    /// How long it takes [s] (0: a step).
    pub ramp_s: f64,
    /// The output load [N·m]; `None`: `η_o·i·M_in` of the healthy drive.
    pub output_torque_nm: Option<f64>,
    /// Relative σ of the Gaussian noise on the input torque (0.01 = 1 %).
    pub noise: f64,
    pub seed: u64,
}

impl Default for FrictionSpec {
    /// Healthy: scale 1, 0.5 % noise, seed 1.
    fn default() -> Self {
        Self {
            scale: 1.0,
            onset_s: 0.0,
            ramp_s: 0.0,
            output_torque_nm: None,
            noise: 0.005,
            seed: 1,
        }
    }
}

/// The `[friction]` table of a scenario as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFriction {
    pub scale: Option<f64>,
    pub onset_s: Option<f64>,
    pub ramp_s: Option<f64>,
    pub output_torque_nm: Option<f64>,
    pub noise: Option<f64>,
    pub seed: Option<i64>,
}

impl RawFriction {
    /// Fills the defaults and checks every key (named `friction.<key>`).
    pub fn resolve(self) -> Result<FrictionSpec, InvalidValue> {
        let d = FrictionSpec::default();
        let seed = match self.seed {
            Some(s) if s < 0 => return Err(invalid("friction.seed", s as f64, "0 to 2^63−1")),
            Some(s) => s as u64,
            None => d.seed,
        };
        let spec = FrictionSpec {
            scale: self.scale.unwrap_or(d.scale),
            onset_s: self.onset_s.unwrap_or(d.onset_s),
            ramp_s: self.ramp_s.unwrap_or(d.ramp_s),
            output_torque_nm: self.output_torque_nm,
            noise: self.noise.unwrap_or(d.noise),
            seed,
        };
        spec.validate()?;
        Ok(spec)
    }
}

fn invalid(key: &'static str, value: f64, allowed: &str) -> InvalidValue {
    InvalidValue {
        key,
        value: format!("{value:?}"),
        allowed: format!("allowed: {allowed}"),
    }
}

impl FrictionSpec {
    /// Checks every value against its allowed range.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if !(self.scale.is_finite() && (0.0..=5.0).contains(&self.scale)) {
            return Err(invalid(
                "friction.scale",
                self.scale,
                "0 to 5 (a factor on every friction coefficient; 1 is healthy)",
            ));
        }
        if !(self.onset_s.is_finite() && self.onset_s >= 0.0) {
            return Err(invalid("friction.onset_s", self.onset_s, "a time ≥ 0 s"));
        }
        if !(self.ramp_s.is_finite() && self.ramp_s >= 0.0) {
            return Err(invalid("friction.ramp_s", self.ramp_s, "a duration ≥ 0 s"));
        }
        if let Some(t) = self.output_torque_nm
            && !(t.is_finite() && t > 0.0 && t <= 1e7)
        {
            return Err(invalid(
                "friction.output_torque_nm",
                t,
                "a load above 0, up to 1e7 N·m",
            ));
        }
        if !(self.noise.is_finite() && (0.0..=0.5).contains(&self.noise)) {
            return Err(invalid(
                "friction.noise",
                self.noise,
                "a relative σ from 0 to 0.5",
            ));
        }
        Ok(())
    }

    /// The friction scale at time `t_s`.
    pub fn scale_at(&self, t_s: f64) -> f64 {
        if t_s < self.onset_s {
            1.0
        } else if self.ramp_s > 0.0 && t_s < self.onset_s + self.ramp_s {
            1.0 + (self.scale - 1.0) * (t_s - self.onset_s) / self.ramp_s
        } else {
            self.scale
        }
    }
}

/// The input torque of a drive under a constant output load, sample by sample.
#[derive(Debug, Clone)]
pub struct TorqueModel {
    spec: FrictionSpec,
    fs_hz: f64,
    ratio: f64,
    output_nm: f64,
    /// L(φ) at φ = 2π·k/TABLE_STEPS, with the drive's own coefficients.
    losses: Vec<f64>,
    /// The mean of `losses`: 1 − η_o.
    mean_loss: f64,
    rng: ChaCha8Rng,
    next: u64,
}

impl TorqueModel {
    /// The model of `drive` at sample rate `fs_hz`, its load from `spec` or from the
    /// nominal input torque `input_nm`.
    pub fn new(
        drive: &DriveGeometry,
        spec: FrictionSpec,
        input_nm: f64,
        fs_hz: f64,
    ) -> Result<Self, InvalidValue> {
        spec.validate()?;
        let losses: Vec<f64> = (0..TABLE_STEPS)
            .map(|k| {
                let phi = TAU * k as f64 / TABLE_STEPS as f64;
                1.0 - instantaneous_efficiency(drive, &drive.efficiency, LoadForm::Corrected, phi)
                    .eta
            })
            .collect();
        let mean_loss = losses.iter().sum::<f64>() / TABLE_STEPS as f64;
        // Scaled losses must leave a positive efficiency everywhere.
        let worst = losses.iter().fold(0.0f64, |a, &b| a.max(b));
        if spec.scale * worst >= 0.95 {
            return Err(invalid(
                "friction.scale",
                spec.scale,
                &format!(
                    "below {:.3} for this drive (its losses would reach 95 % of the input)",
                    0.95 / worst
                ),
            ));
        }
        let ratio = drive.reduction_ratio();
        let output_nm = spec
            .output_torque_nm
            .unwrap_or((1.0 - mean_loss) * ratio * input_nm.abs());
        Ok(Self {
            spec,
            fs_hz,
            ratio,
            output_nm,
            losses,
            mean_loss,
            rng: ChaCha8Rng::seed_from_u64(spec.seed),
            next: 0,
        })
    }

    /// The output load [N·m].
    pub fn output_torque_nm(&self) -> f64 {
        self.output_nm
    }

    /// The model's overall efficiency at time `t_s` (Eq. 35 at the friction of that time).
    pub fn efficiency_at(&self, t_s: f64) -> f64 {
        1.0 - self.spec.scale_at(t_s) * self.mean_loss
    }

    pub fn spec(&self) -> &FrictionSpec {
        &self.spec
    }

    /// The loss fraction at crank angle `phi_rad`, with the drive's own coefficients.
    fn loss(&self, phi_rad: f64) -> f64 {
        let u = phi_rad.rem_euclid(TAU) / TAU * TABLE_STEPS as f64;
        let k = (u.floor() as usize).min(TABLE_STEPS - 1);
        let f = u - k as f64;
        let next = self.losses[(k + 1) % TABLE_STEPS];
        self.losses[k] + f * (next - self.losses[k])
    }

    /// The input torque [N·m] of the next samples, at the shaft angles `angle_rad` (one
    /// per sample, continuing the previous call's samples).
    pub fn fill(&mut self, angle_rad: &[f64], out: &mut Vec<f64>) {
        out.clear();
        for &a in angle_rad {
            let t = self.next as f64 / self.fs_hz;
            self.next += 1;
            let eta = 1.0 - self.spec.scale_at(t) * self.loss(a);
            let clean = self.output_nm / (self.ratio * eta);
            let n: f64 = if self.spec.noise > 0.0 {
                StandardNormal.sample(&mut self.rng)
            } else {
                0.0
            };
            out.push(clean * (1.0 + self.spec.noise * n));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn near(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (±{tol})");
    }

    fn angles(n: usize, fs: f64, speed: f64) -> Vec<f64> {
        (0..n).map(|k| TAU * speed * k as f64 / fs).collect()
    }

    /// Healthy: the mean input torque over whole revolutions is M_in, and
    /// T_out/(i·mean T_in) is η_o = 0.8748 (to the 0.5° table's 1e-4).
    #[test]
    fn a_healthy_drive_needs_the_nominal_torque() {
        let g = DriveGeometry::fca25g29();
        let spec = FrictionSpec {
            noise: 0.0,
            ..FrictionSpec::default()
        };
        let mut m = TorqueModel::new(&g, spec, 9.0, 1000.0).expect("valid");
        near(m.efficiency_at(0.0), 0.8748, 2e-4);
        near(m.output_torque_nm(), 0.8748 * 29.0 * 9.0, 0.02);
        let mut t = Vec::new();
        m.fill(&angles(4000, 1000.0, 2.0), &mut t);
        let mean = t.iter().sum::<f64>() / t.len() as f64;
        near(mean, 9.0, 1e-4);
        // The ripple follows 1/η_i: 0.8736–0.8769 → about ±0.2 %.
        let (lo, hi) = t
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(hi / lo > 1.002 && hi / lo < 1.006, "{lo} {hi}");
    }

    /// Doubled friction: η = 1 − 2·(1 − η_o) = 0.7496; the input torque rises to
    /// T_out/(i·η).
    #[test]
    fn doubled_friction_raises_the_input_torque() {
        let g = DriveGeometry::fca25g29();
        let spec = FrictionSpec {
            scale: 2.0,
            onset_s: 1.0,
            ramp_s: 2.0,
            noise: 0.0,
            ..FrictionSpec::default()
        };
        let mut m = TorqueModel::new(&g, spec, 9.0, 1000.0).expect("valid");
        near(m.spec().scale_at(0.5), 1.0, 0.0);
        near(m.spec().scale_at(2.0), 1.5, 1e-12);
        near(m.spec().scale_at(9.0), 2.0, 0.0);
        near(m.efficiency_at(9.0), 1.0 - 2.0 * (1.0 - 0.8748), 4e-4);
        let mut t = Vec::new();
        m.fill(&angles(5000, 1000.0, 2.0), &mut t);
        let late = &t[3000..5000];
        let mean = late.iter().sum::<f64>() / late.len() as f64;
        near(
            m.output_torque_nm() / (29.0 * mean),
            m.efficiency_at(9.0),
            1e-4,
        );
    }

    #[test]
    fn bad_values_name_their_key() {
        let g = DriveGeometry::fca25g29();
        let bad = |s: FrictionSpec| TorqueModel::new(&g, s, 9.0, 1000.0).expect_err("bad").key;
        let d = FrictionSpec::default();
        assert_eq!(bad(FrictionSpec { scale: -1.0, ..d }), "friction.scale");
        assert_eq!(bad(FrictionSpec { scale: 5.5, ..d }), "friction.scale");
        assert_eq!(bad(FrictionSpec { noise: 0.6, ..d }), "friction.noise");
        assert_eq!(
            bad(FrictionSpec {
                ramp_s: f64::NAN,
                ..d
            }),
            "friction.ramp_s"
        );
        assert_eq!(
            bad(FrictionSpec {
                output_torque_nm: Some(0.0),
                ..d
            }),
            "friction.output_torque_nm"
        );
        let raw: RawFriction = toml::from_str("scale = 2.0\nseed = -1").expect("parses");
        assert_eq!(raw.resolve().expect_err("bad").key, "friction.seed");
        assert!(toml::from_str::<RawFriction>("scal = 2.0").is_err());
    }
}
