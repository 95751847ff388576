//! Readers for recordings: the CSV of docs/reference.md §3 and WAV with a channel map,
//! into [`Recording`].
//!
//! * **CSV**: one header row (`time_s`, `accel_m_s2` or `accel_<ch>_m_s2`…,
//!   `angle_rad`, `tacho_v`, `torque_nm`; other columns are ignored), then one row
//!   per sample. The parser works on the raw bytes without allocating per cell and
//!   splits large files between threads at line boundaries. Numbers are decimal
//!   (`-1.25e-3`); they are converted exactly when the mantissa has at most 15
//!   digits (Clinger's fast path), otherwise within one unit in the last place.
//! * Errors name the file, the line (1-based, the header is line 1) and the column.
//!   NaN and infinite cells are errors; the time column must be uniform (within a
//!   quarter of a sample period) unless `--fs` overrides it.
//! * **WAV** (hound): float or integer PCM; integer samples are scaled to ±1 full
//!   scale. The channel map names each WAV channel: `accel` or `accel_<ch>`,
//!   `angle` (float WAV only: radians), `tacho`, `torque`, or `-` to skip.

use std::path::{Path, PathBuf};

use super::recording::{AccelChannel, Recording};
use crate::error::{Classify, ExitCode};

/// A recording that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: line {line}: {message}")]
    Line {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: line {line}, column {column} (`{name}`): {message}")]
    Cell {
        path: PathBuf,
        line: usize,
        column: usize,
        name: String,
        message: String,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
}

impl Classify for ReadError {
    fn exit_code(&self) -> ExitCode {
        // A recording that cannot be read is bad input like one whose contents are bad.
        ExitCode::DataErr
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    Time,
    Accel(usize),
    Angle,
    Tacho,
    Torque,
    Ignore,
}

const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// Parses a decimal number (surrounding blanks allowed); `None` when it is not one.
/// NaN and infinities parse (as themselves) so that the caller can name them.
pub fn parse_number(cell: &[u8]) -> Option<f64> {
    let s = trim(cell);
    let mut i = 0;
    let n = s.len();
    let neg = match s.first() {
        Some(b'-') => {
            i += 1;
            true
        }
        Some(b'+') => {
            i += 1;
            false
        }
        _ => false,
    };
    let mut m: u64 = 0;
    let mut digits = 0u32;
    let mut exp: i32 = 0;
    let mut any = false;
    while i < n && s[i].is_ascii_digit() {
        any = true;
        if digits < 19 {
            m = m * 10 + u64::from(s[i] - b'0');
            if m != 0 {
                digits += 1;
            }
        } else {
            exp += 1;
        }
        i += 1;
    }
    if i < n && s[i] == b'.' {
        i += 1;
        while i < n && s[i].is_ascii_digit() {
            any = true;
            if digits < 19 {
                m = m * 10 + u64::from(s[i] - b'0');
                if m != 0 {
                    digits += 1;
                }
                exp -= 1;
            }
            i += 1;
        }
    }
    if !any {
        return std::str::from_utf8(s).ok()?.parse().ok();
    }
    if i < n && (s[i] == b'e' || s[i] == b'E') {
        i += 1;
        let eneg = match s.get(i) {
            Some(b'-') => {
                i += 1;
                true
            }
            Some(b'+') => {
                i += 1;
                false
            }
            _ => false,
        };
        let mut e: i32 = 0;
        let start = i;
        while i < n && s[i].is_ascii_digit() {
            e = e.saturating_mul(10).saturating_add(i32::from(s[i] - b'0'));
            i += 1;
        }
        if i == start {
            return None;
        }
        exp = exp.saturating_add(if eneg { -e } else { e });
    }
    if i != n {
        return None;
    }
    let v = if m == 0 {
        0.0
    } else if (-22..=22).contains(&exp) {
        let mf = m as f64;
        if exp >= 0 {
            mf * POW10[exp as usize]
        } else {
            mf / POW10[(-exp) as usize]
        }
    } else {
        return std::str::from_utf8(s).ok()?.parse().ok();
    };
    Some(if neg { -v } else { v })
}

fn trim(mut s: &[u8]) -> &[u8] {
    while let [b' ' | b'\t' | b'\r', rest @ ..] = s {
        s = rest;
    }
    while let [rest @ .., b' ' | b'\t' | b'\r'] = s {
        s = rest;
    }
    s
}

/// A parse failure inside a chunk: byte offset of the line, column, message.
struct ChunkError {
    offset: usize,
    column: usize,
    message: String,
}

/// Parses the rows in `data` (whole lines) into one vector per column.
fn parse_chunk(data: &[u8], base: usize, ncols: usize) -> Result<Vec<Vec<f64>>, ChunkError> {
    let rows_guess = data.len() / (ncols * 8).max(1) + 1;
    let mut cols: Vec<Vec<f64>> = (0..ncols).map(|_| Vec::with_capacity(rows_guess)).collect();
    let mut pos = 0;
    while pos < data.len() {
        let end = memchr::memchr(b'\n', &data[pos..]).map_or(data.len(), |e| pos + e);
        let line = &data[pos..end];
        if !trim(line).is_empty() {
            let mut c = 0;
            for cell in line.split(|&b| b == b',') {
                if c >= ncols {
                    return Err(ChunkError {
                        offset: base + pos,
                        column: c + 1,
                        message: format!("more cells than the {ncols} columns of the header"),
                    });
                }
                match parse_number(cell) {
                    Some(v) if v.is_finite() => cols[c].push(v),
                    Some(v) => {
                        return Err(ChunkError {
                            offset: base + pos,
                            column: c + 1,
                            message: format!("{v} is not a finite number"),
                        });
                    }
                    None => {
                        return Err(ChunkError {
                            offset: base + pos,
                            column: c + 1,
                            message: format!(
                                "`{}` is not a number",
                                String::from_utf8_lossy(trim(cell))
                            ),
                        });
                    }
                }
                c += 1;
            }
            if c < ncols {
                return Err(ChunkError {
                    offset: base + pos,
                    column: c + 1,
                    message: format!("missing cell: the row has {c} of {ncols} cells"),
                });
            }
        }
        pos = end + 1;
    }
    Ok(cols)
}

/// Reads a CSV recording. `fs` overrides the sample rate (then `time_s` may be absent).
pub fn read_csv(path: &Path, fs: Option<f64>) -> Result<Recording, ReadError> {
    let data = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_csv(&data, path, fs)
}

/// Parses CSV bytes (see [`read_csv`]); `path` only names the source in errors.
pub fn parse_csv(data: &[u8], path: &Path, fs: Option<f64>) -> Result<Recording, ReadError> {
    let p = || path.to_owned();
    let data = data.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(data);
    let header_end = memchr::memchr(b'\n', data).unwrap_or(data.len());
    let header = std::str::from_utf8(&data[..header_end]).map_err(|_| ReadError::Line {
        path: p(),
        line: 1,
        message: "the header is not UTF-8".into(),
    })?;
    let names: Vec<String> = header.split(',').map(|s| s.trim().to_owned()).collect();
    let mut accel_names = Vec::new();
    let mut roles = Vec::with_capacity(names.len());
    for name in &names {
        let role = match name.as_str() {
            "time_s" => Role::Time,
            "angle_rad" => Role::Angle,
            "tacho_v" => Role::Tacho,
            "torque_nm" => Role::Torque,
            "accel_m_s2" => {
                accel_names.push(String::new());
                Role::Accel(accel_names.len() - 1)
            }
            n if n.starts_with("accel_") && n.ends_with("_m_s2") && n.len() > 11 => {
                accel_names.push(n[6..n.len() - 5].to_owned());
                Role::Accel(accel_names.len() - 1)
            }
            _ => Role::Ignore,
        };
        if role != Role::Ignore && roles.contains(&role) {
            return Err(ReadError::Line {
                path: p(),
                line: 1,
                message: format!("column `{name}` appears twice"),
            });
        }
        roles.push(role);
    }
    if accel_names.is_empty() {
        return Err(ReadError::Line {
            path: p(),
            line: 1,
            message: format!(
                "missing column `accel_m_s2` (or `accel_<channel>_m_s2`); the header has: {}",
                names.join(", ")
            ),
        });
    }
    if fs.is_none() && !roles.contains(&Role::Time) {
        return Err(ReadError::Line {
            path: p(),
            line: 1,
            message: "missing column `time_s` (or give the sample rate with --fs)".into(),
        });
    }
    let body_start = (header_end + 1).min(data.len());
    let body = &data[body_start..];
    // Split the body between threads at line boundaries.
    let threads = if body.len() > 4 << 20 {
        std::thread::available_parallelism().map_or(1, |n| n.get().min(4))
    } else {
        1
    };
    let mut bounds = vec![0usize];
    for t in 1..threads {
        let guess = body.len() * t / threads;
        let cut = memchr::memchr(b'\n', &body[guess..]).map_or(body.len(), |e| guess + e + 1);
        if cut > *bounds.last().unwrap_or(&0) {
            bounds.push(cut);
        }
    }
    bounds.push(body.len());
    bounds.dedup();
    let ncols = names.len();
    let results: Vec<Result<Vec<Vec<f64>>, ChunkError>> = std::thread::scope(|s| {
        let handles: Vec<_> = bounds
            .windows(2)
            .map(|w| {
                let (a, b) = (w[0], w[1]);
                s.spawn(move || parse_chunk(&body[a..b], a, ncols))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(ChunkError {
                        offset: 0,
                        column: 0,
                        message: "parser thread failed".into(),
                    })
                })
            })
            .collect()
    });
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); ncols];
    for r in results {
        match r {
            Ok(part) => {
                for (c, mut v) in cols.iter_mut().zip(part) {
                    if c.is_empty() {
                        *c = v;
                    } else {
                        c.append(&mut v);
                    }
                }
            }
            Err(e) => {
                let line = 2 + body[..e.offset.min(body.len())]
                    .iter()
                    .filter(|&&b| b == b'\n')
                    .count();
                let name = names
                    .get(e.column.wrapping_sub(1))
                    .cloned()
                    .unwrap_or_default();
                return Err(ReadError::Cell {
                    path: p(),
                    line,
                    column: e.column,
                    name,
                    message: e.message,
                });
            }
        }
    }
    let n = cols.first().map_or(0, Vec::len);
    if n == 0 {
        return Err(ReadError::Format {
            path: p(),
            message: "no data rows after the header".into(),
        });
    }
    let col = |role: Role| roles.iter().position(|r| *r == role);
    let time = col(Role::Time).map(|i| std::mem::take(&mut cols[i]));
    let start_s = time.as_ref().map_or(0.0, |t| t[0]);
    let sample_rate_hz = match fs {
        Some(f) => f,
        None => {
            let t = time.as_deref().unwrap_or(&[]);
            if n < 2 {
                return Err(ReadError::Format {
                    path: p(),
                    message: "one row only: the sample rate cannot be derived (give --fs)".into(),
                });
            }
            let span = t[n - 1] - t[0];
            if span.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                return Err(ReadError::Cell {
                    path: p(),
                    line: n + 1,
                    column: col(Role::Time).map_or(0, |c| c + 1),
                    name: "time_s".into(),
                    message: format!("time does not increase ({} → {})", t[0], t[n - 1]),
                });
            }
            let fs = (n - 1) as f64 / span;
            let dt = 1.0 / fs;
            for (i, &ti) in t.iter().enumerate() {
                let expect = t[0] + i as f64 * dt;
                if (ti - expect).abs() > 0.25 * dt {
                    return Err(ReadError::Cell {
                        path: p(),
                        line: i + 2,
                        column: col(Role::Time).map_or(0, |c| c + 1),
                        name: "time_s".into(),
                        message: format!(
                            "non-uniform time: {ti} s where uniform sampling at {fs:.6} Hz puts {expect} s"
                        ),
                    });
                }
            }
            fs
        }
    };
    let mut accel: Vec<AccelChannel> = accel_names
        .into_iter()
        .map(|name| AccelChannel {
            name,
            values: Vec::new(),
        })
        .collect();
    for (i, role) in roles.iter().enumerate() {
        if let Role::Accel(a) = role {
            accel[*a].values = std::mem::take(&mut cols[i]);
        }
    }
    let mut take = |role: Role| col(role).map(|i| std::mem::take(&mut cols[i]));
    Ok(Recording {
        sample_rate_hz,
        start_s,
        accel,
        angle_rad: take(Role::Angle),
        tacho_v: take(Role::Tacho),
        torque_nm: take(Role::Torque),
    })
}

/// Reads a WAV recording; `channels` names each WAV channel (see the module docs).
pub fn read_wav(path: &Path, channels: &[String]) -> Result<Recording, ReadError> {
    let fmt_err = |message: String| ReadError::Format {
        path: path.to_owned(),
        message,
    };
    let mut reader = hound::WavReader::open(path).map_err(|e| match e {
        hound::Error::IoError(source) => ReadError::Io {
            path: path.to_owned(),
            source,
        },
        other => fmt_err(format!("not a readable WAV file: {other}")),
    })?;
    let spec = reader.spec();
    let nch = usize::from(spec.channels);
    if channels.len() != nch {
        return Err(fmt_err(format!(
            "the file has {nch} channels but --channels names {} ({}); name each, `-` to skip",
            channels.len(),
            channels.join(",")
        )));
    }
    let mut roles = Vec::with_capacity(nch);
    let mut accel_names = Vec::new();
    for c in channels {
        let role = match c.as_str() {
            "angle" => Role::Angle,
            "tacho" => Role::Tacho,
            "torque" => Role::Torque,
            "time" => {
                return Err(fmt_err(
                    "a WAV file has no time channel: its header gives the sample rate".into(),
                ));
            }
            "-" => Role::Ignore,
            "accel" => {
                accel_names.push(String::new());
                Role::Accel(accel_names.len() - 1)
            }
            a if a.starts_with("accel_") && a.len() > 6 => {
                accel_names.push(a[6..].to_owned());
                Role::Accel(accel_names.len() - 1)
            }
            other => {
                return Err(fmt_err(format!(
                    "unknown channel name `{other}` (allowed: accel, accel_<ch>, angle, tacho, torque, -)"
                )));
            }
        };
        if role != Role::Ignore && roles.contains(&role) {
            return Err(fmt_err(format!("channel `{c}` is named twice")));
        }
        roles.push(role);
    }
    if accel_names.is_empty() {
        return Err(fmt_err("--channels names no `accel` channel".into()));
    }
    if spec.sample_format == hound::SampleFormat::Int && roles.contains(&Role::Angle) {
        return Err(fmt_err(
            "an angle channel needs a float WAV (radians); this one is integer PCM".into(),
        ));
    }
    let frames = reader.duration() as usize;
    let mut cols: Vec<Vec<f64>> = (0..nch).map(|_| Vec::with_capacity(frames)).collect();
    let mut push = |i: usize, v: f64| -> Result<(), ReadError> {
        if !v.is_finite() {
            return Err(fmt_err(format!(
                "sample {} of channel {} (`{}`) is {v}",
                i / nch + 1,
                i % nch + 1,
                channels[i % nch]
            )));
        }
        cols[i % nch].push(v);
        Ok(())
    };
    match spec.sample_format {
        hound::SampleFormat::Float => {
            for (i, s) in reader.samples::<f32>().enumerate() {
                let v = s.map_err(|e| fmt_err(format!("cannot read sample {i}: {e}")))?;
                push(i, f64::from(v))?;
            }
        }
        hound::SampleFormat::Int => {
            let scale = 1.0 / f64::from(1u32 << (spec.bits_per_sample.clamp(1, 32) - 1));
            for (i, s) in reader.samples::<i32>().enumerate() {
                let v = s.map_err(|e| fmt_err(format!("cannot read sample {i}: {e}")))?;
                push(i, f64::from(v) * scale)?;
            }
        }
    }
    let mut accel: Vec<AccelChannel> = accel_names
        .into_iter()
        .map(|name| AccelChannel {
            name,
            values: Vec::new(),
        })
        .collect();
    let mut angle_rad = None;
    let mut tacho_v = None;
    let mut torque_nm = None;
    for (role, col) in roles.iter().zip(cols) {
        match role {
            Role::Accel(a) => accel[*a].values = col,
            Role::Angle => angle_rad = Some(col),
            Role::Tacho => tacho_v = Some(col),
            Role::Torque => torque_nm = Some(col),
            _ => {}
        }
    }
    if accel[0].values.is_empty() {
        return Err(fmt_err("the file holds no samples".into()));
    }
    Ok(Recording {
        sample_rate_hz: f64::from(spec.sample_rate),
        start_s: 0.0,
        accel,
        angle_rad,
        tacho_v,
        torque_nm,
    })
}

/// Reads a recording by extension: `.wav` (needs `channels`) or CSV otherwise.
pub fn read_recording(
    path: &Path,
    fs: Option<f64>,
    channels: Option<&[String]>,
) -> Result<Recording, ReadError> {
    let is_wav = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("wav"));
    if is_wav {
        let ch = channels.ok_or_else(|| ReadError::Format {
            path: path.to_owned(),
            message: "a WAV recording needs a channel map, e.g. --channels accel,angle".into(),
        })?;
        let mut r = read_wav(path, ch)?;
        if let Some(f) = fs {
            r.sample_rate_hz = f;
        }
        Ok(r)
    } else {
        read_csv(path, fs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers() {
        for (s, v) in [
            ("1", 1.0),
            (" -2.5e-3 ", -2.5e-3),
            ("0.1", 0.1),
            ("3.", 3.0),
            (".5", 0.5),
            ("1E5", 1e5),
            ("0.12345678901234568", 0.12345678901234568),
            ("1e-300", 1e-300),
        ] {
            let got = parse_number(s.as_bytes()).unwrap();
            assert!((got - v).abs() <= v.abs() * 2.3e-16, "{s}: {got}");
        }
        for s in ["", "abc", "1.2.3", "1e", "--1", "1,2"] {
            assert!(parse_number(s.as_bytes()).is_none(), "{s}");
        }
        assert!(parse_number(b"NaN").unwrap().is_nan());
    }

    fn parse(s: &str) -> Result<Recording, ReadError> {
        parse_csv(s.as_bytes(), Path::new("r.csv"), None)
    }

    #[test]
    fn reads_columns_and_rate() {
        let r = parse("time_s,accel_m_s2,angle_rad,extra\n0,1,0,9\n0.001,2,0.1,9\n0.002,3,0.2,9\n")
            .unwrap();
        assert!((r.sample_rate_hz - 1000.0).abs() < 1e-9);
        assert_eq!(r.accel[0].values, [1.0, 2.0, 3.0]);
        assert_eq!(r.angle_rad.unwrap(), [0.0, 0.1, 0.2]);
        assert!(r.tacho_v.is_none());
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = parse("time_s,accel_m_s2\n0,1\n0.001,x1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3, column 2 (`accel_m_s2`)"), "{e}");
        let e = parse("time_s,accel_m_s2\n0,1\n0.001,inf\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("finite"), "{e}");
        let e = parse("time_s,angle_rad\n0,1\n").unwrap_err().to_string();
        assert!(e.contains("missing column `accel_m_s2`"), "{e}");
        let e = parse("time_s,accel_m_s2\n0,1\n0.001,1\n0.0035,1\n0.004,1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("non-uniform") && e.contains("line 4"), "{e}");
        let e = parse("time_s,accel_m_s2\n0,1\n0.001\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("missing cell"), "{e}");
    }
}
