//! Issue 10 items 2, 3 and 6: `cyclomon calibrate` from healthy recordings and
//! `cyclomon analyze --calibration` judging against the file, end to end through the
//! binary.
//!
//! The motivating failure: the healthy Table 3 drive (f_n = 1000 Hz) judged against the
//! configured model (f_n = 140 Hz) reads `danger`. Calibrated on three other healthy
//! Table 3 recordings (noise-free as the paper's, 24, 30 and 36 s long), an unseen healthy
//! one (20 s) is `ok`, and one with a housing-pin fault that lifts its order by 6 dB is
//! `alert` or worse. Bad input exits 65 (data) or 64 (a bad calibration file), with the
//! reason.
//!
//! Noise-free, because the Table 3 drive has no line at the housing-pin order (order 1):
//! with noise its band holds noise alone, whose block-to-block spread (σ ≈ 0.2 in ln at
//! α = 0.5) puts a 10⁻⁵ per-indicator limit about 9 dB over the median, so a 6 dB rise
//! there is not separable from healthy noise at `--pfa 1e-4` (docs/calibration.md).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_cyclomon");
const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/scenarios/table3.toml");

/// Housing-pin severity that lifts order 1 of the Table 3 recording by 6 dB (measured:
/// the test checks the rise it gives).
const PIN_SEVERITY: &str = "10";

fn cyclomon(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("run cyclomon")
}

fn ok(args: &[&str]) -> Output {
    let out = cyclomon(args);
    assert!(
        out.status.success(),
        "cyclomon {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn fails(args: &[&str], code: i32, needle: &str) {
    let out = cyclomon(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "cyclomon {args:?}: {err}");
    assert!(
        err.contains(needle),
        "cyclomon {args:?}: `{needle}` not in: {err}"
    );
}

/// A noise-free Table 3 recording of `seconds` at 10 kHz (3 revolutions a second), `extra` flags.
fn table3(dir: &Path, name: &str, seconds: u64, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let seconds = seconds.to_string();
    let mut args = vec![
        "simulate",
        "--scenario",
        SCENARIO,
        "--fs",
        "10000",
        "--seconds",
        &seconds,
        "--filter-samples",
        "20000",
        "--snr-db",
        "inf",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(&args);
    out
}

fn analyze(input: &Path, cal: &Path) -> Value {
    let out = ok(&[
        "analyze",
        "--input",
        input.to_str().unwrap(),
        "--torque",
        "9",
        "--calibration",
        cal.to_str().unwrap(),
        "--json",
    ]);
    serde_json::from_slice(&out.stdout).expect("JSON")
}

fn indicator<'a>(json: &'a Value, name: &str) -> &'a Value {
    json["indicators"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["name"] == name)
        .unwrap_or_else(|| panic!("indicator {name}"))
}

#[test]
fn table3_calibrated_on_healthy_recordings_judges_healthy_ok_and_a_pin_fault_alert() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let healthy: Vec<PathBuf> = [24, 30, 36]
        .iter()
        .map(|&s| table3(d, &format!("h{s}.csv"), s, &[]))
        .collect();
    let cal = d.join("cal.toml");
    let plot = d.join("limits.png");
    let mut args = vec![
        "calibrate",
        "--machine",
        "t3",
        "--torque",
        "9",
        "--revs-per-block",
        "4",
    ];
    for h in &healthy {
        args.extend_from_slice(&["--input", h.to_str().unwrap()]);
    }
    args.extend_from_slice(&[
        "--out",
        cal.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]);
    let out = ok(&args);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("bin s3.0-t10.0"), "{text}");
    assert!(plot.exists());
    let file: toml::Table = toml::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(file["version"].as_integer(), Some(1));
    assert_eq!(file["sources"].as_array().unwrap().len(), 3);
    let fn_hz = file["model"]["fn_hz"].as_float().unwrap();
    assert!(
        (fn_hz / 1000.0 - 1.0).abs() < 0.02,
        "identified f_n = {fn_hz}"
    );

    // Unseen healthy: ok, every indicator against data-derived limits.
    let h9 = table3(d, "h20.csv", 20, &[]);
    let j = analyze(&h9, &cal);
    assert_eq!(j["diagnosis"]["level"], "ok", "{}", j["indicators"]);
    assert_eq!(j["calibration"]["scale"], "file");
    assert_eq!(j["calibration"]["bin"], "s3.0-t10.0");
    let id = j["calibration"]["id"].as_str().unwrap();
    assert!(id.starts_with("t3-") && id.ends_with("-s3.0-t10.0"), "{id}");
    let blocks = j["blocks"].as_array().unwrap();
    assert!(
        blocks.iter().all(|b| b["calibration_id"] == id),
        "every block cites the file"
    );
    assert!(
        blocks.iter().all(|b| b["indicators"]
            .as_array()
            .unwrap()
            .iter()
            .all(|i| i["level"] == "ok")),
        "a healthy block over a limit"
    );

    // A housing-pin fault about 6 dB over the healthy level at its order: alert or worse.
    let fault = format!("housing_pin:severity={PIN_SEVERITY}");
    let f9 = table3(d, "f20.csv", 20, &["--fault", &fault]);
    let jf = analyze(&f9, &cal);
    let h = indicator(&j, "housing_pin")["amplitude_rms"]
        .as_f64()
        .unwrap();
    let f = indicator(&jf, "housing_pin")["amplitude_rms"]
        .as_f64()
        .unwrap();
    let rise = 20.0 * (f / h).log10();
    eprintln!(
        "housing_pin rise {rise:.2} dB; level {}",
        jf["diagnosis"]["level"]
    );
    assert!(
        (4.5..=7.5).contains(&rise),
        "the fault lifts its order by {rise:.2} dB"
    );
    let level = jf["diagnosis"]["level"].as_str().unwrap();
    assert!(level == "alert" || level == "danger", "{level}");
    // The first suspect is the pin (issue 11): at R = 4 it has no comb of its own, so the
    // crank's lines cannot tell it from the eccentric, which is named second.
    assert_eq!(
        jf["diagnosis"]["suspects"][0], "housing_pin",
        "{}",
        jf["diagnosis"]
    );

    // Bad input: a recording at a speed no bin covers.
    let fast = d.join("fast.csv");
    ok(&[
        "simulate",
        "--speed",
        "4.5",
        "--fn",
        "1000",
        "--fs",
        "10000",
        "--seconds",
        "4",
        "--torque",
        "9",
        "--quiet",
        "--out",
        fast.to_str().unwrap(),
    ]);
    fails(
        &[
            "analyze",
            "--input",
            fast.to_str().unwrap(),
            "--torque",
            "9",
            "--calibration",
            cal.to_str().unwrap(),
        ],
        65,
        "does not cover the operating point s4.5-t10.0",
    );
    // A file of another version, another drive, or not a calibration: refused, 64.
    let text = std::fs::read_to_string(&cal).unwrap();
    let v2 = d.join("v2.toml");
    std::fs::write(&v2, text.replacen("version = 1", "version = 2", 1)).unwrap();
    let h9s = h9.to_str().unwrap();
    fails(
        &[
            "analyze",
            "--input",
            h9s,
            "--calibration",
            v2.to_str().unwrap(),
        ],
        64,
        "version 2 is unknown",
    );
    let other = d.join("other.toml");
    let fp = file["drive_fingerprint"].as_str().unwrap();
    std::fs::write(&other, text.replace(fp, "0123456789abcdef")).unwrap();
    fails(
        &[
            "analyze",
            "--input",
            h9s,
            "--calibration",
            other.to_str().unwrap(),
        ],
        64,
        "calibrate this drive",
    );
    // The file of machine t3 judging as machine drive1: refused, 64, with the reason.
    fails(
        &[
            "analyze",
            "--input",
            h9s,
            "--machine",
            "drive1",
            "--calibration",
            cal.to_str().unwrap(),
        ],
        64,
        "made for machine `t3`, not `drive1`",
    );
    let junk = d.join("junk.toml");
    std::fs::write(&junk, "version = 1\nid = 3\n").unwrap();
    fails(
        &[
            "analyze",
            "--input",
            h9s,
            "--calibration",
            junk.to_str().unwrap(),
        ],
        64,
        "not a calibration",
    );
    // The daemon's configuration refuses it the same way (exit 64 at validate).
    let conf = d.join("cyclomon.toml");
    std::fs::write(
        &conf,
        "[machines.t3]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 9.0\ncalibration = \"v2.toml\"\n",
    )
    .unwrap();
    fails(
        &["validate", "--config", conf.to_str().unwrap()],
        64,
        "machines.t3.calibration",
    );
    // A calibration made with R = 4 under the configured R = 87: refused, naming the key.
    std::fs::write(
        &conf,
        "[machines.t3]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 9.0\ncalibration = \"cal.toml\"\n",
    )
    .unwrap();
    fails(
        &["validate", "--config", conf.to_str().unwrap()],
        64,
        "analysis.revs_per_block",
    );
    // Machine t3's file given to machine t4: refused at validate, naming the key and both.
    std::fs::write(
        &conf,
        "[machines.t4]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 9.0\ncalibration = \"cal.toml\"\n",
    )
    .unwrap();
    for needle in ["machines.t4.calibration", "made for machine `t3`, not `t4`"] {
        fails(
            &["validate", "--config", conf.to_str().unwrap()],
            64,
            needle,
        );
    }
}

#[test]
fn calibrate_refuses_bad_recordings_with_the_cause() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("cal.toml");
    let outs = out.to_str().unwrap();
    // Too short for one block (2 s at 3 Hz: 6 revolutions, a block needs 87).
    let short = d.join("short.csv");
    ok(&[
        "simulate",
        "--speed",
        "3",
        "--fn",
        "1000",
        "--fs",
        "10000",
        "--seconds",
        "2",
        "--torque",
        "9",
        "--quiet",
        "--out",
        short.to_str().unwrap(),
    ]);
    fails(
        &[
            "calibrate",
            "--machine",
            "m",
            "--input",
            short.to_str().unwrap(),
            "--out",
            outs,
        ],
        65,
        "too short for one block",
    );
    // Without the needed columns: no shaft angle.
    let noangle = d.join("noangle.csv");
    std::fs::write(&noangle, "time_s,accel_m_s2\n0,0.1\n0.001,0.2\n0.002,0.1\n").unwrap();
    fails(
        &[
            "calibrate",
            "--machine",
            "m",
            "--input",
            noangle.to_str().unwrap(),
            "--out",
            outs,
        ],
        65,
        "no shaft angle",
    );
    // The resonance outside the band the sample rate allows: f_n = 9.7 kHz at 20 kHz.
    let slow = d.join("slow.csv");
    ok(&[
        "simulate",
        "--speed",
        "4",
        "--fn",
        "9700",
        "--zeta",
        "0.02",
        "--snr-db",
        "20",
        "--fs",
        "20000",
        "--seconds",
        "25",
        "--torque",
        "9",
        "--quiet",
        "--out",
        slow.to_str().unwrap(),
    ]);
    fails(
        &[
            "calibrate",
            "--machine",
            "m",
            "--input",
            slow.to_str().unwrap(),
            "--out",
            outs,
        ],
        65,
        "the resonance lies at or above the band the sample rate allows",
    );
    assert!(!out.exists(), "no file is written on bad data");
}
