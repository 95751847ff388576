//! `cyclomon identify` as a user runs it: simulate → identify, the numbers, the
//! unidentifiable records (exit 0) and the bad ones (exit 65).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cyclomon"))
}

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn simulate(out: &Path, extra: &[&str]) {
    let mut args = vec!["simulate", "--quiet", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = run(&args);
    assert!(o.status.success(), "simulate: {}", stderr(&o));
}

/// `identify --json` on a file: the exit code and the parsed JSON (Null if none).
fn identify(input: &Path, extra: &[&str]) -> (Option<i32>, serde_json::Value, String) {
    let mut args = vec!["identify", "--json", "--input", input.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = run(&args);
    let json = serde_json::from_slice(&o.stdout).unwrap_or(serde_json::Value::Null);
    (o.status.code(), json, stderr(&o))
}

/// A CSV with the given vibration, an angle at `speed_hz` and 9 N·m.
fn write_csv(path: &Path, accel: &[f64], speed_hz: f64, torque: bool) {
    let fs = 20_000.0;
    let mut s = String::from(if torque {
        "time_s,accel_m_s2,angle_rad,torque_nm\n"
    } else {
        "time_s,accel_m_s2,angle_rad\n"
    });
    for (i, a) in accel.iter().enumerate() {
        let t = i as f64 / fs;
        let angle = 0.3 + std::f64::consts::TAU * speed_hz * t;
        let _ = write!(s, "{t},{a},{angle}");
        s.push_str(if torque { ",9\n" } else { "\n" });
    }
    std::fs::write(path, s).unwrap();
}

fn noise(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| StandardNormal.sample(&mut rng)).collect()
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` is not a number in {v}"))
}

#[test]
fn table3_scenario_is_identified_exactly_with_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("t3.csv");
    let png = dir.path().join("fit.png");
    simulate(
        &csv,
        &[
            "--scenario",
            repo("configs/scenarios/table3.toml").to_str().unwrap(),
        ],
    );
    let (code, v, err) = identify(&csv, &["--plot", png.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(v["identifiable"], true, "{v}");
    assert!(v["reason"].is_null());
    assert!((num(&v, "fn_hz") / 1000.0 - 1.0).abs() < 1e-9, "{v}");
    assert!((num(&v, "zeta") / 5e-4 - 1.0).abs() < 1e-6, "{v}");
    assert!((num(&v, "k_n_per_m") / 2e13 - 1.0).abs() < 1e-6, "{v}");
    for key in ["fn_hz_stderr", "zeta_stderr", "residual_rms"] {
        assert!(num(&v, key) >= 0.0 && num(&v, key) < 1e-6, "{key}: {v}");
    }
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..4], b"\x89PNG");
}

#[test]
fn a_noisy_varying_speed_record_meets_the_stated_accuracy() {
    // 20 s at 20 kHz, Table 3's varying speed, SNR 0 dB, f_n off the mesh harmonics.
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("n.csv");
    simulate(
        &csv,
        &[
            "--scenario",
            repo("configs/scenarios/table3.toml").to_str().unwrap(),
            "--seconds",
            "20",
            "--snr-db",
            "0",
            "--fn",
            "217.3",
            "--zeta",
            "0.005",
        ],
    );
    let (code, v, err) = identify(&csv, &[]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(v["identifiable"], true, "{v}");
    assert!((num(&v, "fn_hz") / 217.3 - 1.0).abs() < 1e-3, "{v}");
    assert!((num(&v, "zeta") / 5e-3 - 1.0).abs() < 0.1, "{v}");
    // The torque flag replaces the column (k scales with it).
    let (_, v2, _) = identify(&csv, &["--torque", "18"]);
    assert!((num(&v2, "k_n_per_m") / num(&v, "k_n_per_m") - 2.0).abs() < 1e-6);
}

#[test]
fn unidentifiable_records_say_why_and_exit_0() {
    let dir = tempfile::tempdir().unwrap();
    let n = 100_000;
    // Pure noise on a turning shaft.
    let noisy = dir.path().join("noise.csv");
    write_csv(&noisy, &noise(n, 1), 4.0, true);
    // A standing shaft: no events.
    let standing = dir.path().join("standing.csv");
    write_csv(&standing, &noise(n, 2), 0.0, true);
    // 50 ms at SNR 0 dB: far too short.
    let short = dir.path().join("short.csv");
    simulate(
        &short,
        &[
            "--seconds",
            "0.05",
            "--snr-db",
            "0",
            "--fn",
            "217.3",
            "--zeta",
            "0.005",
        ],
    );
    // 1 s at −5 dB of a broad resonance: found, but f_n's stderr exceeds 0.1 %.
    let vague = dir.path().join("vague.csv");
    simulate(
        &vague,
        &[
            "--speed",
            "4",
            "--seconds",
            "1",
            "--snr-db",
            "-5",
            "--fn",
            "800",
            "--zeta",
            "0.05",
        ],
    );
    for (path, want) in [
        (&noisy, "too noisy"),
        (&standing, "no events"),
        (&short, "too noisy"),
        (&vague, "too uncertain"),
    ] {
        let (code, v, err) = identify(path, &[]);
        assert_eq!(code, Some(0), "{}: {err}", path.display());
        assert_eq!(v["identifiable"], false, "{v}");
        assert!(v["fn_hz"].is_null() && v["zeta"].is_null(), "{v}");
        let reason = v["reason"].as_str().unwrap();
        assert!(reason.contains(want), "{}: {reason}", path.display());
    }
}

#[test]
fn bad_inputs_exit_65_and_name_the_cause() {
    let dir = tempfile::tempdir().unwrap();
    let tiny = dir.path().join("tiny.csv");
    simulate(&tiny, &["--samples", "100"]);
    let no_torque = dir.path().join("no_torque.csv");
    write_csv(&no_torque, &noise(2000, 3), 4.0, false);
    let no_angle = dir.path().join("no_angle.csv");
    let mut s = String::from("time_s,accel_m_s2\n");
    for i in 0..2000 {
        let _ = writeln!(s, "{},{}", i as f64 / 2e4, (i % 7) as f64);
    }
    std::fs::write(&no_angle, s).unwrap();
    let above = dir.path().join("above.csv");
    simulate(
        &above,
        &[
            "--seconds",
            "2",
            "--snr-db",
            "20",
            "--fn",
            "9700",
            "--zeta",
            "0.02",
        ],
    );
    for (path, want) in [
        (&tiny, "too short for one block"),
        (&no_torque, "--torque"),
        (&no_angle, "no shaft angle"),
        (&above, "above the band the sample rate allows"),
    ] {
        let (code, _, err) = identify(path, &[]);
        assert_eq!(code, Some(65), "{}: {err}", path.display());
        assert!(err.contains(want), "{}: {err}", path.display());
    }
    // A bad flag is a usage error.
    let (code, _, err) = identify(&tiny, &["--torque", "nan"]);
    assert_eq!(code, Some(64), "{err}");
    assert!(err.contains("--torque"), "{err}");
}
