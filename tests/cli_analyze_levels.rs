//! `cyclomon analyze --torque`: model-calibrated thresholds and levels (issue 4 item 5,
//! docs/reference.md §4, §7) on simulated records (Table 2 drive at 4 Hz, 9 N·m, SNR 20 dB),
//! and the determinism of the model baseline.

use std::path::Path;
use std::process::Command;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::OrderOptions;
use cyclomon::dsp::analysis::ChainSettings;
use cyclomon::dsp::spectrum::Averaging;
use cyclomon::dsp::tracker::TrackerSettings;
use cyclomon::dsp::window::WindowKind;
use cyclomon::model::simulator::SimConfig;
use cyclomon::monitor::{BaselineSource, ModelBaseline, OperatingPoint};
use serde_json::Value;

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cyclomon"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Simulates 40 s (160 revolutions: 2 blocks of 64) with optional faults.
fn simulate(dir: &Path, name: &str, faults: &[&str]) -> String {
    let p = dir.join(name).display().to_string();
    let mut args = vec!["simulate", "--seconds", "40", "--snr-db", "20", "--out", &p];
    for f in faults {
        args.push("--fault");
        args.push(f);
    }
    let (code, _, err) = run(&args);
    assert_eq!(code, 0, "{err}");
    p
}

fn analyze_json(input: &str, extra: &[&str]) -> Value {
    let mut args = vec![
        "analyze",
        "--input",
        input,
        "--revs-per-block",
        "64",
        "--json",
    ];
    args.extend_from_slice(extra);
    let (code, out, err) = run(&args);
    assert_eq!(code, 0, "{err}");
    serde_json::from_str(&out).unwrap()
}

fn level<'a>(v: &'a Value, name: &str) -> &'a str {
    v["indicators"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["name"] == name)
        .unwrap()["level"]
        .as_str()
        .unwrap()
}

fn suspects(v: &Value) -> Vec<String> {
    v["diagnosis"]["suspects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_owned())
        .collect()
}

#[test]
fn healthy_record_is_ok_everywhere_and_names_its_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulate(dir.path(), "healthy.csv", &[]);
    // Torque from the recording's torque_nm column (9 N·m) → bin centre 10 N·m.
    let v = analyze_json(&rec, &[]);
    for i in v["indicators"].as_array().unwrap() {
        assert_eq!(i["level"], "ok", "{i}");
        let (a, d) = (i["alert"].as_f64().unwrap(), i["danger"].as_f64().unwrap());
        assert!(a > 0.0 && d > a, "{i}");
        // Default alert 3 dB and danger 12 dB over the same baseline: 9 dB apart.
        assert!((d / a - 10f64.powf(9.0 / 20.0)).abs() < 1e-9, "{i}");
    }
    assert_eq!(v["diagnosis"]["level"], "ok");
    assert!(suspects(&v).is_empty());
    assert_eq!(v["calibration"]["id"], "fca25g29-s4.0-t10.0-v1");
    assert_eq!(v["calibration"]["scale"], "model_units");
    assert_eq!(v["calibration"]["speed_hz"], 4.0);
    assert_eq!(v["calibration"]["torque_nm"], 10.0);
    // --torque overrides the column: 26 N·m falls in the 30 N·m bin.
    let v = analyze_json(&rec, &["--torque", "26"]);
    assert_eq!(v["calibration"]["id"], "fca25g29-s4.0-t30.0-v1");
}

#[test]
fn housing_pin_fault_on_three_discs_raises_order_3_and_names_housing_pin() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulate(dir.path(), "pin.csv", &["housing_pin:discs=3:severity=20"]);
    let v = analyze_json(&rec, &["--torque", "9", "--pin-fault-discs", "3"]);
    let l = level(&v, "housing_pin");
    assert!(l == "alert" || l == "danger", "{l}");
    assert_eq!(level(&v, "rotation_3"), l);
    assert!(suspects(&v).contains(&"housing_pin".to_owned()), "{v}");
    assert!(v["diagnosis"]["level"] == "alert" || v["diagnosis"]["level"] == "danger");
    // Order 1 (rotation_1) is not raised by a fault on all three discs.
    assert_eq!(level(&v, "rotation_1"), "ok");
}

#[test]
fn disc_lobe_fault_names_both_families_on_the_shared_order() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulate(dir.path(), "lobe.csv", &["disc_lobe:severity=20"]);
    let v = analyze_json(&rec, &["--torque", "9"]);
    let l = level(&v, "disc_lobe");
    assert!(l == "alert" || l == "danger", "{l}");
    assert_eq!(level(&v, "output_roller"), l);
    let s = suspects(&v);
    assert!(s.contains(&"disc_lobe".to_owned()), "{s:?}");
    assert!(s.contains(&"output_roller".to_owned()), "{s:?}");
    assert_eq!(level(&v, "rotation_1"), "ok");
}

#[test]
fn without_torque_there_are_no_threshold_keys_and_the_text_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulate(dir.path(), "h.csv", &[]);
    // Strip the torque column.
    let text = std::fs::read_to_string(&rec).unwrap();
    let stripped: String = text
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.truncate(3);
            f.join(",") + "\n"
        })
        .collect();
    let p = dir.path().join("no_torque.csv").display().to_string();
    std::fs::write(&p, stripped).unwrap();
    let v = analyze_json(&p, &[]);
    assert!(v.get("diagnosis").is_none() && v.get("calibration").is_none());
    for i in v["indicators"].as_array().unwrap() {
        assert!(i.get("alert").is_none() && i.get("level").is_none(), "{i}");
    }
    let (code, out, _) = run(&["analyze", "--input", &p, "--revs-per-block", "64"]);
    assert_eq!(code, 0);
    assert!(out.contains("note: no torque"), "{out}");
    // Bad factors are usage errors.
    let (code, _, err) = run(&[
        "analyze",
        "--input",
        &p,
        "--torque",
        "9",
        "--alert-db",
        "12",
        "--danger-db",
        "6",
    ]);
    assert_eq!(code, 64, "{err}");
}

fn baseline_source(revs_per_block: usize) -> ModelBaseline {
    let drive = DriveGeometry::fca25g29();
    let orders = drive.characteristic_orders(&OrderOptions::default());
    let chain = ChainSettings {
        tracker: TrackerSettings::new(2e4, 512, revs_per_block),
        window: WindowKind::Hann,
        averaging: Averaging::Linear,
        band_bins: 1,
        envelope: None,
    };
    ModelBaseline::new(
        drive,
        SimConfig {
            snr_db: None,
            ..SimConfig::table2()
        },
        chain,
        orders,
    )
}

#[test]
fn model_baseline_is_deterministic_and_scales_with_torque() {
    let src = baseline_source(32);
    let p = OperatingPoint::new(4.0, 10.0);
    let a = src.baseline(&p).unwrap();
    let b = src.baseline(&p).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.len(), 9);
    assert!(a.iter().all(|(_, v)| v.is_finite() && *v >= 0.0));
    // The mesh line dominates a healthy drive.
    let get = |v: &[(String, f64)], n: &str| v.iter().find(|(m, _)| m == n).unwrap().1;
    assert!(get(&a, "mesh_1") > get(&a, "rotation_1"));
    // Simplified load weighting: every event force ∝ torque, so amplitudes double.
    let c = src.baseline(&OperatingPoint::new(4.0, 20.0)).unwrap();
    for ((n, x), (_, y)) in a.iter().zip(&c) {
        if *x > 1e-9 * get(&a, "mesh_1") {
            assert!((y / x - 2.0).abs() < 1e-6, "{n}: {x} → {y}");
        }
    }
    // No speed, no model: an error, not a panic.
    assert!(src.baseline(&OperatingPoint::new(0.0, 10.0)).is_err());
}

/// Regression: at analyze's default block length (R = 87) the disc-lobe/output-roller
/// band (order 30/29) is three bins from the rotation line and empty in the healthy
/// model; with limits on the model baseline alone (raised to −60 dB of the largest)
/// a healthy record at SNR 20 dB read `danger` there. The limits now stand on the
/// model baseline plus the record's own noise in the band.
#[test]
fn healthy_record_at_the_default_block_length_is_ok() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("h87.csv").display().to_string();
    let (code, _, err) = run(&["simulate", "--seconds", "45", "--snr-db", "20", "--out", &p]);
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = run(&["analyze", "--input", &p, "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["order_spectrum"]["revs_per_block"], 87);
    for i in v["indicators"].as_array().unwrap() {
        assert_eq!(i["level"], "ok", "{i}");
        let floor = i["noise_floor"].as_f64().unwrap();
        assert!(floor > 0.0 && i["alert"].as_f64().unwrap() > floor, "{i}");
    }
    assert_eq!(v["diagnosis"]["level"], "ok");
}
