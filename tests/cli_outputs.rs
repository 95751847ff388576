//! analyze's outputs as MATLAB users expect them (issue 14 item 4): order tracks against
//! time and speed (`--track`, `--track-png`), the frequency × speed map (`--rpm-map`),
//! plot ranges and dB (`--orders`, `--freq`, `--db`), and their bad values.

use std::path::Path;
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

fn simulate(out: &Path, extra: &[&str]) {
    let mut a = vec![
        "simulate",
        "--fs",
        "10000",
        "--snr-db",
        "40",
        "--seed",
        "3",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    a.extend_from_slice(extra);
    let (code, _, err) = cyclomon(&a);
    assert_eq!(code, 0, "simulate {extra:?}: {err}");
}

fn json(args: &[&str]) -> serde_json::Value {
    let (code, out, err) = cyclomon(args);
    assert_eq!(code, 0, "{args:?}: {err}");
    serde_json::from_str(&out).unwrap()
}

/// The median of a track's amplitudes over the frames `keep` selects.
fn median(v: &serde_json::Value, k: usize, keep: impl Fn(&serde_json::Value) -> bool) -> f64 {
    let mut a: Vec<f64> = v["tracks"]["frames"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| keep(f))
        .filter_map(|f| f["amplitude_rms"][k].as_f64())
        .collect();
    assert!(a.len() >= 5, "{} frames", a.len());
    a.sort_by(f64::total_cmp);
    a[a.len() / 2]
}

/// A joint that moves back and forth at ±4 Hz and dwells 30 % of the time: the tracks of
/// the mesh line and of a disc-lobe fault's line read, on the moving frames, what they
/// read at a constant 4 Hz (within 1 dB), and the speed has its sign.
#[test]
fn tracks_of_a_back_and_forth_joint_match_constant_speed() {
    let dir = tempfile::tempdir().unwrap();
    let profile = dir.path().join("joint.csv");
    // 10 s cycles: 0.5 s ramps, 3 s at +4 Hz, 1.5 s dwell, 3 s at −4 Hz, 1.5 s dwell.
    let mut p = String::from("time_s,speed_hz\n");
    for c in 0..4 {
        // (The dwell from 9.5 s runs into the next cycle's first point.)
        let t = 10.0 * f64::from(c);
        for (dt, v) in [
            (0.0, 0.0),
            (0.5, 4.0),
            (3.5, 4.0),
            (4.0, 0.0),
            (5.5, 0.0),
            (6.0, -4.0),
            (9.0, -4.0),
            (9.5, 0.0),
        ] {
            p.push_str(&format!("{},{v}\n", t + dt));
        }
    }
    std::fs::write(&profile, p).unwrap();
    let moving = dir.path().join("joint-run.csv");
    let steady = dir.path().join("steady.csv");
    let fault = ["--fault", "disc_lobe:severity=3"];
    let prof = profile.to_str().unwrap();
    simulate(
        &moving,
        &[&["--profile", prof, "--seconds", "40"][..], &fault].concat(),
    );
    simulate(
        &steady,
        &[&["--speed", "4", "--seconds", "20"][..], &fault].concat(),
    );
    let track = ["--track", "mesh_1,disc_lobe", "--track-revs", "6", "--json"];
    let args = |f: &Path| {
        let mut a = vec![
            "analyze",
            "--input",
            f.to_str().unwrap(),
            "--revs-per-block",
            "6",
        ];
        a.extend_from_slice(&track);
        a.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |f: &Path| {
        let a = args(f);
        json(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let m = run(&moving);
    let s = run(&steady);
    let orders = m["tracks"]["orders"].as_array().unwrap();
    assert_eq!(orders.len(), 2);
    let at = |sign: f64| {
        move |f: &serde_json::Value| {
            !f["reversing"].as_bool().unwrap()
                && (f["speed_hz"].as_f64().unwrap() - sign * 4.0).abs() < 0.02
        }
    };
    for (k, order) in orders.iter().enumerate() {
        let reference = median(&s, k, |_| true);
        for sign in [1.0, -1.0] {
            let v = median(&m, k, at(sign));
            let d = 20.0 * (v / reference).log10();
            assert!(
                d.abs() < 1.0,
                "order {order}: {d:+.2} dB at {sign:+} × 4 Hz against the constant-speed run"
            );
        }
    }
    // Backward frames are there, with their sign, and reversals are flagged.
    let frames = m["tracks"]["frames"].as_array().unwrap();
    assert!(
        frames
            .iter()
            .any(|f| f["speed_hz"].as_f64().unwrap() < -3.9)
    );
    assert!(frames.iter().any(|f| f["reversing"].as_bool().unwrap()));
}

/// Every picture is written, with ranges and dB; the ranges' and the tracks' bad values
/// are refused with exit 64 and a message that names the flag.
#[test]
fn plots_ranges_and_bad_values() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("r.csv");
    simulate(&rec, &["--speed", "4", "--seconds", "24"]);
    let input = rec.to_str().unwrap();
    let png = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let (plot, map, freq, track, rpm) = (
        png("plot.png"),
        png("map.png"),
        png("freq.png"),
        png("track.png"),
        png("rpm.png"),
    );
    for db in [false, true] {
        let mut a = vec![
            "analyze",
            "--input",
            input,
            "--plot",
            &plot,
            "--map",
            &map,
            "--frequency",
            &freq,
            "--track",
            "1,30,60",
            "--track-png",
            &track,
            "--rpm-map",
            &rpm,
            "--orders",
            "20:70",
            "--freq",
            "0:1500",
        ];
        if db {
            a.push("--db");
        }
        let (code, _, err) = cyclomon(&a);
        assert_eq!(code, 0, "{err}");
        for p in [&plot, &map, &freq, &track, &rpm] {
            let bytes = std::fs::read(p).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{p}");
            std::fs::remove_file(p).unwrap();
        }
    }
    let bad: [(&[&str], &str); 6] = [
        (&["--orders", "5:3"], "--orders"),
        (&["--orders", "5000:6000", "--plot", &plot], "--orders 5000"),
        (&["--freq", "1e6:2e6", "--frequency", &freq], "--freq"),
        (
            &["--track", "1,spoke"],
            "neither a number nor one of the drive's orders",
        ),
        (&["--track-png", &track], "--track"),
        (&["--track", "1", "--track-revs", "0.5"], "--track-revs"),
    ];
    for (extra, needle) in bad {
        let mut a = vec!["analyze", "--input", input];
        a.extend_from_slice(extra);
        let (code, _, err) = cyclomon(&a);
        assert_eq!(code, 64, "{extra:?}: {err}");
        assert!(err.contains(needle), "{extra:?}: {err}");
    }
}
