//! Issue 11 item 4: the diagnostic-power study's own code (`cyclomon::pipeline::power`,
//! run by `examples/diagnostic_power.rs`) on a tiny configuration: the daemon's default
//! machine at a constant 4 Hz, 5120 Hz, SNR 10 dB, the pipeline judging every block.
//!
//! * a strong one-disc pin fault is detected within 10 blocks, named `housing_pin` first,
//!   its own order risen, and the localisation (against the run's healthy warm-up) names
//!   the damaged pin;
//! * a fault far under the +6 dB severity raises nothing, and neither does a healthy run;
//! * the per-order comparison is read from the same run;
//! * the +6 dB severity solves the power sum of a line and a fault (analytic).

use cyclomon::model::profile::MotionProfile;
use cyclomon::pipeline::power::{
    Family, PowerSettings, TrialSpec, run_healthy, run_localisation_trial, run_parallel, run_trial,
    six_db_severity,
};
use cyclomon::service::config::Settings;

fn settings() -> PowerSettings {
    let s = Settings::defaults().expect("defaults");
    PowerSettings {
        analysis: s.analysis.clone(),
        thresholds: s.thresholds.clone(),
        alarms: s.alarms.clone(),
        machine: s.machines[0].clone(),
        fs_hz: 5120.0,
        profile: MotionProfile::Constant { speed_hz: 4.0 },
        mean_speed_hz: 4.0,
        warmup_blocks: 4,
        window_blocks: 10,
        localise: true,
        localise_false_alarm: 1e-3,
    }
}

#[test]
fn a_strong_fault_is_found_and_named_a_weak_one_and_a_healthy_drive_raise_nothing() {
    let s = settings();
    let sigma = s.noise_sigma(10.0).expect("sigma");
    assert!(sigma > 0.0 && sigma.is_finite());
    let spec = |severity: f64, seed: u64| TrialSpec {
        family: Family::PinOneDisc,
        snr_db: 10.0,
        sigma,
        severity,
        seed,
        localise: true,
    };
    // Severity 100 lifts the pin's order ~15 dB; 0.3 is ~30 dB under the +6 dB severity (~13).
    let specs = [spec(100.0, 1), spec(100.0, 2), spec(0.3, 1), spec(0.3, 2)];
    let trials = run_parallel(&specs, 2, &|sp| run_trial(&s, *sp), &|_, _| {});
    let trials: Vec<_> = trials.into_iter().map(|t| t.expect("trial")).collect();
    for t in &trials[..2] {
        assert!(t.detected(), "strong fault not detected: {t:#?}");
        assert!(t.detected_block.unwrap() <= 10, "{t:#?}");
        assert!(t.right_first(), "strong fault: suspects {:?}", t.suspects);
        assert!(t.order_rise_db > 6.0, "{t:#?}");
        assert!(!t.alarm_before_onset, "{t:#?}");
        assert!((1..=60).contains(&t.position), "{t:#?}");
        assert_eq!(t.located_right(), Some(true), "{t:#?}");
    }
    // The two seeds damage different pins (the position is drawn from the seed).
    assert_ne!(trials[0].position, trials[1].position);
    for t in &trials[2..] {
        assert!(!t.detected(), "weak fault raised an alarm: {t:#?}");
        assert!(
            !t.old_detected(),
            "weak fault raised the per-order alarm: {t:#?}"
        );
        assert!(t.order_rise_db.abs() < 3.0, "{t:#?}");
    }
    let h = run_healthy(&s, sigma, 9, 20).expect("healthy run");
    assert_eq!(h.judged_blocks, 20);
    assert_eq!(h.alarms, 0, "{h:#?}");
    assert_eq!(h.old_alarms, 0, "{h:#?}");
    assert!(
        h.closest_family_db < 0.0 && h.closest_family_db > -20.0,
        "{h:#?}"
    );
}

/// A line of healthy level h0 (noise-free) under a fault of amplitude a·s in its own
/// band: v(s) = √(h0² + (a·s)²). With noise in the band the healthy level is h; the
/// +6 dB target √(3h² + h0²) is reached at s = √3·h/a.
#[test]
fn six_db_severity_solves_the_power_sum() {
    let (h0, a) = (2e-3, 1e-4);
    let mut calls = 0;
    let mut v = |s: f64| {
        calls += 1;
        Ok((h0 * h0 + (a * s) * (a * s)).sqrt())
    };
    let healthy = [2e-3, 3e-3, 1e-2];
    let r = six_db_severity(&mut v, &healthy).expect("solved");
    for (x, h) in r.iter().zip(healthy) {
        let want = 3f64.sqrt() * h / a;
        assert!(
            (x.severity / want - 1.0).abs() < 0.01,
            "{} vs {want}",
            x.severity
        );
        assert!((x.target - (3.0 * h * h + h0 * h0).sqrt()).abs() < 1e-15);
    }
    assert!(calls < 80, "{calls} evaluations");
    // A fault that never gets there is an error naming the target.
    let e = six_db_severity(&mut |_| Ok(1e-3), &[1.0]).unwrap_err();
    assert!(e.contains("lifts the order"), "{e}");
}

#[test]
fn families_parse_by_name_and_say_what_is_allowed() {
    for f in Family::ALL {
        assert_eq!(f.as_str().parse::<Family>(), Ok(f));
    }
    let e = "pin".parse::<Family>().unwrap_err();
    assert!(e.contains("housing_pin_1disc"), "{e}");
    assert_eq!(Family::PinAllDiscs.discs(3), 3);
    assert_eq!(Family::OutputRoller.component(), "output_roller");
}

#[test]
fn parallel_results_keep_their_order() {
    let items: Vec<u64> = (0..50).collect();
    let r = run_parallel(&items, 3, &|&i| i * i, &|_, _| {});
    assert_eq!(r, items.iter().map(|i| i * i).collect::<Vec<_>>());
}

/// At ±20 % every 8 s a local fault's strikes ring the resonance at every order it sweeps
/// (29–44 here): that energy lands between every comb's lines alike, and above the band a
/// local fault's lines are attenuated. A swinging block's local combs therefore leave out
/// the orders from the resonance at the block's top speed up
/// (`dsp::analysis::swept_orders`). With whole combs the same runs named the pin
/// `eccentric` and the lobe `mesh` (docs/diagnostic-power.md); with the cut, a strong pin
/// fault is named `housing_pin` and a strong lobe fault `disc_lobe`, with the default
/// per-block floor and with the healthy floor frozen (`thresholds.noise_floor_blocks`).
#[test]
fn under_a_swinging_speed_pin_and_lobe_faults_are_named_by_the_combs_under_the_resonance() {
    let mut s = settings();
    s.profile = MotionProfile::Sine {
        mean_hz: 4.0,
        amplitude_hz: 0.8,
        frequency_hz: 1.0 / 8.0,
    };
    s.localise = false;
    assert_eq!(s.thresholds.noise_floor_blocks, 0, "the default");
    let sigma = s.noise_sigma(10.0).expect("sigma");
    // +12 dB over each family's +6 dB severity at SNR 10 dB (docs/diagnostic-power.md),
    // two positions each.
    let specs: Vec<TrialSpec> = [(Family::PinOneDisc, 53.0), (Family::DiscLobe, 36.0)]
        .into_iter()
        .flat_map(|(family, severity)| {
            [1001, 1002].into_iter().map(move |seed| TrialSpec {
                family,
                snr_db: 10.0,
                sigma,
                severity,
                seed,
                localise: false,
            })
        })
        .collect();
    let run = |s: &PowerSettings| -> Vec<_> {
        run_parallel(&specs, 2, &|sp| run_trial(s, *sp), &|_, _| {})
            .into_iter()
            .map(|t| t.expect("trial"))
            .collect()
    };
    let mut frozen = s.clone();
    frozen.thresholds.noise_floor_blocks = 3;
    for t in run(&s).into_iter().chain(run(&frozen)) {
        assert!(t.detected(), "{t:#?}");
        assert!(!t.alarm_before_onset, "{t:#?}");
        assert!(t.right_first(), "{t:#?}");
    }
}

/// The localisation under the study's swing (±20 % around 4 Hz every 8 s), alone
/// (`--localise-only`): at the +6 dB severity of each family at SNR 10 dB
/// (docs/diagnostic-power.md: 13.3, 3.8, 9.0, 3.35) the part is located on two seeds each,
/// the all-disc pin among its three look-alikes; a healthy run per family is not
/// significant. The ring fit alone located none of the one-disc pins and lobes of the
/// quick study's seeds 1000…1003 at this point (docs/localisation.md, step 6).
#[test]
fn under_a_swinging_speed_the_part_is_located_and_a_healthy_drive_is_quiet() {
    let mut s = settings();
    s.profile = MotionProfile::Sine {
        mean_hz: 4.0,
        amplitude_hz: 0.8,
        frequency_hz: 1.0 / 8.0,
    };
    let sigma = s.noise_sigma(10.0).expect("sigma");
    let mut specs = Vec::new();
    for (family, severity) in [
        (Family::PinOneDisc, 13.3),
        (Family::PinAllDiscs, 3.8),
        (Family::DiscLobe, 9.0),
        (Family::OutputRoller, 3.35),
    ] {
        for (seed, severity) in [(1000, severity), (1001, severity), (5000, 0.0)] {
            specs.push(TrialSpec {
                family,
                snr_db: 10.0,
                sigma,
                severity,
                seed,
                localise: true,
            });
        }
    }
    let trials = run_parallel(&specs, 2, &|sp| run_localisation_trial(&s, *sp), &|_, _| {});
    for t in trials.into_iter().map(|t| t.expect("trial")) {
        let (significant, _) = t.location.expect("tested");
        if t.spec.severity > 0.0 {
            assert_eq!(t.located_right(), Some(true), "{t:#?}");
        } else {
            assert!(!significant, "healthy: {t:#?}");
        }
        assert!(t.detected_block.is_none(), "no block pipeline: {t:#?}");
    }
}
