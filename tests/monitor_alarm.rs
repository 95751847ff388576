//! The alarm state machine against sequence tables: delays, hysteresis, latching,
//! `not_ok`, `inactive`, and a long healthy run that must raise nothing.

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::{CharacteristicOrder, OrderOptions};
use cyclomon::monitor::alarm::MACHINE;
use cyclomon::monitor::{
    AlarmConfig, BaselineSource, BlockInput, CacheConfig, Calibration, CalibrationCache,
    CalibrationError, Factor, Hysteresis, Level, Lookup, MachineAlarms, NotOkReason,
    OperatingPoint, QualityVerdict, ScaleMode, SpeedWindow, ThresholdFactors, Transition,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// One indicator `mesh_1` at order 60 with alert 1.0, danger 2.0.
fn one() -> Vec<CharacteristicOrder> {
    vec![CharacteristicOrder {
        name: "mesh_1".into(),
        family: "mesh",
        order: 60.0,
        suspect: "mesh",
        kind: Default::default(),
    }]
}

/// A source whose baselines are 0.5 for every indicator: alert 1.0, danger 2.0 with factors 2 and 4.
struct Flat(Vec<String>);

impl BaselineSource for Flat {
    fn baseline(&self, _: &OperatingPoint) -> Result<Vec<(String, f64)>, CalibrationError> {
        Ok(self.0.iter().map(|n| (n.clone(), 0.5)).collect())
    }
}

fn calibration(indicators: &[CharacteristicOrder], at: OperatingPoint) -> Calibration {
    let names: Vec<String> = indicators.iter().map(|o| o.name.clone()).collect();
    let mut cfg = CacheConfig::new("fca25g29", names.clone());
    cfg.factors = ThresholdFactors::new(Factor::Ratio(2.0), Factor::Ratio(4.0)).unwrap();
    cfg.scale = ScaleMode::ModelUnits;
    let mut cache = CalibrationCache::new(cfg).unwrap();
    let bin = cache.bins().bin_of(&at).unwrap();
    let Lookup::Start(job) = cache.request(bin) else {
        panic!()
    };
    cache.complete(job.run(&Flat(names))).unwrap();
    cache.get(&bin).unwrap().clone()
}

fn cfg(on: u32, off: u32, h: Hysteresis, latching: bool) -> AlarmConfig {
    AlarmConfig {
        on_delay: on,
        off_delay: off,
        hysteresis: h,
        latching,
        quality_on_delay: 1,
        quality_off_delay: 2,
        window: SpeedWindow {
            min_hz: 1.0,
            max_hz: 20.0,
            hysteresis_hz: 0.2,
        },
    }
}

const P: OperatingPoint = OperatingPoint {
    speed_hz: 4.0,
    torque_nm: 10.0,
};

struct Rig {
    alarms: MachineAlarms,
    cal: Calibration,
    t: i64,
    all: Vec<Transition>,
}

impl Rig {
    fn new(c: AlarmConfig) -> Self {
        let ind = one();
        Self {
            alarms: MachineAlarms::new("m1", &ind, c).unwrap(),
            cal: calibration(&ind, P),
            t: 0,
            all: Vec::new(),
        }
    }

    /// One block; returns the transitions it caused.
    fn block(&mut self, values: &[f64], speed: f64, q: QualityVerdict) -> Vec<Transition> {
        self.t += 1;
        let b = BlockInput {
            block_start_ns: self.t * 1_000,
            block_end_ns: self.t * 1_000 + 999,
            time_ns: self.t * 1_000 + 1_500,
            point: OperatingPoint::new(speed, 10.0),
            quality: q,
            values,
            noise_floor: &[],
        };
        let mut out = Vec::new();
        self.alarms.process_block(&b, Some(&self.cal), &mut out);
        self.all.extend(out.iter().cloned());
        out
    }

    fn value(&mut self, v: f64) -> Vec<Transition> {
        self.block(&[v], 4.0, QualityVerdict::Good)
    }

    fn level(&self) -> Level {
        self.alarms.status().indicators[0].level
    }

    /// Runs `values`, returns the level after each block.
    fn run(&mut self, values: &[f64]) -> Vec<Level> {
        values
            .iter()
            .map(|v| {
                self.value(*v);
                self.level()
            })
            .collect()
    }
}

use Level::{Alert as A, Danger as D, Ok as O};

/// Transitions must chain: each one's previous level is the level before it.
fn assert_chained(all: &[Transition]) {
    let mut by: std::collections::HashMap<&str, Level> = std::collections::HashMap::new();
    for t in all {
        let prev = by.get(t.indicator.as_str()).copied().unwrap_or(Level::Ok);
        assert_eq!(t.previous_level, prev, "{t:?}");
        assert_ne!(t.level, t.previous_level, "{t:?}");
        by.insert(&t.indicator, t.level);
    }
}

#[test]
fn on_delay_and_off_delay_with_fractional_hysteresis() {
    // alert 1.0 (clears under 0.9), danger 2.0 (clears under 1.8).
    let mut r = Rig::new(cfg(2, 3, Hysteresis::Fraction(0.1), false));
    #[rustfmt::skip]
    let table: &[(f64, Level)] = &[
        (0.5, O), (1.5, O), (0.5, O),          // one block over: not enough
        (1.5, O), (1.5, A),                    // two in a row: alert
        (1.0, A),                              // exactly at the limit: not over, not under the clear
        (0.95, A), (0.89, A), (0.89, A),       // 0.95 is above the clear limit 0.9: the run starts at 0.89
        (0.89, O),                             // third block under 0.9: ok
        (2.5, O), (2.5, D),                    // two over danger: straight to danger
        (1.85, D), (1.7, D), (1.7, D), (1.5, A), // under 1.8 three times (1.7, 1.7, 1.5): alert
        (2.1, A), (2.1, D),                    // and back up
        (0.5, D), (0.5, D), (0.5, O),          // three under 0.9 from danger: straight to ok
        (1.1, O), (0.9, O), (1.1, O), (0.9, O), // alternating never raises
    ];
    let values: Vec<f64> = table.iter().map(|(v, _)| *v).collect();
    let want: Vec<Level> = table.iter().map(|(_, l)| *l).collect();
    assert_eq!(r.run(&values), want);
    // One transition per change, each chained.
    let changes = want.windows(2).filter(|w| w[0] != w[1]).count() + usize::from(want[0] != O);
    assert_eq!(r.all.len(), changes);
    assert_chained(&r.all);
    let lv: Vec<(Level, Level)> = r.all.iter().map(|t| (t.previous_level, t.level)).collect();
    assert_eq!(lv, [(O, A), (A, O), (O, D), (D, A), (A, D), (D, O)]);
}

#[test]
fn db_hysteresis() {
    // 6.0206 dB = ×0.5: alert 1.0 clears under 0.5; on 1, off 1.
    let mut r = Rig::new(cfg(1, 1, Hysteresis::Db(20.0 * 2f64.log10()), false));
    #[rustfmt::skip]
    let table: &[(f64, Level)] = &[
        (1.01, A), (0.6, A), (0.51, A), (0.49, O), (1.2, A), (0.9, A), (2.01, D), (1.01, D), (0.99, A), (0.4, O),
    ];
    let values: Vec<f64> = table.iter().map(|(v, _)| *v).collect();
    let want: Vec<Level> = table.iter().map(|(_, l)| *l).collect();
    assert_eq!(r.run(&values), want);
    assert_chained(&r.all);
}

#[test]
fn a_transition_carries_the_alarm_fields() {
    let mut r = Rig::new(cfg(1, 1, Hysteresis::Fraction(0.1), false));
    let t = r.value(1.5);
    assert_eq!(t.len(), 1);
    let t = &t[0];
    assert_eq!(t.machine, "m1");
    assert_eq!(t.indicator, "mesh_1");
    assert_eq!(t.order, 60.0);
    assert_eq!(t.suspect, "mesh");
    assert_eq!((t.previous_level, t.level), (O, A));
    assert_eq!(t.value, 1.5);
    assert!((t.alert - 1.0).abs() < 1e-12 && (t.danger - 2.0).abs() < 1e-12);
    assert_eq!((t.speed_hz, t.torque_nm), (4.0, 10.0));
    assert_eq!(
        (t.block_start_ns, t.block_end_ns, t.time_ns),
        (1_000, 1_999, 2_500)
    );
    assert_eq!(t.calibration_id, "fca25g29-s4.0-t10.0-v1");
    assert_eq!(t.reason, None);
    let json = serde_json::to_value(t).unwrap();
    for key in cyclomon::service::codec::ALARM_JSON_KEYS {
        assert!(json.get(key).is_some(), "{key}");
    }
    assert_eq!(json["level"], "alert");
    assert_eq!(json["previous_level"], "ok");
}

#[test]
fn latching_holds_until_acknowledged() {
    let mut r = Rig::new(cfg(1, 2, Hysteresis::Fraction(0.1), true));
    assert_eq!(r.run(&[2.5, 0.1, 0.1, 0.1, 1.5]), [D, D, D, D, D]);
    let st = r.alarms.status();
    assert!(st.indicators[0].latched);
    // The live level is alert now (1.5): acknowledging falls to it, not to ok.
    let mut out = Vec::new();
    assert_eq!(
        r.alarms.acknowledge(Some("mesh_1"), 99, &mut out).unwrap(),
        1
    );
    assert_eq!(out.len(), 1);
    assert_eq!(
        (out[0].previous_level, out[0].level, out[0].time_ns),
        (D, A, 99)
    );
    assert_eq!(r.level(), A);
    // A second acknowledgement does nothing.
    out.clear();
    assert_eq!(r.alarms.acknowledge(None, 100, &mut out).unwrap(), 0);
    assert!(out.is_empty());
    // Live clears after two blocks, but latched alert stays; then acknowledged to ok.
    assert_eq!(r.run(&[0.1, 0.1, 0.1]), [A, A, A]);
    assert_eq!(r.alarms.acknowledge(None, 101, &mut out).unwrap(), 1);
    assert_eq!(r.level(), O);
    assert!(!r.alarms.status().indicators[0].latched);
    // Raising still works while latched (alert → danger).
    assert_eq!(r.run(&[1.5, 2.5, 0.1]), [A, D, D]);
    let e = r.alarms.acknowledge(Some("nope"), 0, &mut out).unwrap_err();
    assert!(e.to_string().contains("mesh_1"));
}

#[test]
fn not_ok_suppresses_and_recovers() {
    let mut r = Rig::new(cfg(2, 2, Hysteresis::Fraction(0.1), false));
    assert_eq!(r.run(&[1.5, 1.5]), [O, A]);
    // Clipping: one machine transition, the indicator is not judged.
    let clip = QualityVerdict::not_ok(NotOkReason::Clipping);
    let t = r.block(&[5.0], 4.0, clip);
    assert_eq!(t.len(), 1);
    assert_eq!(t[0].indicator, MACHINE);
    assert_eq!((t[0].previous_level, t[0].level), (O, Level::NotOk));
    assert_eq!(t[0].reason, Some(NotOkReason::Clipping));
    let st = r.alarms.status();
    assert_eq!(st.level, Level::NotOk);
    assert_eq!(st.reason, Some(NotOkReason::Clipping));
    assert_eq!(st.indicators[0].level, Level::NotOk);
    assert_eq!(st.indicators[0].condition_level, A);
    assert_eq!(r.alarms.diagnosis(0.01).level, Level::NotOk);
    // Still bad, other reason: no transition, status follows the reason.
    assert!(
        r.block(&[5.0], 4.0, QualityVerdict::not_ok(NotOkReason::Nan))
            .is_empty()
    );
    assert_eq!(r.alarms.status().reason, Some(NotOkReason::Nan));
    // Values that would raise danger are never judged while not ok …
    for _ in 0..10 {
        assert!(r.block(&[5.0], 4.0, clip).is_empty());
    }
    // … nor during the first good block of the recovery (quality_off_delay = 2).
    assert!(r.value(5.0).is_empty());
    let t = r.value(5.0);
    assert_eq!(t.len(), 1, "{t:?}");
    assert_eq!(
        (t[0].indicator.as_str(), t[0].previous_level, t[0].level),
        (MACHINE, Level::NotOk, O)
    );
    assert_eq!(r.level(), A);
    // The recovery block is judged, and the runs started afresh there: danger
    // (on_delay = 2) comes with the next block, not before.
    assert_eq!(r.value(5.0)[0].level, D);
    assert_chained(&r.all);
}

#[test]
fn a_bad_block_breaks_a_run_even_before_not_ok_is_announced() {
    let mut c = cfg(2, 2, Hysteresis::Fraction(0.1), false);
    c.quality_on_delay = 3;
    let mut r = Rig::new(c);
    r.value(1.5);
    let gap = QualityVerdict::not_ok(NotOkReason::Gap);
    assert!(r.block(&[1.5], 4.0, gap).is_empty());
    assert_eq!(r.alarms.machine_level(), O);
    assert!(r.value(1.5).is_empty());
    assert_eq!(r.value(1.5)[0].level, A);
    // Three bad blocks in a row: not_ok.
    assert!(r.block(&[1.5], 4.0, gap).is_empty());
    assert!(r.block(&[1.5], 4.0, gap).is_empty());
    assert_eq!(r.block(&[1.5], 4.0, gap)[0].level, Level::NotOk);
}

#[test]
fn nan_speed_is_a_missing_encoder() {
    let mut r = Rig::new(cfg(1, 1, Hysteresis::Fraction(0.1), false));
    let t = r.block(&[0.1], f64::NAN, QualityVerdict::Good);
    assert_eq!(t[0].level, Level::NotOk);
    assert_eq!(t[0].reason, Some(NotOkReason::EncoderMissing));
}

#[test]
fn inactive_outside_the_speed_window_with_hysteresis() {
    // Window 1..20 Hz, 0.2 Hz hysteresis.
    let mut r = Rig::new(cfg(1, 1, Hysteresis::Fraction(0.1), false));
    // The first block is judged against the plain window.
    let t = r.block(&[0.1], 0.9, QualityVerdict::Good);
    assert_eq!(
        (t[0].indicator.as_str(), t[0].level),
        (MACHINE, Level::Inactive)
    );
    // Inactive values are not judged.
    assert!(r.block(&[9.0], 0.5, QualityVerdict::Good).is_empty());
    assert_eq!(r.alarms.status().indicators[0].level, Level::Inactive);
    assert_eq!(r.alarms.diagnosis(0.01).level, Level::Inactive);
    // Back inside the plain window: active, judged at once.
    let t = r.block(&[1.5], 1.0, QualityVerdict::Good);
    assert_eq!(t.len(), 2);
    assert_eq!((t[0].indicator.as_str(), t[0].level), (MACHINE, O));
    assert_eq!((t[1].indicator.as_str(), t[1].level), ("mesh_1", A));
    // Jitter below min_hz but within the hysteresis stays active.
    for s in [0.95, 0.85, 1.05, 0.81, 0.9] {
        assert!(r.block(&[1.5], s, QualityVerdict::Good).is_empty(), "{s}");
    }
    // Below 0.8 Hz: inactive; the alert is held, not cleared.
    let t = r.block(&[0.1], 0.79, QualityVerdict::Good);
    assert_eq!((t[0].previous_level, t[0].level), (O, Level::Inactive));
    assert_eq!(r.alarms.status().indicators[0].condition_level, A);
    // And back with 0.9 Hz: still inactive (must be inside [1, 20]).
    assert!(r.block(&[0.1], 0.9, QualityVerdict::Good).is_empty());
    // Over-speed and reversal.
    assert_eq!(r.block(&[0.1], -4.0, QualityVerdict::Good)[0].level, O);
    assert_eq!(
        r.block(&[0.1], 20.3, QualityVerdict::Good)[0].level,
        Level::Inactive
    );
    assert_chained(&r.all);
}

#[test]
fn no_ready_calibration_judges_nothing() {
    let ind = one();
    let mut m =
        MachineAlarms::new("m1", &ind, cfg(1, 1, Hysteresis::Fraction(0.1), false)).unwrap();
    let b = BlockInput {
        block_start_ns: 0,
        block_end_ns: 1,
        time_ns: 2,
        point: P,
        quality: QualityVerdict::Good,
        values: &[100.0],
        noise_floor: &[],
    };
    let mut out = Vec::new();
    m.process_block(&b, None, &mut out);
    assert!(out.is_empty());
    // A learning calibration neither.
    let names = vec!["mesh_1".to_owned()];
    let mut c = CacheConfig::new("fca25g29", names.clone());
    c.scale = ScaleMode::Learned { blocks: 5 };
    let mut cache = CalibrationCache::new(c).unwrap();
    let bin = cache.bins().bin_of(&P).unwrap();
    let Lookup::Start(job) = cache.request(bin) else {
        panic!()
    };
    cache.complete(job.run(&Flat(names))).unwrap();
    m.process_block(&b, cache.get(&bin), &mut out);
    assert!(out.is_empty());
    let st = m.status();
    assert!(matches!(
        st.calibration_state,
        Some(cyclomon::monitor::CalibrationState::Learning { have: 0, need: 5 })
    ));
    // Values of the wrong length are not a panic.
    let short = BlockInput { values: &[], ..b };
    m.process_block(&short, cache.get(&bin), &mut out);
    assert!(out.is_empty());
}

#[test]
fn a_new_calibration_restarts_the_runs() {
    let mut r = Rig::new(cfg(2, 1, Hysteresis::Fraction(0.1), false));
    r.value(1.5);
    // Same limits, other bin (other id): the run over alert starts again.
    r.cal = calibration(&one(), OperatingPoint::new(8.0, 10.0));
    assert!(r.value(1.5).is_empty());
    assert_eq!(r.value(1.5)[0].calibration_id, "fca25g29-s8.0-t10.0-v1");
}

#[test]
fn settings_are_validated() {
    let ind = one();
    let mut c = cfg(0, 1, Hysteresis::Fraction(0.1), false);
    assert_eq!(
        MachineAlarms::new("m", &ind, c).unwrap_err().key,
        "alarm.on_delay"
    );
    c.on_delay = 1;
    c.hysteresis = Hysteresis::Fraction(1.0);
    assert_eq!(
        MachineAlarms::new("m", &ind, c).unwrap_err().key,
        "alarm.hysteresis"
    );
    c.hysteresis = Hysteresis::Db(-1.0);
    assert_eq!(
        MachineAlarms::new("m", &ind, c).unwrap_err().key,
        "alarm.hysteresis"
    );
    c.hysteresis = Hysteresis::Db(1.0);
    c.window.max_hz = 0.5;
    assert_eq!(
        MachineAlarms::new("m", &ind, c).unwrap_err().key,
        "alarm.window.max_hz"
    );
    // From TOML, with the hysteresis in dB, unknown keys refused.
    let c: AlarmConfig = toml::from_str(
        "on_delay = 4\noff_delay = 6\nhysteresis = \"1 dB\"\nlatching = true\n[window]\nmin_hz = 1.0\nmax_hz = 30.0\n",
    )
    .unwrap();
    assert_eq!((c.on_delay, c.off_delay, c.latching), (4, 6, true));
    assert_eq!(c.hysteresis, Hysteresis::Db(1.0));
    assert!(toml::from_str::<AlarmConfig>("on_dlay = 4").is_err());
}

/// The nine indicators of the FCA25 drive, all with a 0.5 baseline.
fn fca25() -> Vec<CharacteristicOrder> {
    DriveGeometry::fca25g29().characteristic_orders(&OrderOptions::default())
}

#[test]
fn a_long_noisy_healthy_run_raises_nothing() {
    // Values scatter around the baseline (0.5) with 2 dB standard deviation; the
    // alert is at +6 dB, i.e. 3 σ: single blocks over it happen, three in a row never.
    let ind = fca25();
    let cal = calibration(&ind, P);
    let run = |on_delay: u32| -> usize {
        let mut m = MachineAlarms::new(
            "m1",
            &ind,
            cfg(on_delay, 5, Hysteresis::Fraction(0.1), false),
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2026);
        let db = Normal::new(0.0, 2.0).unwrap();
        let mut values = vec![0.0; ind.len()];
        let mut out = Vec::new();
        for k in 0..20_000i64 {
            for v in values.iter_mut() {
                *v = 0.5 * 10f64.powf(db.sample(&mut rng) / 20.0);
            }
            let b = BlockInput {
                block_start_ns: k,
                block_end_ns: k,
                time_ns: k,
                point: P,
                quality: QualityVerdict::Good,
                values: &values,
                noise_floor: &[],
            };
            m.process_block(&b, Some(&cal), &mut out);
        }
        assert_eq!(m.diagnosis(0.01).level, Level::Ok);
        out.len()
    };
    assert_eq!(run(3), 0);
    // The same data without an on-delay does raise: the test can fail.
    assert!(run(1) > 100);
}

#[test]
fn random_sequences_obey_the_delays() {
    // Property: whenever a level is raised, the last on_delay judged values were over
    // its limit; whenever it falls, the last off_delay were under the cleared limit.
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let step = Normal::new(0.0, 0.35).unwrap();
    for &(on, off) in &[(1u32, 1u32), (2, 3), (4, 2), (5, 5)] {
        let mut r = Rig::new(cfg(on, off, Hysteresis::Fraction(0.1), false));
        let mut hist: Vec<f64> = Vec::new();
        let mut v: f64 = 1.0;
        for _ in 0..5000 {
            v = (v + step.sample(&mut rng)).clamp(0.0, 3.0);
            hist.push(v);
            for t in r.value(v) {
                let recent = &hist[hist.len() - on.max(off) as usize..];
                let limit = |l: Level| if l == D { 2.0 } else { 1.0 };
                if t.level > t.previous_level {
                    let l = limit(t.level);
                    assert!(
                        recent[recent.len() - on as usize..].iter().all(|x| *x > l),
                        "{t:?} {recent:?}"
                    );
                } else {
                    // Falling from previous: the last off_delay under 0.9 × the limit left.
                    let l = limit(if t.level == O { A } else { D }) * 0.9;
                    assert!(
                        recent[recent.len() - off as usize..].iter().all(|x| *x < l),
                        "{t:?} {recent:?}"
                    );
                }
            }
            if hist.len() > 16 {
                hist.drain(..1);
            }
        }
        assert!(
            r.all.len() > 20,
            "the walk should cross the limits ({on}, {off})"
        );
        assert_chained(&r.all);
    }
}

#[test]
fn status_snapshot_of_every_indicator() {
    let ind = fca25();
    let cal = calibration(&ind, P);
    let mut m =
        MachineAlarms::new("m7", &ind, cfg(1, 1, Hysteresis::Fraction(0.1), false)).unwrap();
    let mut values = vec![0.4; ind.len()];
    values[7] = 1.2; // disc_lobe over its alert
    let b = BlockInput {
        block_start_ns: 10,
        block_end_ns: 20,
        time_ns: 30,
        point: P,
        quality: QualityVerdict::Good,
        values: &values,
        noise_floor: &[],
    };
    let mut out = Vec::new();
    m.process_block(&b, Some(&cal), &mut out);
    assert_eq!(out.len(), 1);
    let st = m.status();
    assert_eq!(st.machine, "m7");
    assert_eq!(st.level, O);
    assert_eq!(st.indicators.len(), 9);
    assert_eq!(st.calibration_id.as_deref(), Some("fca25g29-s4.0-t10.0-v1"));
    let lobe = &st.indicators[7];
    assert_eq!(
        (lobe.indicator.as_str(), lobe.level, lobe.since_ns),
        ("disc_lobe", A, Some(30))
    );
    assert!(st.indicators.iter().filter(|i| i.level == O).count() == 8);
    let d = m.diagnosis(0.01);
    assert_eq!(d.level, A);
    assert_eq!(d.suspects, ["disc_lobe", "output_roller"]);
    let json = serde_json::to_value(&st).unwrap();
    assert_eq!(json["indicators"][7]["level"], "alert");
}

/// Issue 13.4: a latched alert saved before a restart is restored latched, stays latched
/// through healthy blocks with no transition, and falls only when acknowledged.
#[test]
fn a_saved_latch_survives_a_restart_until_acknowledged() {
    let mut r = Rig::new(cfg(2, 2, Hysteresis::Fraction(0.1), true));
    r.run(&[1.5, 1.5, 0.5, 0.5]);
    assert_eq!(r.level(), Level::Alert);
    let st = r.alarms.status();
    assert!(st.indicators[0].latched, "{st:?}");
    let saved = r.alarms.saved();
    let text = serde_json::to_string(&saved).expect("json");
    let back: cyclomon::monitor::alarm::SavedAlarms = serde_json::from_str(&text).expect("parse");
    assert_eq!(back, saved);

    // The restarted process: a new machine, the saved state.
    let mut n = Rig::new(cfg(2, 2, Hysteresis::Fraction(0.1), true));
    let restored = n.alarms.restore(&back);
    assert_eq!((restored.indicators, restored.latched), (1, 1));
    assert!(restored.unknown.is_empty());
    let st = n.alarms.status();
    assert_eq!(st.indicators[0].level, Level::Alert);
    assert!(st.indicators[0].latched);
    assert_eq!(st.indicators[0].since_ns, saved.indicators[0].since_ns);
    assert_eq!(st.indicators[0].alert, 1.0);
    assert!(n.run(&[0.5; 6]).iter().all(|l| *l == Level::Alert));
    assert!(n.all.is_empty(), "{:?}", n.all);
    let mut out = Vec::new();
    assert_eq!(n.alarms.acknowledge(None, 99_000, &mut out).unwrap(), 1);
    assert_eq!(out.len(), 1);
    assert_eq!(
        (out[0].previous_level, out[0].level),
        (Level::Alert, Level::Ok)
    );
}

/// Without latching a restored raised level is not announced again; it clears as usual
/// (after `off_delay` healthy blocks), and a saved indicator the machine no longer has is
/// left out; a condition level saved as machine level is taken as `ok`.
#[test]
fn a_restored_level_clears_as_usual_and_odd_saved_entries_are_left_out() {
    let mut r = Rig::new(cfg(2, 2, Hysteresis::Fraction(0.1), false));
    r.run(&[2.5, 2.5]);
    assert_eq!(r.level(), Level::Danger);
    let mut saved = r.alarms.saved();
    saved
        .indicators
        .push(cyclomon::monitor::alarm::SavedIndicator {
            name: "gone_7".into(),
            live: Level::Alert,
            announced: Level::Alert,
            since_ns: None,
            value: None,
            alert: None,
            danger: None,
        });
    let mut n = Rig::new(cfg(2, 2, Hysteresis::Fraction(0.1), false));
    let restored = n.alarms.restore(&saved);
    assert_eq!(restored.unknown, vec!["gone_7".to_string()]);
    assert_eq!(restored.latched, 0);
    assert_eq!(n.level(), Level::Danger);
    assert!(n.value(2.5).is_empty(), "still danger: nothing to announce");
    n.value(0.5);
    let t = n.value(0.5);
    assert_eq!(t.len(), 1, "{t:?}");
    assert_eq!(
        (t[0].previous_level, t[0].level),
        (Level::Danger, Level::Ok)
    );

    saved.level = Level::Alert;
    let mut m = Rig::new(cfg(2, 2, Hysteresis::Fraction(0.1), false));
    m.alarms.restore(&saved);
    assert_eq!(m.alarms.machine_level(), Level::Ok);
}

/// A machine saved `not_ok` comes back `not_ok` (with its reason) and announces `ok` once
/// good data return: the stream of transitions goes on where it stopped.
#[test]
fn a_restored_not_ok_machine_announces_its_recovery() {
    let mut r = Rig::new(cfg(2, 2, Hysteresis::Fraction(0.1), false));
    r.value(0.5);
    r.block(&[0.5], 4.0, QualityVerdict::not_ok(NotOkReason::Clipping));
    let saved = r.alarms.saved();
    assert_eq!(saved.level, Level::NotOk);
    let mut n = Rig::new(cfg(2, 2, Hysteresis::Fraction(0.1), false));
    n.alarms.restore(&saved);
    assert_eq!(n.alarms.status().reason, Some(NotOkReason::Clipping));
    assert!(n.value(0.5).is_empty());
    let t = n.value(0.5);
    assert_eq!(t.len(), 1, "{t:?}");
    assert_eq!(t[0].indicator, MACHINE);
    assert_eq!((t[0].previous_level, t[0].level), (Level::NotOk, Level::Ok));
}
