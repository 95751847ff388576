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
    // The text summary says which blocks were judged in bins of their own.
    let text = |f: &Path| {
        let p = f.to_str().unwrap();
        let (code, out, err) = cyclomon(&["analyze", "--input", p, "--revs-per-block", "6"]);
        assert_eq!(code, 0, "{err}");
        out
    };
    let (tm, ts) = (text(&moving), text(&steady));
    assert!(tm.contains("blocks fall in other bins ("), "{tm}");
    assert!(!ts.contains("fall in other bins"), "{ts}");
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

/// The simulator's robot-joint motion (`--moves`): S-curve point-to-point moves of 12
/// revolutions, out and back, with 30 % of the time at standstill. The recording's angle
/// goes out 12 revolutions and comes home; the tracks of the mesh line and of an output
/// roller fault's line read, while the joint cruises, within 1 dB of a constant 4 Hz run.
#[test]
fn s_curve_moves_with_dwell_keep_the_order_lines() {
    let dir = tempfile::tempdir().unwrap();
    let moving = dir.path().join("moves.csv");
    let steady = dir.path().join("steady.csv");
    let fault = ["--fault", "output_roller:severity=3"];
    // Ramps of 0.35 s (0.7 rev), 2.65 s cruise, 1.44 s dwell: 30.1 % standstill.
    let spec = "revs=12,speed=4,accel=16,jerk=160,dwell=1.44";
    simulate(
        &moving,
        &[&["--moves", spec, "--seconds", "38.32"][..], &fault].concat(),
    );
    simulate(
        &steady,
        &[&["--speed", "4", "--seconds", "20"][..], &fault].concat(),
    );
    // The angle column: out 12 revolutions, home again, standing still 30 % of the time.
    let text = std::fs::read_to_string(&moving).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "angle_rad").unwrap();
    let angle: Vec<f64> = lines
        .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
        .collect();
    let tau = std::f64::consts::TAU;
    let (lo, hi) = angle
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    assert!(
        lo.abs() < 1e-9 && (hi - 12.0 * tau).abs() < 1e-6,
        "{lo} {hi}"
    );
    assert!(
        angle.last().unwrap().abs() < 1e-6,
        "{}",
        angle.last().unwrap()
    );
    let still = angle.windows(2).filter(|w| w[1] == w[0]).count() as f64 / angle.len() as f64;
    assert!((still - 0.301).abs() < 0.01, "standstill {still}");

    let run = |f: &Path| {
        json(&[
            "analyze",
            "--input",
            f.to_str().unwrap(),
            "--revs-per-block",
            "6",
            "--track",
            "mesh_1,output_roller",
            "--track-revs",
            "6",
            "--json",
        ])
    };
    let (m, s) = (run(&moving), run(&steady));
    let orders = m["tracks"]["orders"].as_array().unwrap();
    for (k, order) in orders.iter().enumerate() {
        let reference = median(&s, k, |_| true);
        for sign in [1.0, -1.0] {
            let v = median(&m, k, |f: &serde_json::Value| {
                !f["reversing"].as_bool().unwrap()
                    && (f["speed_hz"].as_f64().unwrap() - sign * 4.0).abs() < 0.05
            });
            let d = 20.0 * (v / reference).log10();
            eprintln!("moves: order {order} at {sign:+} × 4 Hz: {d:+.3} dB");
            assert!(
                d.abs() < 1.0,
                "order {order}: {d:+.2} dB at {sign:+} × 4 Hz against the constant-speed run"
            );
        }
    }
    // The pipeline's blocks run over the distance travelled: 12-revolution moves give
    // 29-revolution blocks, which span the reversals and skip the dwells, and say so.
    let v = json(&[
        "analyze",
        "--input",
        moving.to_str().unwrap(),
        "--revs-per-block",
        "29",
        "--json",
    ]);
    let blocks = v["blocks"].as_array().unwrap();
    assert!(blocks.len() >= 4, "{} blocks", blocks.len());
    for b in blocks {
        assert!(b["reversals"].as_u64().unwrap() >= 2, "{b}");
        assert!(b["standstill_s"].as_f64().unwrap() > 2.5, "{b}");
        let speed = b["speed_hz"].as_f64().unwrap().abs();
        assert!(speed > 3.0 && speed < 4.0, "{b}");
    }
    assert!(blocks.iter().any(|b| b["speed_hz"].as_f64().unwrap() < 0.0));
    let (code, text, _) = cyclomon(&[
        "analyze",
        "--input",
        moving.to_str().unwrap(),
        "--revs-per-block",
        "29",
    ]);
    assert_eq!(code, 0);
    assert!(
        text.contains("span a reversal") && text.contains("standstill"),
        "{text}"
    );
    // A move description that cannot be: exit 64, naming the flag and the key.
    for (spec, want) in [
        ("revs=0,speed=4,accel=16", "revs"),
        ("revs=2,speed=4", "accel"),
        ("revs=2,speed=4,accel=16,jerk=-1", "jerk"),
        ("revs=2,speed=4,accel=16,rpm=3", "rpm"),
    ] {
        let (code, _, err) = cyclomon(&["simulate", "--moves", spec, "--out", "x.csv"]);
        assert_eq!(code, 64, "{spec}: {err}");
        assert!(
            err.contains("--moves") && err.contains(want),
            "{spec}: {err}"
        );
    }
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
