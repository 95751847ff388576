//! A machine's state across restarts: one file per machine in the state directory
//! (`[state] dir`, docs/operations.md "State across restarts"), written atomically and
//! read back at start.
//!
//! **What is kept** ([`MachineState`]): the alarm history (what the history queryable
//! answers, acknowledgement events included), the last alarm sequence number, the
//! sequence the alarm publisher has confirmed, and the alarm state (the machine level and
//! every indicator's live and announced level, so a latch stays latched).
//!
//! **File format** (`<dir>/<machine>.state`), version [`VERSION`], two lines:
//!
//! ```text
//! {"format":"cyclomon-state","version":1,"length":1234,"fnv1a64":"8c3f…"}
//! {"machine":"drive1","drive":"fca25g29",…}
//! ```
//!
//! The first line is the header: the format name, the version, the byte length and the
//! FNV-1a 64-bit hash of the second line, the body (JSON, [`MachineState`]). A body that
//! is shorter than its length is a truncated file; one whose hash differs is corrupt.
//! Later versions add keys to the body (readers of version 1 ignore keys they do not
//! know); a change that version 1 readers would misread gets a new version number.
//!
//! **Writing** ([`StateStore::write`]): the file is written next to its final name
//! (`.<machine>.state.tmp`), flushed to disk (`fsync`), renamed over the old file and the
//! directory is flushed too, so at any instant the file is the old state or the new one,
//! whole — a crash (power loss, SIGKILL) never leaves half a file under the name.
//!
//! **Reading** ([`StateStore::load`]): no file is a first start. A file that cannot be
//! used (truncated, corrupt, not JSON, an unknown format or version, another machine's or
//! another drive's) is renamed aside to `<machine>.state.corrupt-<unix seconds>` and
//! reported with the path and the reason ([`Loaded::SetAside`]); the machine starts clean.
//! Nothing here panics on a file's content.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::monitor::alarm::SavedAlarms;
use crate::service::proto::{Alarm, AlarmJson};

/// The `format` of the header line.
pub const FORMAT: &str = "cyclomon-state";

/// The file version this build writes and reads.
pub const VERSION: u32 = 1;

/// Largest state file read [bytes]: far above a full history (`alarms.history_len` at
/// its maximum), so that a stray huge file is set aside instead of filling the memory.
pub const MAX_FILE_BYTES: u64 = 512 * 1024 * 1024;

/// The header line of a state file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    /// Bytes of the body line (without its newline).
    length: u64,
    /// FNV-1a 64 of the body line, 16 lower-case hex digits.
    fnv1a64: String,
}

/// What one machine's state file holds (the body line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MachineState {
    /// The machine id this state belongs to.
    pub machine: String,
    /// The drive the machine was configured with (`machines.ID.drive`, as written).
    pub drive: String,
    /// When the file was written [ns since the Unix epoch].
    pub written_ns: i64,
    /// The last alarm sequence number handed out.
    pub alarm_sequence: u64,
    /// The highest alarm sequence the publisher had confirmed put when the file was
    /// written: alarms of the history above it are published again at start.
    pub published_through: u64,
    /// Levels and latches.
    pub alarms: SavedAlarms,
    /// The alarm history, oldest first (at most `alarms.history_len`).
    pub history: Vec<AlarmJson>,
}

/// Why a state file was not used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StateFileError {
    #[error("cannot read it: {0}")]
    Read(String),
    #[error("it is larger than {MAX_FILE_BYTES} bytes")]
    TooLarge,
    #[error("it is empty")]
    Empty,
    #[error("truncated: the header line is not complete")]
    TruncatedHeader,
    #[error("the header line is not a {FORMAT} header: {0}")]
    Header(String),
    #[error("format \"{0}\", expected \"{FORMAT}\"")]
    Format(String),
    #[error("unknown version {0} (this cyclomon reads version {VERSION})")]
    Version(u64),
    #[error("truncated: the body has {have} of its {want} bytes")]
    Truncated { have: u64, want: u64 },
    #[error("corrupt: {have} bytes after the header, the header says {want}")]
    Length { have: u64, want: u64 },
    #[error("corrupt: the body's hash is {have}, the header says {want}")]
    Hash { have: String, want: String },
    #[error("the body is not a state record: {0}")]
    Body(String),
    #[error("it is the state of machine \"{0}\"")]
    OtherMachine(String),
    #[error("it is the state of drive \"{found}\"; the machine is now drive \"{now}\"")]
    OtherDrive { found: String, now: String },
}

/// FNV-1a, 64 bits: a hash to tell a damaged body from a whole one (not a defence against
/// a forger: the state directory is the daemon's own).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The bytes of a state file holding `state`.
pub fn encode(state: &MachineState) -> Vec<u8> {
    // A MachineState is plain data (strings, numbers, options, lists): it always serialises.
    let body = serde_json::to_vec(state).unwrap_or_default();
    let header = Header {
        format: FORMAT.to_string(),
        version: VERSION,
        length: body.len() as u64,
        fnv1a64: format!("{:016x}", fnv1a64(&body)),
    };
    let mut out = serde_json::to_vec(&header).unwrap_or_default();
    out.push(b'\n');
    out.extend_from_slice(&body);
    out.push(b'\n');
    out
}

/// The state in `bytes`, checked: header, length, hash, body, machine and drive.
pub fn decode(bytes: &[u8], machine: &str, drive: &str) -> Result<MachineState, StateFileError> {
    if bytes.is_empty() {
        return Err(StateFileError::Empty);
    }
    let Some(nl) = bytes.iter().position(|b| *b == b'\n') else {
        return Err(StateFileError::TruncatedHeader);
    };
    // Format and version first: a later version may have another header.
    let head: serde_json::Value =
        serde_json::from_slice(&bytes[..nl]).map_err(|e| StateFileError::Header(e.to_string()))?;
    match head.get("format").and_then(serde_json::Value::as_str) {
        Some(FORMAT) => {}
        Some(f) => return Err(StateFileError::Format(f.to_string())),
        None => return Err(StateFileError::Header("no \"format\"".to_string())),
    }
    match head.get("version").and_then(serde_json::Value::as_u64) {
        Some(v) if v == u64::from(VERSION) => {}
        Some(v) => return Err(StateFileError::Version(v)),
        None => return Err(StateFileError::Header("no \"version\"".to_string())),
    }
    let header: Header =
        serde_json::from_value(head).map_err(|e| StateFileError::Header(e.to_string()))?;
    let rest = &bytes[nl + 1..];
    let body = rest.strip_suffix(b"\n").unwrap_or(rest);
    let (have, want) = (body.len() as u64, header.length);
    if have < want {
        return Err(StateFileError::Truncated { have, want });
    }
    if have > want {
        return Err(StateFileError::Length { have, want });
    }
    let hash = format!("{:016x}", fnv1a64(body));
    if hash != header.fnv1a64 {
        return Err(StateFileError::Hash {
            have: hash,
            want: header.fnv1a64,
        });
    }
    let state: MachineState =
        serde_json::from_slice(body).map_err(|e| StateFileError::Body(e.to_string()))?;
    for (k, a) in state.history.iter().enumerate() {
        if let Err(e) = Alarm::try_from(a) {
            return Err(StateFileError::Body(format!("history[{k}]: {e}")));
        }
        if a.alarm_sequence > state.alarm_sequence {
            return Err(StateFileError::Body(format!(
                "history[{k}] has alarm_sequence {} above the file's last, {}",
                a.alarm_sequence, state.alarm_sequence
            )));
        }
    }
    if state.machine != machine {
        return Err(StateFileError::OtherMachine(state.machine));
    }
    if state.drive != drive {
        return Err(StateFileError::OtherDrive {
            found: state.drive,
            now: drive.to_string(),
        });
    }
    Ok(state)
}

/// What [`StateStore::load`] found.
#[derive(Debug)]
pub enum Loaded {
    /// No state file: a first start.
    Missing,
    Restored(Box<MachineState>),
    /// A file that could not be used, renamed aside to `moved_to` (`None` if even the
    /// rename failed: `rename_error` says why; the file is then overwritten by the first
    /// write).
    SetAside {
        reason: StateFileError,
        moved_to: Option<PathBuf>,
        rename_error: Option<String>,
    },
}

/// One machine's state file in the state directory.
#[derive(Debug, Clone)]
pub struct StateStore {
    dir: PathBuf,
    machine: String,
    drive: String,
}

impl StateStore {
    /// The store of `machine` (configured with `drive`) in `dir`, which is created if
    /// missing. Fails if the directory cannot be created.
    pub fn open(dir: &Path, machine: &str, drive: &str) -> io::Result<Self> {
        fs::create_dir_all(dir)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            machine: machine.to_string(),
            drive: drive.to_string(),
        })
    }

    /// `<dir>/<machine>.state`.
    pub fn path(&self) -> PathBuf {
        self.dir.join(format!("{}.state", self.machine))
    }

    fn temp_path(&self) -> PathBuf {
        self.dir.join(format!(".{}.state.tmp", self.machine))
    }

    /// Reads the machine's state; a file that cannot be used is renamed aside (see the
    /// module docs). `now_s` (Unix seconds) names the renamed file.
    pub fn load(&self, now_s: u64) -> Loaded {
        let path = self.path();
        let bytes = match read_bounded(&path) {
            Ok(Some(b)) => b,
            Ok(None) => return Loaded::Missing,
            Err(reason) => return self.set_aside(reason, now_s),
        };
        match decode(&bytes, &self.machine, &self.drive) {
            Ok(s) => Loaded::Restored(Box::new(s)),
            Err(reason) => self.set_aside(reason, now_s),
        }
    }

    fn set_aside(&self, reason: StateFileError, now_s: u64) -> Loaded {
        let from = self.path();
        let mut to = self
            .dir
            .join(format!("{}.state.corrupt-{now_s}", self.machine));
        let mut k = 1;
        while to.exists() {
            to = self
                .dir
                .join(format!("{}.state.corrupt-{now_s}-{k}", self.machine));
            k += 1;
        }
        match fs::rename(&from, &to) {
            Ok(()) => {
                let _ = sync_dir(&self.dir);
                Loaded::SetAside {
                    reason,
                    moved_to: Some(to),
                    rename_error: None,
                }
            }
            Err(e) => Loaded::SetAside {
                reason,
                moved_to: None,
                rename_error: Some(e.to_string()),
            },
        }
    }

    /// Replaces the state file with `state`, atomically (see the module docs).
    pub fn write(&self, state: &MachineState) -> io::Result<()> {
        write_atomic(&self.path(), &self.temp_path(), &encode(state))
    }
}

/// Replaces `path` with `bytes` atomically: written to `tmp` (in the same directory),
/// flushed to disk, renamed over `path`, the directory flushed (see the module docs). The
/// other files the daemon keeps in the state directory are written the same way.
pub fn write_atomic(path: &Path, tmp: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let result = (|| {
        let mut f = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(tmp, path)?;
        sync_dir(dir)
    })();
    if result.is_err() {
        let _ = fs::remove_file(tmp);
    }
    result
}

/// The file's bytes (at most [`MAX_FILE_BYTES`]); `None` if there is no file.
pub fn read_bounded(path: &Path) -> Result<Option<Vec<u8>>, StateFileError> {
    match fs::metadata(path) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(StateFileError::Read(e.to_string())),
        Ok(m) if m.len() > MAX_FILE_BYTES => return Err(StateFileError::TooLarge),
        Ok(_) => {}
    }
    match fs::read(path) {
        Ok(b) => Ok(Some(b)),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(StateFileError::Read(e.to_string())),
    }
}

/// Flushes a directory's entries (the rename) to disk.
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::monitor::Level;
    use crate::monitor::alarm::SavedIndicator;

    fn sample(seq: u64) -> MachineState {
        let alarm = AlarmJson {
            machine: "m1".into(),
            instance: "default".into(),
            daemon_zid: String::new(),
            indicator: "housing_pin_1".into(),
            order: 60.0,
            suspect: Some("housing_pin".into()),
            suspects: vec!["housing_pin".into()],
            level: Some("alert".into()),
            previous_level: Some("ok".into()),
            value: Some(1.5),
            alert: Some(1.0),
            danger: Some(2.0),
            speed_hz: Some(4.0),
            torque_nm: Some(20.0),
            operating_point: "4 Hz".into(),
            block_start_ns: 1,
            block_end_ns: 2,
            calibration_id: "c1".into(),
            scale: "model_units".into(),
            time_ns: 3,
            reason: String::new(),
            alarm_sequence: seq,
            latched: true,
            operator: String::new(),
            cleared: vec![],
            evidence: vec![],
            score: None,
            explanation: String::new(),
            location: None,
            locations: Vec::new(),
        };
        MachineState {
            machine: "m1".into(),
            drive: "fca25g29".into(),
            written_ns: 42,
            alarm_sequence: seq,
            published_through: seq - 1,
            alarms: SavedAlarms {
                level: Level::Ok,
                reason: None,
                indicators: vec![SavedIndicator {
                    name: "housing_pin_1".into(),
                    live: Level::Ok,
                    announced: Level::Alert,
                    since_ns: Some(3),
                    value: Some(0.4),
                    alert: Some(1.0),
                    danger: Some(2.0),
                }],
            },
            history: vec![alarm],
        }
    }

    fn store(dir: &Path) -> StateStore {
        StateStore::open(&dir.join("state"), "m1", "fca25g29").expect("open")
    }

    fn aside(l: Loaded) -> (StateFileError, PathBuf) {
        match l {
            Loaded::SetAside {
                reason,
                moved_to: Some(p),
                ..
            } => (reason, p),
            other => panic!("expected set aside, got {other:?}"),
        }
    }

    #[test]
    fn a_written_state_reads_back_the_same_and_a_missing_file_is_a_first_start() {
        let d = tempfile::tempdir().unwrap();
        let s = store(d.path());
        assert!(matches!(s.load(1), Loaded::Missing));
        s.write(&sample(7)).unwrap();
        s.write(&sample(8)).unwrap();
        let Loaded::Restored(got) = s.load(1) else {
            panic!("restored")
        };
        assert_eq!(*got, sample(8));
        // Nothing else is left in the directory: no temporary file.
        let names: Vec<String> = fs::read_dir(d.path().join("state"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["m1.state".to_string()]);
    }

    #[test]
    fn every_truncation_of_a_file_is_refused_never_misread() {
        let bytes = encode(&sample(5));
        // Every prefix short of the whole (with or without the final newline).
        for n in 0..bytes.len() - 1 {
            let r = decode(&bytes[..n], "m1", "fca25g29");
            assert!(r.is_err(), "a file cut at {n} bytes was read: {r:?}");
        }
        assert!(decode(&bytes[..bytes.len() - 1], "m1", "fca25g29").is_ok());
        let cut = bytes.len() - 10;
        assert!(matches!(
            decode(&bytes[..cut], "m1", "fca25g29"),
            Err(StateFileError::Truncated { .. })
        ));
    }

    #[test]
    fn a_changed_byte_in_the_body_is_corrupt() {
        let mut bytes = encode(&sample(5));
        let nl = bytes.iter().position(|b| *b == b'\n').unwrap();
        // A digit of the sequence number turned into another one: valid JSON, wrong hash.
        let at = nl
            + 1
            + bytes[nl + 1..]
                .windows(b"\"alarm_sequence\":5".len())
                .position(|w| w == b"\"alarm_sequence\":5")
                .unwrap()
            + b"\"alarm_sequence\":".len();
        bytes[at] = b'6';
        let e = decode(&bytes, "m1", "fca25g29").unwrap_err();
        assert!(matches!(e, StateFileError::Hash { .. }), "{e}");
        assert!(e.to_string().contains("corrupt"), "{e}");
    }

    #[test]
    fn unknown_versions_formats_machines_and_drives_are_refused_by_name() {
        let bytes = encode(&sample(5));
        let text = String::from_utf8(bytes.clone()).unwrap();
        let v2 = text.replacen("\"version\":1", "\"version\":2", 1);
        let e = decode(v2.as_bytes(), "m1", "fca25g29").unwrap_err();
        assert_eq!(e, StateFileError::Version(2));
        assert!(e.to_string().contains("version 2"), "{e}");
        let other = text.replacen("cyclomon-state", "other-state", 1);
        assert!(matches!(
            decode(other.as_bytes(), "m1", "fca25g29"),
            Err(StateFileError::Format(_))
        ));
        let e = decode(&bytes, "m2", "fca25g29").unwrap_err();
        assert_eq!(e, StateFileError::OtherMachine("m1".into()));
        let e = decode(&bytes, "m1", "other").unwrap_err();
        assert!(e.to_string().contains("drive \"fca25g29\""), "{e}");
        for junk in [&b"\x00\xff\x13garbage\n{}"[..], b"{}\n{}\n", b"not json"] {
            assert!(decode(junk, "m1", "fca25g29").is_err());
        }
    }

    #[test]
    fn a_bad_file_is_set_aside_with_its_reason_and_the_next_start_is_clean() {
        let d = tempfile::tempdir().unwrap();
        let s = store(d.path());
        s.write(&sample(9)).unwrap();
        let bytes = fs::read(s.path()).unwrap();
        fs::write(s.path(), &bytes[..bytes.len() / 2]).unwrap();
        let (reason, moved) = aside(s.load(1_700_000_000));
        assert!(reason.to_string().contains("truncated"), "{reason}");
        assert_eq!(
            moved.file_name().unwrap().to_string_lossy(),
            "m1.state.corrupt-1700000000"
        );
        assert_eq!(fs::read(&moved).unwrap(), &bytes[..bytes.len() / 2]);
        assert!(!s.path().exists());
        assert!(matches!(s.load(1_700_000_000), Loaded::Missing));

        // A second bad file in the same second does not overwrite the first one set aside.
        fs::write(s.path(), b"{\"format\":\"cyclomon-state\",\"version\":9}\n").unwrap();
        let (reason, moved2) = aside(s.load(1_700_000_000));
        assert_eq!(reason, StateFileError::Version(9));
        assert_ne!(moved, moved2);
        assert!(moved.exists() && moved2.exists());
    }

    #[test]
    fn a_leftover_temporary_file_of_a_crashed_write_changes_nothing() {
        let d = tempfile::tempdir().unwrap();
        let s = store(d.path());
        s.write(&sample(3)).unwrap();
        // A crash between creating the temporary file and the rename.
        let half = encode(&sample(4));
        fs::write(s.temp_path(), &half[..half.len() / 3]).unwrap();
        let Loaded::Restored(got) = s.load(1) else {
            panic!("restored")
        };
        assert_eq!(got.alarm_sequence, 3);
        s.write(&sample(4)).unwrap();
        let Loaded::Restored(got) = s.load(1) else {
            panic!("restored")
        };
        assert_eq!(got.alarm_sequence, 4);
        assert!(!s.temp_path().exists());
    }

    #[test]
    fn fnv1a64_matches_the_published_test_vectors() {
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }
}
