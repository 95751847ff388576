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

// ---------------------------------------------------------------------------------
// Diagnosis per component, from the family evidence (docs/alarms.md, "One alarm per
// suspected component").
// ---------------------------------------------------------------------------------

/// One family indicator of a judged block, as the component diagnosis reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct FamilyReading<'a> {
    pub indicator: &'a str,
    /// The component the indicator belongs to.
    pub component: &'a str,
    /// The announced (held) condition level: delays, hysteresis and latching applied.
    pub level: Level,
    pub value: f64,
    pub alert: f64,
    pub danger: f64,
    /// The healthy level the limits stand on (the alert limit ÷ the alert factor).
    pub healthy: f64,
}

/// One indicator that rose, by how much over its alert limit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evidence {
    pub indicator: String,
    pub level: Level,
    pub value: f64,
    pub alert: f64,
    pub danger: f64,
    /// 20·log10(value / alert) [dB]: > 0 over the alert limit.
    pub over_alert_db: f64,
}

/// One suspected component of a finding.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Suspect {
    pub component: &'static str,
    pub level: Level,
    /// The largest `over_alert_db` of its raised evidence [dB].
    pub score: f64,
    /// Its raised indicators, strongest first.
    pub evidence: Vec<Evidence>,
}

/// One alarm's worth of diagnosis: the component it is named after, its level, the
/// suspects ranked (one, or the few the evidence cannot separate) and why (several suspects, or the part the synchronous average located).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// The alarm name: the first suspect's component.
    pub component: &'static str,
    pub level: Level,
    pub suspects: Vec<Suspect>,
    /// Why more than one suspect remains, or why the synchronous average named this one
    /// (rule 6); empty otherwise.
    pub reason: String,
}

impl Finding {
    /// The evidence of the first suspect that rose most: the value and limits an alarm
    /// shows.
    pub fn top(&self) -> Option<&Evidence> {
        self.suspects.first().and_then(|s| s.evidence.first())
    }

    pub fn score(&self) -> f64 {
        self.suspects.first().map_or(f64::NAN, |s| s.score)
    }
}

fn rank(s: &str) -> usize {
    SUSPECTS
        .iter()
        .position(|k| *k == s)
        .unwrap_or(SUSPECTS.len())
}

/// The fraction of a healthy family's rise [dB over its healthy level] that a local
/// family covering its lines must show to explain it. A fault striking at the rotation's
/// angles scales every integer harmonic alike, so both rise by the same dB; an unbalance
/// raises the low lines alone, and the local comb stays at its healthy level (0 dB).
pub const EXPLAINED_RISE_FRACTION: f64 = 0.5;

/// The findings of one block from the family indicators (docs/alarms.md, whose rule
/// numbers these follow):
///
/// 1. a component is raised when one of its family indicators is (`alert`/`danger`,
///    announced); its level is the highest, its score the largest dB over the alert
///    limit;
/// 2. a local family raised by its envelope alone, whose comb rose under half as much
///    as another local family's comb, which rose at least as much as that envelope, is
///    not named (the other's strikes modulate the resonance band at every order);
/// 3. a raised healthy family (`eccentric`, `mesh`) whose lines are all harmonics of a
///    local fault that rose along with them (by at least [`EXPLAINED_RISE_FRACTION`] of
///    their rise in dB over the healthy level, raised or not yet) is explained by it and
///    not named: a pin fault on one disc raises the rotation lines, a lobe or roller
///    fault the mesh lines; an unbalanced crank raises the rotation lines alone, and is
///    named;
/// 4. a raised healthy family struck along by a local family of the same fundamental
///    that has no reading of its own (no comb at this block length) is one finding with
///    it, the local fault first, with that reason;
/// 5. raised local families that strike at the same angles (the same fundamental) are
///    one finding: no spectrum can tell them apart, so both are named, ranked by score
///    (ties in the fixed order of [`SUSPECTS`]), with that reason;
/// 6. findings are ordered by level, then score.
pub fn diagnose_components(
    plan: &crate::drive::families::FamilyPlan,
    readings: &[FamilyReading<'_>],
) -> Vec<Finding> {
    let over = |r: &FamilyReading<'_>| 20.0 * (r.value / r.alert).log10();
    // Every family's largest rise over its healthy level [dB] (raised or not).
    let rise_of = |component: &str| {
        readings
            .iter()
            .filter(|r| r.component == component && r.value.is_finite() && r.healthy > 0.0)
            .map(|r| 20.0 * (r.value / r.healthy).log10())
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let mut raised: Vec<Suspect> = Vec::new();
    for f in &plan.families {
        let mut evidence: Vec<Evidence> = readings
            .iter()
            .filter(|r| r.component == f.component && r.level.is_raised())
            .map(|r| Evidence {
                indicator: r.indicator.to_owned(),
                level: r.level,
                value: r.value,
                alert: r.alert,
                danger: r.danger,
                over_alert_db: over(r),
            })
            .collect();
        if evidence.is_empty() {
            continue;
        }
        evidence.sort_by(|a, b| b.over_alert_db.total_cmp(&a.over_alert_db));
        raised.push(Suspect {
            component: f.component,
            level: evidence.iter().map(|e| e.level).max().unwrap_or(Level::Ok),
            score: evidence[0].over_alert_db,
            evidence,
        });
    }
    // 1b. A local family raised by its envelope alone, while another local family's comb
    // rose at least as much and its own comb rose under half of that, reads the other's
    // strikes: a strike train that starts, stops or changes within a block modulates the
    // resonance band at every order, its own and the others' (a strong pin fault's onset
    // lifted env_disc_lobe before the pin's alarm came, tests/daemon_zenoh.rs).
    let rise_ind = |name: &str| {
        readings
            .iter()
            .filter(|r| r.indicator == name && r.value.is_finite() && r.healthy > 0.0)
            .map(|r| 20.0 * (r.value / r.healthy).log10())
            .fold(f64::NEG_INFINITY, f64::max)
    };
    raised.retain(|s| {
        let Some(x) = plan.family(s.component).filter(|f| f.local) else {
            return true;
        };
        let comb = x.comb_name();
        if s.evidence.iter().any(|e| e.indicator == comb) {
            return true;
        }
        let env_rise = s
            .evidence
            .iter()
            .map(|e| rise_ind(&e.indicator))
            .fold(f64::NEG_INFINITY, f64::max);
        let own = rise_ind(&comb);
        !plan.families.iter().any(|y| {
            let ry = rise_ind(&y.comb_name());
            y.local
                && y.component != x.component
                && !plan.same_train(y.component, x.component)
                && ry > 0.0
                && ry >= env_rise
                && own < EXPLAINED_RISE_FRACTION * ry
        })
    });
    // 2. Explained rises: a local family that covers the lines and rose along with them
    // (at least EXPLAINED_RISE_FRACTION of their rise, raised or about to be).
    let locals: Vec<(&'static str, f64)> = plan
        .families
        .iter()
        .filter(|f| f.local)
        .map(|f| (f.component, rise_of(f.component)))
        .collect();
    raised.retain(|s| {
        let rise = rise_of(s.component);
        !locals.iter().any(|(l, r)| {
            plan.explains(l, s.component) && *r > 0.0 && *r >= EXPLAINED_RISE_FRACTION * rise
        })
    });
    // 2b. A raised healthy family that a local family with the same fundamental strikes
    // along with (a pin on one or two discs: once per input revolution, at the crank's
    // angles), where that local family has no reading of its own in this configuration
    // (a block too short for its comb to keep a line: every harmonic shares a band with
    // another family's), cannot be told from it: both are named, with the same evidence,
    // the local fault first (ties rank in the order of SUSPECTS).
    let mut twins: Vec<(&'static str, &'static str)> = Vec::new();
    let healthy_raised: Vec<Suspect> = raised
        .iter()
        .filter(|s| plan.family(s.component).is_some_and(|f| !f.local))
        .cloned()
        .collect();
    for h in &healthy_raised {
        let Some(hf) = plan.family(h.component) else {
            continue;
        };
        for l in plan.families.iter().filter(|f| f.local) {
            let same = (l.fundamental - hf.fundamental).abs() <= 1e-9;
            let unread = rise_of(l.component) == f64::NEG_INFINITY;
            if same && unread && !raised.iter().any(|s| s.component == l.component) {
                twins.push((l.component, h.component));
                raised.push(Suspect {
                    component: l.component,
                    ..h.clone()
                });
            }
        }
    }
    let twin = |a: &str, b: &str| {
        twins
            .iter()
            .any(|&(l, h)| (l, h) == (a, b) || (h, l) == (a, b))
    };
    // 3. Same trains.
    let mut findings: Vec<Finding> = Vec::new();
    let mut taken = vec![false; raised.len()];
    for i in 0..raised.len() {
        if taken[i] {
            continue;
        }
        let mut group = vec![raised[i].clone()];
        for j in i + 1..raised.len() {
            let (a, b) = (raised[i].component, raised[j].component);
            if !taken[j] && (plan.same_train(a, b) || twin(a, b)) {
                taken[j] = true;
                group.push(raised[j].clone());
            }
        }
        group.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then(rank(a.component).cmp(&rank(b.component)))
        });
        let twin_pair = group
            .iter()
            .flat_map(|a| group.iter().map(move |b| (a.component, b.component)))
            .find(|&(a, b)| twins.contains(&(a, b)));
        let reason = if let Some((l, h)) = twin_pair {
            let order = plan.family(h).map_or(f64::NAN, |f| f.fundamental);
            format!(
                "{l} strikes at the {h}'s angles on this drive (order {order:.4} per input \
                 revolution) and has no line of its own at this block length (each of its \
                 harmonics shares a band with another family's): the {h}'s lines cannot tell \
                 them apart; a longer block (analysis.revs_per_block) gives it its comb"
            )
        } else if group.len() > 1 {
            let names: Vec<&str> = group.iter().map(|s| s.component).collect();
            let order = plan
                .family(group[0].component)
                .map_or(f64::NAN, |f| f.fundamental);
            format!(
                "{} strike at the same angles on this drive (order {order:.4} per input \
                 revolution): no spectrum tells them apart",
                names.join(" and ")
            )
        } else {
            String::new()
        };
        findings.push(Finding {
            component: group[0].component,
            level: group.iter().map(|s| s.level).max().unwrap_or(Level::Ok),
            suspects: group,
            reason,
        });
    }
    sort_findings(&mut findings);
    findings
}

/// What a local family's synchronous-average test says at a block (docs/alarms.md, rule 6;
/// `pipeline::localisation`): an impulse at one of its parts' angles, significant at the
/// test's false-alarm rate, with a one-line account of it; tested and not significant; or
/// not tested (no reference yet, too few revolutions, no angle).
#[derive(Debug, Clone, PartialEq)]
pub enum Synchronous {
    Located(String),
    NotSignificant,
    Untested,
}

/// One line on a located part, for a finding's reason: `pin 7 (statistic 1.20e6 over its
/// limit 12.61 at a false-alarm rate of 1e-3)`, `pin 7|27|47` when the angle cannot tell
/// those apart.
pub fn located_account(
    family: &str,
    index: u32,
    candidates: &[u32],
    statistic: f64,
    limit: f64,
    false_alarm: f64,
) -> String {
    let part = match family {
        "housing_pin" => "pin",
        "disc_lobe" => "lobe",
        "output_roller" => "roller",
        other => other,
    };
    let index = if candidates.len() > 1 {
        candidates
            .iter()
            .map(u32::to_string)
            .collect::<Vec<_>>()
            .join("|")
    } else {
        index.to_string()
    };
    let num = |x: f64| {
        if x.abs() >= 1e4 || (x != 0.0 && x.abs() < 1e-2) {
            format!("{x:.2e}")
        } else {
            format!("{x:.2}")
        }
    };
    format!(
        "{part} {index} (statistic {} over its limit {} at a false-alarm rate of {false_alarm:.0e})",
        num(statistic),
        num(limit)
    )
}

/// Findings worst first: level, then score, then the fixed order of [`SUSPECTS`].
fn sort_findings(findings: &mut [Finding]) {
    findings.sort_by(|a, b| {
        b.level
            .cmp(&a.level)
            .then(b.score().total_cmp(&a.score()))
            .then(rank(a.component).cmp(&rank(b.component)))
    });
}

/// Rule 6 of docs/alarms.md: where the spectra leave the part ambiguous, the synchronous
/// average decides. `test(family)` runs (or recalls) the synchronous test of a local
/// family; it is asked only for the findings below, each family at most once.
///
/// * A finding named after a healthy family (`eccentric`, `mesh`) whose lines are all
///   harmonics of a local family ([`FamilyPlan::explains`]): when that family's test
///   locates an impulse, the finding is that family's — the strikes of a part at fixed
///   angles raise those lines (a pin on one disc, once per revolution: the rotation
///   lines), while an unbalance or a mesh change leaves no impulse in the average. The
///   finding keeps its evidence and level, and says why in its reason.
/// * A finding whose suspects are all local families raised by their envelopes alone
///   (no comb of theirs over its limit): when none of its own families' tests locates
///   an impulse and another local family's does, the envelope reads that family's
///   strikes (a train at one angle modulates the resonance band at every order): the
///   finding is dropped when that family has a finding of its own, and is renamed to it
///   otherwise.
///
/// Every other finding is kept as it is, and so is every finding when no test locates
/// anything (before the reference is learned, or an unbalance).
///
/// [`FamilyPlan::explains`]: crate::drive::families::FamilyPlan::explains
pub fn confirm_by_synchronous_average(
    plan: &crate::drive::families::FamilyPlan,
    findings: Vec<Finding>,
    test: &mut dyn FnMut(&'static str) -> Synchronous,
) -> Vec<Finding> {
    let mut asked: Vec<(&'static str, Synchronous)> = Vec::new();
    let mut outcome = |family: &'static str| -> Synchronous {
        if let Some((_, s)) = asked.iter().find(|(f, _)| *f == family) {
            return s.clone();
        }
        let s = test(family);
        asked.push((family, s.clone()));
        s
    };
    let locals: Vec<&'static str> = plan
        .families
        .iter()
        .filter(|f| f.local)
        .map(|f| f.component)
        .collect();
    let raised: Vec<&'static str> = findings
        .iter()
        .flat_map(|f| f.suspects.iter().map(|s| s.component))
        .collect();
    let mut out: Vec<Finding> = Vec::with_capacity(findings.len());
    for f in findings {
        let healthy = plan.family(f.component).is_some_and(|x| !x.local);
        if healthy {
            let by = locals
                .iter()
                .copied()
                .filter(|l| plan.explains(l, f.component))
                .find_map(|l| match outcome(l) {
                    Synchronous::Located(why) => Some((l, why)),
                    _ => None,
                });
            match by {
                Some((l, why)) => out.push(renamed(f, l, &why, false)),
                None => out.push(f),
            }
            continue;
        }
        let local = f
            .suspects
            .iter()
            .all(|s| plan.family(s.component).is_some_and(|x| x.local));
        let envelope_only = local
            && f.suspects.iter().all(|s| {
                let comb = format!("comb_{}", s.component);
                !s.evidence.iter().any(|e| e.indicator == comb)
            });
        if !envelope_only {
            out.push(f);
            continue;
        }
        let own: Vec<&'static str> = f.suspects.iter().map(|s| s.component).collect();
        if own
            .iter()
            .any(|c| matches!(outcome(c), Synchronous::Located(_)))
        {
            out.push(f);
            continue;
        }
        let other = locals
            .iter()
            .copied()
            .filter(|l| !own.contains(l) && own.iter().all(|c| !plan.same_train(c, l)))
            .find_map(|l| match outcome(l) {
                Synchronous::Located(why) => Some((l, why)),
                _ => None,
            });
        match other {
            Some((l, _)) if raised.contains(&l) => {}
            Some((l, why)) => out.push(renamed(f, l, &why, true)),
            None => out.push(f),
        }
    }
    sort_findings(&mut out);
    out
}

/// `f` named after local family `by`, with its evidence and level, and the reason:
/// `envelope` when `f` was raised by local families' envelopes alone, else by a healthy
/// family's lines.
fn renamed(f: Finding, by: &'static str, why: &str, envelope: bool) -> Finding {
    let lines: Vec<&str> = f
        .suspects
        .iter()
        .flat_map(|s| s.evidence.iter().map(|e| e.indicator.as_str()))
        .collect();
    let names: Vec<&str> = f.suspects.iter().map(|s| s.component).collect();
    let reason = if envelope {
        format!(
            "the synchronous average locates {by} at {why} and no {}: {} read its strikes \
             (a train of strikes at one angle modulates the resonance band at every order)",
            names.join(" or "),
            lines.join(", ")
        )
    } else {
        format!(
            "the synchronous average locates {by} at {why}: {} rose with its strikes, and {} \
             alone would leave no impulse in the average",
            lines.join(", "),
            names.join(" or ")
        )
    };
    let evidence: Vec<Evidence> = f.suspects.iter().flat_map(|s| s.evidence.clone()).collect();
    let score = evidence
        .iter()
        .map(|e| e.over_alert_db)
        .fold(f64::NEG_INFINITY, f64::max);
    Finding {
        component: by,
        level: f.level,
        suspects: vec![Suspect {
            component: by,
            level: f.level,
            score,
            evidence,
        }],
        reason,
    }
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

    mod components {
        use super::super::*;
        use crate::drive::DriveGeometry;
        use crate::drive::families::FamilyPlan;
        use crate::drive::orders::OrderOptions;

        fn plan() -> FamilyPlan {
            FamilyPlan::new(
                &DriveGeometry::fca25g29(),
                &OrderOptions::default(),
                512,
                87,
                2.0,
                1,
            )
        }

        fn reading<'a>(indicator: &'a str, component: &'a str, value: f64) -> FamilyReading<'a> {
            let level = if value > 2.0 {
                Level::Danger
            } else if value > 1.0 {
                Level::Alert
            } else {
                Level::Ok
            };
            FamilyReading {
                indicator,
                component,
                level,
                value,
                alert: 1.0,
                danger: 2.0,
                healthy: 0.5,
            }
        }

        #[test]
        fn a_pin_fault_explains_the_rotation_lines() {
            let p = plan();
            let r = [
                reading("comb_housing_pin", "housing_pin", 3.0),
                reading("env_housing_pin", "housing_pin", 1.5),
                reading("comb_eccentric", "eccentric", 2.5),
                reading("comb_mesh", "mesh", 1.2),
                reading("comb_disc_lobe", "disc_lobe", 0.5),
            ];
            let f = diagnose_components(&p, &r);
            assert_eq!(f.len(), 1, "{f:?}");
            assert_eq!(f[0].component, "housing_pin");
            assert_eq!(f[0].level, Level::Danger);
            assert_eq!(f[0].suspects.len(), 1);
            assert!(f[0].reason.is_empty());
            let e = &f[0].suspects[0].evidence;
            assert_eq!(e[0].indicator, "comb_housing_pin");
            assert!((f[0].score() - 20.0 * 3f64.log10()).abs() < 1e-12);
            assert_eq!(e.len(), 2);
        }

        fn tested<'a>(
            located: &'static [&'static str],
            asked: &'a mut Vec<&'static str>,
        ) -> impl FnMut(&'static str) -> Synchronous + 'a {
            move |family| {
                asked.push(family);
                if located.contains(&family) {
                    Synchronous::Located(format!("{family} 2"))
                } else {
                    Synchronous::NotSignificant
                }
            }
        }

        #[test]
        fn rotation_lines_with_a_located_pin_are_the_pin() {
            // A pin on one disc struck away from the crank's impulse: the rotation lines
            // rise, the pin comb hardly (docs/alarms.md, rule 6).
            let p = plan();
            let r = [
                reading("comb_housing_pin", "housing_pin", 0.6),
                reading("comb_eccentric", "eccentric", 1.5),
            ];
            let f = diagnose_components(&p, &r);
            assert_eq!(f[0].component, "eccentric");
            let mut asked = Vec::new();
            let c =
                confirm_by_synchronous_average(&p, f, &mut tested(&["housing_pin"], &mut asked));
            assert_eq!(
                asked,
                ["housing_pin"],
                "only the family whose harmonics they are"
            );
            assert_eq!(c.len(), 1, "{c:?}");
            assert_eq!(c[0].component, "housing_pin");
            assert_eq!(c[0].level, Level::Alert);
            assert_eq!(c[0].suspects.len(), 1);
            assert_eq!(c[0].suspects[0].evidence[0].indicator, "comb_eccentric");
            assert!(c[0].reason.contains("housing_pin 2"), "{}", c[0].reason);
            assert!(c[0].reason.contains("comb_eccentric"), "{}", c[0].reason);
        }

        #[test]
        fn rotation_lines_without_an_impulse_stay_the_eccentric() {
            let p = plan();
            let r = [
                reading("comb_housing_pin", "housing_pin", 0.55),
                reading("comb_eccentric", "eccentric", 1.5),
            ];
            let f = diagnose_components(&p, &r);
            let mut asked = Vec::new();
            let c = confirm_by_synchronous_average(&p, f.clone(), &mut tested(&[], &mut asked));
            assert_eq!(c, f);
            let untested =
                confirm_by_synchronous_average(&p, f.clone(), &mut |_| Synchronous::Untested);
            assert_eq!(untested, f);
        }

        #[test]
        fn an_envelope_alone_with_another_family_located_is_that_family() {
            // A pin struck between the crank's impulses modulates the resonance band at
            // the lobe's orders too: env_disc_lobe and env_housing_pin both rise, no comb.
            let p = plan();
            let r = [
                reading("env_disc_lobe", "disc_lobe", 1.8),
                reading("env_output_roller", "output_roller", 1.8),
                reading("env_housing_pin", "housing_pin", 1.05),
                reading("comb_housing_pin", "housing_pin", 0.5),
                reading("comb_disc_lobe", "disc_lobe", 0.5),
            ];
            let f = diagnose_components(&p, &r);
            assert_eq!(f.len(), 2, "{f:?}");
            assert_eq!(f[0].component, "disc_lobe");
            let mut asked = Vec::new();
            let c = confirm_by_synchronous_average(
                &p,
                f.clone(),
                &mut tested(&["housing_pin"], &mut asked),
            );
            assert_eq!(c.len(), 1, "{c:?}");
            assert_eq!(c[0].component, "housing_pin");
            assert!(
                c[0].reason.is_empty(),
                "the pin's own finding is kept as it was"
            );
            // Without the pin's own finding, the lobe's is renamed to the pin.
            let alone: Vec<Finding> = f
                .iter()
                .filter(|x| x.component != "housing_pin")
                .cloned()
                .collect();
            let mut asked = Vec::new();
            let c = confirm_by_synchronous_average(
                &p,
                alone,
                &mut tested(&["housing_pin"], &mut asked),
            );
            assert_eq!(c.len(), 1);
            assert_eq!(c[0].component, "housing_pin");
            assert!(c[0].reason.contains("env_disc_lobe"), "{}", c[0].reason);
            // The lobe located itself: kept.
            let mut asked = Vec::new();
            let c = confirm_by_synchronous_average(
                &p,
                f.clone(),
                &mut tested(&["disc_lobe", "housing_pin"], &mut asked),
            );
            assert_eq!(c, f);
        }

        #[test]
        fn a_comb_over_its_limit_is_not_put_to_the_test() {
            let p = plan();
            let r = [
                reading("comb_disc_lobe", "disc_lobe", 1.5),
                reading("comb_output_roller", "output_roller", 1.5),
            ];
            let f = diagnose_components(&p, &r);
            let mut asked = Vec::new();
            let c = confirm_by_synchronous_average(
                &p,
                f.clone(),
                &mut tested(&["housing_pin"], &mut asked),
            );
            assert_eq!(c, f);
            assert!(asked.is_empty(), "{asked:?}");
        }

        #[test]
        fn an_eccentric_alone_is_named_alone() {
            let p = plan();
            let r = [
                reading("comb_housing_pin", "housing_pin", 0.55),
                reading("comb_eccentric", "eccentric", 1.5),
            ];
            let f = diagnose_components(&p, &r);
            assert_eq!(f.len(), 1);
            assert_eq!(f[0].component, "eccentric");
        }

        #[test]
        fn lobe_and_roller_are_one_finding_with_the_reason() {
            let p = plan();
            let r = [
                reading("comb_disc_lobe", "disc_lobe", 1.5),
                reading("comb_output_roller", "output_roller", 1.5),
                reading("comb_mesh", "mesh", 1.5),
            ];
            let f = diagnose_components(&p, &r);
            assert_eq!(f.len(), 1, "{f:?}");
            let names: Vec<&str> = f[0].suspects.iter().map(|s| s.component).collect();
            assert_eq!(names, ["disc_lobe", "output_roller"]);
            assert!(f[0].reason.contains("same angles"), "{}", f[0].reason);
            // A true mesh fault (no local comb raised) is named.
            let f = diagnose_components(&p, &[reading("comb_mesh", "mesh", 1.5)]);
            assert_eq!(f[0].component, "mesh");
        }

        /// tests/daemon_zenoh.rs: a strong pin fault's onset lifts the lobe's envelope
        /// comb (a strike train that starts within a block modulates the resonance band
        /// at every order) before the pin's alarm: the pin is named, not the lobe.
        #[test]
        fn an_envelope_rise_under_another_familys_comb_is_not_named() {
            let p = plan();
            let r = [
                reading("comb_housing_pin", "housing_pin", 1.9),
                reading("env_disc_lobe", "disc_lobe", 1.1),
                reading("comb_disc_lobe", "disc_lobe", 0.5),
            ];
            let f = diagnose_components(&p, &r);
            let names: Vec<&str> = f.iter().map(|f| f.component).collect();
            assert_eq!(names, ["housing_pin"], "{f:?}");
            // The pin's comb over its alert but not announced yet (its on-delay runs):
            // nothing is named until it is.
            let r = [
                FamilyReading {
                    level: Level::Ok,
                    ..reading("comb_housing_pin", "housing_pin", 1.9)
                },
                reading("env_disc_lobe", "disc_lobe", 1.1),
            ];
            assert!(diagnose_components(&p, &r).is_empty());
            // A lobe fault (its envelope first, the pin's comb at its healthy level) is named.
            let r = [
                reading("comb_housing_pin", "housing_pin", 0.52),
                reading("env_disc_lobe", "disc_lobe", 1.5),
                reading("comb_disc_lobe", "disc_lobe", 0.8),
            ];
            let f = diagnose_components(&p, &r);
            assert_eq!(f[0].component, "disc_lobe", "{f:?}");
        }

        /// tests/cli_calibrate.rs: at R = 4 the one-disc pin comb keeps no harmonic (each
        /// is within a band of a lobe harmonic) and the pin strikes at the crank's angle:
        /// the rotation lines cannot tell them apart, so both are named, the pin first.
        #[test]
        fn a_pin_without_a_comb_of_its_own_is_named_with_the_rotation_lines() {
            let p = FamilyPlan::new(
                &DriveGeometry::fca25g29(),
                &OrderOptions::default(),
                512,
                4,
                2.0,
                1,
            );
            assert!(p.family("housing_pin").unwrap().comb.is_empty());
            let r = [
                reading("comb_eccentric", "eccentric", 1.5),
                reading("comb_mesh", "mesh", 0.5),
            ];
            let f = diagnose_components(&p, &r);
            assert_eq!(f.len(), 1, "{f:?}");
            assert_eq!(f[0].component, "housing_pin");
            let names: Vec<&str> = f[0].suspects.iter().map(|s| s.component).collect();
            assert_eq!(names, ["housing_pin", "eccentric"]);
            assert!(
                f[0].reason.contains("no line of its own"),
                "{}",
                f[0].reason
            );
            assert_eq!(f[0].top().unwrap().indicator, "comb_eccentric");
            // With its comb (R = 87) at the healthy level: the crank alone.
            let r = [
                reading("comb_housing_pin", "housing_pin", 0.5),
                reading("comb_eccentric", "eccentric", 1.5),
            ];
            let f = diagnose_components(&plan(), &r);
            let names: Vec<&str> = f[0].suspects.iter().map(|s| s.component).collect();
            assert_eq!(names, ["eccentric"]);
        }

        #[test]
        fn two_separate_faults_are_two_findings_worst_first() {
            let p = plan();
            let r = [
                reading("comb_disc_lobe", "disc_lobe", 1.5),
                reading("comb_housing_pin", "housing_pin", 2.5),
            ];
            let f = diagnose_components(&p, &r);
            let names: Vec<&str> = f.iter().map(|f| f.component).collect();
            assert_eq!(names, ["housing_pin", "disc_lobe"]);
            assert!(diagnose_components(&p, &[]).is_empty());
        }
    }
}
