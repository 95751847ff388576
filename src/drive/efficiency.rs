//! Mechanical efficiency from the internal loads (paper §3.3, Eq. 33–35, after
//! Malhotra and Parameswaran; model-spec §5).
//!
//! Five friction losses are charged against the input work, each as a force times a
//! friction coefficient times the rotation of the element involved:
//!
//! | loss | where | Eq. 33, per output rotation dθ |
//! |---|---|---|
//! | W1 | eccentric (disc) bearings, rolling | `f_r1·γ1·Σ_l R_l·ψ1` |
//! | W2 | output rollers on the disc eyelets, rolling | `f_r2·Σ_l Σ_j Q_lj·ψ2` |
//! | W3 | housing pins on the disc lobes, rolling | `f_r3·Σ_l Σ_i P_li·ψ3,li` |
//! | W4 | output-roller sleeves on their pins, sliding | `f_s1·γ4·Σ_j Q_j·ψ4` |
//! | W5 | housing pins in their grooves, sliding | `f_s2·γ5·Σ_i P_i·ψ5,i` |
//!
//! # Conventions
//!
//! * dθ is the rotation of the output flange; the input turns i·dθ, so the input work
//!   over dθ is `i·M_in·dθ` (the paper's `M_in·τ⁻¹·dθ`, model-spec §8.1).
//! * Instantaneous efficiency (Eq. 34): `η_i(φ) = 1 − Σ_u (dW_u/dθ) / (i·M_in)`.
//! * Overall efficiency (Eq. 35): per input revolution,
//!   `W_u = (1/i)·∫_0^{2π} (dW_u/dθ) dφ` and `η_o = 1 − Σ_u W_u / (2π·M_in)`. The
//!   paper's integral "over 2πτ" is over 2π/i of output rotation.
//! * Losses ([`Losses`]) are fractions of the input work (0.0472 = 4.72 %).
//! * Every force is linear in M_in, so η depends neither on torque nor on speed (the
//!   coefficients are constants): wear or lubricant ageing can only show through the
//!   coefficients, chiefly the sliding ones f_s1, f_s2.
//!
//! # Coefficients ([`EfficiencyParams`], the drive file's `[efficiency]` table)
//!
//! The paper gives none of the values (and Malhotra's could not be found). The
//! defaults are general tribology figures, model-spec §5:
//!
//! | key | meaning | default | plausible |
//! |---|---|---|---|
//! | `f_r1_m`, `f_r2_m`, `f_r3_m` | rolling-friction lever arms [m] | 5e-6 | 5e-6–1.3e-5 (hardened steel) |
//! | `f_s1`, `f_s2` | sliding-friction coefficients | 0.01 | 0.005–0.05 (lubricated) |
//! | `gamma1` | eccentric-bearing pitch diameter / its roller diameter | 6 | 4–10 |
//! | `gamma4_m` | sliding radius of the roller sleeve on its pin [m] | the drive's `roller_radius_m` (5e-3) | a few mm |
//! | `gamma5_m` | sliding radius of the housing pin in its groove [m] | the drive's `pin_radius_m` (2.5e-3) | a few mm |
//! | `psi` | ψ1, ψ2, ψ4: `"paper"` or `"kinematic"` ([`PsiChoice`]) | `"paper"` | |
//!
//! # Where this departs from, or completes, the paper (model-spec §5, §8.14)
//!
//! * The paper calls γ4, γ5 ratios but they multiply a force into a work: they must be
//!   lengths (the roller and pin radii).
//! * ψ1 = ψ2 = ψ4 = τ⁻¹ = i is the paper's value and the default ([`PsiChoice::Paper`]),
//!   because model-spec §5's reference numbers use it. The kinematic values
//!   ([`PsiChoice::Kinematic`]) are ψ1 = i + 1 (the eccentric bearing turns with the
//!   crank relative to the disc) and ψ2 = ψ4 = (e/r_r)·(i + 1) (a roller rolling
//!   inside an eyelet that orbits it at radius e).
//! * ψ3 = ψ5 are not given. Here, pure rolling of each loaded pin on the disc, which
//!   turns about the pole C1: ψ = (|pin − C1| − r_p)/r_p, per pin and per disc, with
//!   C1 at its true distance r_C = e·Z_HP/d from O in both load forms (this is
//!   kinematics, not Eq. 29). Its load-weighted mean is 18.41 for Table 1.
//! * dW4 and dW5 use per-element totals over the discs. For W5 the spin ψ5 belongs to
//!   a contact, so the sum runs over (disc, pin) contacts; on the FCA 25 no pin is
//!   loaded by two discs at once, so this is the same thing.
//! * The loads come from [`super::loads`] in the chosen [`LoadForm`]; with the default
//!   (corrected) loads and coefficients, η_o = 0.8748.
//!
//! The integral over φ uses the midpoint rule on `steps` crank angles. The integrand
//! jumps where pins enter or leave the loaded zone, so the error falls as 1/steps;
//! with [`DEFAULT_STEPS`] (0.1°) η_o is converged to 1e-7. The instantaneous extremes
//! sit at those jumps, so they are the extremes *on the grid*: 4× more steps move
//! them by about 2e-5.

use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;
use std::fmt;
use std::str::FromStr;

use super::DriveGeometry;
use super::loads::{LoadForm, drive_loads, eccentricity_angle_rad};

/// Crank angles per revolution for [`efficiency`] in the CLI and the daemon (0.1°).
pub const DEFAULT_STEPS: usize = 3600;

/// Which rotation ratios ψ1, ψ2, ψ4 to use (Eq. 33).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PsiChoice {
    /// The paper's ψ1 = ψ2 = ψ4 = i (model-spec §5 default).
    #[default]
    Paper,
    /// Kinematic: ψ1 = i + 1, ψ2 = ψ4 = (e/r_r)·(i + 1).
    Kinematic,
}

impl PsiChoice {
    /// The name used in drive files, on the command line and in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            PsiChoice::Paper => "paper",
            PsiChoice::Kinematic => "kinematic",
        }
    }
}

impl fmt::Display for PsiChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for PsiChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(PsiChoice::Paper),
            "kinematic" => Ok(PsiChoice::Kinematic),
            other => Err(format!(
                "unknown ψ choice `{other}` (allowed: paper, kinematic)"
            )),
        }
    }
}

/// The friction coefficients of Eq. 33 (see the module table for ranges).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EfficiencyParams {
    /// Rolling lever arm of the eccentric bearings, f_r1 [m].
    pub f_r1_m: f64,
    /// Rolling lever arm of the rollers in the eyelets, f_r2 [m].
    pub f_r2_m: f64,
    /// Rolling lever arm of the pins on the lobes, f_r3 [m].
    pub f_r3_m: f64,
    /// Sliding coefficient of the roller sleeves on their pins, f_s1.
    pub f_s1: f64,
    /// Sliding coefficient of the housing pins in their grooves, f_s2.
    pub f_s2: f64,
    /// Eccentric bearing: pitch diameter / roller diameter, γ1.
    pub gamma1: f64,
    /// Sliding radius of the roller sleeves, γ4 [m].
    pub gamma4_m: f64,
    /// Sliding radius of the housing pins, γ5 [m].
    pub gamma5_m: f64,
    /// ψ1, ψ2, ψ4.
    pub psi: PsiChoice,
}

impl Default for EfficiencyParams {
    /// Model-spec §5 defaults (γ4, γ5 = the FCA 25 roller and pin radii).
    fn default() -> Self {
        Self {
            f_r1_m: 5e-6,
            f_r2_m: 5e-6,
            f_r3_m: 5e-6,
            f_s1: 0.01,
            f_s2: 0.01,
            gamma1: 6.0,
            gamma4_m: 5e-3,
            gamma5_m: 2.5e-3,
            psi: PsiChoice::Paper,
        }
    }
}

/// A coefficient outside its allowed range: `key` is its path in the drive file.
#[derive(Debug, Clone, PartialEq)]
pub struct InvalidCoefficient {
    pub key: &'static str,
    pub value: f64,
    pub allowed: &'static str,
}

impl EfficiencyParams {
    /// The defaults with γ4, γ5 taken from the drive's roller and pin radii.
    pub fn for_drive(g: &DriveGeometry) -> Self {
        Self {
            gamma4_m: g.roller_radius_m,
            gamma5_m: g.pin_radius_m,
            ..Self::default()
        }
    }

    /// The same coefficients with both sliding coefficients set to `f_s`.
    pub fn with_sliding(self, f_s: f64) -> Self {
        Self {
            f_s1: f_s,
            f_s2: f_s,
            ..self
        }
    }

    /// (ψ1, ψ2, ψ4) for this drive.
    pub fn psi_124(&self, g: &DriveGeometry) -> (f64, f64, f64) {
        let i = g.reduction_ratio();
        match self.psi {
            PsiChoice::Paper => (i, i, i),
            PsiChoice::Kinematic => {
                let roll = g.eccentricity_m / g.roller_radius_m * (i + 1.0);
                (i + 1.0, roll, roll)
            }
        }
    }

    /// Checks every coefficient against its hard limits.
    pub fn validate(&self) -> Result<(), InvalidCoefficient> {
        let checks: [(&'static str, f64, f64, f64, bool, &'static str); 8] = [
            ("efficiency.f_r1_m", self.f_r1_m, 0.0, 1e-3, true, ROLL),
            ("efficiency.f_r2_m", self.f_r2_m, 0.0, 1e-3, true, ROLL),
            ("efficiency.f_r3_m", self.f_r3_m, 0.0, 1e-3, true, ROLL),
            ("efficiency.f_s1", self.f_s1, 0.0, 1.0, true, SLIDE),
            ("efficiency.f_s2", self.f_s2, 0.0, 1.0, true, SLIDE),
            ("efficiency.gamma1", self.gamma1, 1.0, 100.0, false, GAMMA1),
            (
                "efficiency.gamma4_m",
                self.gamma4_m,
                0.0,
                0.1,
                false,
                RADIUS,
            ),
            (
                "efficiency.gamma5_m",
                self.gamma5_m,
                0.0,
                0.1,
                false,
                RADIUS,
            ),
        ];
        for (key, value, lo, hi, lo_closed, allowed) in checks {
            let above = if lo_closed { value >= lo } else { value > lo };
            if !(value.is_finite() && above && value <= hi) {
                return Err(InvalidCoefficient {
                    key,
                    value,
                    allowed,
                });
            }
        }
        Ok(())
    }
}

const ROLL: &str = "allowed: 0 to 1e-3 m (rolling lever arm; hardened steel 5e-6 to 1.3e-5 m)";
const SLIDE: &str = "allowed: 0 to 1 (sliding coefficient; lubricated steel 0.005 to 0.05)";
const GAMMA1: &str =
    "allowed: above 1, up to 100 (bearing pitch / roller diameter; typically 4 to 10)";
const RADIUS: &str = "allowed: above 0, up to 0.1 m (a sliding radius: the roller or pin radius)";

/// The `[efficiency]` table of a drive file as written; every key is optional.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawEfficiency {
    f_r1_m: Option<f64>,
    f_r2_m: Option<f64>,
    f_r3_m: Option<f64>,
    f_s1: Option<f64>,
    f_s2: Option<f64>,
    gamma1: Option<f64>,
    gamma4_m: Option<f64>,
    gamma5_m: Option<f64>,
    psi: Option<PsiChoice>,
}

impl RawEfficiency {
    /// Fills the missing keys with the defaults (γ4, γ5: the given radii).
    pub(crate) fn resolve(self, roller_radius_m: f64, pin_radius_m: f64) -> EfficiencyParams {
        let d = EfficiencyParams::default();
        EfficiencyParams {
            f_r1_m: self.f_r1_m.unwrap_or(d.f_r1_m),
            f_r2_m: self.f_r2_m.unwrap_or(d.f_r2_m),
            f_r3_m: self.f_r3_m.unwrap_or(d.f_r3_m),
            f_s1: self.f_s1.unwrap_or(d.f_s1),
            f_s2: self.f_s2.unwrap_or(d.f_s2),
            gamma1: self.gamma1.unwrap_or(d.gamma1),
            gamma4_m: self.gamma4_m.unwrap_or(roller_radius_m),
            gamma5_m: self.gamma5_m.unwrap_or(pin_radius_m),
            psi: self.psi.unwrap_or(d.psi),
        }
    }
}

/// The five losses W1…W5 as fractions of the input work.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Losses {
    /// Eccentric bearings (rolling).
    pub w1: f64,
    /// Rollers in the eyelets (rolling).
    pub w2: f64,
    /// Pins on the lobes (rolling).
    pub w3: f64,
    /// Roller sleeves on their pins (sliding).
    pub w4: f64,
    /// Housing pins in their grooves (sliding).
    pub w5: f64,
}

impl Losses {
    /// W1 + … + W5.
    pub fn total(&self) -> f64 {
        self.w1 + self.w2 + self.w3 + self.w4 + self.w5
    }

    /// The losses as an array [W1, …, W5].
    pub fn as_array(&self) -> [f64; 5] {
        [self.w1, self.w2, self.w3, self.w4, self.w5]
    }
}

/// Efficiency at one crank angle (Eq. 34).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InstantEfficiency {
    /// η_i = 1 − losses.total().
    pub eta: f64,
    /// dW_u / (i·M_in·dθ).
    pub losses: Losses,
}

/// Efficiency over one input revolution (Eq. 34–35).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Efficiency {
    /// η_o (Eq. 35).
    pub overall: f64,
    /// Smallest η_i over the revolution (on the integration grid).
    pub instantaneous_min: f64,
    /// Largest η_i over the revolution (on the integration grid).
    pub instantaneous_max: f64,
    /// W1…W5 over the revolution, as fractions of the input work 2π·M_in.
    pub losses: Losses,
}

/// Rotation of a housing pin per unit rotation of the disc when it rolls without
/// slip on the disc at angle `theta_rad` from the disc's eccentricity (ψ3 = ψ5):
/// `(|pin − C1| − r_p)/r_p`, with C1 at r_C from O.
pub fn pin_spin_ratio(g: &DriveGeometry, theta_rad: f64) -> f64 {
    let h = g.pin_circle_radius_m;
    let r_c = g.ring_pitch_radius_m();
    let dist = (h * h + r_c * r_c - 2.0 * h * r_c * theta_rad.cos())
        .max(0.0)
        .sqrt();
    (dist - g.pin_radius_m) / g.pin_radius_m
}

/// Instantaneous efficiency and loss split at crank angle `crank_rad` (Eq. 33–34).
pub fn instantaneous_efficiency(
    g: &DriveGeometry,
    p: &EfficiencyParams,
    form: LoadForm,
    crank_rad: f64,
) -> InstantEfficiency {
    // Every force is linear in the torque: work at 1 N·m.
    let loads = drive_loads(g, 1.0, crank_rad, form);
    let (psi1, psi2, psi4) = p.psi_124(g);
    let (mut r_sum, mut q_sum, mut p_psi) = (0.0, 0.0, 0.0);
    for d in &loads {
        r_sum += d.crank.force_n;
        q_sum += d.roller_force_sum_n();
        let ecc = eccentricity_angle_rad(g, crank_rad, d.disc);
        for pin in d.pins.iter().filter(|pin| pin.force_n > 0.0) {
            p_psi += pin.force_n * pin_spin_ratio(g, pin.angle_rad - ecc);
        }
    }
    // Input work per unit output rotation: i·M_in.
    let input = g.reduction_ratio();
    let losses = Losses {
        w1: p.f_r1_m * p.gamma1 * r_sum * psi1 / input,
        w2: p.f_r2_m * q_sum * psi2 / input,
        w3: p.f_r3_m * p_psi / input,
        // Σ_j of the per-roller totals over discs = Σ_l Σ_j Q_lj.
        w4: p.f_s1 * p.gamma4_m * q_sum * psi4 / input,
        w5: p.f_s2 * p.gamma5_m * p_psi / input,
    };
    InstantEfficiency {
        eta: 1.0 - losses.total(),
        losses,
    }
}

/// Overall efficiency over one input revolution, with the instantaneous range
/// (Eq. 33–35), on `steps` crank angles (midpoint rule; at least 1).
pub fn efficiency(
    g: &DriveGeometry,
    p: &EfficiencyParams,
    form: LoadForm,
    steps: usize,
) -> Efficiency {
    let steps = steps.max(1);
    let mut sum = [0.0; 5];
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for n in 0..steps {
        let phi = TAU * (n as f64 + 0.5) / steps as f64;
        let inst = instantaneous_efficiency(g, p, form, phi);
        for (s, w) in sum.iter_mut().zip(inst.losses.as_array()) {
            *s += w;
        }
        lo = lo.min(inst.eta);
        hi = hi.max(inst.eta);
    }
    // W_u/(2π M_in) = (1/(2π i M_in))·∫ dW_u/dθ dφ = the mean of the instantaneous fractions.
    let mean = |s: f64| s / steps as f64;
    let losses = Losses {
        w1: mean(sum[0]),
        w2: mean(sum[1]),
        w3: mean(sum[2]),
        w4: mean(sum[3]),
        w5: mean(sum[4]),
    };
    Efficiency {
        overall: 1.0 - losses.total(),
        instantaneous_min: lo,
        instantaneous_max: hi,
        losses,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g() -> DriveGeometry {
        DriveGeometry::fca25g29()
    }

    #[track_caller]
    fn near(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (±{tol})");
    }

    /// Model-spec §5: η_o = 0.8748, η_i in 0.8736–0.8769, the loss split.
    #[test]
    fn reference_efficiency_with_defaults() {
        let g = g();
        let p = EfficiencyParams::default();
        assert_eq!(p, EfficiencyParams::for_drive(&g));
        let e = efficiency(&g, &p, LoadForm::Corrected, DEFAULT_STEPS);
        near(e.overall, 0.8748, 5e-5);
        near(e.instantaneous_min, 0.8736, 5e-5);
        near(e.instantaneous_max, 0.8769, 5e-5);
        let want = [4.72, 0.51, 0.36, 5.13, 1.80];
        for (got, want) in e.losses.as_array().iter().zip(want) {
            near(got * 100.0, want, 0.005);
        }
        near(e.overall + e.losses.total(), 1.0, 1e-12);
    }

    /// Model-spec §5 f_s table, paper and kinematic ψ (3-digit figures: 0.80548 is
    /// printed there as 0.806, hence ±6e-4).
    #[test]
    fn sliding_coefficient_table() {
        let g = g();
        let rows = [
            (0.005, 0.909, None),
            (0.02, 0.806, Some(0.889)),
            (0.05, 0.598, Some(0.803)),
        ];
        for (f_s, paper, kinematic) in rows {
            let p = EfficiencyParams::default().with_sliding(f_s);
            near(
                efficiency(&g, &p, LoadForm::Corrected, 720).overall,
                paper,
                6e-4,
            );
            if let Some(k) = kinematic {
                let p = EfficiencyParams {
                    psi: PsiChoice::Kinematic,
                    ..p
                };
                near(
                    efficiency(&g, &p, LoadForm::Corrected, 720).overall,
                    k,
                    6e-4,
                );
            }
        }
        let (a, b, c) = EfficiencyParams {
            psi: PsiChoice::Kinematic,
            ..Default::default()
        }
        .psi_124(&g);
        near(a, 30.0, 1e-12);
        near(b, 6.0, 1e-12);
        near(c, 6.0, 1e-12);
    }

    /// ψ3 = ψ5: load-weighted mean over a revolution and the discs is 18.41.
    #[test]
    fn pin_spin_ratio_mean() {
        let g = g();
        let (mut num, mut den) = (0.0, 0.0);
        for n in 0..3600 {
            let phi = TAU * f64::from(n) / 3600.0;
            for d in drive_loads(&g, 9.0, phi, LoadForm::Corrected) {
                let ecc = eccentricity_angle_rad(&g, phi, d.disc);
                for pin in &d.pins {
                    num += pin.force_n * pin_spin_ratio(&g, pin.angle_rad - ecc);
                    den += pin.force_n;
                }
            }
        }
        near(num / den, 18.41, 0.01);
        // On the eccentricity ray the pin is h − r_C from C1: (30 − 2.5)/2.5 = 11.
        near(pin_spin_ratio(&g, 0.0), 11.0, 1e-12);
    }

    /// Frictionless coefficients give η = 1; η does not depend on torque or sign.
    #[test]
    fn frictionless_and_torque_independent() {
        let g = g();
        let zero = EfficiencyParams {
            f_r1_m: 0.0,
            f_r2_m: 0.0,
            f_r3_m: 0.0,
            f_s1: 0.0,
            f_s2: 0.0,
            ..Default::default()
        };
        assert_eq!(efficiency(&g, &zero, LoadForm::Corrected, 10).overall, 1.0);
        // Losses are linear in each coefficient: doubling f_r1 doubles W1 only.
        let p = EfficiencyParams::default();
        let a = instantaneous_efficiency(&g, &p, LoadForm::Paper, 0.3);
        let b = instantaneous_efficiency(
            &g,
            &EfficiencyParams {
                f_r1_m: 2.0 * p.f_r1_m,
                ..p
            },
            LoadForm::Paper,
            0.3,
        );
        near(b.losses.w1, 2.0 * a.losses.w1, 1e-15);
        near(b.losses.w4, a.losses.w4, 1e-15);
        assert!(
            efficiency(&g, &p, LoadForm::Corrected, 0)
                .overall
                .is_finite()
        );
    }

    #[test]
    fn validation_names_the_key_and_range() {
        let bad = EfficiencyParams {
            f_s2: -0.1,
            ..Default::default()
        };
        let e = bad.validate().unwrap_err();
        assert_eq!(e.key, "efficiency.f_s2");
        assert!(e.allowed.contains("0 to 1"));
        let bad = EfficiencyParams {
            gamma4_m: f64::NAN,
            ..Default::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "efficiency.gamma4_m");
        assert!(EfficiencyParams::default().validate().is_ok());
        assert_eq!("kinematic".parse::<PsiChoice>(), Ok(PsiChoice::Kinematic));
        assert!("exact".parse::<PsiChoice>().is_err());
    }
}
