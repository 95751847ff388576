//! `cyclomon simulate` as a user runs it: files written, exit codes, messages.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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

#[test]
fn table2_scenario_writes_the_csv_of_design_section_3() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t2.csv");
    let o = run(&[
        "simulate",
        "--scenario",
        repo("configs/scenarios/table2.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("time_s,accel_m_s2,angle_rad,torque_nm"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 400_000);
    assert_eq!(rows[1][0], 5e-5);
    assert!((rows[5000][2] - std::f64::consts::TAU).abs() < 1e-12);
    assert_eq!(rows[7][3], 9.0);
    // SNR 0 dB: the noisy signal's power is about twice the clean 0.6008².
    let ms = rows.iter().map(|r| r[1] * r[1]).sum::<f64>() / rows.len() as f64;
    assert!((ms / (2.0 * 0.6008f64.powi(2)) - 1.0).abs() < 0.02, "{ms}");
}

#[test]
fn same_seed_same_bytes_and_snr_inf_is_clean() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let common = ["simulate", "--samples", "20000", "--snr-db", "3", "--quiet"];
    for (name, seed) in [("a.csv", "7"), ("b.csv", "7"), ("c.csv", "8")] {
        let mut args = common.to_vec();
        let path = p(name);
        args.extend(["--seed", seed, "--out", &path]);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let a = std::fs::read(p("a.csv")).unwrap();
    assert_eq!(a, std::fs::read(p("b.csv")).unwrap());
    assert_ne!(a, std::fs::read(p("c.csv")).unwrap());
    let clean = p("clean.csv");
    let o = run(&[
        "simulate",
        "--samples",
        "100",
        "--snr-db",
        "inf",
        "--out",
        &clean,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&clean).unwrap();
    let first: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
    // Sample 0 holds the rotation (3000 N) and mesh (299.93 N) events: (3000 + P)·s(0).
    let y0: f64 = first[1].parse().unwrap();
    assert!((y0 / (3299.93 * -3.4033e-8) - 1.0).abs() < 1e-4, "{y0}");
}

#[test]
fn wav_output_with_faults() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("f.wav");
    let o = run(&[
        "simulate",
        "--speed",
        "5",
        "--seconds",
        "1.5",
        "--fault",
        "housing_pin:discs=3:severity=0.5:onset=0.5",
        "--fault",
        "output_roller",
        "--snr-db",
        "inf",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("channels accel,angle,torque"),
        "{}",
        stderr(&o)
    );
    let r = hound::WavReader::open(&out).unwrap();
    assert_eq!(r.spec().channels, 3);
    assert_eq!(r.spec().sample_rate, 20_000);
    assert_eq!(r.spec().sample_format, hound::SampleFormat::Float);
    assert_eq!(r.len(), 3 * 30_000);
}

#[test]
fn bad_input_exits_64_with_a_message_naming_the_key_and_range() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.csv");
    let out = out.to_str().unwrap();
    for (args, needles) in [
        (vec!["--zeta", "1.0"], vec!["--zeta", "0 < ζ < 1"]),
        (vec!["--fs", "0"], vec!["--fs", "> 0"]),
        (vec!["--fs", "-1"], vec!["--fs", "> 0"]),
        (vec!["--fn", "10000"], vec!["--fn", "f_s/2"]),
        (vec!["--samples", "-4"], vec!["--samples", "1 to"]),
        (vec!["--snr-db", "loud"], vec!["--snr-db", "inf"]),
        (vec!["--fault", "gear"], vec!["--fault", "housing_pin"]),
        (
            vec!["--fault", "none", "--fault", "housing_pin"],
            vec!["--fault none", "no other fault"],
        ),
        (
            vec!["--fault", "disc_lobe:discs=9"],
            vec!["discs=9", "1 to 3"],
        ),
        (
            vec!["--fault", "disc_lobe:depth=1"],
            vec!["depth", "allowed"],
        ),
        (
            vec!["--filter-samples", "500000"],
            vec!["--filter-samples", "n_s ≤ n"],
        ),
    ] {
        let mut a = vec!["simulate"];
        a.extend(args.iter().copied());
        a.extend(["--out", out]);
        let o = run(&a);
        assert_eq!(o.status.code(), Some(64), "{args:?}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(!e.contains("panicked"), "{e}");
        for n in needles {
            assert!(e.contains(n), "{args:?}: `{n}` not in {e}");
        }
    }
    let o = run(&["simulate", "--out", "x.txt"]);
    assert_eq!(o.status.code(), Some(64));
    assert!(stderr(&o).contains(".csv, .wav, .mat or .tdms"));
}

#[test]
fn bad_scenario_profile_and_drive_files_exit_65_naming_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.csv");
    let out = out.to_str().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_owned()
    };
    let cases = [
        ("unknown.toml", "speed = 4.0\n", "speed"),
        (
            "zeta.toml",
            "[sdof]\ndamping_ratio = 1.5\n",
            "sdof.damping_ratio",
        ),
        ("fs.toml", "fs_hz = 0.0\n", "fs_hz"),
        ("fn.toml", "fs_hz = 200.0\n", "sdof.natural_hz"),
        ("neg.toml", "samples = -1\n", "samples"),
    ];
    for (name, text, key) in cases {
        let p = write(name, text);
        let o = run(&["simulate", "--scenario", &p, "--out", out]);
        assert_eq!(o.status.code(), Some(65), "{name}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(e.contains(name) && e.contains(key), "{name}: {e}");
    }
    // A drive file with Z_HP ≤ Z_L.
    let drive = cyclomon::drive::geometry::FCA25G29_TOML.replace("pins = 60", "pins = 58");
    let d = write("bad_drive.toml", &drive);
    let o = run(&["simulate", "--drive", &d, "--out", out]);
    assert_eq!(o.status.code(), Some(65), "{}", stderr(&o));
    assert!(stderr(&o).contains("bad_drive.toml") && stderr(&o).contains("pins"));
    // A profile CSV with a bad row.
    let prof = write("prof.csv", "time_s,speed_hz\n0,1\n1,fast\n");
    let o = run(&["simulate", "--profile", &prof, "--out", out]);
    assert_eq!(o.status.code(), Some(65), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("prof.csv") && stderr(&o).contains("line 3"),
        "{}",
        stderr(&o)
    );
    // A good profile runs.
    let prof = write("ramp.csv", "time_s,speed_hz\n0,1\n0.5,3\n");
    let o = run(&[
        "simulate",
        "--profile",
        &prof,
        "--samples",
        "20000",
        "--out",
        out,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn table3_scenario_runs_noise_free() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t3.csv");
    let o = run(&[
        "simulate",
        "--scenario",
        repo("configs/scenarios/table3.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("no noise"), "{}", stderr(&o));
    let text = std::fs::read_to_string(&out).unwrap();
    let last: Vec<f64> = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    // 8 s at a mean 3 Hz: 24 revolutions.
    assert!(
        (last[2] / std::f64::consts::TAU - 24.0).abs() < 0.01,
        "{}",
        last[2]
    );
}

#[test]
fn help_lists_the_flags() {
    let o = run(&["simulate", "--help"]);
    assert!(o.status.success());
    let h = String::from_utf8_lossy(&o.stdout);
    for f in [
        "--scenario",
        "--speed",
        "--profile",
        "--fault",
        "--fn",
        "--zeta",
        "--snr-db",
        "--seed",
        "--out",
    ] {
        assert!(h.contains(f), "{f}");
    }
}

/// `--fault none` is a healthy drive, as `demo --fault none`, also over a scenario's
/// faults: the same bytes as no fault at all.
#[test]
fn fault_none_is_the_healthy_drive() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let scenario = p("faulty.toml");
    std::fs::write(
        &scenario,
        "[[faults]]\nkind = \"housing_pin\"\nseverity = 5.0\n",
    )
    .unwrap();
    let sim = |out: &str, extra: &[&str]| {
        let mut a = vec![
            "simulate",
            "--seconds",
            "2",
            "--seed",
            "7",
            "--snr-db",
            "20",
        ];
        a.extend_from_slice(extra);
        a.extend(["--out", out, "--quiet"]);
        let o = run(&a);
        assert_eq!(o.status.code(), Some(0), "{extra:?}: {}", stderr(&o));
        std::fs::read(out).unwrap()
    };
    let healthy = sim(&p("h.csv"), &[]);
    assert_eq!(sim(&p("n.csv"), &["--fault", "none"]), healthy);
    assert_eq!(
        sim(&p("s.csv"), &["--scenario", &scenario, "--fault", "none"]),
        healthy
    );
    assert_ne!(sim(&p("f.csv"), &["--scenario", &scenario]), healthy);
}
