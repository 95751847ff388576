//! Load weighting of the event skeleton (paper §2.2 step 4, §3.2, §4.1; model-spec §3,
//! §4, §8.15, §8.18).
//!
//! Each event carries a force [N] as its weight. The forces come from
//! [`crate::drive::loads`] (the corrected Eq. 20–32):
//!
//! | family | simplified (paper §4.1, default) | full (§3 loads at the event's crank angle φ) |
//! |---|---|---|
//! | rotation | `M_in/(Z_D·e)` = 3000 N at 9 N·m: the component of one disc's crank reaction perpendicular to the eccentricity | `|R|` of the crank reaction of disc 1 at φ (4726.9 N at φ = 0) |
//! | mesh | max P of disc 1 at φ = 0 = 299.93 N | the largest pin force of any disc at φ |
//! | housing-pin / disc-lobe fault | severity × max P at φ = 0 | severity × the touched disc's largest pin force at φ |
//! | output-roller fault | severity × max Q at φ = 0 = 805.56 N | severity × the touched disc's largest roller force at φ |
//!
//! * **Severity** is the impact force of a fault as a fraction of the largest contact
//!   force on that kind of element: 1.0 means the damaged pin (or lobe) is struck as
//!   hard as the most loaded pin is pressed; a roller fault is referred to the most
//!   loaded roller. It is a model parameter, not a measured depth of damage.
//! * The crank angle φ of an event is its exact shaft angle (the crank is the input
//!   shaft). At the mesh events (multiples of 6°) the pin pattern is the same as at
//!   φ = 0, so the full mesh weight equals the simplified one at constant torque; the
//!   full weighting differs for the rotation events (|R| rather than its perpendicular
//!   part, which the paper takes, §8.18) and for faults whose events fall between.
//! * A negative torque mirrors the loaded zone (model-spec §8.13): the weights are the
//!   force magnitudes, so they do not change sign.

use std::f64::consts::TAU;

use crate::drive::DriveGeometry;
use crate::drive::loads::{LoadForm, disc_loads};

/// Which loads weight the events.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoadWeighting {
    /// Paper §4.1: constant weights (M_in/(Z_D e) for rotation, max P for mesh).
    #[default]
    Simplified,
    /// §3 loads evaluated at the crank angle of each event.
    Full,
}

impl std::str::FromStr for LoadWeighting {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "simplified" => Ok(Self::Simplified),
            "full" => Ok(Self::Full),
            o => Err(format!(
                "unknown load weighting `{o}` (allowed: simplified, full)"
            )),
        }
    }
}

/// The reference forces of the simplified weighting at a torque [N].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceForces {
    /// Rotation events: M_in/(Z_D·e).
    pub rotation_n: f64,
    /// Largest pin force of disc 1 at φ = 0 (mesh events, pin and lobe faults).
    pub max_pin_n: f64,
    /// Largest roller force of disc 1 at φ = 0 (roller faults).
    pub max_roller_n: f64,
}

impl ReferenceForces {
    /// Forces of disc 1 at crank angle 0 under input torque `torque_nm` (magnitudes).
    pub fn simplified(g: &DriveGeometry, torque_nm: f64) -> Self {
        let zd = f64::from(g.discs);
        let d = disc_loads(g, torque_nm, 0.0, 0, LoadForm::Corrected);
        Self {
            rotation_n: torque_nm.abs() / (zd * g.eccentricity_m),
            max_pin_n: d.max_pin_force_n(),
            max_roller_n: d.max_roller_force_n(),
        }
    }
}

/// What a train's events stand for, for the full weighting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventSource {
    Rotation,
    Mesh,
    /// A pin or lobe fault on disc `disc` (0-based).
    PinContact {
        disc: u32,
    },
    /// A roller fault on disc `disc`.
    RollerContact {
        disc: u32,
    },
}

/// The weight of an event at crank angle `crank_rad` [rad] under the full weighting,
/// before the severity factor.
pub fn full_weight(g: &DriveGeometry, torque_nm: f64, source: EventSource, crank_rad: f64) -> f64 {
    let phi = crank_rad.rem_euclid(TAU);
    match source {
        EventSource::Rotation => disc_loads(g, torque_nm, phi, 0, LoadForm::Corrected)
            .crank
            .force_n
            .abs(),
        EventSource::Mesh => (0..g.discs)
            .map(|l| disc_loads(g, torque_nm, phi, l, LoadForm::Corrected).max_pin_force_n())
            .fold(0.0, f64::max),
        EventSource::PinContact { disc } => disc_loads(
            g,
            torque_nm,
            phi,
            disc.min(g.discs - 1),
            LoadForm::Corrected,
        )
        .max_pin_force_n(),
        EventSource::RollerContact { disc } => disc_loads(
            g,
            torque_nm,
            phi,
            disc.min(g.discs - 1),
            LoadForm::Corrected,
        )
        .max_roller_force_n(),
    }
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
        assert!((neg.max_pin_n - f.max_pin_n).abs() < 1e-9);
        assert!((neg.rotation_n - f.rotation_n).abs() < 1e-9);
    }

    #[test]
    fn full_weights_at_crank_angles() {
        let g = DriveGeometry::fca25g29();
        // |R| = 4726.9 N at φ = 0 (model-spec §4).
        let r = full_weight(&g, 9.0, EventSource::Rotation, 0.0);
        assert!((r / 4726.9 - 1.0).abs() < 1e-3, "{r}");
        // Mesh events sit on multiples of 6°: max P = 299.93 N there.
        for k in [0, 1, 17, 59] {
            let w = full_weight(&g, 9.0, EventSource::Mesh, f64::from(k) * TAU / 60.0);
            assert!((w - 299.93).abs() < 0.01, "{k}: {w}");
        }
        // Between them, max P ranges over 278.04–299.93 N.
        let mid = full_weight(
            &g,
            9.0,
            EventSource::PinContact { disc: 0 },
            3f64.to_radians(),
        );
        assert!((278.0..299.93).contains(&mid), "{mid}");
        let q = full_weight(&g, 9.0, EventSource::RollerContact { disc: 0 }, 0.0);
        assert!((q - 805.56).abs() < 0.01, "{q}");
    }
}
