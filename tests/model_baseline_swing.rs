//! Issue 11: the model baseline follows the measured speed (docs/calibration.md, "The
//! model follows the measured speed").
//!
//! * the healthy model along a ±20 % speed swing differs from the constant-speed model as
//!   the drive does: the pin comb (which holds harmonic 35 on the SDOF resonance, built up
//!   coherently only at a constant speed) far lower, the lobe comb (between the integer
//!   orders, which the swept resonance fills) far higher, the rotation and mesh lines
//!   (far below the resonance, quasi-static) within about 1 dB;
//! * a steady drive at 4.05 Hz gets the model at 4.05 Hz, not the 4.0 Hz bin centre's;
//! * through the daemon's pipeline at ±20 % every 8 s (the study's profile, SNR 10 dB): a
//!   swinging bin is its own bin (`-w20` in the calibration id, the model along the
//!   block's trace), a healthy run raises no alarm, and a strong housing-pin fault is
//!   detected. It is still named `eccentric` first: following the speed fixes the
//!   baseline, not the naming (docs/diagnostic-power.md, "Quick run with the model along
//!   the measured speed").

use std::sync::Arc;

use cyclomon::model::profile::MotionProfile;
use cyclomon::monitor::{ModelRun, OperatingPoint, SpeedTrace};
use cyclomon::pipeline::power::{Family, PowerSettings, TrialSpec, run_healthy, run_trial};
use cyclomon::service::config::Settings;

const FS: f64 = 5120.0;

fn power(profile: MotionProfile) -> PowerSettings {
    let s = Settings::defaults().expect("defaults");
    PowerSettings {
        analysis: s.analysis.clone(),
        thresholds: s.thresholds.clone(),
        alarms: s.alarms.clone(),
        machine: s.machines[0].clone(),
        fs_hz: FS,
        profile,
        mean_speed_hz: 4.0,
        warmup_blocks: 4,
        window_blocks: 10,
        localise: false,
        localise_false_alarm: 1e-3,
    }
}

fn swing() -> MotionProfile {
    MotionProfile::Sine {
        mean_hz: 4.0,
        amplitude_hz: 0.8,
        frequency_hz: 1.0 / 8.0,
    }
}

/// The ±20 % / 8 s sine over one block of 87 revolutions (~22 s), a knot every 50 ms.
fn swing_trace() -> SpeedTrace {
    let p = swing();
    let n = (22.0 / 0.05) as usize;
    SpeedTrace::new(
        (0..=n)
            .map(|k| (k as f64 * 0.05, p.speed_hz(k as f64 * 0.05)))
            .collect(),
    )
    .expect("trace")
}

fn db(a: f64, b: f64) -> f64 {
    20.0 * (a / b).log10()
}

fn value(ind: &[(String, f64)], name: &str) -> f64 {
    ind.iter()
        .find(|(n, _)| n == name)
        .unwrap_or_else(|| panic!("no indicator {name}"))
        .1
}

#[test]
fn the_model_along_a_swing_loses_the_resonance_build_up_but_keeps_the_rotation_lines() {
    let ps = power(swing()).pipeline(None).expect("settings");
    let src = ps.baseline(FS);
    let torque = 20.0;
    let (_, steady) = src
        .analyse(&OperatingPoint::new(4.0, torque))
        .expect("steady");
    let run = ModelRun {
        speed_hz: 4.0,
        torque_nm: torque,
        swing_percent: 20,
        trace: Some(Arc::new(swing_trace())),
    };
    let (_, swinging) = src.analyse_run(&run).expect("along the trace");
    for (name, v) in &swinging {
        eprintln!(
            "{name:>22}: steady {:.4e}  swing {v:.4e}  {:+.1} dB",
            value(&steady, name),
            db(*v, value(&steady, name))
        );
    }
    for name in ["rotation_1", "rotation_2", "rotation_3"] {
        let d = db(value(&swinging, name), value(&steady, name));
        assert!(d.abs() < 1.5, "{name}: {d:+.2} dB");
    }
    // The pin comb (integer harmonics, harmonic 35 on the resonance) loses the build-up
    // (measured −26.8 dB) ...
    let d = db(
        value(&swinging, "comb_housing_pin"),
        value(&steady, "comb_housing_pin"),
    );
    assert!(
        d < -10.0,
        "comb_housing_pin only {d:+.2} dB under the steady model"
    );
    // ... and the swept resonance spreads over the orders between the rotation lines,
    // which the steady model leaves empty: the lobe comb (harmonics of 30/29) rises
    // (measured +88 dB, from window leakage to a third of the rotation line's level).
    let d = db(
        value(&swinging, "comb_disc_lobe"),
        value(&steady, "comb_disc_lobe"),
    );
    assert!(
        d > 20.0,
        "comb_disc_lobe only {d:+.2} dB over the steady model"
    );
    let d = db(value(&swinging, "mesh_1"), value(&steady, "mesh_1"));
    assert!(d.abs() < 1.5, "mesh_1: {d:+.2} dB");
    // The model is deterministic: the same run gives the same numbers.
    assert_eq!(src.analyse_run(&run).expect("again").1, swinging);
}

#[test]
fn a_steady_drive_off_the_bin_centre_gets_the_model_at_its_own_speed() {
    // 4.05 Hz: harmonic 35 lies 1.75 Hz off the 140 Hz resonance, not on it.
    let s = power(MotionProfile::Constant { speed_hz: 4.05 });
    let ps = s.pipeline(None).expect("settings");
    let src = ps.baseline(FS);
    let (_, centre) = src
        .analyse(&OperatingPoint::new(4.0, 20.0))
        .expect("centre");
    let (_, own) = src.analyse(&OperatingPoint::new(4.05, 20.0)).expect("own");
    let d = db(
        value(&own, "comb_housing_pin"),
        value(&centre, "comb_housing_pin"),
    );
    assert!(d < -3.0, "comb at 4.05 Hz only {d:+.2} dB under 4.0 Hz's");
    // The pipeline's calibration of that drive ran the model at 4.05 Hz.
    let sigma = s.noise_sigma(20.0).expect("sigma");
    let h = run_healthy(&s, sigma, 11, 30).expect("healthy run");
    assert_eq!(h.alarms, 0, "{h:#?}");
}

#[test]
fn at_variable_speed_a_healthy_drive_raises_nothing_and_a_strong_pin_fault_is_detected() {
    let s = power(swing());
    let sigma = s.noise_sigma(10.0).expect("sigma");
    let h = run_healthy(&s, sigma, 5000, 300).expect("healthy run");
    eprintln!("{h:#?}");
    assert_eq!(h.judged_blocks, 300);
    assert_eq!(h.alarms, 0, "false alarms at ±20 %: {h:#?}");
    assert_eq!(h.old_alarms, 0, "{h:#?}");
    for seed in [1000, 1001] {
        let t = run_trial(
            &s,
            TrialSpec {
                family: Family::PinOneDisc,
                snr_db: 10.0,
                sigma,
                severity: 60.0,
                seed,
                localise: false,
            },
        )
        .expect("trial");
        eprintln!("{t:#?}");
        assert!(!t.alarm_before_onset, "{t:#?}");
        assert!(t.detected(), "pin fault not detected at ±20 %: {t:#?}");
        assert!(t.detected_block.is_some_and(|b| b <= 10), "{t:#?}");
        // Not asserted, because not met: the fault is still named `eccentric` first (the
        // pin comb does not rise over its limit, docs/diagnostic-power.md).
    }
}

/// The trace is played backwards, then forwards, …: the speed is continuous at every
/// turn, the body (from the warm-up's end) starts with the trace itself, and the warm-up
/// ends on the trace's first seconds played backwards.
#[test]
fn the_trace_is_played_back_and_forth_with_a_continuous_speed() {
    use cyclomon::monitor::model_baseline::along_trace;
    let trace = SpeedTrace::new(vec![(0.0, 3.0), (2.0, 5.0), (5.0, 4.0)]).expect("trace");
    let p = along_trace(&trace, 7.0, 12.0).expect("profile");
    let at = |t: f64| p.speed_hz(t);
    // Body: the trace itself from 7 s, then backwards from 12 s.
    for (t, want) in [
        (7.0, 3.0),
        (8.0, 4.0),
        (9.0, 5.0),
        (12.0, 4.0),
        (15.0, 5.0),
        (17.0, 3.0),
    ] {
        assert!((at(t) - want).abs() < 1e-9, "{t} s: {} Hz", at(t));
    }
    // Warm-up: backwards over the last 5 s before the body, forwards before that.
    for (t, want) in [(5.0, 5.0), (2.0, 4.0), (-1.0, 5.0)] {
        assert!((at(t) - want).abs() < 1e-9, "{t} s: {} Hz", at(t));
    }
    // No jump anywhere: the speed changes at most at the trace's steepest slope.
    let mut prev = at(0.0);
    for k in 1..=19_000 {
        let v = at(k as f64 * 1e-3);
        assert!(
            (v - prev).abs() <= 1e-3 + 1e-9,
            "jump at {} s",
            k as f64 * 1e-3
        );
        prev = v;
    }
}

/// A block that reverses and stands still: the model follows it (through zero and back)
/// and gives finite baselines; a backward block's trace runs mirrored.
#[test]
fn a_reversing_trace_with_a_standstill_is_followed() {
    let ps = power(swing()).pipeline(None).expect("settings");
    let src = ps.baseline(FS);
    // 6 s forward at up to 5 Hz, through zero, 2 s back at −2 Hz, a 0.5 s stop, forward again.
    let pts = vec![
        (0.0, 4.0),
        (3.0, 5.0),
        (6.0, 4.0),
        (7.0, -2.0),
        (9.0, -2.0),
        (9.5, 0.0),
        (10.0, 0.0),
        (11.0, 4.0),
        (14.0, 4.5),
    ];
    let run = |speed: f64, pts: Vec<(f64, f64)>| ModelRun {
        speed_hz: speed,
        torque_nm: 20.0,
        swing_percent: 100,
        trace: Some(Arc::new(SpeedTrace::new(pts).expect("trace"))),
    };
    let (_, fwd) = src
        .analyse_run(&run(3.0, pts.clone()))
        .expect("reversing trace");
    assert!(
        fwd.iter().all(|(_, v)| v.is_finite() && *v >= 0.0),
        "{fwd:?}"
    );
    assert!(value(&fwd, "mesh_1") > 0.0);
    let mirrored: Vec<(f64, f64)> = pts.iter().map(|&(t, v)| (t, -v)).collect();
    let (_, back) = src
        .analyse_run(&run(-3.0, mirrored))
        .expect("backward block");
    assert_eq!(back, fwd, "a backward block's model is the forward one's");
}
