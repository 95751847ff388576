//! Event families and characteristic orders (paper Eq. 5–10; model-spec §2, §8.2–8.5).
//!
//! An *order* is a number of events (or cycles) per revolution of the input shaft.
//! Every family is a train of impacts at exactly known input-shaft angles
//! `offset + k·spacing`, one train per disc that the family touches:
//!
//! | family | spacing per disc | order (corrected) | order (paper as printed) |
//! |---|---|---|---|
//! | rotation | 2π | 1 | 1 |
//! | mesh | 2π/Z_HP (all discs mesh in phase) | Z_HP, harmonics 2·Z_HP, 3·Z_HP | λ·Z_HP |
//! | housing-pin fault | 2π, disc l at l·2π/Z_D | 1, or Z_D when all discs touch | λ (period Θ/λ) |
//! | disc-lobe fault | 2π·Z_L/Z_HP = 348° | Z_HP/Z_L = 1.0345 | i/(i+1) = 0.9667 (Eq. 10 inverted) |
//! | output-roller fault | 2π·i/(i+1) | (i+1)/i = 1.0345 per disc (×(1+e/r_r) for a free sleeve) | λ |
//!
//! Why the corrections (model-spec §8):
//! * Eq. 10 prints the lobe-fault *order* as its period: 372.41° is not a multiple of
//!   the 6° pin pitch, while the corrected 348° is 58 pitches — the damaged lobe
//!   meets a pin two pitches back each turn of the crank, the "non-adjacent pins".
//! * Eq. 7/8 give the roller order as λ, ignoring that the contact direction on the
//!   disc turns at (i+1)/i relative to the carrier (the disc counter-rotates at 1/i).
//! * The three discs are 120° = 20 pin pitches apart, so their mesh events coincide:
//!   λ in Eq. 5/9 is only a harmonic index.

use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;
use std::fmt;
use std::str::FromStr;

use super::DriveGeometry;

/// A localised fault (lost material) on one of the drive's rolling parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// A housing pin: every disc that the damage spans hits it once per input revolution.
    HousingPin,
    /// A lobe of one disc.
    DiscLobe,
    /// An output roller (or its pin/eyelet).
    OutputRoller,
}

impl FaultKind {
    pub const ALL: [FaultKind; 3] = [
        FaultKind::HousingPin,
        FaultKind::DiscLobe,
        FaultKind::OutputRoller,
    ];

    /// The name used on the command line, in files and in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            FaultKind::HousingPin => "housing_pin",
            FaultKind::DiscLobe => "disc_lobe",
            FaultKind::OutputRoller => "output_roller",
        }
    }
}

impl fmt::Display for FaultKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for FaultKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "housing_pin" => Ok(FaultKind::HousingPin),
            "disc_lobe" => Ok(FaultKind::DiscLobe),
            "output_roller" => Ok(FaultKind::OutputRoller),
            other => Err(format!(
                "unknown fault kind `{other}` (allowed: housing_pin, disc_lobe, output_roller)"
            )),
        }
    }
}

/// Which fault kinematics to use: the corrected one (default) or the paper's print.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKinematics {
    /// Eq. 7, 8 and 10 as printed (model-spec §8.3, §8.4 list why they are wrong).
    Paper,
    /// The corrected kinematics of model-spec §2.
    #[default]
    Kinematic,
}

impl FromStr for FaultKinematics {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(Self::Paper),
            "kinematic" => Ok(Self::Kinematic),
            other => Err(format!(
                "unknown kinematics `{other}` (allowed: kinematic, paper)"
            )),
        }
    }
}

/// Where an output-roller defect sits, which sets its order (model-spec §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RollerDefect {
    /// On the roller pin or the disc eyelet: contact direction turns at (i+1)/i.
    #[default]
    Fixed,
    /// On a free sleeve rolling without slip: a further factor (1 + e/r_r).
    FreeSleeve,
}

/// A family of impact events.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EventFamily {
    /// Once per input revolution (crank unbalance / eccentric bearing).
    Rotation,
    /// Pin–lobe meshing: Z_HP events per input revolution.
    Mesh,
    /// A localised fault.
    Fault(FaultKind),
}

/// A periodic train of events in input-shaft angle: at `offset_rad + k·spacing_rad`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventTrain {
    /// Angle between consecutive events [rad of input shaft], > 0.
    pub spacing_rad: f64,
    /// Angle of event k = 0 [rad], in [0, spacing).
    pub offset_rad: f64,
    /// 0-based disc this train belongs to (None: the whole drive).
    pub disc: Option<u32>,
}

impl EventTrain {
    /// Events per input revolution.
    pub fn order(&self) -> f64 {
        TAU / self.spacing_rad
    }
}

impl DriveGeometry {
    /// The rotation train: once per input revolution at angle 0.
    pub fn rotation_train(&self) -> EventTrain {
        EventTrain {
            spacing_rad: TAU,
            offset_rad: 0.0,
            disc: None,
        }
    }

    /// The mesh train: Z_HP events per revolution. The discs mesh in phase
    /// (their crank phases are whole pin pitches apart), so one train stands for all.
    pub fn mesh_train(&self) -> EventTrain {
        EventTrain {
            spacing_rad: self.pin_pitch_rad(),
            offset_rad: 0.0,
            disc: None,
        }
    }

    /// The event trains of a fault that touches `discs` discs (clamped to 1..=Z_D;
    /// a disc-lobe fault always touches exactly one), on part 1 (see
    /// [`DriveGeometry::fault_trains_at`]).
    pub fn fault_trains(
        &self,
        kind: FaultKind,
        discs: u32,
        kinematics: FaultKinematics,
        roller: RollerDefect,
    ) -> Vec<EventTrain> {
        self.fault_trains_at(kind, discs, kinematics, roller, 1)
    }

    /// How many parts of a kind the drive has: Z_HP pins, Z_L lobes, Z_OR rollers.
    pub fn part_count(&self, kind: FaultKind) -> u32 {
        match kind {
            FaultKind::HousingPin => self.pins,
            FaultKind::DiscLobe => self.lobes,
            FaultKind::OutputRoller => self.rollers,
        }
    }

    /// Input angle [rad] at which disc 1 first meets the damaged part `position`
    /// (1-based, clamped to 1..=[`part_count`](Self::part_count)), from the reference
    /// of docs/localisation.md: at input angle 0 disc 1's eccentricity points at pin 1,
    /// pin 1 is engaged with lobe 1, and roller 1 is the roller the contact direction
    /// of disc 1 passes at that instant; pins, lobes and rollers are numbered in the
    /// direction the input turns.
    ///
    /// * pin n: disc 1's eccentricity ε₁ = φ reaches pin n's angle (n−1)·2π/Z_HP;
    /// * lobe n: the eccentricity ray turns at (i+1)/i relative to the disc, so it
    ///   reaches lobe n (at (n−1)·2π/Z_L on the disc) at φ = (n−1)·2π/Z_HP, where
    ///   lobe n meets pin n;
    /// * roller n: likewise the contact direction reaches roller n (at (n−1)·2π/Z_OR on
    ///   the disc) at φ = (n−1)·2π·i/((i+1)·Z_OR).
    pub fn part_angle_rad(&self, kind: FaultKind, position: u32) -> f64 {
        let n = f64::from(position.clamp(1, self.part_count(kind)) - 1);
        let i = self.reduction_ratio();
        match kind {
            FaultKind::HousingPin | FaultKind::DiscLobe => n * self.pin_pitch_rad(),
            FaultKind::OutputRoller => n * TAU * i / ((i + 1.0) * f64::from(self.rollers)),
        }
    }

    /// The event trains of a fault on part `position` (1-based pin, lobe or roller;
    /// [`part_angle_rad`](Self::part_angle_rad)) that touches `discs` discs.
    ///
    /// Disc l (0-based) leads disc 1 by l·2π/Z_D of crank angle (model-spec §4:
    /// ε_l = φ + l·2π/Z_D), so it meets the same pin l·2π/Z_D of input angle *earlier*;
    /// for a roller the contact direction turns at (i+1)/i relative to the carrier, so
    /// the shift is the same fraction l/Z_D of the per-disc period, earlier too.
    /// Offsets are taken modulo the spacing.
    pub fn fault_trains_at(
        &self,
        kind: FaultKind,
        discs: u32,
        kinematics: FaultKinematics,
        roller: RollerDefect,
        position: u32,
    ) -> Vec<EventTrain> {
        let lambda = discs.clamp(1, self.discs);
        let i = self.reduction_ratio();
        let at = self.part_angle_rad(kind, position);
        match kinematics {
            FaultKinematics::Paper => {
                let spacing = match kind {
                    // Eq. 8 and Eq. 7: period Θ/λ.
                    FaultKind::HousingPin | FaultKind::OutputRoller => TAU / f64::from(lambda),
                    // Eq. 10 as printed: Θ(i+1)/i.
                    FaultKind::DiscLobe => TAU * (i + 1.0) / i,
                };
                vec![EventTrain {
                    spacing_rad: spacing,
                    offset_rad: at.rem_euclid(spacing),
                    disc: None,
                }]
            }
            FaultKinematics::Kinematic => {
                let per_disc = match kind {
                    FaultKind::HousingPin => TAU,
                    FaultKind::DiscLobe => TAU * f64::from(self.lobes) / f64::from(self.pins),
                    FaultKind::OutputRoller => {
                        let base = TAU * i / (i + 1.0);
                        match roller {
                            RollerDefect::Fixed => base,
                            RollerDefect::FreeSleeve => {
                                base / (1.0 + self.eccentricity_m / self.roller_radius_m)
                            }
                        }
                    }
                };
                let touched = if kind == FaultKind::DiscLobe {
                    1
                } else {
                    lambda
                };
                (0..touched)
                    .map(|l| {
                        let frac = f64::from(l) / f64::from(self.discs);
                        EventTrain {
                            spacing_rad: per_disc,
                            offset_rad: snap_mod(at - frac * per_disc, per_disc),
                            disc: Some(l),
                        }
                    })
                    .collect()
            }
        }
    }

    /// The synchronous-average period of a fault family [whole input revolutions]:
    /// the fewest revolutions after which its events recur at the same input angles,
    /// i.e. the damaged part meets the same pin again with the crank in the same place.
    /// A pin fault (any number of discs): 1. A lobe, or a roller on its pin or eyelet:
    /// the numerator of the spacing Z_L/Z_HP revolutions in lowest terms,
    /// Z_L/gcd(Z_L, Z_HP) (29 on the FCA 25: one output turn). The paper's printed
    /// kinematics: its spacings (i+1)/i = Z_HP/Z_L and 1/λ in lowest terms likewise.
    /// `None` for a free sleeve: its slip-free rolling ratio (1 + e/r_r) makes the
    /// period no whole number of revolutions in general.
    pub fn fault_period_revs(
        &self,
        kind: FaultKind,
        kinematics: FaultKinematics,
        roller: RollerDefect,
    ) -> Option<u64> {
        let (zl, zhp) = (u64::from(self.lobes), u64::from(self.pins));
        let g = gcd(zl, zhp);
        match (kind, kinematics) {
            (FaultKind::HousingPin, _) => Some(1),
            (FaultKind::DiscLobe, FaultKinematics::Kinematic) => Some(zl / g),
            (FaultKind::DiscLobe, FaultKinematics::Paper) => Some(zhp / g),
            (FaultKind::OutputRoller, FaultKinematics::Paper) => Some(1),
            (FaultKind::OutputRoller, FaultKinematics::Kinematic) => match roller {
                RollerDefect::Fixed => Some(zl / g),
                RollerDefect::FreeSleeve => None,
            },
        }
    }

    /// The characteristic (fundamental) order of a fault's combined event train.
    ///
    /// With all Z_D discs touched, the per-disc trains interleave evenly and the
    /// fundamental is Z_D times the per-disc order; with fewer, the per-disc order
    /// stays the fundamental (its harmonics are weighted, e.g. 2|cos(mπ/3)| for 2 of 3).
    pub fn fault_order(
        &self,
        kind: FaultKind,
        discs: u32,
        kinematics: FaultKinematics,
        roller: RollerDefect,
    ) -> f64 {
        let trains = self.fault_trains(kind, discs, kinematics, roller);
        let base = trains[0].order();
        if kinematics == FaultKinematics::Kinematic
            && trains.len() as u32 == self.discs
            && self.discs > 1
        {
            base * f64::from(self.discs)
        } else {
            base
        }
    }
}

/// Greatest common divisor (gcd(0, b) = b).
pub fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// `x` modulo `m` in [0, m), with values within 1e-9·m of m taken as 0 (an event
/// that rounds to the end of the spacing is the next one's start).
fn snap_mod(x: f64, m: f64) -> f64 {
    let r = x.rem_euclid(m);
    if (m - r).abs() <= 1e-9 * m { 0.0 } else { r }
}

/// Options that select which orders the indicators look at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrderOptions {
    pub kinematics: FaultKinematics,
    pub roller_defect: RollerDefect,
    /// Discs a housing-pin fault is assumed to span (1 to Z_D).
    pub pin_fault_discs: u32,
    /// Discs an output-roller fault is assumed to span (1 to Z_D).
    pub roller_fault_discs: u32,
}

impl Default for OrderOptions {
    fn default() -> Self {
        Self {
            kinematics: FaultKinematics::Kinematic,
            roller_defect: RollerDefect::Fixed,
            pin_fault_discs: 1,
            roller_fault_discs: 1,
        }
    }
}

/// One characteristic order of a drive, named for indicators and reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CharacteristicOrder {
    /// Indicator name, e.g. `mesh_1`, `rotation_2`, `housing_pin`.
    pub name: String,
    /// `rotation`, `mesh` or a fault kind's name.
    pub family: &'static str,
    /// Events per input revolution.
    pub order: f64,
    /// The component a rise at this order points to: `eccentric`, `mesh` or a fault kind.
    pub suspect: &'static str,
    /// A single line (the per-order indicators), or a family's comb
    /// ([`super::families`]).
    #[serde(skip)]
    pub kind: IndicatorKind,
}

/// What an indicator measures (docs/reference.md §7).
#[derive(Debug, Clone, PartialEq, Default)]
pub enum IndicatorKind {
    /// The band RMS at `order` of the order spectrum.
    #[default]
    Line,
    /// The RMS over the bands at these orders of the order spectrum (a family's
    /// harmonics k·f_o, shared ones left out).
    Comb { harmonics: Vec<f64> },
    /// The RMS over the bands at these orders of the envelope order spectrum.
    Envelope { harmonics: Vec<f64> },
}

impl IndicatorKind {
    /// The orders the indicator reads (a line: its own).
    pub fn orders<'a>(&'a self, line: &'a f64) -> &'a [f64] {
        match self {
            IndicatorKind::Line => std::slice::from_ref(line),
            IndicatorKind::Comb { harmonics } | IndicatorKind::Envelope { harmonics } => harmonics,
        }
    }
}

impl DriveGeometry {
    /// Rotation harmonics 1..=3, mesh harmonics 1..=3 and the three fault orders.
    pub fn characteristic_orders(&self, opts: &OrderOptions) -> Vec<CharacteristicOrder> {
        let mut out = Vec::with_capacity(9);
        for h in 1..=3u32 {
            out.push(CharacteristicOrder {
                name: format!("rotation_{h}"),
                family: "rotation",
                order: f64::from(h),
                suspect: "eccentric",
                kind: IndicatorKind::Line,
            });
        }
        for h in 1..=3u32 {
            out.push(CharacteristicOrder {
                name: format!("mesh_{h}"),
                family: "mesh",
                order: f64::from(h * self.pins),
                suspect: "mesh",
                kind: IndicatorKind::Line,
            });
        }
        for kind in FaultKind::ALL {
            let discs = match kind {
                FaultKind::HousingPin => opts.pin_fault_discs,
                FaultKind::OutputRoller => opts.roller_fault_discs,
                FaultKind::DiscLobe => 1,
            };
            out.push(CharacteristicOrder {
                name: kind.as_str().to_owned(),
                family: kind.as_str(),
                order: self.fault_order(kind, discs, opts.kinematics, opts.roller_defect),
                suspect: kind.as_str(),
                kind: IndicatorKind::Line,
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g() -> DriveGeometry {
        DriveGeometry::fca25g29()
    }
    const K: FaultKinematics = FaultKinematics::Kinematic;
    const P: FaultKinematics = FaultKinematics::Paper;
    const F: RollerDefect = RollerDefect::Fixed;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn mesh_and_rotation() {
        assert!(close(g().mesh_train().order(), 60.0, 1e-12));
        assert!(close(g().rotation_train().order(), 1.0, 1e-15));
    }

    #[test]
    fn lobe_fault_period_is_348_degrees() {
        let t = g().fault_trains(FaultKind::DiscLobe, 1, K, F);
        assert_eq!(t.len(), 1);
        assert!(close(t[0].spacing_rad.to_degrees(), 348.0, 1e-9));
        assert!(close(
            g().fault_order(FaultKind::DiscLobe, 1, K, F),
            60.0 / 58.0,
            1e-12
        ));
        // 348° is exactly 58 pin pitches.
        assert!(close(t[0].spacing_rad / g().pin_pitch_rad(), 58.0, 1e-9));
        // The paper's printed Eq. 10 instead.
        assert!(close(
            g().fault_order(FaultKind::DiscLobe, 1, P, F),
            29.0 / 30.0,
            1e-12
        ));
    }

    #[test]
    fn pin_fault_orders() {
        assert!(close(
            g().fault_order(FaultKind::HousingPin, 1, K, F),
            1.0,
            1e-12
        ));
        assert!(close(
            g().fault_order(FaultKind::HousingPin, 2, K, F),
            1.0,
            1e-12
        ));
        assert!(close(
            g().fault_order(FaultKind::HousingPin, 3, K, F),
            3.0,
            1e-12
        ));
        // Disc 2 leads by 120° of crank: it meets the pin 120° earlier (at 240°).
        let t = g().fault_trains(FaultKind::HousingPin, 3, K, F);
        assert!(close(t[1].offset_rad.to_degrees(), 240.0, 1e-9));
        assert!(close(t[2].offset_rad.to_degrees(), 120.0, 1e-9));
        assert!(close(
            g().fault_order(FaultKind::HousingPin, 2, P, F),
            2.0,
            1e-12
        ));
    }

    #[test]
    fn roller_fault_orders() {
        assert!(close(
            g().fault_order(FaultKind::OutputRoller, 1, K, F),
            30.0 / 29.0,
            1e-12
        ));
        assert!(close(
            g().fault_order(FaultKind::OutputRoller, 3, K, F),
            3.0 * 30.0 / 29.0,
            1e-12
        ));
        assert!(close(
            g().fault_order(FaultKind::OutputRoller, 1, K, RollerDefect::FreeSleeve),
            30.0 / 29.0 * 1.2,
            1e-12
        ));
        // 1.2414 in model-spec §2.
        assert!(close(
            g().fault_order(FaultKind::OutputRoller, 1, K, RollerDefect::FreeSleeve),
            1.2414,
            1e-4
        ));
        assert!(close(
            g().fault_order(FaultKind::OutputRoller, 3, P, F),
            3.0,
            1e-12
        ));
    }

    #[test]
    fn characteristic_orders_in_hz() {
        let orders = g().characteristic_orders(&OrderOptions::default());
        let names: Vec<_> = orders.iter().map(|o| o.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "rotation_1",
                "rotation_2",
                "rotation_3",
                "mesh_1",
                "mesh_2",
                "mesh_3",
                "housing_pin",
                "disc_lobe",
                "output_roller"
            ]
        );
        let mesh3 = &orders[5];
        assert!(close(mesh3.order * 4.0, 720.0, 1e-9));
    }

    #[test]
    fn part_positions_follow_the_kinematics() {
        let d = g();
        let deg = |x: f64| x.to_degrees();
        // Pin 7 on one disc: met at 6 pitches = 36°; on three discs also 120° and 240°
        // earlier (disc 2 leads by 120°).
        let t = d.fault_trains_at(FaultKind::HousingPin, 3, K, F, 7);
        assert!(close(deg(t[0].offset_rad), 36.0, 1e-9));
        assert!(close(deg(t[1].offset_rad), 276.0, 1e-9));
        assert!(close(deg(t[2].offset_rad), 156.0, 1e-9));
        // Lobe 5 meets pin 5 at 24°, then every 348° (two pitches back each time).
        let t = d.fault_trains_at(FaultKind::DiscLobe, 1, K, F, 5);
        assert!(close(deg(t[0].offset_rad), 24.0, 1e-9));
        assert!(close(deg(t[0].spacing_rad), 348.0, 1e-9));
        // Roller 3: two roller pitches (2 × 30° on the disc) × 29/30 = 58°.
        let t = d.fault_trains_at(FaultKind::OutputRoller, 1, K, F, 3);
        assert!(close(deg(t[0].offset_rad), 58.0, 1e-9));
        // The last part and out-of-range positions are clamped.
        let t = d.fault_trains_at(FaultKind::HousingPin, 1, K, F, 60);
        assert!(close(deg(t[0].offset_rad), 354.0, 1e-9));
        assert_eq!(
            d.fault_trains(FaultKind::DiscLobe, 1, K, F)[0].offset_rad,
            0.0
        );
        assert_eq!(d.part_count(FaultKind::OutputRoller), 12);
    }

    #[test]
    fn synchronous_periods() {
        let d = g();
        assert_eq!(d.fault_period_revs(FaultKind::HousingPin, K, F), Some(1));
        // 58/60 = 29/30 revolutions apart: 30 events in 29 revolutions, the output's turn.
        assert_eq!(d.fault_period_revs(FaultKind::DiscLobe, K, F), Some(29));
        assert_eq!(d.fault_period_revs(FaultKind::OutputRoller, K, F), Some(29));
        assert_eq!(
            d.fault_period_revs(FaultKind::OutputRoller, K, RollerDefect::FreeSleeve),
            None
        );
        assert_eq!(d.fault_period_revs(FaultKind::DiscLobe, P, F), Some(30));
        // A lobe meets the same pin again after exactly that many revolutions.
        let t = d.fault_trains_at(FaultKind::DiscLobe, 1, K, F, 1)[0];
        let events_per_period = 29.0 * TAU / t.spacing_rad;
        assert!(close(events_per_period, 30.0, 1e-12));
        assert_eq!(gcd(58, 60), 2);
    }

    #[test]
    fn fault_kind_round_trip() {
        for k in FaultKind::ALL {
            assert_eq!(k.as_str().parse::<FaultKind>().unwrap(), k);
        }
        assert!("pin".parse::<FaultKind>().unwrap_err().contains("allowed"));
    }
}
