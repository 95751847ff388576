//! `cyclomon validate` and the configuration loader: good and broken configs, every error
//! listed with its key path, environment overrides, unknown keys.

use std::collections::HashMap;
use std::io::Write;
use std::process::Command;

use cyclomon::service::config::{self, ZenohMode};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cyclomon"))
}

fn write_config(dir: &tempfile::TempDir, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.path().join(name);
    let mut f = std::fs::File::create(&p).expect("create");
    f.write_all(text.as_bytes()).expect("write");
    p
}

const GOOD: &str = r#"
[zenoh]
prefix = "plant7"
listen = ["tcp/127.0.0.1:17447"]

[metrics]
bind = "127.0.0.1:19464"

[machines.press3]
drive = "fca25g29"
accel_channels = ["x", "y"]
torque_stream = true
"#;

#[test]
fn a_good_config_validates_and_exits_0() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = write_config(&dir, "good.toml", GOOD);
    let out = bin()
        .arg("validate")
        .arg("--config")
        .arg(&p)
        .output()
        .expect("run");
    assert_eq!(
        out.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("ok"), "{stdout}");
    assert!(stdout.contains("press3"), "{stdout}");

    // The file's machines replace the example machine; unset keys keep their defaults.
    let s = config::load_with_env(Some(&p), &HashMap::new()).expect("valid");
    assert_eq!(s.machines.len(), 1);
    assert_eq!(s.machines[0].id, "press3");
    assert_eq!(s.zenoh.prefix, "plant7");
    assert_eq!(s.zenoh.mode, ZenohMode::Peer);
    assert_eq!(s.analysis.revs_per_block, 87);
    assert_eq!(s.machines[0].pin_fault_discs, 1);
}

#[test]
fn every_error_is_listed_with_its_key_path_and_exit_64() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = write_config(
        &dir,
        "bad.toml",
        r#"
[zenoh]
mode = "router"
alarm_encoding = "xml"

[analysis]
overlap = 2.0
window = "kaiser"
samples_per_rev = 100
average_alpha = 0.0

[thresholds]
alert = "12 dB"
danger = "6 dB"

[alarms]
hysteresis = 1.5

[metrics]
bind = "localhost"

[machines.m1]
drive = "no/such/drive.toml"
accel_channels = []
angle_source = "laser"
amplitude_scale = "guess"
"#,
    );
    let out = bin()
        .arg("validate")
        .arg("--config")
        .arg(&p)
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(64));
    let err = String::from_utf8_lossy(&out.stderr);
    for key in [
        "zenoh.mode",
        "zenoh.alarm_encoding",
        "analysis.overlap",
        "analysis.window",
        "analysis.samples_per_rev",
        "thresholds.danger",
        "alarms.hysteresis",
        "metrics.bind",
        "machines.m1.drive",
        "machines.m1.accel_channels",
        "machines.m1.angle_source",
        "machines.m1.torque_nm",
        "machines.m1.amplitude_scale",
        "analysis.average_alpha",
    ] {
        assert!(err.contains(key), "no error for {key} in:\n{err}");
    }
    // The allowed values are named.
    assert!(err.contains("\"peer\", \"client\""), "{err}");
    assert!(
        err.contains("\"hann\", \"flattop\", \"rectangular\""),
        "{err}"
    );
    assert!(err.contains("\"model_units\", \"learned\""), "{err}");
}

#[test]
fn an_unknown_key_is_an_error() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = write_config(
        &dir,
        "unknown.toml",
        "[zenoh]\nprefx = \"x\"\n\n[colour]\nred = 1\n",
    );
    let out = bin()
        .arg("validate")
        .arg("--config")
        .arg(&p)
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(64));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("zenoh.prefx: unknown key"), "{err}");
    assert!(err.contains("colour: unknown key"), "{err}");
}

#[test]
fn structural_and_value_errors_are_reported_together() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = write_config(
        &dir,
        "mixed.toml",
        r#"
[zenoh]
mode = "router"
prefx = 1

[analysis]
samples_per_rev = "many"
window = "kaiser"

[machines.m1]
drive = "fca25g29"
accel_channels = ["a1"]
torque_nm = 5
speed_min_hz = "fast"
angle_source = "laser"
"#,
    );
    let out = bin()
        .arg("validate")
        .arg("--config")
        .arg(&p)
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(64));
    let err = String::from_utf8_lossy(&out.stderr);
    for key in [
        "zenoh.prefx",
        "zenoh.mode",
        "analysis.samples_per_rev",
        "analysis.window",
        "machines.m1.speed_min_hz",
        "machines.m1.angle_source",
    ] {
        assert!(
            err.contains(&format!("  {key}: ")),
            "no error for {key} in:\n{err}"
        );
    }
    assert!(
        err.contains("5 error(s)") || err.contains("6 error(s)"),
        "{err}"
    );
}

#[test]
fn a_syntax_error_names_the_line() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = write_config(&dir, "syntax.toml", "[zenoh]\nprefix = \n");
    let out = bin()
        .arg("validate")
        .arg("--config")
        .arg(&p)
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(64));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 2"), "{err}");
}

#[test]
fn a_missing_file_is_a_config_error() {
    let out = bin()
        .args(["validate", "--config", "does-not-exist.toml"])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(64));
    assert!(String::from_utf8_lossy(&out.stderr).contains("does-not-exist.toml"));
}

#[test]
fn environment_overrides_the_file() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = write_config(&dir, "good.toml", GOOD);
    let env: HashMap<String, String> = [
        ("CYCLOMON__ZENOH__PREFIX", "plant9"),
        (
            "CYCLOMON__ZENOH__CONNECT",
            "tcp/127.0.0.1:7001,tcp/127.0.0.1:7002",
        ),
        ("CYCLOMON__ALARMS__ON_DELAY_BLOCKS", "7"),
        ("CYCLOMON__THRESHOLDS__ALERT", "3"),
        ("CYCLOMON__MACHINES__PRESS3__TORQUE_NM", "45.5"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    let s = config::load_with_env(Some(&p), &env).expect("valid");
    assert_eq!(s.zenoh.prefix, "plant9");
    assert_eq!(
        s.zenoh.connect,
        vec!["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"]
    );
    assert_eq!(s.alarms.on_delay_blocks, 7);
    assert_eq!(s.thresholds.alert_factor, 3.0);
    assert_eq!(s.machines[0].torque.initial_nm(), 45.5);

    // Through the binary: a bad value from the environment is reported with its key.
    let out = bin()
        .arg("validate")
        .arg("--config")
        .arg(&p)
        .env("CYCLOMON__ANALYSIS__OVERLAP", "0.95")
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(64));
    assert!(String::from_utf8_lossy(&out.stderr).contains("analysis.overlap"));
}

#[test]
fn the_embedded_defaults_validate() {
    let out = bin().arg("validate").output().expect("run");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
