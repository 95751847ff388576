//! The readers against hostile files (issue 12): `analyze` ends with one line naming the
//! file and what is wrong, exit 65 (64 for a bad `--fs`), never an abort, a silent
//! success or a message that blames the shaft; and a WAV that `simulate` writes names its
//! own channels.

mod common;

use std::fmt::Write as _;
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

/// A RIFF/WAVE file: a 16-byte `fmt ` chunk, then `data` with `data_size` in its header.
fn wav_bytes(
    tag: u16,
    channels: u16,
    rate: u32,
    bits: u16,
    data_size: u32,
    body: &[u8],
) -> Vec<u8> {
    let align = channels * bits / 8;
    let mut w = Vec::new();
    w.extend_from_slice(b"RIFF");
    w.extend_from_slice(&(36 + body.len() as u32).to_le_bytes());
    w.extend_from_slice(b"WAVEfmt ");
    w.extend_from_slice(&16u32.to_le_bytes());
    w.extend_from_slice(&tag.to_le_bytes());
    w.extend_from_slice(&channels.to_le_bytes());
    w.extend_from_slice(&rate.to_le_bytes());
    w.extend_from_slice(&(rate * u32::from(align)).to_le_bytes());
    w.extend_from_slice(&align.to_le_bytes());
    w.extend_from_slice(&bits.to_le_bytes());
    w.extend_from_slice(b"data");
    w.extend_from_slice(&data_size.to_le_bytes());
    w.extend_from_slice(body);
    w
}

/// A CSV of `n` rows at 1 kHz with a 4 Hz wrapped angle; `cell(i)` is the accel cell.
fn csv_text(n: usize, time: impl Fn(usize) -> String, cell: impl Fn(usize) -> String) -> String {
    let mut s = String::from("time_s,accel_m_s2,angle_rad\n");
    for i in 0..n {
        let th = (std::f64::consts::TAU * 4.0 * i as f64 / 1000.0) % std::f64::consts::TAU;
        writeln!(s, "{},{},{th}", time(i), cell(i)).unwrap();
    }
    s
}

fn check(args: &[&str], code: i32, needles: &[&str]) {
    let mut a = vec!["analyze", "--input"];
    a.extend_from_slice(args);
    let (got, out, err) = cyclomon(&a);
    assert_eq!(got, code, "{a:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{a:?}: `{n}` not in: {err}");
    }
    assert!(!err.contains("shaft"), "{a:?} blames the shaft: {err}");
    assert_eq!(err.lines().count(), 1, "{a:?}: {err}");
    assert!(out.is_empty(), "{a:?}: {out}");
}

#[test]
fn hostile_files_give_one_message_and_exit_65() {
    let dir = tempfile::tempdir().unwrap();
    let put = |name: &str, bytes: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p.to_str().unwrap().to_owned()
    };
    // 8-bit mono PCM whose data chunk says 0xFFFFFFF0 bytes in a 4 KB file: it aborted
    // on a 34 GB allocation.
    let body: Vec<u8> = (0..4000u32).map(|i| (i % 251) as u8).collect();
    let huge = put("huge.wav", &wav_bytes(1, 1, 8000, 8, 0xFFFF_FFF0, &body));
    check(
        &[&huge, "--channels", "accel"],
        65,
        &["huge.wav", "truncated data chunk", "4294967280"],
    );
    // A truncated float WAV and a file that is no WAV at all.
    let mut good = Vec::new();
    for i in 0..2000u32 {
        good.extend_from_slice(&((i as f32 * 0.01).sin()).to_le_bytes());
    }
    let full = wav_bytes(3, 1, 5000, 32, good.len() as u32, &good);
    let cut = put("cut.wav", &full[..full.len() - 1001]);
    check(
        &[&cut, "--channels", "accel"],
        65,
        &["cut.wav", "truncated data chunk"],
    );
    let junk = put("junk.wav", b"time_s,accel_m_s2\n0,1\n");
    check(
        &[&junk, "--channels", "accel"],
        65,
        &["junk.wav", "not a RIFF/WAVE file"],
    );
    let short = put("short.wav", b"RIFF");
    check(
        &[&short, "--channels", "accel"],
        65,
        &["short.wav", "not a RIFF/WAVE file"],
    );
    // A WAV at 0 Hz: the header is named, not the shaft.
    let zero = put(
        "zero.wav",
        &wav_bytes(3, 1, 0, 32, good.len() as u32, &good),
    );
    check(
        &[&zero, "--channels", "accel"],
        65,
        &["zero.wav", "WAV header's sample rate is 0 Hz"],
    );
    // One sample of 1e308: it gave exit 0, nothing on stderr and null amplitudes.
    let big = put(
        "big.csv",
        csv_text(
            20000,
            |i| format!("{}", i as f64 / 1000.0),
            |i| {
                if i == 777 {
                    "1e308".into()
                } else {
                    format!("{}", (i as f64).sin())
                }
            },
        )
        .as_bytes(),
    );
    check(
        &[&big],
        65,
        &["big.csv", "line 779, column 2 (`accel_m_s2`)", "1e308"],
    );
    // A time column that overflows, and one with steps of 1e-300 s.
    let over = put(
        "over.csv",
        csv_text(
            3000,
            |i| format!("{:e}", -1.7e308 + i as f64 * 1.1e305),
            |i| format!("{}", (i as f64).sin()),
        )
        .as_bytes(),
    );
    check(&[&over], 65, &["over.csv", "`time_s`"]);
    let tiny = put(
        "tiny.csv",
        csv_text(
            3000,
            |i| format!("{:e}", i as f64 * 1e-300),
            |i| format!("{}", (i as f64).sin()),
        )
        .as_bytes(),
    );
    check(
        &[&tiny],
        65,
        &[
            "tiny.csv",
            "`time_s`",
            "sample rate of 1.000e300 Hz",
            "--fs",
        ],
    );
    let slow = put(
        "slow.csv",
        csv_text(
            3000,
            |i| format!("{}", i as f64 * 10.0),
            |i| format!("{}", (i as f64).sin()),
        )
        .as_bytes(),
    );
    check(
        &[&slow],
        65,
        &["slow.csv", "`time_s`", "sample rate of 0.1 Hz"],
    );
    // A bad --fs is a bad flag: 64, naming it.
    let ok = put(
        "ok.csv",
        csv_text(
            3000,
            |i| format!("{}", i as f64 / 1000.0),
            |i| format!("{}", (i as f64).sin()),
        )
        .as_bytes(),
    );
    check(
        &[&ok, "--fs", "1e12"],
        64,
        &["--fs 1000000000000", "1 Hz to 10000000 Hz"],
    );
    check(&[&ok, "--fs", "0.5"], 64, &["--fs 0.5"]);
}

/// `simulate --out x.wav` names its channels in the file: `analyze` reads it back
/// without `--channels` and finds what it finds in the CSV of the same simulation
/// (within the WAV's f32 rounding).
#[test]
fn simulated_wav_reads_back_without_channels() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let (csv, wav) = (p("x.csv"), p("x.wav"));
    for out in [&csv, &wav] {
        let (code, _, err) = cyclomon(&[
            "simulate",
            "--speed",
            "10",
            "--seconds",
            "10",
            "--snr-db",
            "inf",
            "--quiet",
            "--out",
            out,
        ]);
        assert_eq!(code, 0, "{err}");
    }
    let json = |input: &str| -> serde_json::Value {
        let (code, out, err) = cyclomon(&["analyze", "--input", input, "--json"]);
        assert_eq!(code, 0, "{input}: {err}");
        serde_json::from_str(&out).unwrap()
    };
    let (a, b) = (json(&csv), json(&wav));
    assert_eq!(a["input"]["samples"], b["input"]["samples"]);
    assert_eq!(a["input"]["sample_rate_hz"], b["input"]["sample_rate_hz"]);
    assert_eq!(a["input"]["angle_source"], b["input"]["angle_source"]);
    assert_eq!(a["order_spectrum"]["blocks"], b["order_spectrum"]["blocks"]);
    let close = |x: &serde_json::Value, y: &serde_json::Value, what: &str| {
        let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
        assert!(
            (x - y).abs() <= 1e-4 * x.abs().max(1e-9),
            "{what}: {x} vs {y}"
        );
    };
    close(&a["speed"]["mean_hz"], &b["speed"]["mean_hz"], "speed");
    close(
        &a["order_spectrum"]["overall_rms"],
        &b["order_spectrum"]["overall_rms"],
        "rms",
    );
    let (pa, pb) = (
        a["peaks"].as_array().unwrap(),
        b["peaks"].as_array().unwrap(),
    );
    assert!(!pa.is_empty());
    assert_eq!(pa.len(), pb.len());
    for (x, y) in pa.iter().zip(pb) {
        assert_eq!(x["order"], y["order"]);
        close(&x["amplitude_rms"], &y["amplitude_rms"], "peak");
    }
    let (ia, ib) = (
        a["indicators"].as_array().unwrap(),
        b["indicators"].as_array().unwrap(),
    );
    assert_eq!(ia.len(), ib.len());
    // --channels still overrides what the file says.
    let (code, _, err) = cyclomon(&[
        "analyze",
        "--input",
        &wav,
        "--channels",
        "accel,-",
        "--json",
    ]);
    assert_eq!(code, 65);
    assert!(err.contains("3 channels but --channels names 2"), "{err}");
    assert!(Path::new(&wav).exists());
}

/// A simulated CSV rewritten as another tool would write it — semicolons, decimal commas,
/// time in ms, acceleration in g, angle in degrees, names of its own — reads through
/// `--column` to the same analysis as the original; `replay` and `identify` take the
/// same flags, and wrong ones exit 64 naming the flag.
#[test]
fn a_foreign_csv_reads_through_the_column_map() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let (csv, de) = (p("x.csv"), p("de.csv"));
    let (code, _, err) = cyclomon(&[
        "simulate",
        "--speed",
        "10",
        "--seconds",
        "10",
        "--snr-db",
        "20",
        "--quiet",
        "--out",
        &csv,
    ]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("time_s,accel_m_s2,angle_rad,torque_nm"),
        "the layout simulate writes"
    );
    let mut out = String::from("Zeit [ms];Beschl. [g];Winkel [deg];Moment\n");
    for line in lines {
        let v: Vec<f64> = line.split(',').map(|c| c.parse().unwrap()).collect();
        let row = [v[0] * 1e3, v[1] / 9.806_65, v[2].to_degrees(), v[3]]
            .map(|x| format!("{x:e}").replace('.', ","));
        writeln!(out, "{}", row.join(";")).unwrap();
    }
    std::fs::write(&de, out).unwrap();
    let map = [
        "--column",
        "time=Zeit [ms]:ms",
        "--column",
        "accel=Beschl. [g]:g",
        "--column",
        "angle=Winkel [deg]:deg",
        "--column",
        "torque=Moment",
    ];
    let json = |args: &[&str]| -> serde_json::Value {
        let (code, out, err) = cyclomon(args);
        assert_eq!(code, 0, "{args:?}: {err}");
        serde_json::from_str(&out).unwrap()
    };
    let a = json(&["analyze", "--input", &csv, "--json"]);
    let mut args = vec!["analyze", "--input", &de, "--json"];
    args.extend(map);
    let b = json(&args);
    assert_eq!(a["input"]["samples"], b["input"]["samples"]);
    assert_eq!(a["order_spectrum"]["blocks"], b["order_spectrum"]["blocks"]);
    let close = |x: &serde_json::Value, y: &serde_json::Value, what: &str| {
        let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
        assert!(
            (x - y).abs() <= 1e-9 * x.abs().max(1e-12),
            "{what}: {x} vs {y}"
        );
    };
    close(
        &a["input"]["sample_rate_hz"],
        &b["input"]["sample_rate_hz"],
        "rate",
    );
    close(&a["speed"]["mean_hz"], &b["speed"]["mean_hz"], "speed");
    close(
        &a["order_spectrum"]["overall_rms"],
        &b["order_spectrum"]["overall_rms"],
        "rms",
    );
    for (x, y) in a["peaks"]
        .as_array()
        .unwrap()
        .iter()
        .zip(b["peaks"].as_array().unwrap())
    {
        assert_eq!(x["order"], y["order"]);
        close(&x["amplitude_rms"], &y["amplitude_rms"], "peak");
    }

    // The same flags, wrong: a column the file lacks, a unit of another role, a bad role,
    // mV without a sensitivity, CSV flags on a WAV.
    for (flags, says) in [
        (vec!["--column", "accel=Ch1:g"], "--column accel=Ch1: "),
        (
            vec!["--column", "angle=Winkel [deg]:g"],
            "unit `g` is not one of angle's",
        ),
        (
            vec!["--column", "speed=Winkel [deg]"],
            "unknown role `speed`",
        ),
        (
            vec!["--column", "accel=Beschl. [g]:mV"],
            "needs the accelerometer's --sensitivity",
        ),
        (vec!["--delimiter", ":"], "allowed: , ; | tab"),
    ] {
        let mut args = vec!["analyze", "--input", &de];
        args.extend(flags.iter().copied());
        let (code, _, err) = cyclomon(&args);
        assert_eq!(code, 64, "{flags:?}: {err}");
        assert!(err.contains(says), "{flags:?}: {err}");
    }
    let (code, _, err) = cyclomon(&[
        "identify",
        "--input",
        &de,
        "--json",
        "--column",
        "accel=Ch1",
    ]);
    assert_eq!(code, 64, "{err}");
    assert!(err.contains("has no column `Ch1`"), "{err}");
}

/// Every number of two JSON documents within `rel` of each other, every other value equal
/// (`skip`: keys whose values may differ, e.g. the input's file name).
fn assert_json_close(
    a: &serde_json::Value,
    b: &serde_json::Value,
    rel: f64,
    at: &str,
    skip: &[&str],
) {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= rel * x.abs().max(y.abs()).max(1e-300),
                "{at}: {x} vs {y}"
            );
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}: lengths");
            for (i, (x, y)) in x.iter().zip(y).enumerate() {
                assert_json_close(x, y, rel, &format!("{at}[{i}]"), skip);
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{at}: keys"
            );
            for (k, v) in x {
                if !skip.contains(&k.as_str()) {
                    assert_json_close(v, &y[k], rel, &format!("{at}.{k}"), skip);
                }
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

/// `simulate` of one seed (10 Hz, 20 s, SNR 20 dB, 20 N·m) written to `csv` and to `other`.
fn simulate_both(csv: &str, other: &str) {
    for out in [csv, other] {
        let (code, _, err) = cyclomon(&[
            "simulate",
            "--speed",
            "10",
            "--seconds",
            "20",
            "--snr-db",
            "20",
            "--torque",
            "20",
            "--quiet",
            "--out",
            out,
        ]);
        assert_eq!(code, 0, "{err}");
    }
}

/// `analyze --json` of `args`, which must succeed.
fn json(args: &[&str]) -> serde_json::Value {
    let (code, out, err) = cyclomon(args);
    assert_eq!(code, 0, "{args:?}: {err}");
    serde_json::from_str(&out).unwrap()
}

/// `other` analyses as `csv` does, within 1e-9 in every number (judged, two blocks at
/// least); returns `other`'s JSON.
fn analyze_alike(csv: &str, other: &str) -> serde_json::Value {
    let a = json(&["analyze", "--input", csv, "--json"]);
    let b = json(&["analyze", "--input", other, "--json"]);
    assert!(a["order_spectrum"]["blocks"].as_u64().unwrap() >= 2);
    assert!(
        a["calibration"]["id"].is_string(),
        "judged: {}",
        a["calibration"]
    );
    assert_json_close(&a, &b, 1e-9, "", &["file"]);
    b
}

/// `simulate --out x.mat` and `--out x.csv` of one seed analyse to the same JSON (the MAT
/// holds the doubles themselves, the CSV their shortest decimals, which read back exactly:
/// only the sample rate differs, derived from `time_s` for the CSV); a MATLAB-style file
/// (a compressed `double` stored as `int16`, other names, a sample rate as `Fs`) reads
/// through `--column`; and the bad ones exit 65 or 64 naming the variable or the flag.
#[test]
fn simulated_mat_analyses_like_its_csv() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let (csv, mat) = (p("x.csv"), p("x.mat"));
    simulate_both(&csv, &mat);
    let b = analyze_alike(&csv, &mat);
    // Through the column map, by the file's own names.
    let c = json(&[
        "analyze",
        "--input",
        &mat,
        "--column",
        "accel=accel_m_s2",
        "--column",
        "angle=angle_rad:rad",
        "--json",
    ]);
    assert_json_close(&b, &c, 0.0, "", &[]);
    // The identify and replay readers take the same file.
    let (code, _, err) = cyclomon(&["identify", "--input", &mat, "--json"]);
    assert_eq!(code, 0, "identify: {err}");

    // Bad input: a variable that is not there, a non-numeric one, CSV flags, --channels.
    let (code, _, err) = cyclomon(&["analyze", "--input", &mat, "--column", "accel=Data1"]);
    assert_eq!(code, 65, "{err}");
    assert!(
        err.contains("--column accel=Data1: no variable `Data1`; the file has: sample_rate_hz (double 1×1), start_s (double 1×1), accel_m_s2 (double 400000×1)"),
        "{err}"
    );
    let (code, _, err) = cyclomon(&["analyze", "--input", &mat, "--delimiter", ";"]);
    assert_eq!(code, 64, "{err}");
    assert!(
        err.contains("--delimiter") && err.contains("for CSV files"),
        "{err}"
    );
    let (code, _, err) = cyclomon(&["analyze", "--input", &mat, "--channels", "accel"]);
    assert_eq!(code, 64, "{err}");
    assert!(err.contains("--channels is for WAV files"), "{err}");
    let (code, _, err) = cyclomon(&[
        "analyze",
        "--input",
        &mat,
        "--column",
        "accel=Data1:furlong",
    ]);
    assert_eq!(code, 64, "{err}");
    assert!(err.contains("unit `furlong`"), "{err}");
}

/// A MAT-file of version 7.3 (HDF5 behind MATLAB's 512-byte header) written by an outside
/// writer, Python's `hdf5storage` through libhdf5 (chunked, deflate-compressed N×1
/// doubles, as MATLAB's `save -v7.3` stores them), analyses exactly as `simulate`'s own
/// level-5 MAT-file of the same doubles; a variable that is not there and a char one given
/// as the accelerometer exit 65 naming it.
#[test]
fn a_matlab_7_3_file_from_libhdf5_analyses_like_the_level_5_one() {
    let Some(python) = common::zenoh_python() else {
        eprintln!(
            "NOTE: no test Python (CYCLOMON_TEST_PYTHON unset, no cached virtualenv): the \
             MAT v7.3 check against libhdf5 is left out; scripts/test runs it"
        );
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let (csv, mat5, mat73) = (p("x.csv"), p("x.mat"), p("x73.mat"));
    simulate_both(&csv, &mat5);
    // The CSV holds each double's shortest decimals, which Python reads back exactly.
    let script = r#"
import sys, numpy as np, hdf5storage
src, out = sys.argv[1], sys.argv[2]
d = np.loadtxt(src, delimiter=",", skiprows=1)
col = lambda i: d[:, i].reshape(-1, 1)
hdf5storage.savemat(out, {
    "accel_m_s2": col(1), "angle_rad": col(2), "torque_nm": col(3),
    "sample_rate_hz": np.float64(1.0 / (d[1, 0] - d[0, 0])), "start_s": np.float64(0.0),
    "label": "bench run",
}, format="7.3", matlab_compatible=True)
"#;
    let out = Command::new(&python)
        .args(["-c", script, &csv, &mat73])
        .output()
        .expect("run the test Python");
    assert!(
        out.status.success(),
        "hdf5storage (scripts/test installs it into the test virtualenv): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let head = std::fs::read(&mat73).unwrap();
    assert!(head.starts_with(b"MATLAB 7.3 MAT-file"), "not a v7.3 file");
    let a = json(&["analyze", "--input", &mat5, "--json"]);
    let b = json(&["analyze", "--input", &mat73, "--json"]);
    assert!(a["order_spectrum"]["blocks"].as_u64().unwrap() >= 2);
    // The rate is 1/Δt of the CSV's times here, the simulator's own in the level-5 file.
    assert_json_close(&a, &b, 1e-9, "", &["file"]);
    let (code, _, err) = cyclomon(&["analyze", "--input", &mat73, "--column", "accel=Data1"]);
    assert_eq!(code, 65, "{err}");
    assert!(
        err.contains("no variable `Data1`")
            && err.contains("accel_m_s2 (double 400000×1)")
            && err.contains("label (char array 1×9)"),
        "{err}"
    );
    let (code, _, err) = cyclomon(&["analyze", "--input", &mat73, "--column", "accel=label"]);
    assert_eq!(code, 65, "{err}");
    assert!(err.contains("not a real numeric array"), "{err}");
}

/// A MAT-file as MATLAB saves it with `-v7`: compressed variables, an acceleration in g
/// kept as `int16` counts of a scale, an encoder in counts, the rate as `Fs`; and a char
/// variable named as the accelerometer.
#[test]
fn a_matlab_file_reads_by_its_variable_names() {
    use std::io::Write as _;
    fn element(ty: u32, data: &[u8]) -> Vec<u8> {
        let mut out = ty.to_le_bytes().to_vec();
        out.extend_from_slice(&(data.len() as u32).to_le_bytes());
        out.extend_from_slice(data);
        out.resize(out.len().div_ceil(8) * 8, 0);
        out
    }
    fn array(name: &str, class: u8, dims: [i32; 2], ty: u32, data: &[u8]) -> Vec<u8> {
        let mut m = element(6, &[class, 0, 0, 0, 0, 0, 0, 0]);
        m.extend(element(
            5,
            &[dims[0].to_le_bytes(), dims[1].to_le_bytes()].concat(),
        ));
        m.extend(element(1, name.as_bytes()));
        m.extend(element(ty, data));
        element(14, &m)
    }
    fn compressed(el: &[u8]) -> Vec<u8> {
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(el).unwrap();
        let z = z.finish().unwrap();
        let mut out = 15u32.to_le_bytes().to_vec();
        out.extend_from_slice(&(z.len() as u32).to_le_bytes());
        out.extend(z);
        out
    }
    let fs = 5000.0;
    let n = 50_000usize;
    // 10 Hz shaft, a tone at order 7 of 0.5 g; the encoder counts 1024 a revolution.
    let mut accel = Vec::new();
    let mut enc = Vec::new();
    for k in 0..n {
        let th = std::f64::consts::TAU * 10.0 * k as f64 / fs;
        accel.extend_from_slice(&((0.5 * (7.0 * th).sin() * 20000.0).round() as i16).to_le_bytes());
        enc.extend_from_slice(
            &(((th / std::f64::consts::TAU * 1024.0).floor() as u32) % 1024).to_le_bytes(),
        );
    }
    let mut file = b"MATLAB 5.0 MAT-file, Platform: GLNXA64, Created on: Sun Dec 20 2026".to_vec();
    file.resize(116, b' ');
    file.extend_from_slice(&[0; 8]);
    file.extend_from_slice(&0x0100u16.to_le_bytes());
    file.extend_from_slice(b"IM");
    file.extend(compressed(&array("Fs", 6, [1, 1], 9, &fs.to_le_bytes())));
    file.extend(compressed(&array("Data1", 6, [n as i32, 1], 3, &accel)));
    file.extend(compressed(&array("Enc", 13, [1, n as i32], 6, &enc)));
    file.extend(array("Notes", 4, [1, 2], 4, &[b'o', 0, b'k', 0]));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mat");
    std::fs::write(&path, &file).unwrap();
    let path = path.to_str().unwrap();
    let (code, out, err) = cyclomon(&[
        "analyze",
        "--input",
        path,
        "--column",
        "accel=Data1:g",
        "--column",
        "angle=Enc:counts:1024",
        "--revs-per-block",
        "20",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(j["input"]["sample_rate_hz"], 5000.0);
    assert_eq!(j["input"]["samples"], n);
    assert!(
        (j["speed"]["mean_hz"].as_f64().unwrap() - 10.0).abs() < 0.01,
        "{}",
        j["speed"]
    );
    // The tone: 0.5 g × 20000 counts, in g → m/s², RMS = A/√2.
    let want = 0.5 * 20000.0 * 9.806_65 / std::f64::consts::SQRT_2;
    let top = &j["peaks"][0];
    assert!((top["order"].as_f64().unwrap() - 7.0).abs() < 1e-9, "{top}");
    let got = top["amplitude_rms"].as_f64().unwrap();
    assert!((got / want - 1.0).abs() < 0.01, "{got} vs {want}");
    let (code, _, err) = cyclomon(&["analyze", "--input", path, "--column", "accel=Notes"]);
    assert_eq!(code, 65, "{err}");
    assert!(
        err.contains("variable `Notes` (char array 1×2), given as accel: not a real numeric"),
        "{err}"
    );
    let (code, _, err) = cyclomon(&["analyze", "--input", path]);
    assert_eq!(code, 65, "{err}");
    assert!(
        err.contains("no accelerometer") && err.contains("Data1 (double 50000×1)"),
        "{err}"
    );
}

/// `simulate --out x.tdms` and `--out x.csv` of one seed analyse to the same JSON (the
/// TDMS holds the doubles themselves and its rate as `wf_increment`, the CSV the shortest
/// decimals and `time_s`); the channels read by `GROUP/CHANNEL` and by name alone; the
/// identify reader takes the file (and replay, before it connects, refuses a bad one);
/// and a group or channel that is not there,
/// a truncated file and CSV or WAV flags exit 65 or 64 naming the place (issue 14, item 3).
#[test]
fn simulated_tdms_analyses_like_its_csv() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_str().unwrap().to_owned();
    let (csv, tdms) = (p("x.csv"), p("x.tdms"));
    simulate_both(&csv, &tdms);
    let b = analyze_alike(&csv, &tdms);
    // Through the column map: by group and channel, and by the channel's name alone.
    let c = json(&[
        "analyze",
        "--input",
        &tdms,
        "--column",
        "accel=cyclomon/accel_m_s2",
        "--column",
        "angle=angle_rad:rad",
        "--json",
    ]);
    assert_json_close(&b, &c, 0.0, "", &[]);
    let (code, _, err) = cyclomon(&["identify", "--input", &tdms, "--json"]);
    assert_eq!(code, 0, "identify: {err}");
    // replay reads it through the same reader: a missing group is refused before any
    // connection is tried.
    let (code, _, err) = cyclomon(&[
        "replay",
        "--input",
        &tdms,
        "--machine",
        "m1",
        "--column",
        "accel=Messung/x",
    ]);
    assert_eq!(code, 65, "replay: {err}");
    assert!(err.contains("no group `Messung`"), "replay: {err}");

    // Bad input, each named: the group, the channel, a truncated file.
    let has = "the file has: cyclomon/accel_m_s2 (f64 × 400000), cyclomon/angle_rad (f64 × \
               400000), cyclomon/torque_nm (f64 × 400000)";
    for (column, says) in [
        ("accel=Messung/accel_m_s2", "no group `Messung`"),
        ("accel=cyclomon/Ch1", "no channel `cyclomon/Ch1`"),
        ("accel=Ch1", "no channel `Ch1` in any group"),
    ] {
        let (code, _, err) = cyclomon(&["analyze", "--input", &tdms, "--column", column]);
        assert_eq!(code, 65, "{err}");
        assert!(
            err.contains(&format!("{tdms}: --column {column}: {says}; {has}")),
            "{err}"
        );
    }
    let cut = p("cut.tdms");
    let bytes = std::fs::read(&tdms).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() - 1000]).unwrap();
    let (code, _, err) = cyclomon(&["analyze", "--input", &cut]);
    assert_eq!(code, 65, "{err}");
    assert!(
        err.contains(&format!("{cut}: segment 1 (byte 0): says it holds"))
            && err.contains("the file is truncated"),
        "{err}"
    );
    for (flag, value, says) in [
        ("--delimiter", ";", "--delimiter: "),
        ("--decimal", ",", "--decimal: "),
        ("--channels", "accel", "--channels is for WAV files"),
    ] {
        let (code, _, err) = cyclomon(&["analyze", "--input", &tdms, flag, value]);
        assert_eq!(code, 64, "{flag}: {err}");
        assert!(err.contains(says) && err.contains(&tdms), "{flag}: {err}");
    }
    let (code, _, err) = cyclomon(&["analyze", "--input", &tdms, "--column", "accel=Ch1:furlong"]);
    assert_eq!(code, 64, "{err}");
    assert!(err.contains("unit `furlong`"), "{err}");
}
