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
    Family, PowerSettings, SIX_DB_TOLERANCE, TrialSpec, noise_free_value, run_healthy,
    run_localisation_trial, run_parallel, run_trial, six_db_per_position, six_db_severity,
    trial_position,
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
        // The pin comb over its alert, risen over the warm-up.
        assert!(t.comb_peak_db > 0.0 && t.comb_rise_db > 6.0, "{t:#?}");
        assert!(
            t.closest_db >= t.comb_peak_db && t.closest_blocks_over >= 3,
            "{t:#?}"
        );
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
        assert!(t.comb_peak_db < 0.0 && t.comb_rise_db.abs() < 3.0, "{t:#?}");
        assert!(t.closest_db < 0.0 && t.closest_blocks_over == 0, "{t:#?}");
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
    let r = six_db_severity(&mut v, &healthy, 10.0).expect("solved");
    for (x, h) in r.iter().zip(healthy) {
        let want = 3f64.sqrt() * h / a;
        assert!(
            (x.severity / want - 1.0).abs() < 1e-6,
            "{} vs {want}",
            x.severity
        );
        assert!((x.target - (3.0 * h * h + h0 * h0).sqrt()).abs() < 1e-15);
    }
    // 0, the probe, twice the probe, and one check per target.
    assert_eq!(calls, 6, "{calls} evaluations");
    // A fault that never gets there is an error naming the target.
    let e = six_db_severity(&mut |_| Ok(1e-3), &[1.0], 10.0).unwrap_err();
    assert!(e.contains("lifts the order"), "{e}");
}

/// A pin fault's line adds as a phasor to the healthy line at the pin's phase φ:
/// v(s)² = v0² + 2·v0·a·s·cos φ + a²·s². Against the phase (cos φ < 0) the line first
/// drops, so a rise of +6 dB needs more severity than in phase; the root of
/// a²s² + 2·v0·a·cos φ·s + v0² − T² = 0 is known. Three values fix the quadratic and one
/// more confirms each root, at every phase.
#[test]
fn six_db_severity_finds_the_phasor_root_at_every_phase() {
    let (v0, a) = (1.5e-3, 2.5e-4);
    let healthy = [3.2e-3, 1.8e-3, 1.55e-3];
    for phi_deg in [0.0, 60.0, 90.0, 135.0, 180.0] {
        let c = f64::cos(phi_deg * std::f64::consts::PI / 180.0);
        let mut calls = 0;
        let mut v = |s: f64| {
            calls += 1;
            Ok((v0 * v0 + 2.0 * v0 * a * s * c + a * a * s * s).sqrt())
        };
        let r = six_db_severity(&mut v, &healthy, 10.0).expect("solved");
        for (x, h) in r.iter().zip(healthy) {
            let t2 = 3.0 * h * h + v0 * v0;
            let want = (-v0 * c + (v0 * v0 * c * c - v0 * v0 + t2).sqrt()) / a;
            assert!(
                (x.severity / want - 1.0).abs() < 1e-6,
                "φ {phi_deg}°: {} vs {want}",
                x.severity
            );
        }
        assert_eq!(calls, 6, "φ {phi_deg}°: {calls} evaluations");
    }
    // In phase a smaller severity suffices than against it.
    let at = |c: f64| {
        six_db_severity(
            &mut |s| Ok((v0 * v0 + 2.0 * v0 * a * s * c + a * a * s * s).sqrt()),
            &[1.8e-3],
            10.0,
        )
        .expect("solved")[0]
            .severity
    };
    assert!(at(1.0) < at(0.0) && at(0.0) < at(-1.0));
}

/// A value that is not a quadratic in the severity's power (an amplitude average of
/// blocks, say: v = v0 + a·s^1.5) is still solved to the tolerance: the quadratic is
/// fitted again through the values nearest the target, and the root checked.
#[test]
fn six_db_severity_converges_when_the_power_is_not_a_quadratic() {
    let (v0, a) = (1e-3, 1e-5);
    let f = |s: f64| v0 + a * s.powf(1.5);
    let healthy = [2e-3];
    let mut calls = 0;
    let r = six_db_severity(
        &mut |s| {
            calls += 1;
            Ok(f(s))
        },
        &healthy,
        10.0,
    )
    .expect("solved");
    // Refitted, not the grid's last resort (33 values and more).
    assert!(calls <= 9, "{calls} evaluations");
    let target = (3.0 * 4e-6 + v0 * v0).sqrt();
    let want = ((target - v0) / a).powf(1.0 / 1.5);
    assert!(
        (f(r[0].severity) / target - 1.0).abs() <= 1e-3,
        "{} vs {want}",
        r[0].severity
    );
    assert!((r[0].severity / want - 1.0).abs() < 3e-3);
    assert!(six_db_severity(&mut |s| Ok(f(s)), &healthy, 0.0).is_err());
}

/// On the simulator under the study's swing, the +6 dB severity is found per damaged
/// part: the parts the seeds 1000 and 1001 draw (pins 1 and 15) need severities apart by
/// more than 2 dB (the pin's line adds to the rotation line at its own phase), and at
/// each the noise-free per-order value stands on the target.
#[test]
fn the_six_db_severity_is_found_per_part_on_the_simulator() {
    let mut s = settings();
    s.profile = MotionProfile::Sine {
        mean_hz: 4.0,
        amplitude_hz: 0.8,
        frequency_hz: 1.0 / 8.0,
    };
    let parts: Vec<u32> = [1000, 1001]
        .iter()
        .map(|&seed| trial_position(&s, Family::PinOneDisc, seed))
        .collect();
    assert_eq!(parts, [1, 15], "the parts the study's first seeds draw");
    // A healthy level with noise 1 dB over the noise-free one.
    let v0 = noise_free_value(&s, Family::PinOneDisc, 0.0, 1, 5).expect("healthy");
    let h = v0 * 10f64.powf(1.0 / 20.0);
    let r = six_db_per_position(&s, Family::PinOneDisc, &[h], &parts, 2).expect("searched");
    assert!(r.position_dependent, "{r:#?}");
    assert_eq!(r.positions.len(), 2);
    for &p in &parts {
        let x = r.at(p).expect("searched part")[0];
        assert!((x.target - (3.0 * h * h + v0 * v0).sqrt()).abs() < 1e-12 * x.target);
        let v = noise_free_value(&s, Family::PinOneDisc, x.severity, p, 5).expect("value");
        assert!(
            (v / x.target - 1.0).abs() <= SIX_DB_TOLERANCE,
            "part {p}: {v} against {}",
            x.target
        );
    }
    let (lo, hi) = r.range(0);
    assert!(20.0 * (hi / lo).log10() > 2.0, "{lo} .. {hi}");
    assert!(r.at(7).is_none());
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
