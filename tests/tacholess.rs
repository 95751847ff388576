//! `cyclomon analyze --tacholess` end to end on the simulator's records: the speed
//! estimated from the vibration alone against the simulator's truth, and the order
//! spectrum against the encoder-based analysis of the same record (issue 14, item 2:
//! mean speed within 0.05 % at constant speed and SNR 10 dB; indicators within 0.5 dB
//! on a ±20 % sweep).

use std::path::{Path, PathBuf};
use std::process::Command;

fn cyclomon(args: &[&str]) -> (i32, String, String) {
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

fn simulate(dir: &Path, name: &str, motion: &[&str], seed: &str) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec![
        "simulate",
        "--fs",
        "20000",
        "--seconds",
        "40",
        "--snr-db",
        "10",
        "--seed",
        seed,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(motion);
    let (code, _, err) = cyclomon(&args);
    assert_eq!(code, 0, "simulate: {err}");
    out
}

fn analyze_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["analyze", "--json"];
    all.extend_from_slice(args);
    let (code, out, err) = cyclomon(&all);
    assert_eq!(code, 0, "analyze {args:?}: {err}");
    serde_json::from_str(&out).unwrap()
}

/// (name, amplitude) of the indicators that stand clear of the noise.
fn lines(v: &serde_json::Value) -> Vec<(String, f64)> {
    v["indicators"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| {
            (
                i["name"].as_str().unwrap().to_string(),
                i["amplitude_rms"].as_f64().unwrap(),
            )
        })
        .collect()
}

/// Analyses `csv` with its encoder and without (`tacholess` flags), and returns the
/// tacholess JSON and the worst difference [dB] of the indicators that stand clear of
/// the noise (over 5 % of the largest), those on the reference order's harmonics
/// (`mesh_*`) apart when `skip_reference`, with their differences printed.
fn compare_with_encoder(
    csv: &Path,
    tacholess: &[&str],
    skip_reference: bool,
) -> (serde_json::Value, f64) {
    let p = csv.to_str().unwrap();
    let enc = analyze_json(&["--input", p]);
    let mut args = vec!["--input", p, "--tacholess"];
    args.extend_from_slice(tacholess);
    let tl = analyze_json(&args);
    assert_eq!(tl["input"]["angle_source"], "tacholess");
    let (a, b) = (lines(&enc), lines(&tl));
    assert_eq!(a.len(), b.len());
    // The per-order lines are compared; the family combs and envelopes (issue 11: sums over
    // up to ~200 harmonics, most at the noise) are printed, not judged.
    let family = |n: &str| n.starts_with("comb_") || n.starts_with("env_");
    let top = a
        .iter()
        .filter(|x| !family(&x.0))
        .map(|x| x.1)
        .fold(0.0, f64::max);
    let mut worst = 0.0f64;
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        let db = 20.0 * (y / x).log10();
        eprintln!("  {name:14} encoder {x:.4e}  tacholess {y:.4e}  {db:+.2} dB");
        if !family(name) && *x > 0.05 * top && !(skip_reference && name.starts_with("mesh_")) {
            worst = worst.max(db.abs());
        }
    }
    (tl, worst)
}

#[test]
fn constant_speed_to_half_a_permille() {
    let dir = tempfile::tempdir().unwrap();
    let csv = simulate(dir.path(), "c.csv", &["--speed", "4.2"], "1");
    let (v, worst) = compare_with_encoder(&csv, &["--speed-hint", "4"], false);
    assert!(
        worst < 0.5,
        "worst indicator {worst:.2} dB from the encoder's"
    );
    let t = &v["speed"]["tacholess"];
    let mean = t["mean_hz"].as_f64().unwrap();
    let rel = (mean - 4.2).abs() / 4.2;
    eprintln!(
        "constant 4.2 Hz, SNR 10 dB: tacholess mean {mean:.6} Hz ({:.1e} relative), sd {:.1e} Hz, \
         worst indicator {worst:.3} dB",
        rel,
        t["mean_sd_hz"].as_f64().unwrap()
    );
    assert!(rel < 5e-4, "mean speed {mean} vs 4.2 Hz");
    assert_eq!(
        t["ref_order"].as_f64().unwrap(),
        60.0,
        "the FCA 25 G29's mesh order Z_HP"
    );
    // The track says the speed was constant.
    for s in t["track"]["speed_hz"].as_array().unwrap() {
        assert!((s.as_f64().unwrap() - 4.2).abs() < 0.02, "{s}");
    }
}

#[test]
fn a_sweep_of_twenty_percent_reads_as_the_encoder_does() {
    let dir = tempfile::tempdir().unwrap();
    let profile = dir.path().join("sweep.csv");
    std::fs::write(&profile, "time_s,speed_hz\n0,3.3\n20,4.9\n40,3.3\n").unwrap();
    let csv = simulate(
        dir.path(),
        "s.csv",
        &["--profile", profile.to_str().unwrap()],
        "2",
    );
    let png = dir.path().join("speed.png");
    let hint = ["--speed-hint", "4.1", "--speed-tolerance", "0.25"];
    let (v, worst) = compare_with_encoder(&csv, &hint, true);
    let mean = v["speed"]["tacholess"]["mean_hz"].as_f64().unwrap();
    let truth = 4.1;
    eprintln!(
        "sweep 3.3 → 4.9 → 3.3 Hz, SNR 10 dB: mean {mean:.5} Hz ({:.1e} relative), worst \
         indicator off the reference order's harmonics {worst:.3} dB",
        (mean - truth).abs() / truth
    );
    assert!(
        (mean - truth).abs() / truth < 5e-4,
        "mean {mean} vs {truth}"
    );
    assert!(
        worst < 0.5,
        "worst indicator {worst:.2} dB from the encoder's"
    );
    assert!(
        v["speed"]["tacholess"]["warnings"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    let p = csv.to_str().unwrap();
    let (code, out, err) = cyclomon(&[
        "analyze",
        "--input",
        p,
        "--tacholess",
        "--speed-hint",
        "4.1",
        "--speed-tolerance",
        "0.25",
        "--speed-png",
        png.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("tacholess: the line at order 60"), "{out}");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}

#[test]
fn bad_flags_and_records_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let csv = simulate(dir.path(), "c.csv", &["--speed", "4.2"], "3");
    let p = csv.to_str().unwrap();
    // --speed-hint without --tacholess, and the reverse: usage errors.
    let (code, _, err) = cyclomon(&["analyze", "--input", p, "--speed-hint", "4"]);
    assert_eq!(code, 64, "{err}");
    let (code, _, err) = cyclomon(&["analyze", "--input", p, "--tacholess"]);
    assert_eq!(code, 64, "{err}");
    let (code, _, err) = cyclomon(&["analyze", "--input", p, "--tacholess", "--speed-hint", "-3"]);
    assert_eq!(code, 64, "{err}");
    // A line above the Nyquist: a data error that names the cure.
    let (code, _, err) = cyclomon(&[
        "analyze",
        "--input",
        p,
        "--tacholess",
        "--speed-hint",
        "4",
        "--ref-order",
        "3000",
    ]);
    assert_eq!(code, 65, "{err}");
    assert!(err.contains("--ref-order"), "{err}");
}
