//! Issue 3, item 7: the paper's Table 3 scenario (speed pattern repeated 5× per
//! revolution, f_n = 1000 Hz) through the whole chain — `cyclomon simulate` writes the
//! recording, `cyclomon analyze --json` tracks it in angle — shows the mesh orders
//! 60/120/180 with the amplitudes of model-spec §7, the pattern order 5 with its
//! harmonic 10 and the sidebands 60 ± 5; with 3.7 patterns per revolution order 5
//! collapses (the control check of model-spec §7).
//!
//! The largest peaks of the whole spectrum sit at orders 193–204, not at the mesh
//! orders: 1000 Hz / 5 Hz = 200, so the resonance rings there at the top speed of
//! the pattern (model-spec §7). The mesh orders are the largest peaks below it.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_cyclomon");
const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/scenarios/table3.toml");

fn run(args: &[&str]) -> std::process::Output {
    let out = Command::new(BIN).args(args).output().expect("run cyclomon");
    assert!(
        out.status.success(),
        "cyclomon {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Simulates `scenario` noise-free and returns the analyze JSON (4-revolution blocks:
/// the record holds about 24 revolutions).
fn analyze_scenario(scenario: &Path, dir: &Path) -> Value {
    let csv = dir.join("t3.csv");
    let csv = csv.to_str().unwrap();
    run(&[
        "simulate",
        "--scenario",
        scenario.to_str().unwrap(),
        "--snr-db",
        "inf",
        "--out",
        csv,
    ]);
    let out = run(&[
        "analyze",
        "--input",
        csv,
        "--revs-per-block",
        "4",
        "--json",
        "--peaks",
        "60",
    ]);
    serde_json::from_slice(&out.stdout).expect("analyze prints JSON")
}

/// Peak amplitude (RMS × √2, the single-sided amplitude of model-spec §7) at `order`.
fn peak_at(json: &Value, order: f64) -> f64 {
    let orders = json["order_spectrum"]["orders"].as_array().unwrap();
    let amps = json["order_spectrum"]["amplitude_rms"].as_array().unwrap();
    let i = orders
        .iter()
        .map(|o| (o.as_f64().unwrap() - order).abs())
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
        .0;
    amps[i].as_f64().unwrap() * std::f64::consts::SQRT_2
}

fn peaks_below(json: &Value, limit: f64) -> Vec<(f64, f64)> {
    json["peaks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["order"].as_f64().unwrap(),
                p["amplitude_rms"].as_f64().unwrap(),
            )
        })
        .filter(|(o, _)| *o < limit)
        .collect()
}

#[test]
fn table3_mesh_orders_pattern_order_and_sidebands() {
    let dir = tempfile::tempdir().unwrap();
    let json = analyze_scenario(Path::new(SCENARIO), dir.path());

    // model-spec §7, Table 3 (±5 %).
    for (order, want) in [
        (5.0, 0.0536),
        (10.0, 0.0230),
        (55.0, 0.064),
        (60.0, 0.306),
        (65.0, 0.063),
        (120.0, 0.406),
        (180.0, 1.03),
    ] {
        let got = peak_at(&json, order);
        assert!(
            (got / want - 1.0).abs() < 0.05,
            "order {order}: amplitude {got:.4}, model-spec §7 says {want}"
        );
    }

    // Below the resonance skirt (orders ≥ ~170 at the pattern's top speed) the
    // largest peak is mesh_3, then come mesh_2 and mesh_1 among the orders < 170.
    let peaks = peaks_below(&json, 170.0);
    let top: Vec<f64> = peaks.iter().take(2).map(|p| p.0).collect();
    assert_eq!(
        top,
        [120.0, 60.0],
        "largest peaks below order 170: {peaks:?}"
    );
    assert_eq!(peaks_below(&json, 190.0)[0].0, 180.0);
    // The repeating pattern: order 5 is the largest line below the mesh sidebands.
    let low = peaks_below(&json, 50.0);
    assert_eq!(low[0].0, 5.0, "largest peak below order 50: {low:?}");
}

#[test]
fn table3_control_without_whole_patterns_per_revolution() {
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(SCENARIO)
        .unwrap()
        .replace("patterns_per_rev = 5.0", "patterns_per_rev = 3.7");
    assert!(base.contains("patterns_per_rev = 3.7"));

    // Mesh events only: order 5 was the pattern's line and is gone (model-spec §7's
    // control check gives 0.0023); the pattern line moves to order 3.7.
    let mesh_only = base.replace(
        r#"families = ["rotation", "mesh"]"#,
        r#"families = ["mesh"]"#,
    );
    assert!(mesh_only.contains(r#"families = ["mesh"]"#));
    let scenario = dir.path().join("control-mesh.toml");
    std::fs::write(&scenario, mesh_only).unwrap();
    let json = analyze_scenario(&scenario, dir.path());
    let order5 = peak_at(&json, 5.0);
    assert!(
        order5 < 0.0023,
        "order 5 with 3.7 patterns/rev, mesh only: {order5:.5}"
    );
    assert!(
        peak_at(&json, 3.75) > 0.03,
        "the pattern line moves to order 3.7"
    );

    // With the once-per-revolution rotation events as well, order 5 is only the 5th
    // rotation harmonic: no larger than its integer neighbours. (The rotation impulse
    // now lands at a different speed every revolution, so every integer order
    // carries about the same line; with 5 whole patterns it always lands at 1 Hz.)
    let scenario = dir.path().join("control.toml");
    std::fs::write(&scenario, base).unwrap();
    let json = analyze_scenario(&scenario, dir.path());
    let (o4, o5, o6) = (
        peak_at(&json, 4.0),
        peak_at(&json, 5.0),
        peak_at(&json, 6.0),
    );
    assert!(
        o5 < 1.1 * o4.max(o6),
        "order 5 ({o5:.4}) should not stand out from orders 4 ({o4:.4}) and 6 ({o6:.4})"
    );
}
