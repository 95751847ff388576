//! `cyclomon loads`: JSON values, text output, the PNG and exit codes (the binary is run).

use std::path::Path;
use std::process::{Command, Output};

fn cyclomon(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cyclomon"))
        .args(args)
        .output()
        .expect("the cyclomon binary runs")
}

fn json(args: &[&str]) -> serde_json::Value {
    let out = cyclomon(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("valid JSON on stdout")
}

#[track_caller]
fn close(v: &serde_json::Value, want: f64, rel: f64) {
    let got = v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"));
    assert!((got - want).abs() <= rel * want.abs(), "{got} vs {want}");
}

fn code(out: &Output) -> i32 {
    out.status.code().expect("exited")
}

#[test]
fn json_reference_values_at_nine_newton_metres() {
    let v = json(&["loads", "--torque", "9", "--json"]);
    close(&v["torque_nm"], 9.0, 0.0);
    close(&v["crank_deg"], 0.0, 0.0);
    assert_eq!(v["form"], "corrected");
    let discs = v["discs"].as_array().unwrap();
    assert_eq!(discs.len(), 3);
    let d1 = &discs[0];
    assert_eq!(d1["disc"], 1);
    let pins = d1["pins"].as_array().unwrap();
    assert_eq!(pins.len(), 60);
    assert_eq!(pins[10]["index"], 10);
    close(&pins[10]["angle_deg"], 60.0, 1e-12);
    close(&pins[10]["force_n"], 299.93, 1e-4);
    close(&pins[1]["force_n"], 62.03, 1e-3);
    close(&pins[14]["force_n"], 278.70, 1e-3);
    assert_eq!(pins[15]["force_n"], 0.0);
    assert_eq!(d1["loaded_pins"], 14);
    close(&d1["pin_force_sum_n"], 3399.9, 1e-4);
    let rollers = d1["rollers"].as_array().unwrap();
    assert_eq!(rollers.len(), 12);
    close(&rollers[3]["force_n"], 805.56, 1e-4);
    close(&d1["crank"]["force_n"], 4726.9, 1e-4);
    close(&d1["crank"]["angle_deg"], 39.39, 1e-3);
    close(&d1["input_torque_nm"], 3.0, 1e-9);
    close(&d1["output_torque_nm"], 87.0, 1e-9);
    // Disc 2 is disc 1 turned by 120°.
    close(&discs[1]["eccentricity_deg"], 120.0, 1e-12);
    close(&discs[1]["pins"][30]["force_n"], 299.93, 1e-4);
    // Fig. 7 totals.
    assert_eq!(v["totals"]["loaded_pins"], 42);
    close(&v["totals"]["pin_force_sum_n"], 10199.7, 1e-4);
    close(&v["totals"]["rollers_n"][0], 697.63, 1e-4);
    close(&v["totals"]["rollers_n"][1], 805.56, 1e-4);
    // Efficiency (model-spec §5).
    let e = &v["efficiency"];
    close(&e["overall"], 0.8748, 1e-4);
    close(&e["instantaneous_min"], 0.8736, 1e-4);
    close(&e["instantaneous_max"], 0.8769, 1e-4);
    close(&e["losses"]["w4"], 0.0513, 2e-3);
    assert_eq!(e["psi"], "paper");
}

#[test]
fn paper_form_and_kinematic_psi() {
    let v = json(&["loads", "--torque", "9", "--form", "paper", "--json"]);
    assert_eq!(v["form"], "paper");
    let d1 = &v["discs"][0];
    close(&d1["pins"][10]["force_n"], 302.50, 1e-3);
    close(&d1["output_torque_nm"], 84.0, 1e-9);
    close(&d1["max_roller_force_n"], 777.78, 1e-4);
    close(&d1["crank"]["force_n"], 4681.3, 1e-4);
    let v = json(&["loads", "--torque", "9", "--psi", "kinematic", "--json"]);
    assert_eq!(v["efficiency"]["psi"], "kinematic");
    let eta = v["efficiency"]["overall"].as_f64().unwrap();
    assert!(eta > 0.9 && eta < 0.95, "{eta}");
}

#[test]
fn negative_torque_and_crank_angle() {
    let v = json(&["loads", "--torque", "-9", "--crank-deg", "-30", "--json"]);
    close(&v["crank_deg"], -30.0, 0.0);
    let d1 = &v["discs"][0];
    close(&d1["input_torque_nm"], -3.0, 1e-9);
    close(&d1["output_torque_nm"], -87.0, 1e-9);
    for p in d1["pins"].as_array().unwrap() {
        let f = p["force_n"].as_f64().unwrap();
        let theta = p["theta_deg"].as_f64().unwrap();
        assert!(f >= 0.0);
        if f > 0.0 {
            assert!(theta < 0.0 && theta > -90.0, "θ = {theta}");
        }
    }
    // Zero torque: zero forces, finite numbers, efficiency still defined.
    let v = json(&["loads", "--torque", "0", "--json"]);
    assert_eq!(v["discs"][0]["max_pin_force_n"], 0.0);
    assert_eq!(v["discs"][2]["crank"]["force_n"], 0.0);
    close(&v["efficiency"]["overall"], 0.8748, 1e-4);
}

#[test]
fn text_output_names_the_numbers() {
    let out = cyclomon(&["loads", "--torque", "9"]);
    assert_eq!(code(&out), 0);
    let text = String::from_utf8(out.stdout).unwrap();
    for want in [
        "Disc 1",
        "Disc 3",
        "299.93",
        "805.56",
        "42 of 60 pins loaded",
        "η_o = 0.8748",
    ] {
        assert!(text.contains(want), "missing {want:?} in\n{text}");
    }
}

#[test]
fn writes_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("loads.png");
    let out = cyclomon(&[
        "loads",
        "--torque",
        "9",
        "--crank-deg",
        "10",
        "--plot",
        png.to_str().unwrap(),
    ]);
    assert_eq!(code(&out), 0, "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    assert!(bytes.len() > 10_000, "an almost empty image");
}

#[test]
fn bad_flags_exit_64() {
    for args in [
        &["loads", "--torque", "nan"][..],
        &["loads", "--torque", "inf"],
        &["loads", "--torque", "9", "--crank-deg", "-inf"],
        &["loads", "--torque", "9", "--crank-deg", "NaN"],
        &["loads", "--torque", "9", "--form", "printed"],
        &["loads", "--torque", "nine"],
        &["loads"],
    ] {
        let out = cyclomon(args);
        assert_eq!(code(&out), 64, "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.is_empty(), "{args:?}: no message");
        if args.contains(&"nan") || args.contains(&"inf") {
            assert!(err.contains("--torque") && err.contains("finite"), "{err}");
        }
        if args.contains(&"-inf") || args.contains(&"NaN") {
            assert!(
                err.contains("--crank-deg") && err.contains("finite"),
                "{err}"
            );
        }
    }
}

#[test]
fn drive_file_errors() {
    let dir = tempfile::tempdir().unwrap();
    // A bad coefficient in [efficiency]: a data error naming the file and the key.
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/drives/fca25g29.toml"),
    )
    .unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, format!("{text}\n[efficiency]\nf_s1 = -1.0\n")).unwrap();
    let out = cyclomon(&["loads", "--torque", "9", "--drive", bad.to_str().unwrap()]);
    assert_eq!(code(&out), 65);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("efficiency.f_s1"),
        "{err}"
    );
    // Higher sliding friction from the drive file lowers the efficiency.
    let worn = dir.path().join("worn.toml");
    std::fs::write(
        &worn,
        format!("{text}\n[efficiency]\nf_s1 = 0.02\nf_s2 = 0.02\n"),
    )
    .unwrap();
    let v = json(&[
        "loads",
        "--torque",
        "9",
        "--drive",
        worn.to_str().unwrap(),
        "--json",
    ]);
    close(&v["efficiency"]["overall"], 0.8055, 1e-3);
    // A missing file is bad input too.
    let out = cyclomon(&["loads", "--torque", "9", "--drive", "no/such/drive.toml"]);
    assert_eq!(code(&out), 65);
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such/drive.toml"));
    // An unwritable plot path is a runtime failure.
    let out = cyclomon(&["loads", "--torque", "9", "--plot", "no/such/dir/x.png"]);
    assert_eq!(code(&out), 1);
    assert!(String::from_utf8_lossy(&out.stderr).contains("x.png"));
}

/// Issue 12: `cyclomon orders | true` and `cyclomon validate | head` panicked on the closed
/// pipe (exit 101). The reading end is closed before the command writes, so every write
/// meets a broken pipe; the command must end quietly with 0.
#[test]
fn text_output_into_a_closed_pipe_ends_quietly() {
    for args in [&["orders"][..], &["validate"][..]] {
        let (reader, writer) = std::io::pipe().expect("pipe");
        drop(reader);
        let out = Command::new(env!("CARGO_BIN_EXE_cyclomon"))
            .args(args)
            .stdout(writer)
            .stderr(std::process::Stdio::piped())
            .output()
            .expect("the cyclomon binary runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(code(&out), 0, "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}
