//! Diagnosis: the worst level of a machine and the components it points to
//! (docs/reference.md §4 `diagnosis`, §7 on shared orders).
//!
//! Every raised indicator (`alert` or `danger`) names its suspect (`eccentric` for
//! the rotation lines, `mesh` for the mesh lines, the fault kind for a fault order).
//! Where two families share an order — within `tolerance` orders — a raised line
//! cannot tell them apart, so the diagnosis names both rather than guess:
//!
//! * a disc-lobe fault (Z_HP/Z_L = 30/29 = 1.0345) and a one-disc output-roller
//!   fault ((i+1)/i = 30/29, corrected kinematics, model-spec §2) sit on the same line;
//! * a housing-pin fault touching one or two discs is at order 1, on the rotation line
//!   (eccentric); touching all three, at order 3 = `rotation_3`.
//!
//! The tolerance should be about half the order resolution of a block (1/revolutions
//! per block): with blocks of 58 revolutions or more, 1.0 and 1.0345 are told apart
//! (the default 0.01 assumes that); with shorter blocks use a larger tolerance, and
//! the rotation line, the lobe and the roller faults are then named together.
//!
//! `level` is the worst level in the ordering of [`Level`]; suspects are listed in
//! the fixed order `housing_pin, disc_lobe, output_roller, eccentric, mesh, friction`, each
//! once (`friction`: the efficiency indicator, worn parts or a degraded lubricant).
//! Any `not_ok` indicator makes the diagnosis `not_ok` with no suspects (the data
//! cannot be trusted); `inactive` indicators are left out, and when all are, the
//! diagnosis is `inactive` with no suspects.

use serde::Serialize;

use super::level::Level;
use crate::drive::orders::CharacteristicOrder;

/// The suspects docs/reference.md §4 names, in the order a diagnosis lists them.
pub const SUSPECTS: [&str; 6] = [
    "housing_pin",
    "disc_lobe",
    "output_roller",
    "eccentric",
    "mesh",
    "friction",
];

/// Default shared-order tolerance [orders].
pub const DEFAULT_TOLERANCE: f64 = 0.01;

/// The worst level and the suspected components.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Diagnosis {
    pub level: Level,
    pub suspects: Vec<&'static str>,
}

impl Diagnosis {
    /// A diagnosis with no suspects.
    pub fn unjudged(level: Level) -> Self {
        Self {
            level,
            suspects: Vec::new(),
        }
    }
}

/// One indicator's order, suspect and level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IndicatorLevel {
    pub order: f64,
    pub suspect: &'static str,
    pub level: Level,
}

/// The diagnosis from indicator levels (see the module docs).
pub fn diagnose(indicators: &[IndicatorLevel], tolerance: f64) -> Diagnosis {
    if indicators.iter().any(|i| i.level == Level::NotOk) {
        return Diagnosis::unjudged(Level::NotOk);
    }
    let judged = indicators.iter().filter(|i| i.level.is_condition());
    let Some(level) = judged.map(|i| i.level).max() else {
        let any = indicators.first().map_or(Level::Ok, |i| i.level);
        return Diagnosis::unjudged(any);
    };
    let tol = if tolerance.is_finite() {
        tolerance.abs()
    } else {
        0.0
    };
    let mut named: Vec<&'static str> = Vec::new();
    for raised in indicators.iter().filter(|i| i.level.is_raised()) {
        for other in indicators.iter().filter(|i| i.level.is_condition()) {
            let same = std::ptr::eq(other, raised) || (other.order - raised.order).abs() <= tol;
            if same && !named.contains(&other.suspect) {
                named.push(other.suspect);
            }
        }
    }
    let rank = |s: &str| {
        SUSPECTS
            .iter()
            .position(|k| *k == s)
            .unwrap_or(SUSPECTS.len())
    };
    // Stable: unknown suspects keep their order of appearance, after the known ones.
    named.sort_by_key(|s| rank(s));
    Diagnosis {
        level,
        suspects: named,
    }
}

/// The diagnosis for characteristic orders and their levels, paired by position.
pub fn diagnose_orders(
    orders: &[CharacteristicOrder],
    levels: &[Level],
    tolerance: f64,
) -> Diagnosis {
    let v: Vec<IndicatorLevel> = orders
        .iter()
        .zip(levels)
        .map(|(o, l)| IndicatorLevel {
            order: o.order,
            suspect: o.suspect,
            level: *l,
        })
        .collect();
    diagnose(&v, tolerance)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::DriveGeometry;
    use crate::drive::orders::{FaultKinematics, OrderOptions, RollerDefect};

    fn orders(opts: &OrderOptions) -> Vec<CharacteristicOrder> {
        DriveGeometry::fca25g29().characteristic_orders(opts)
    }

    /// Levels with `raised` names at `level`, the rest ok.
    fn levels(orders: &[CharacteristicOrder], raised: &[(&str, Level)]) -> Vec<Level> {
        orders
            .iter()
            .map(|o| {
                raised
                    .iter()
                    .find(|(n, _)| *n == o.name)
                    .map_or(Level::Ok, |(_, l)| *l)
            })
            .collect()
    }

    #[test]
    fn healthy_has_no_suspects() {
        let o = orders(&OrderOptions::default());
        let d = diagnose_orders(&o, &levels(&o, &[]), DEFAULT_TOLERANCE);
        assert_eq!(d, Diagnosis::unjudged(Level::Ok));
        assert_eq!(diagnose(&[], 0.01), Diagnosis::unjudged(Level::Ok));
    }

    #[test]
    fn mesh_alone() {
        let o = orders(&OrderOptions::default());
        let d = diagnose_orders(
            &o,
            &levels(&o, &[("mesh_2", Level::Alert)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.level, Level::Alert);
        assert_eq!(d.suspects, ["mesh"]);
    }

    #[test]
    fn lobe_and_roller_share_an_order() {
        // Corrected kinematics, fixed roller defect, one disc: both at 30/29.
        let o = orders(&OrderOptions::default());
        let lobe = o.iter().find(|c| c.name == "disc_lobe").unwrap().order;
        let roller = o.iter().find(|c| c.name == "output_roller").unwrap().order;
        assert!((lobe - roller).abs() < 1e-12);
        assert!((lobe - 1.0345).abs() < 1e-4);
        let d = diagnose_orders(
            &o,
            &levels(&o, &[("disc_lobe", Level::Danger)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.level, Level::Danger);
        assert_eq!(d.suspects, ["disc_lobe", "output_roller"]);
        // Raised on the roller indicator instead: the same answer.
        let d = diagnose_orders(
            &o,
            &levels(&o, &[("output_roller", Level::Alert)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.suspects, ["disc_lobe", "output_roller"]);
        // The rotation line is 0.0345 orders away: not named with the default tolerance …
        assert!(!d.suspects.contains(&"eccentric"));
        // … but is with blocks too short to separate them.
        let d = diagnose_orders(&o, &levels(&o, &[("disc_lobe", Level::Alert)]), 0.05);
        assert_eq!(
            d.suspects,
            ["housing_pin", "disc_lobe", "output_roller", "eccentric"]
        );
    }

    #[test]
    fn free_sleeve_roller_is_told_apart() {
        let o = orders(&OrderOptions {
            roller_defect: RollerDefect::FreeSleeve,
            ..OrderOptions::default()
        });
        let d = diagnose_orders(
            &o,
            &levels(&o, &[("output_roller", Level::Alert)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.suspects, ["output_roller"]);
    }

    #[test]
    fn one_disc_pin_fault_sits_on_the_rotation_line() {
        let o = orders(&OrderOptions::default());
        let d = diagnose_orders(
            &o,
            &levels(&o, &[("housing_pin", Level::Alert)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.suspects, ["housing_pin", "eccentric"]);
        let d = diagnose_orders(
            &o,
            &levels(&o, &[("rotation_1", Level::Alert)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.suspects, ["housing_pin", "eccentric"]);
        // A three-disc pin fault is at order 3: shared with rotation_3, not rotation_1.
        let o3 = orders(&OrderOptions {
            pin_fault_discs: 3,
            ..OrderOptions::default()
        });
        let d = diagnose_orders(
            &o3,
            &levels(&o3, &[("housing_pin", Level::Danger)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.suspects, ["housing_pin", "eccentric"]);
        let d = diagnose_orders(
            &o3,
            &levels(&o3, &[("rotation_1", Level::Alert)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.suspects, ["eccentric"]);
    }

    #[test]
    fn paper_kinematics_lobe_order_is_its_own() {
        let o = orders(&OrderOptions {
            kinematics: FaultKinematics::Paper,
            ..OrderOptions::default()
        });
        let d = diagnose_orders(
            &o,
            &levels(&o, &[("disc_lobe", Level::Alert)]),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.suspects, ["disc_lobe"]);
    }

    #[test]
    fn worst_level_and_several_faults() {
        let o = orders(&OrderOptions::default());
        let d = diagnose_orders(
            &o,
            &levels(
                &o,
                &[("mesh_1", Level::Alert), ("disc_lobe", Level::Danger)],
            ),
            DEFAULT_TOLERANCE,
        );
        assert_eq!(d.level, Level::Danger);
        assert_eq!(d.suspects, ["disc_lobe", "output_roller", "mesh"]);
    }

    #[test]
    fn not_ok_and_inactive_name_nobody() {
        let o = orders(&OrderOptions::default());
        let mut l = levels(&o, &[("mesh_1", Level::Danger)]);
        l[0] = Level::NotOk;
        assert_eq!(
            diagnose_orders(&o, &l, DEFAULT_TOLERANCE),
            Diagnosis::unjudged(Level::NotOk)
        );
        let l = vec![Level::Inactive; o.len()];
        assert_eq!(
            diagnose_orders(&o, &l, DEFAULT_TOLERANCE),
            Diagnosis::unjudged(Level::Inactive)
        );
        let mut l = levels(&o, &[("mesh_1", Level::Danger)]);
        l[2] = Level::Inactive;
        // An inactive indicator among judged ones is simply left out.
        let d = diagnose_orders(&o, &l, DEFAULT_TOLERANCE);
        assert_eq!(d.level, Level::Danger);
        assert_eq!(d.suspects, ["mesh"]);
    }
}
