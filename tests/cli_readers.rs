//! The readers against hostile files (issue 12): `analyze` ends with one line naming the
//! file and what is wrong, exit 65 (64 for a bad `--fs`), never an abort, a silent
//! success or a message that blames the shaft; and a WAV that `simulate` writes names its
//! own channels.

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
