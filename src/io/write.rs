//! Writing a [`Recording`] as CSV or WAV (docs/reference.md §3).
//!
//! **CSV**: UTF-8, one header row, one row per sample, columns in this order and only
//! those the recording has: `time_s`, the acceleration column(s) (`accel_m_s2`, or
//! `accel_<ch>_m_s2` per channel), `angle_rad`, `tacho_v`, `torque_nm`. Numbers are the
//! shortest decimal that reads back to the same `f64` (`ryu`), so a CSV round-trips
//! exactly; `time_s` is `start_s + k/fs`.
//!
//! **WAV**: 32-bit IEEE float PCM at the (integer) sample rate, one channel per signal in
//! the order **accel channel(s), angle, tacho, torque** — the channel map to give
//! `cyclomon analyze --channels`, e.g. `accel,angle,torque` for a simulated recording
//! ([`wav_channel_map`] returns it), which the file also names in a `cych` chunk (ASCII,
//! NUL-padded to an even length) so that `analyze` needs no `--channels`. Because f32
//! keeps only 24 bits, the angle channel is written **wrapped to [0, 2π)** (resolution better than 5e-7 rad); readers unwrap it.
//! Acceleration and torque are written as they are (f32 rounding, ~6e-8 relative).

use std::f64::consts::TAU;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::recording::Recording;
use crate::error::{Classify, ExitCode};

/// Errors of writing a recording.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("{path}: cannot write: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
}

impl Classify for WriteError {
    fn exit_code(&self) -> ExitCode {
        match self {
            WriteError::Io { .. } => ExitCode::Runtime,
            WriteError::Format { .. } => ExitCode::Usage,
        }
    }
}

/// The file formats a recording can be written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Csv,
    Wav,
    /// MATLAB MAT-file, level 5 ([`super::mat`]).
    Mat,
}

impl Format {
    /// From a file name's extension (`.csv`, `.wav`, `.mat`, any case).
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "csv" => Some(Self::Csv),
            "wav" => Some(Self::Wav),
            "mat" => Some(Self::Mat),
            _ => None,
        }
    }
}

fn columns(rec: &Recording) -> Vec<(String, &[f64])> {
    let mut cols: Vec<(String, &[f64])> = rec
        .accel
        .iter()
        .map(|c| (c.column_name(), c.values.as_slice()))
        .collect();
    if let Some(a) = &rec.angle_rad {
        cols.push(("angle_rad".into(), a));
    }
    if let Some(t) = &rec.tacho_v {
        cols.push(("tacho_v".into(), t));
    }
    if let Some(t) = &rec.torque_nm {
        cols.push(("torque_nm".into(), t));
    }
    cols
}

fn push_f64(buf: &mut Vec<u8>, fmt: &mut ryu::Buffer, v: f64) {
    if v.is_finite() {
        let s = fmt.format_finite(v);
        // ryu writes "4.0" for 4: keep it, it reads back everywhere.
        buf.extend_from_slice(s.as_bytes());
    } else if v.is_nan() {
        buf.extend_from_slice(b"NaN");
    } else if v > 0.0 {
        buf.extend_from_slice(b"inf");
    } else {
        buf.extend_from_slice(b"-inf");
    }
}

/// Writes the CSV form to any writer (buffered internally, in large chunks).
pub fn write_csv_to<W: Write>(rec: &Recording, mut out: W) -> std::io::Result<()> {
    let cols = columns(rec);
    let n = rec.len();
    let mut buf = Vec::with_capacity(1 << 20);
    buf.extend_from_slice(b"time_s");
    for (name, _) in &cols {
        buf.push(b',');
        buf.extend_from_slice(name.as_bytes());
    }
    buf.push(b'\n');
    let mut fmt = ryu::Buffer::new();
    for k in 0..n {
        push_f64(&mut buf, &mut fmt, rec.time_s(k));
        for (_, v) in &cols {
            buf.push(b',');
            push_f64(&mut buf, &mut fmt, v.get(k).copied().unwrap_or(f64::NAN));
        }
        buf.push(b'\n');
        if buf.len() > (1 << 20) - 512 {
            out.write_all(&buf)?;
            buf.clear();
        }
    }
    out.write_all(&buf)?;
    out.flush()
}

/// Writes the CSV file.
pub fn write_csv(rec: &Recording, path: &Path) -> Result<(), WriteError> {
    let io = |source| WriteError::Io {
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::create(path).map_err(io)?;
    write_csv_to(rec, file).map_err(io)
}

/// The WAV channel map of a recording, e.g. `accel,angle,torque` (one `accel_<ch>` per
/// named channel).
pub fn wav_channel_map(rec: &Recording) -> String {
    let mut names: Vec<String> = rec
        .accel
        .iter()
        .map(|c| {
            if c.name.is_empty() {
                "accel".to_owned()
            } else {
                format!("accel_{}", c.name)
            }
        })
        .collect();
    if rec.angle_rad.is_some() {
        names.push("angle".into());
    }
    if rec.tacho_v.is_some() {
        names.push("tacho".into());
    }
    if rec.torque_nm.is_some() {
        names.push("torque".into());
    }
    names.join(",")
}

/// Writes a 32-bit float WAV with the channel order of [`wav_channel_map`], which it
/// also names in a `cych` chunk (before the data) so that the readers need no
/// `--channels` ([`crate::io::read::parse_wav`]).
pub fn write_wav(rec: &Recording, path: &Path) -> Result<(), WriteError> {
    let io = |source| WriteError::Io {
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::create(path).map_err(io)?;
    write_wav_to(rec, std::io::BufWriter::with_capacity(1 << 20, file)).map_err(|e| match e {
        WavWriteError::Io(source) => io(source),
        WavWriteError::Format(message) => WriteError::Format {
            path: path.to_owned(),
            message,
        },
    })
}

/// Why [`write_wav_to`] failed: the writer's error, or a recording WAV cannot hold.
#[derive(Debug)]
pub enum WavWriteError {
    Io(std::io::Error),
    Format(String),
}

impl From<std::io::Error> for WavWriteError {
    fn from(e: std::io::Error) -> Self {
        Self::Io(e)
    }
}

/// Writes the WAV form (see [`write_wav`]) to any writer.
pub fn write_wav_to<W: Write>(rec: &Recording, mut out: W) -> Result<(), WavWriteError> {
    let fs = rec.sample_rate_hz;
    if !(fs.is_finite() && fs >= 1.0 && fs <= f64::from(u32::MAX) && fs.fract() == 0.0) {
        return Err(WavWriteError::Format(format!(
            "sample rate {fs:?} Hz: WAV needs a whole number of Hz (1 to {}); write CSV instead",
            u32::MAX
        )));
    }
    let cols = columns(rec);
    // The frame size (4 bytes a channel) is a 16-bit field.
    let block_align = u16::try_from(4 * cols.len()).map_err(|_| {
        WavWriteError::Format(format!(
            "{} channels: a 32-bit WAV holds at most 16383",
            cols.len()
        ))
    })?;
    let channels = block_align / 4;
    let mut names = wav_channel_map(rec).into_bytes();
    if names.len() % 2 == 1 {
        names.push(0);
    }
    let block = 4 * u64::from(channels);
    let data_len = block * rec.len() as u64;
    // RIFF size: "WAVE" + fmt (8 + 16) + cych (8 + names) + data (8 + data).
    let riff_len = 4 + 24 + 8 + names.len() as u64 + 8 + data_len;
    let riff_len = u32::try_from(riff_len).map_err(|_| {
        WavWriteError::Format(format!(
            "{} samples × {channels} channels do not fit in a WAV file (4 GiB); write CSV instead",
            rec.len()
        ))
    })?;
    let rate = fs as u32;
    out.write_all(b"RIFF")?;
    out.write_all(&riff_len.to_le_bytes())?;
    out.write_all(b"WAVEfmt ")?;
    out.write_all(&16u32.to_le_bytes())?;
    out.write_all(&3u16.to_le_bytes())?; // WAVE_FORMAT_IEEE_FLOAT
    out.write_all(&channels.to_le_bytes())?;
    out.write_all(&rate.to_le_bytes())?;
    let byte_rate = u32::try_from(u64::from(rate) * block).unwrap_or(u32::MAX);
    out.write_all(&byte_rate.to_le_bytes())?;
    out.write_all(&block_align.to_le_bytes())?;
    out.write_all(&32u16.to_le_bytes())?;
    out.write_all(crate::io::read::CHANNELS_CHUNK_ID)?;
    out.write_all(&(names.len() as u32).to_le_bytes())?;
    out.write_all(&names)?;
    out.write_all(b"data")?;
    out.write_all(&(data_len as u32).to_le_bytes())?;
    let angle_col = rec.angle_rad.as_ref().map(|_| rec.accel.len());
    for k in 0..rec.len() {
        for (c, (_, v)) in cols.iter().enumerate() {
            let mut x = v.get(k).copied().unwrap_or(f64::NAN);
            if Some(c) == angle_col {
                x = x.rem_euclid(TAU);
            }
            out.write_all(&(x as f32).to_le_bytes())?;
        }
    }
    out.flush()?;
    Ok(())
}

/// Writes the MAT-file form ([`super::mat::write_mat_to`]).
pub fn write_mat(rec: &Recording, path: &Path) -> Result<(), WriteError> {
    let file = std::fs::File::create(path).map_err(|source| WriteError::Io {
        path: path.to_owned(),
        source,
    })?;
    super::mat::write_mat_to(rec, std::io::BufWriter::with_capacity(1 << 20, file)).map_err(|e| {
        if e.kind() == std::io::ErrorKind::InvalidInput {
            WriteError::Format {
                path: path.to_owned(),
                message: e.to_string(),
            }
        } else {
            WriteError::Io {
                path: path.to_owned(),
                source: e,
            }
        }
    })
}

/// Writes CSV, WAV or MAT, chosen by the file name's extension.
pub fn write_recording(rec: &Recording, path: &Path) -> Result<(), WriteError> {
    match Format::from_path(path) {
        Some(Format::Csv) => write_csv(rec, path),
        Some(Format::Wav) => write_wav(rec, path),
        Some(Format::Mat) => write_mat(rec, path),
        None => Err(WriteError::Format {
            path: path.to_owned(),
            message: "unknown output format: the name must end in .csv, .wav or .mat".into(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::recording::AccelChannel;

    fn rec() -> Recording {
        Recording {
            sample_rate_hz: 4.0,
            start_s: 0.0,
            accel: vec![AccelChannel {
                name: String::new(),
                values: vec![0.1, -2.5e-8, 3.0],
            }],
            angle_rad: Some(vec![0.0, 1.0, 7.0]),
            tacho_v: None,
            torque_nm: Some(vec![9.0; 3]),
        }
    }

    #[test]
    fn csv_layout_and_round_trip() {
        let mut out = Vec::new();
        write_csv_to(&rec(), &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "time_s,accel_m_s2,angle_rad,torque_nm");
        assert_eq!(lines.len(), 4);
        let row: Vec<f64> = lines[2].split(',').map(|v| v.parse().unwrap()).collect();
        assert_eq!(row, vec![0.25, -2.5e-8, 1.0, 9.0]);
    }

    #[test]
    fn simulated_recording_round_trips_through_the_readers() {
        let sim = crate::model::simulate(
            &crate::drive::DriveGeometry::fca25g29(),
            &crate::model::SimConfig {
                samples: 5000,
                ..crate::model::SimConfig::table2()
            },
        )
        .unwrap();
        let rec = Recording::from(sim);
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("s.csv");
        write_recording(&rec, &csv).unwrap();
        let back = crate::io::read::read_recording(&csv, None, None).unwrap();
        // ryu writes the shortest exact decimal; the reader converts within one ulp.
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(x, y)| (x - y).abs() <= 4.0 * f64::EPSILON * y.abs())
        };
        assert!(close(&back.accel[0].values, &rec.accel[0].values));
        assert!(close(
            back.angle_rad.as_deref().unwrap(),
            rec.angle_rad.as_deref().unwrap()
        ));
        assert_eq!(back.torque_nm, rec.torque_nm);
        assert!((back.sample_rate_hz - 2e4).abs() < 1e-6);
        let wav = dir.path().join("s.wav");
        write_recording(&rec, &wav).unwrap();
        let map: Vec<String> = wav_channel_map(&rec)
            .split(',')
            .map(str::to_owned)
            .collect();
        let w = crate::io::read::read_recording(&wav, None, Some(&map)).unwrap();
        let a = w.angle_rad.unwrap();
        for (k, (x, y)) in w.accel[0]
            .values
            .iter()
            .zip(&rec.accel[0].values)
            .enumerate()
        {
            assert!((x - y).abs() <= 1e-6 * y.abs().max(1e-3), "{k}");
        }
        let orig = rec.angle_rad.unwrap();
        for k in (0..5000).step_by(97) {
            let d = (a[k] - orig[k]).rem_euclid(TAU);
            assert!(d < 1e-5 || TAU - d < 1e-5, "{k}: {} vs {}", a[k], orig[k]);
        }
    }

    #[test]
    fn wav_channels_and_wrapped_angle() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.wav");
        write_recording(&rec(), &p).unwrap();
        assert_eq!(wav_channel_map(&rec()), "accel,angle,torque");
        let mut r = hound::WavReader::open(&p).unwrap();
        assert_eq!(r.spec().channels, 3);
        assert_eq!(r.spec().sample_rate, 4);
        let v: Vec<f32> = r.samples::<f32>().map(|s| s.unwrap()).collect();
        assert_eq!(v.len(), 9);
        assert_eq!(v[6], 3.0);
        assert!((f64::from(v[7]) - (7.0 - TAU)).abs() < 1e-6);
        let bad = write_recording(&rec(), &dir.path().join("r.txt")).unwrap_err();
        assert!(bad.to_string().contains(".csv, .wav or .mat"));
        let mut odd = rec();
        odd.sample_rate_hz = 2.5;
        let e = write_wav(&odd, &p).unwrap_err();
        assert!(e.to_string().contains("whole number"), "{e}");
    }
}
