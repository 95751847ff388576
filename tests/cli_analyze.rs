//! `cyclomon analyze` end to end: JSON contract (docs/reference.md §4), amplitudes, plots,
//! and one clear message with exit code 65 (64 for bad flags) for bad input.

use std::f64::consts::TAU;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

const FS: f64 = 5000.0;

/// A CSV recording: speed 4 → 5 Hz; tones of peak 0.8 at order 60 and 0.3 at 30/29;
/// wrapped encoder angle and a once-per-rev tacho.
fn write_csv(dir: &Path, secs: f64) -> PathBuf {
    let n = (secs * FS) as usize;
    let mut s = String::from("time_s,accel_m_s2,angle_rad,tacho_v\n");
    for i in 0..n {
        let t = i as f64 / FS;
        let th = TAU * (4.0 * t + 0.5 * (1.0 / secs) * t * t);
        let a = 0.8 * (60.0 * th).sin() + 0.3 * (th * 30.0 / 29.0 + 1.0).sin();
        let tacho = if (th + 0.3).sin() > 0.0 { 5.0 } else { 0.0 };
        writeln!(s, "{t},{a},{},{tacho}", th.rem_euclid(TAU)).unwrap();
    }
    let p = dir.join("rec.csv");
    std::fs::write(&p, s).unwrap();
    p
}

fn analyze(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cyclomon"))
        .arg("analyze")
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn json_contract_and_amplitudes() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write_csv(dir.path(), 50.0);
    let (code, out, err) = analyze(&["--input", csv.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["input"]["samples"], 250_000);
    assert!((v["input"]["sample_rate_hz"].as_f64().unwrap() - FS).abs() < 1e-6);
    let mean = v["speed"]["mean_hz"].as_f64().unwrap();
    assert!((mean - 4.5).abs() < 0.01, "{mean}");
    let os = &v["order_spectrum"];
    assert!((os["resolution"].as_f64().unwrap() - 1.0 / 87.0).abs() < 1e-12);
    assert_eq!(
        os["orders"].as_array().unwrap().len(),
        os["amplitude_rms"].as_array().unwrap().len()
    );
    assert!(v["frequency_spectrum"]["resolution_hz"].as_f64().unwrap() > 0.0);
    assert!(
        !v["frequency_spectrum"]["peaks"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    let peaks = v["peaks"].as_array().unwrap();
    assert!((peaks[0]["order"].as_f64().unwrap() - 60.0).abs() < 1e-9);
    assert!((peaks[0]["amplitude_rms"].as_f64().unwrap() - 0.8 / 2f64.sqrt()).abs() < 1e-3);
    assert!((peaks[1]["order"].as_f64().unwrap() - 30.0 / 29.0).abs() < 1e-9);
    let ind = v["indicators"].as_array().unwrap();
    let get = |name: &str| {
        ind.iter()
            .find(|i| i["name"] == name)
            .unwrap_or_else(|| panic!("{name}"))
    };
    assert_eq!(get("mesh_1")["family"], "mesh");
    let m1 = get("mesh_1")["amplitude_rms"].as_f64().unwrap();
    assert!(
        (20.0 * (m1 * 2f64.sqrt() / 0.8).log10()).abs() < 0.05,
        "{m1}"
    );
    let lobe = get("disc_lobe")["amplitude_rms"].as_f64().unwrap();
    assert!(
        (20.0 * (lobe * 2f64.sqrt() / 0.3).log10()).abs() < 0.05,
        "{lobe}"
    );
    // The rotation line is 3 bins from the fault line: nothing leaks into it.
    assert!(get("rotation_1")["amplitude_rms"].as_f64().unwrap() < 1e-3);
    // Threshold keys belong to the monitor (next issue).
    assert!(v.get("diagnosis").is_none());
    assert!(ind[0].get("level").is_none());

    // The tacho path agrees with the encoder path.
    let (code, out, err) = analyze(&[
        "--input",
        csv.to_str().unwrap(),
        "--json",
        "--tacho-ppr",
        "1",
    ]);
    assert_eq!(code, 0, "{err}");
    let t: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(t["input"]["angle_source"], "tacho");
    let tm1 = t["indicators"][3]["amplitude_rms"].as_f64().unwrap();
    assert!((20.0 * (tm1 / m1).log10()).abs() < 0.1, "{tm1} vs {m1}");
}

#[test]
fn text_summary_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write_csv(dir.path(), 20.0);
    let png = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let (code, out, err) = analyze(&[
        "--input",
        csv.to_str().unwrap(),
        "--revs-per-block",
        "29",
        "--overlap",
        "0.5",
        "--plot",
        &png("s.png"),
        "--map",
        &png("m.png"),
        "--frequency",
        &png("f.png"),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("mesh_1") && out.contains("largest order peaks"),
        "{out}"
    );
    for n in ["s.png", "m.png", "f.png"] {
        let b = std::fs::read(dir.path().join(n)).unwrap();
        assert_eq!(&b[1..4], b"PNG", "{n}");
    }
}

#[test]
fn bad_input_gives_one_message_and_exit_65() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, body: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, body).unwrap();
        p.to_str().unwrap().to_owned()
    };
    // 10 s at 4 to 5 Hz: 42 revolutions, fewer than the default block of 87.
    let good = write_csv(dir.path(), 10.0);
    let good = good.to_str().unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![write("a.csv", "time_s,angle_rad\n0,0\n0.001,0.1\n")],
            "missing column `accel_m_s2`",
        ),
        (
            vec![write(
                "b.csv",
                "time_s,accel_m_s2,angle_rad\n0,1,0\n0.001,zz,0.1\n",
            )],
            "line 3, column 2",
        ),
        (
            vec![write(
                "c.csv",
                "time_s,accel_m_s2,angle_rad\n0,1,0\n0.001,1,0.1\n0.0031,1,0.2\n0.004,1,0.3\n",
            )],
            "non-uniform time",
        ),
        (
            vec![write(
                "d.csv",
                "time_s,accel_m_s2,angle_rad\n0,1,0\n0.001,NaN,0.1\n",
            )],
            "not a finite number",
        ),
        (
            vec![write("e.csv", &{
                let mut s = String::from("time_s,accel_m_s2,angle_rad\n");
                for i in 0..5000 {
                    writeln!(s, "{},{},1.5", i as f64 / 1000.0, (i as f64).sin()).unwrap();
                }
                s
            })],
            "never advances",
        ),
        (
            vec![write("f.csv", &{
                let mut s = String::from("time_s,accel_m_s2,tacho_v\n");
                for i in 0..5000 {
                    writeln!(s, "{},{},0.0", i as f64 / 1000.0, (i as f64).sin()).unwrap();
                }
                s
            })],
            "pulses",
        ),
        // An explicit R longer than the record is an error; the default R falls
        // back to the record's length (`short_record_with_the_default_block_length`).
        (
            vec![good.to_owned(), "--revs-per-block".into(), "87".into()],
            "fewer samples than one block",
        ),
    ];
    for (args, needle) in cases {
        let mut a = vec!["--input".to_owned()];
        a.extend(args);
        let refs: Vec<&str> = a.iter().map(String::as_str).collect();
        let (code, out, err) = analyze(&refs);
        assert_eq!(code, 65, "{a:?}: {err}");
        assert!(err.contains(needle), "{a:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(out.is_empty());
    }
    // Bad flags: 64, K and R out of range included (issue 12: they were 65).
    for (flag, value) in [
        ("--window", "kaiser"),
        ("--fs", "-3"),
        ("--samples-per-rev", "7"),
        ("--revs-per-block", "0"),
    ] {
        let (code, _, err) = analyze(&["--input", good, flag, value]);
        assert_eq!(code, 64, "{flag} {value}: {err}");
        assert!(err.contains(flag) && err.contains(value), "{err}");
    }
}

#[test]
fn wav_with_a_channel_map() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.wav");
    let spec = hound::WavSpec {
        channels: 2,
        sample_rate: 5000,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let mut w = hound::WavWriter::create(&p, spec).unwrap();
    for i in 0..(5000 * 12) {
        let th = TAU * 5.0 * i as f64 / 5000.0;
        w.write_sample((0.5 * (12.0 * th).sin()) as f32).unwrap();
        w.write_sample(th.rem_euclid(TAU) as f32).unwrap();
    }
    w.finalize().unwrap();
    let path = p.to_str().unwrap();
    let (code, out, err) = analyze(&[
        "--input",
        path,
        "--channels",
        "accel,angle",
        "--revs-per-block",
        "20",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!((v["peaks"][0]["order"].as_f64().unwrap() - 12.0).abs() < 1e-9);
    let a = v["peaks"][0]["amplitude_rms"].as_f64().unwrap();
    assert!((a - 0.5 / 2f64.sqrt()).abs() < 1e-3, "{a}");
    let (code, _, err) = analyze(&["--input", path, "--json"]);
    assert_eq!(code, 65);
    assert!(err.contains("--channels"), "{err}");
}

/// A record shorter than one default block (here 10 s ≈ 45 revolutions against the
/// drive-derived R = 87, like the paper's 20 s Table 2 record) is analysed in one
/// block as long as the record allows, with a note saying so.
#[test]
fn short_record_with_the_default_block_length() {
    let dir = tempfile::tempdir().unwrap();
    let input = write_csv(dir.path(), 10.0);
    let (code, out, err) = analyze(&["--input", input.to_str().unwrap(), "--json"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("note:") && err.contains("fewer than the 87"),
        "{err}"
    );
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let r = v["order_spectrum"]["revs_per_block"].as_u64().unwrap();
    assert!((40..87).contains(&r), "fallback block of {r} revolutions");
    assert_eq!(v["order_spectrum"]["blocks"], 1);
}

/// The defaults `analyze --help` states are the daemon's configuration defaults
/// (configs/cyclomon.toml, embedded): one place for them (issue 9).
#[test]
fn help_states_the_configuration_defaults() {
    let (code, help, err) = analyze(&["--help"]);
    assert_eq!(code, 0, "{err}");
    let help = help.split_whitespace().collect::<Vec<_>>().join(" ");
    let s = cyclomon::service::config::Settings::defaults().expect("embedded defaults");
    let a = &s.analysis;
    let db = |ratio: f64| format!("({} dB)", (20.0 * ratio.log10()).round());
    for want in [
        format!("`analysis.samples_per_rev` ({})", a.samples_per_rev),
        format!("`analysis.revs_per_block` ({}", a.revs_per_block),
        format!("`analysis.window` ({})", a.window),
        format!("`analysis.overlap` ({})", a.overlap),
        format!("`analysis.average_alpha` ({})", a.average_alpha),
        format!("`analysis.band_bins` ({})", a.band_bins),
        format!("`thresholds.alert` {}", db(s.thresholds.alert_factor)),
        format!("`thresholds.danger` {}", db(s.thresholds.danger_factor)),
    ] {
        assert!(help.contains(&want), "--help lacks {want:?}:\n{help}");
    }
}
