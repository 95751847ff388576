//! Evidence per fault family: which harmonics each family's comb indicators read,
//! derived from the drive's orders (docs/alarms.md §"Evidence per family").
//!
//! Five families, each the component an alarm names:
//!
//! | component | fundamental f_o | comb (order spectrum) | envelope comb |
//! |---|---|---|---|
//! | `housing_pin` | the pin-fault order (1, or Z_D when the damage spans all discs) | k·f_o up to 0.4·K | k·f_o up to the envelope half-band |
//! | `disc_lobe` | Z_HP/Z_L | k·f_o | k·f_o |
//! | `output_roller` | (i+1)/i per disc (× Z_D when all discs), free sleeve × (1+e/r_r) | k·f_o | k·f_o |
//! | `eccentric` | 1 | the rotation lines 1, 2, 3 | — |
//! | `mesh` | Z_HP | k·Z_HP up to 0.4·K | — |
//!
//! **Shared harmonics.** Two lines are one line when they are less than
//! `sep = (L + b)/R` orders apart (L the window's main-lobe half-width, b the
//! indicator half-band, R revolutions per block: the rule of [`crate::dsp::plan`]).
//! A local-fault comb (pin, lobe, roller) leaves out every harmonic that is one line
//! with a healthy line (the rotation lines 1–3 and the mesh harmonics: the healthy
//! drive's strongest lines, and the evidence of `eccentric` and `mesh`) or with a
//! harmonic of another local family of a *different* fundamental (on the FCA 25 the
//! 29th lobe harmonic is order 30, the 30th pin harmonic). What is left is what only
//! that family can raise. Excluded harmonics are listed ([`Family::excluded`]) and
//! shown by `cyclomon orders --families`.
//!
//! The envelope comb leaves out only harmonics shared with another local family:
//! the healthy rotation impulse has an envelope comb at the integer orders too, so a
//! pin fault on one disc shows as a rise of that comb over its calibrated healthy
//! level, which is what the limits measure.
//!
//! The healthy families keep all their lines; a rise there that a raised local comb
//! covers (every line of it a harmonic of the local family: the rotation lines 1–3 of
//! a pin fault on one disc, the mesh lines of a lobe or roller fault, since
//! 58 × 30/29 = 60) is explained by that fault ([`FamilyPlan::explains`]), and the
//! diagnosis does not name it.
//!
//! **Families that cannot be told apart.** Two local families with the same
//! fundamental (on the FCA 25 with fixed roller defects: the disc lobe 60/58 and the
//! output roller 30/29 per disc) strike at the same angles: no spectrum tells them
//! apart, and the diagnosis names both with that reason ([`FamilyPlan::same_train`]).
//! Two families whose fundamentals differ by less than `sep` are not resolved by the
//! block length ([`FamilyPlan::unresolved`]); the pipeline reports it as a warning
//! and in status, with the R that would resolve them.

use super::DriveGeometry;
use super::orders::{CharacteristicOrder, FaultKind, IndicatorKind, OrderOptions};

/// Orders closer than this are the same line whatever the resolution.
const SAME: f64 = 1e-9;

/// The largest envelope half-band [orders], and the number of harmonics of the
/// highest local fundamental it holds at least.
const ENVELOPE_HARMONICS: f64 = 4.0;

/// One family's lines.
#[derive(Debug, Clone, PartialEq)]
pub struct Family {
    /// The component an alarm names (`housing_pin`, `disc_lobe`, `output_roller`,
    /// `eccentric`, `mesh`).
    pub component: &'static str,
    /// The family of the per-order indicators (`rotation` for `eccentric`).
    pub family: &'static str,
    pub fundamental: f64,
    /// A local fault: impulsive, with an envelope comb.
    pub local: bool,
    /// The orders its comb indicator reads.
    pub comb: Vec<f64>,
    /// Harmonics left out of the comb, each with the family it is shared with.
    pub excluded: Vec<(f64, &'static str)>,
    /// The orders its envelope comb reads (empty for healthy families).
    pub envelope: Vec<f64>,
}

impl Family {
    /// The comb indicator's name: `comb_<component>`.
    pub fn comb_name(&self) -> String {
        format!("comb_{}", self.component)
    }

    /// The envelope indicator's name: `env_<component>`.
    pub fn envelope_name(&self) -> String {
        format!("env_{}", self.component)
    }
}

/// Two families the block length cannot tell apart.
#[derive(Debug, Clone, PartialEq)]
pub struct Unresolved {
    pub a: &'static str,
    pub b: &'static str,
    pub order_a: f64,
    pub order_b: f64,
    /// The revolutions per block that would resolve them.
    pub revs_needed: usize,
}

impl std::fmt::Display for Unresolved {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} (order {:.4}) and {} (order {:.4}) are not resolved by this block length: \
             their lines are less than a main lobe and an indicator band apart; \
             use --revs-per-block (analysis.revs_per_block) {} or more",
            self.a, self.order_a, self.b, self.order_b, self.revs_needed
        )
    }
}

/// The family evidence of one drive under one analysis (K, R, window, band).
#[derive(Debug, Clone, PartialEq)]
pub struct FamilyPlan {
    pub families: Vec<Family>,
    /// Two lines closer than this are one [orders].
    pub sep: f64,
    /// Highest order of the order spectrum (0.4·K).
    pub top_order: f64,
    /// Half-width of the demodulation band around the resonance [orders]; the
    /// envelope combs reach up to it.
    pub envelope_half_width: f64,
    pub unresolved: Vec<Unresolved>,
}

/// Harmonics k·f (k ≥ 1) up to `top`.
fn harmonics(f: f64, top: f64) -> Vec<f64> {
    if f.is_nan() || f <= 0.0 {
        return Vec::new();
    }
    let n = (top / f + SAME).floor().max(0.0) as usize;
    (1..=n).map(|k| k as f64 * f).collect()
}

/// The first of `lines` within `sep` of `o`.
fn near(o: f64, lines: &[f64], sep: f64) -> bool {
    lines.iter().any(|l| (l - o).abs() < sep - SAME)
}

impl FamilyPlan {
    /// The plan for `drive` with order options `opts`, K samples per revolution, R
    /// revolutions per block, a window main lobe of `main_lobe_bins` half-width and
    /// indicator bands of ± `band_bins`.
    pub fn new(
        drive: &DriveGeometry,
        opts: &OrderOptions,
        samples_per_rev: usize,
        revs_per_block: usize,
        main_lobe_bins: f64,
        band_bins: usize,
    ) -> Self {
        let r = revs_per_block.max(1) as f64;
        let sep = (main_lobe_bins + band_bins as f64) / r;
        let top = 0.4 * samples_per_rev as f64;
        let local: Vec<(FaultKind, f64)> = FaultKind::ALL
            .iter()
            .map(|&k| {
                let discs = match k {
                    FaultKind::HousingPin => opts.pin_fault_discs,
                    FaultKind::OutputRoller => opts.roller_fault_discs,
                    FaultKind::DiscLobe => 1,
                };
                (
                    k,
                    drive.fault_order(k, discs, opts.kinematics, opts.roller_defect),
                )
            })
            .collect();
        let highest = local.iter().map(|(_, f)| *f).fold(0.0, f64::max);
        let half = (ENVELOPE_HARMONICS * highest)
            .ceil()
            .max(ENVELOPE_HARMONICS);
        let rotation: Vec<f64> = vec![1.0, 2.0, 3.0];
        let z = f64::from(drive.pins);
        let mesh = harmonics(z, top);
        let mut families = Vec::new();
        for &(kind, f) in &local {
            let mut comb = Vec::new();
            let mut excluded = Vec::new();
            for o in harmonics(f, top) {
                let with = if near(o, &rotation, sep) {
                    Some("eccentric")
                } else if near(o, &mesh, sep) {
                    Some("mesh")
                } else {
                    local
                        .iter()
                        .filter(|(k, g)| *k != kind && (g - f).abs() > SAME)
                        .find(|(_, g)| near(o, &harmonics(*g, top + 1.0), sep))
                        .map(|(k, _)| k.as_str())
                };
                match with {
                    Some(w) => excluded.push((o, w)),
                    None => comb.push(o),
                }
            }
            let envelope = harmonics(f, half)
                .into_iter()
                .filter(|&o| {
                    !local
                        .iter()
                        .filter(|(k, g)| *k != kind && (g - f).abs() > SAME)
                        .any(|(_, g)| near(o, &harmonics(*g, half + 1.0), sep))
                })
                .collect();
            families.push(Family {
                component: kind.as_str(),
                family: kind.as_str(),
                fundamental: f,
                local: true,
                comb,
                excluded,
                envelope,
            });
        }
        families.push(Family {
            component: "eccentric",
            family: "rotation",
            fundamental: 1.0,
            local: false,
            comb: rotation.into_iter().filter(|&o| o <= top).collect(),
            excluded: Vec::new(),
            envelope: Vec::new(),
        });
        families.push(Family {
            component: "mesh",
            family: "mesh",
            fundamental: z,
            local: false,
            comb: mesh,
            excluded: Vec::new(),
            envelope: Vec::new(),
        });
        let mut unresolved = Vec::new();
        for (i, a) in families.iter().enumerate() {
            for b in &families[i + 1..] {
                let d = (a.fundamental - b.fundamental).abs();
                if d > SAME && d < sep - SAME {
                    unresolved.push(Unresolved {
                        a: a.component,
                        b: b.component,
                        order_a: a.fundamental,
                        order_b: b.fundamental,
                        revs_needed: ((main_lobe_bins + band_bins as f64) / d - 1e-6).ceil()
                            as usize,
                    });
                }
            }
        }
        Self {
            families,
            sep,
            top_order: top,
            envelope_half_width: half,
            unresolved,
        }
    }

    pub fn family(&self, component: &str) -> Option<&Family> {
        self.families.iter().find(|f| f.component == component)
    }

    /// Whether two components strike at the same angles (same fundamental): no
    /// spectrum can tell them apart.
    pub fn same_train(&self, a: &str, b: &str) -> bool {
        match (self.family(a), self.family(b)) {
            (Some(x), Some(y)) => {
                a != b && x.local && y.local && (x.fundamental - y.fundamental).abs() <= SAME
            }
            _ => false,
        }
    }

    /// Whether the lines of `explained` are all harmonics of local family `by`, so
    /// that a fault of `by` raises them too.
    pub fn explains(&self, by: &str, explained: &str) -> bool {
        let (Some(y), Some(x)) = (self.family(by), self.family(explained)) else {
            return false;
        };
        if !y.local || x.local || x.comb.is_empty() {
            return false;
        }
        let h = harmonics(y.fundamental, self.top_order + 1.0);
        x.comb.iter().all(|&o| near(o, &h, self.sep))
    }

    /// Whether `component` is one of the pairs the block length does not resolve.
    pub fn is_unresolved(&self, component: &str) -> bool {
        self.unresolved
            .iter()
            .any(|u| u.a == component || u.b == component)
    }

    /// The family indicators: `comb_<component>` for each family with a comb,
    /// `env_<component>` for each local family with envelope harmonics; `order` is the
    /// fundamental, `suspect` the component.
    pub fn indicators(&self) -> Vec<CharacteristicOrder> {
        let mut out = Vec::new();
        for f in &self.families {
            if !f.comb.is_empty() {
                out.push(CharacteristicOrder {
                    name: f.comb_name(),
                    family: f.family,
                    order: f.fundamental,
                    suspect: f.component,
                    kind: IndicatorKind::Comb {
                        harmonics: f.comb.clone(),
                    },
                });
            }
        }
        for f in &self.families {
            if !f.envelope.is_empty() {
                out.push(CharacteristicOrder {
                    name: f.envelope_name(),
                    family: f.family,
                    order: f.fundamental,
                    suspect: f.component,
                    kind: IndicatorKind::Envelope {
                        harmonics: f.envelope.clone(),
                    },
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::orders::RollerDefect;

    fn fca25(r: usize) -> FamilyPlan {
        FamilyPlan::new(
            &DriveGeometry::fca25g29(),
            &OrderOptions::default(),
            512,
            r,
            2.0,
            1,
        )
    }

    fn has(v: &[f64], o: f64) -> bool {
        v.iter().any(|x| (x - o).abs() < 1e-9)
    }

    #[test]
    fn fca25_combs_leave_out_shared_harmonics() {
        let p = fca25(87);
        assert!((p.sep - 3.0 / 87.0).abs() < 1e-12);
        let pin = p.family("housing_pin").unwrap();
        // Rotation lines, mesh lines and the lobe/roller harmonics 29·30/29 = 30 out.
        for o in [1.0, 2.0, 3.0, 30.0, 60.0, 90.0, 120.0, 180.0] {
            assert!(!has(&pin.comb, o), "{o}");
        }
        assert!(has(&pin.comb, 4.0) && has(&pin.comb, 35.0) && has(&pin.comb, 204.0));
        assert!(pin.excluded.contains(&(30.0, "disc_lobe")));
        assert!(pin.excluded.contains(&(60.0, "mesh")));
        let lobe = p.family("disc_lobe").unwrap();
        // 29·30/29 = 30 is a pin harmonic, 58·30/29 = 60 a mesh line; the rest stay,
        // 1/29 order = 3 bins from the nearest integer.
        assert!(!has(&lobe.comb, 30.0) && !has(&lobe.comb, 60.0));
        assert!(has(&lobe.comb, 30.0 / 29.0) && has(&lobe.comb, 34.0 * 30.0 / 29.0));
        assert_eq!(lobe.comb.len(), 197 - 6);
        // Lobe and roller: the same train, the same comb.
        let roller = p.family("output_roller").unwrap();
        assert_eq!(lobe.comb, roller.comb);
        assert!(p.same_train("disc_lobe", "output_roller"));
        assert!(!p.same_train("disc_lobe", "housing_pin"));
        // Envelope half-band 5 orders: pin 1..5, lobe 1.03..4.14.
        assert_eq!(p.envelope_half_width, 5.0);
        assert_eq!(pin.envelope, [1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(lobe.envelope.len(), 4);
        assert!(p.unresolved.is_empty());
        // Explained rises: the rotation lines by a one-disc pin fault, the mesh lines by
        // any local fault (60 = 60·1 = 58·30/29), never the other way round.
        assert!(p.explains("housing_pin", "eccentric"));
        assert!(p.explains("housing_pin", "mesh"));
        assert!(p.explains("output_roller", "mesh"));
        assert!(!p.explains("disc_lobe", "eccentric"));
        assert!(!p.explains("eccentric", "housing_pin"));
        let names: Vec<String> = p.indicators().into_iter().map(|o| o.name).collect();
        assert_eq!(
            names,
            [
                "comb_housing_pin",
                "comb_disc_lobe",
                "comb_output_roller",
                "comb_eccentric",
                "comb_mesh",
                "env_housing_pin",
                "env_disc_lobe",
                "env_output_roller"
            ]
        );
    }

    #[test]
    fn short_blocks_leave_families_unresolved() {
        // R = 29: 1/29 order = 1 bin between order 1 and 30/29, under L + b = 3 bins.
        let p = fca25(29);
        let u: Vec<(&str, &str)> = p.unresolved.iter().map(|u| (u.a, u.b)).collect();
        assert!(u.contains(&("housing_pin", "disc_lobe")), "{u:?}");
        assert!(u.contains(&("disc_lobe", "eccentric")), "{u:?}");
        assert!(p.unresolved.iter().all(|u| u.revs_needed == 87));
        assert!(p.is_unresolved("output_roller"));
        assert!(!p.is_unresolved("mesh"));
        assert!(p.unresolved[0].to_string().contains("87 or more"));
    }

    #[test]
    fn three_disc_pin_and_free_sleeve_roller() {
        let p = FamilyPlan::new(
            &DriveGeometry::fca25g29(),
            &OrderOptions {
                pin_fault_discs: 3,
                roller_defect: RollerDefect::FreeSleeve,
                ..OrderOptions::default()
            },
            512,
            87,
            2.0,
            1,
        );
        let pin = p.family("housing_pin").unwrap();
        assert_eq!(pin.fundamental, 3.0);
        assert!(!has(&pin.comb, 3.0) && has(&pin.comb, 6.0));
        assert!(!p.explains("housing_pin", "eccentric"));
        assert!(!p.same_train("disc_lobe", "output_roller"));
        let roller = p.family("output_roller").unwrap();
        assert!((roller.fundamental - 1.2414).abs() < 1e-4);
        // The envelope reaches 4 × 3 orders.
        assert_eq!(p.envelope_half_width, 12.0);
    }
}
