//! Load weighting of the event skeleton (paper §2.2 step 4, §4.1; model-spec §3, §8.18).
//!
//! Each event carries a force [N] as its weight:
//!
//! | family | simplified (paper §4.1, default) | full (§3 loads at the event's crank angle) |
//! |---|---|---|
//! | rotation | `M_in/(Z_D·e)` = 3000 N at 9 N·m (the vertical part of one disc's crank reaction) | `|R|` of disc 1's crank reaction (4726.9 N at φ = 0) |
//! | mesh | max pin force P at φ = 0 = 299.93 N | the largest pin force of all discs |
//! | housing-pin / disc-lobe fault | severity × max P | severity × the touched disc's largest pin force |
//! | output-roller fault | severity × max Q at φ = 0 = 805.56 N | severity × the touched disc's largest roller force |
//!
//! **Severity** is the impact force of a fault as a fraction of the largest contact force
//! on that kind of element: 1.0 means a damaged pin (or lobe) is struck as hard as the
//! most loaded pin is pressed; a roller fault is referred to the most loaded roller.
//!
//! The pin and roller forces are the corrected Eq. 28–32 (model-spec §4): loaded pins in
//! the open interval 0 < θ_k < π/2, α from the corrected Eq. 29, Q_j = (M_in/Z_D)·i·b_j/Σb².
//! This module evaluates them at φ = 0 for the simplified weights; they match model-spec
//! §4's table (299.93 N, 805.56 N).

use std::f64::consts::{FRAC_PI_2, TAU};

use crate::drive::DriveGeometry;

/// Which loads weight the events.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoadWeighting {
    /// Paper §4.1: constant weights (M_in/(Z_D e) for rotation, max P for mesh).
    #[default]
    Simplified,
}

impl std::str::FromStr for LoadWeighting {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "simplified" => Ok(Self::Simplified),
            o => Err(format!(
                "unknown load weighting `{o}` (allowed: simplified)"
            )),
        }
    }
}

/// The reference forces of the simplified weighting at a torque [N].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceForces {
    /// Rotation events: M_in/(Z_D·e).
    pub rotation_n: f64,
    /// Largest pin force at φ = 0 (mesh events, pin and lobe faults).
    pub max_pin_n: f64,
    /// Largest roller force at φ = 0 (roller faults).
    pub max_roller_n: f64,
}

impl ReferenceForces {
    /// Forces of disc 1 at crank angle 0 under input torque `torque_nm` (its magnitude;
    /// a negative torque mirrors the loaded zone and gives the same magnitudes).
    pub fn simplified(g: &DriveGeometry, torque_nm: f64) -> Self {
        let m = torque_nm.abs();
        let zd = f64::from(g.discs);
        Self {
            rotation_n: m / (zd * g.eccentricity_m),
            max_pin_n: max_pin_force(g, m, 0.0),
            max_roller_n: max_roller_force(g, m, 0.0),
        }
    }
}

/// Largest pin force of disc 1 at crank angle `phi` (corrected Eq. 28–29).
fn max_pin_force(g: &DriveGeometry, torque_nm: f64, phi: f64) -> f64 {
    let h = g.pin_circle_radius_m;
    let rc = g.ring_pitch_radius_m();
    let mut sum_sin2 = 0.0;
    let mut max_sin = 0.0f64;
    for k in 0..g.pins {
        let theta = (TAU * f64::from(k) / f64::from(g.pins) - phi).rem_euclid(TAU);
        // Open interval: the boundary pins carry no load.
        if theta > 1e-12 && theta < FRAC_PI_2 - 1e-12 {
            let alpha = (h * theta.sin()).atan2(h * theta.cos() - rc);
            let s = alpha.sin();
            sum_sin2 += s * s;
            max_sin = max_sin.max(s);
        }
    }
    if sum_sin2 == 0.0 {
        return 0.0;
    }
    torque_nm * max_sin / (f64::from(g.discs) * g.eccentricity_m * sum_sin2)
}

/// Largest roller force of disc 1 at crank angle `phi` (corrected Eq. 30–32).
fn max_roller_force(g: &DriveGeometry, torque_nm: f64, phi: f64) -> f64 {
    let i = g.reduction_ratio();
    let r = g.roller_circle_radius_m;
    let mut sum_b2 = 0.0;
    let mut max_b = 0.0f64;
    for j in 0..g.rollers {
        let b = r * (TAU * f64::from(j) / f64::from(g.rollers) - phi * (1.0 + 1.0 / i)).sin();
        if b > 1e-15 {
            sum_b2 += b * b;
            max_b = max_b.max(b);
        }
    }
    if sum_b2 == 0.0 {
        return 0.0;
    }
    torque_nm / f64::from(g.discs) * i * max_b / sum_b2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simplified_weights_match_model_spec() {
        let f = ReferenceForces::simplified(&DriveGeometry::fca25g29(), 9.0);
        assert!((f.rotation_n - 3000.0).abs() < 1e-9);
        assert!((f.max_pin_n - 299.93).abs() < 0.01, "{}", f.max_pin_n);
        assert!((f.max_roller_n - 805.56).abs() < 0.01, "{}", f.max_roller_n);
        let neg = ReferenceForces::simplified(&DriveGeometry::fca25g29(), -9.0);
        assert_eq!(neg, f);
    }
}
