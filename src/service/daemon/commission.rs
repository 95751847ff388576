//! Commissioning in the daemon (`machines.ID.learn`), from the worker's side: the
//! machine's [`Learner`] fed with every judged block, its progress kept in the state
//! directory, and the switch to the learned calibration file once it is done
//! (docs/calibration.md "Commissioning in the daemon", docs/reference.md §7.2).
//!
//! **Files** (in the state directory, next to `<machine>.state`):
//!
//! * `<machine>.learning` — the progress: a header line
//!   `{"format":"cyclomon-learning","version":1,"length":N,"fnv1a64":"…"}` and the body,
//!   a JSON [`LearningProgress`] (the state file's framing). Written atomically
//!   ([`crate::service::state::write_atomic`]) at most every [`PROGRESS_WRITE_INTERVAL`]
//!   while blocks come, and at shutdown: a crash loses at most that much. At start a file
//!   that cannot be used (truncated, corrupt, another machine's, drive's or analysis's) is
//!   renamed aside to `<machine>.learning.corrupt-<unix s>`, said in the log and the
//!   status, and learning begins anew.
//! * `<machine>.cal.toml` — the learned calibration, written atomically when learning is
//!   done, by the builder `cyclomon calibrate` uses ([`crate::pipeline::calibrate`]). At
//!   start a machine that has this file uses it and does not learn again; a file that
//!   cannot be used is renamed aside (`<machine>.cal.toml.corrupt-<unix s>`) and the
//!   machine learns again. The progress file is removed once the calibration is written.
//!
//! **While learning** the machine's condition levels are not judged
//! ([`MachinePipeline::set_judging`]): the configured model is not this machine's (that is
//! why it learns), and its limits would raise false alarms or miss real ones. Data quality
//! (`not_ok`) and the speed window (`inactive`) are judged as always, and efficiency
//! monitoring against the model's η goes on.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::monitor::CalibrationFile;
use crate::monitor::calibration_file::{TorqueCoverage, drive_fingerprint, rfc3339_utc};
use crate::monitor::learning::{LearnInput, Learner, LearningProgress};
use crate::monitor::{BinSpec, OperatingPoint};
use crate::pipeline::calibrate::{CalibrationRequest, analysis_info, build_calibration};
use crate::pipeline::{BlockRecord, MachinePipeline, PipelineSettings};
use crate::service::metrics::Metrics;
use crate::service::proto::{Commissioning as CommissioningInfo, LearningBin};
use crate::service::state::{fnv1a64, read_bounded, sync_dir, write_atomic};

/// The `format` of the progress file's header.
pub const FORMAT: &str = "cyclomon-learning";

/// The progress file version this build writes and reads.
pub const VERSION: u32 = 1;

/// Least time between two writes of the progress while blocks come.
pub const PROGRESS_WRITE_INTERVAL: Duration = Duration::from_secs(10);

/// After a failed build of the calibration, the next try waits this long.
const RETRY_BUILD_AFTER: Duration = Duration::from_secs(60);

/// The header line of the progress file.
#[derive(Debug, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    length: u64,
    fnv1a64: String,
}

/// The bytes of a progress file.
pub fn encode(p: &LearningProgress) -> Vec<u8> {
    // Plain data: every number kept is finite.
    let body = serde_json::to_vec(p).unwrap_or_default();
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

/// The progress in `bytes`, checked: header, version, length, hash, body.
pub fn decode(bytes: &[u8]) -> Result<LearningProgress, String> {
    let nl = bytes
        .iter()
        .position(|b| *b == b'\n')
        .ok_or("truncated: the header line is not complete")?;
    let head: serde_json::Value = serde_json::from_slice(&bytes[..nl])
        .map_err(|e| format!("the header line is not a {FORMAT} header: {e}"))?;
    match head.get("format").and_then(serde_json::Value::as_str) {
        Some(FORMAT) => {}
        other => return Err(format!("format {other:?}, expected \"{FORMAT}\"")),
    }
    match head.get("version").and_then(serde_json::Value::as_u64) {
        Some(v) if v == u64::from(VERSION) => {}
        other => {
            return Err(format!(
                "version {other:?} is unknown (this cyclomon reads version {VERSION})"
            ));
        }
    }
    let header: Header = serde_json::from_value(head).map_err(|e| e.to_string())?;
    let rest = &bytes[nl + 1..];
    let body = rest.strip_suffix(b"\n").unwrap_or(rest);
    if body.len() as u64 != header.length {
        return Err(format!(
            "truncated or corrupt: the body has {} bytes, the header says {}",
            body.len(),
            header.length
        ));
    }
    let hash = format!("{:016x}", fnv1a64(body));
    if hash != header.fnv1a64 {
        return Err(format!(
            "corrupt: the body's hash is {hash}, the header says {}",
            header.fnv1a64
        ));
    }
    serde_json::from_slice(body).map_err(|e| format!("the body is not a progress: {e}"))
}

/// The learned calibration is in force: announce it.
pub(super) struct Switch {
    pub id: String,
    pub path: PathBuf,
    pub blocks: u64,
    pub bins: usize,
    pub elapsed_hours: f64,
}

enum Phase {
    Learning {
        learner: Box<Learner>,
        /// No build before this (after a failed one).
        retry_at: Option<Instant>,
    },
    Calibrated {
        file: Arc<CalibrationFile>,
    },
}

/// One machine's commissioning.
pub(super) struct Commissioning {
    machine: String,
    progress_path: PathBuf,
    cal_path: PathBuf,
    phase: Phase,
    info: CommissioningInfo,
    dirty: bool,
    last_write: Option<Instant>,
    last_error_log: Option<Instant>,
}

/// A kept file that cannot be used goes aside as `<name>.corrupt-<unix s>`.
fn set_aside(path: &Path, now_s: i64) -> Result<PathBuf, String> {
    let mut to = PathBuf::from(format!("{}.corrupt-{now_s}", path.display()));
    let mut k = 1;
    while to.exists() {
        to = PathBuf::from(format!("{}.corrupt-{now_s}-{k}", path.display()));
        k += 1;
    }
    std::fs::rename(path, &to).map_err(|e| e.to_string())?;
    if let Some(d) = path.parent() {
        let _ = sync_dir(d);
    }
    Ok(to)
}

/// `machines.ID.learn` without a state directory.
#[derive(Debug, thiserror::Error)]
#[error(
    "machines.{machine}.learn needs a state directory to keep its progress and its calibration in (state.dir, or the service manager's STATE_DIRECTORY): {message}"
)]
pub struct CommissioningError {
    pub machine: String,
    pub message: String,
}

impl Commissioning {
    /// The commissioning of the machine `pipeline` runs, if it has `machines.ID.learn`:
    /// uses the learned file of an earlier run, or goes on with the kept progress, or
    /// begins (see the module docs). Logs what it found and sets the machine to learning.
    pub fn open(
        dir: Option<&Path>,
        pipeline: &mut MachinePipeline,
        metrics: &Metrics,
        now_ns: i64,
    ) -> Result<Option<Self>, CommissioningError> {
        let ps = pipeline.settings().clone();
        let Some(learn) = ps.machine.learn else {
            return Ok(None);
        };
        let machine = ps.machine.id.clone();
        let Some(dir) = dir else {
            return Err(CommissioningError {
                machine,
                message: "the state is not persisted".to_string(),
            });
        };
        std::fs::create_dir_all(dir).map_err(|e| CommissioningError {
            machine: machine.clone(),
            message: format!("{}: {e}", dir.display()),
        })?;
        let progress_path = dir.join(format!("{machine}.learning"));
        let cal_path = dir.join(format!("{machine}.cal.toml"));
        let now_s = now_ns.div_euclid(1_000_000_000);
        let mut info = CommissioningInfo {
            hours: learn.hours,
            min_blocks_per_bin: learn.min_blocks_per_bin,
            pfa: learn.pfa,
            progress_file: progress_path.display().to_string(),
            ..Default::default()
        };
        metrics.learning_completed.with_label_values(&[&machine]);

        // A calibration learned earlier: use it, learn no more.
        if cal_path.exists() {
            match use_file(&cal_path, &ps, pipeline) {
                Ok(file) => {
                    tracing::info!(
                        machine = %machine,
                        file = %cal_path.display(),
                        calibration_id = %file.id,
                        created = %file.created,
                        "Commissioning finished earlier: judging against the learned calibration (delete the file and restart to learn again)."
                    );
                    info.state = "calibrated".into();
                    info.start = "calibrated".into();
                    info.progress_ratio = 1.0;
                    info.calibration_file = cal_path.display().to_string();
                    info.calibration_id = file.id.clone();
                    metrics
                        .learning_progress
                        .with_label_values(&[&machine])
                        .set(1.0);
                    return Ok(Some(Self {
                        machine,
                        progress_path,
                        cal_path,
                        phase: Phase::Calibrated { file },
                        info,
                        dirty: false,
                        last_write: None,
                        last_error_log: None,
                    }));
                }
                Err(reason) => {
                    let moved = set_aside(&cal_path, now_s);
                    tracing::error!(
                        machine = %machine,
                        file = %cal_path.display(),
                        reason = %reason,
                        moved_to = ?moved,
                        "Learned calibration file not used: set aside; the machine learns again."
                    );
                    info.note = format!("learned calibration set aside: {reason}");
                }
            }
        }

        // The progress of an earlier run, or a new one.
        let fresh = LearningProgress::new(
            &machine,
            &drive_fingerprint(&ps.machine.drive),
            ps.orders.iter().map(|o| o.name.clone()).collect(),
            analysis_info(&ps),
            bins_of(&ps),
            now_ns,
        );
        let progress = match read_bounded(&progress_path) {
            Ok(None) => {
                info.start = "new".into();
                tracing::info!(machine = %machine, file = %progress_path.display(), hours = learn.hours, min_blocks_per_bin = learn.min_blocks_per_bin, "Commissioning begins: the machine learns its calibration from healthy blocks; condition levels are not judged until it is done.");
                fresh
            }
            Ok(Some(bytes)) => match decode(&bytes).and_then(|p| {
                p.check_matches(&fresh)
                    .map(|()| p)
                    .map_err(|e| e.to_string())
            }) {
                Ok(p) => {
                    info.start = "restored".into();
                    p
                }
                Err(reason) => {
                    let moved = set_aside(&progress_path, now_s);
                    tracing::error!(machine = %machine, file = %progress_path.display(), reason = %reason, moved_to = ?moved, "Commissioning progress not used: set aside; learning begins anew.");
                    info.start = "set_aside".into();
                    info.note = format!("progress set aside: {reason}");
                    fresh
                }
            },
            Err(e) => {
                let moved = set_aside(&progress_path, now_s);
                tracing::error!(machine = %machine, file = %progress_path.display(), reason = %e, moved_to = ?moved, "Commissioning progress not readable: set aside; learning begins anew.");
                info.start = "set_aside".into();
                info.note = format!("progress set aside: {e}");
                fresh
            }
        };
        let window = (ps.machine.speed_min_hz, ps.machine.speed_max_hz);
        let learner = Learner::new(learn, progress, window);
        if info.start == "restored" {
            tracing::info!(
                machine = %machine,
                file = %progress_path.display(),
                blocks = learner.blocks(),
                bins = learner.bins().len(),
                elapsed_hours = learner.elapsed_s() / 3600.0,
                hours = learn.hours,
                "Commissioning progress restored: learning goes on."
            );
        }
        pipeline.set_judging(false);
        info.state = "learning".into();
        let mut c = Self {
            machine,
            progress_path,
            cal_path,
            phase: Phase::Learning {
                learner: Box::new(learner),
                retry_at: None,
            },
            info,
            dirty: false,
            last_write: None,
            last_error_log: None,
        };
        c.refresh(metrics);
        Ok(Some(c))
    }

    /// Still learning (condition levels not judged).
    pub fn is_learning(&self) -> bool {
        matches!(self.phase, Phase::Learning { .. })
    }

    /// What the status shows.
    pub fn info(&self) -> CommissioningInfo {
        self.info.clone()
    }

    /// Takes a judged block; `Some` when it finished the commissioning (the learned file is
    /// written and in force).
    pub fn on_block(
        &mut self,
        b: &BlockRecord,
        pipeline: &mut MachinePipeline,
        metrics: &Metrics,
        now_ns: i64,
    ) -> Option<Switch> {
        let Phase::Learning { learner, retry_at } = &mut self.phase else {
            return None;
        };
        if let Some(fs) = pipeline.sample_rate_hz() {
            learner.set_sample_rate(fs);
        }
        let n = pipeline.settings().orders.len();
        let values: Vec<f64> = b.indicators.iter().take(n).map(|i| i.value).collect();
        let taken = learner.push(&LearnInput {
            block_start_ns: b.block_start_ns,
            block_end_ns: b.block_end_ns,
            point: OperatingPoint::new(b.speed_hz, b.torque_nm),
            good: b.quality.is_none(),
            values: &values,
        });
        self.dirty |= taken;
        let done = learner.is_done() && retry_at.is_none_or(|t| Instant::now() >= t);
        if done {
            match self.finish_learning(pipeline, now_ns) {
                Ok(sw) => {
                    metrics
                        .learning_completed
                        .with_label_values(&[&self.machine])
                        .inc();
                    self.refresh(metrics);
                    return Some(sw);
                }
                Err(e) => {
                    tracing::error!(machine = %self.machine, error = %e, "Commissioning done, but the calibration cannot be made: learning goes on; tried again in a minute.");
                    self.info.note = format!("the calibration cannot be made: {e}");
                    if let Phase::Learning { retry_at, .. } = &mut self.phase {
                        *retry_at = Some(Instant::now() + RETRY_BUILD_AFTER);
                    }
                }
            }
        }
        self.refresh(metrics);
        if self
            .last_write
            .is_none_or(|t| t.elapsed() >= PROGRESS_WRITE_INTERVAL)
        {
            self.write_progress();
        }
        None
    }

    /// Now and then: writes the progress if blocks came since the last write.
    pub fn on_tick(&mut self) {
        if self.dirty
            && self
                .last_write
                .is_none_or(|t| t.elapsed() >= PROGRESS_WRITE_INTERVAL)
        {
            self.write_progress();
        }
    }

    /// At shutdown: the progress a last time.
    pub fn finish(&mut self) {
        if self.dirty {
            self.write_progress();
        }
    }

    /// New settings (SIGHUP) for a commissioning machine: a calibrated one goes on judging
    /// against its learned file (the configuration names none: it has `learn`); a learning
    /// one takes the new `learn` values and speed window and keeps what it collected.
    /// Returns the settings to run under and whether they judge (see
    /// [`MachinePipeline::use_settings_judging`]).
    pub fn on_reload(&mut self, ps: PipelineSettings) -> (PipelineSettings, bool) {
        match &mut self.phase {
            Phase::Calibrated { file } => {
                let path = self.cal_path.display().to_string();
                match ps.with_calibration_file(Arc::clone(file), &path) {
                    Ok(s) => (s, true),
                    Err(e) => {
                        tracing::error!(machine = %self.machine, error = %e, "The learned calibration cannot be used with the new settings: judging against the model.");
                        (ps, true)
                    }
                }
            }
            Phase::Learning { learner, .. } => {
                if let Some(l) = ps.machine.learn {
                    learner.set_settings(l, (ps.machine.speed_min_hz, ps.machine.speed_max_hz));
                    self.info.hours = l.hours;
                    self.info.min_blocks_per_bin = l.min_blocks_per_bin;
                    self.info.pfa = l.pfa;
                }
                (ps, false)
            }
        }
    }

    /// Builds and writes the calibration, switches the pipeline to it, removes the progress.
    fn finish_learning(
        &mut self,
        pipeline: &mut MachinePipeline,
        now_ns: i64,
    ) -> Result<Switch, String> {
        let Phase::Learning { learner, .. } = &self.phase else {
            return Err("not learning".into());
        };
        let ps = pipeline.settings().clone();
        let fs = learner
            .progress()
            .sample_rate_hz
            .ok_or("no accelerometer sample rate known yet")?;
        let request = CalibrationRequest {
            machine: self.machine.clone(),
            created: rfc3339_utc(now_ns.div_euclid(1_000_000_000)),
            torque: TorqueCoverage::Binned,
            pfa: learner.settings().pfa,
            sdof_source: "configured".into(),
            nominal_torque_nm: None,
            sample_rate_hz: fs,
            runs: learner.runs(),
        };
        // The model runs here, on the worker thread (never on the runtime); a panic in it
        // is contained like the pipeline's own.
        let built = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            build_calibration(&ps, request)
        }))
        .map_err(|_| "the calibration builder panicked".to_string())?
        .map_err(|e| e.to_string())?;
        if built.bin.is_empty() {
            return Err("no bin with healthy blocks".into());
        }
        let tmp = self
            .cal_path
            .with_file_name(format!(".{}.cal.toml.tmp", self.machine));
        write_atomic(&self.cal_path, &tmp, built.to_toml().as_bytes())
            .map_err(|e| format!("cannot write {}: {e}", self.cal_path.display()))?;
        // Read back as any calibration file is: what is in force is what is on disk.
        let file = use_file(&self.cal_path, &ps, pipeline)?;
        let sw = Switch {
            id: file.id.clone(),
            path: self.cal_path.clone(),
            blocks: learner.blocks(),
            bins: file.bin.len(),
            elapsed_hours: learner.elapsed_s() / 3600.0,
        };
        if let Err(e) = std::fs::remove_file(&self.progress_path)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(machine = %self.machine, file = %self.progress_path.display(), error = %e, "Cannot remove the commissioning progress (the learned file is in force and wins at the next start).");
        }
        self.info.state = "calibrated".into();
        self.info.calibration_file = self.cal_path.display().to_string();
        self.info.calibration_id = file.id.clone();
        self.info.finished_ns = now_ns;
        self.info.note.clear();
        self.phase = Phase::Calibrated { file };
        self.dirty = false;
        Ok(sw)
    }

    /// The status and the metrics from the learner.
    fn refresh(&mut self, metrics: &Metrics) {
        match &self.phase {
            Phase::Learning { learner, .. } => {
                self.info.elapsed_hours = learner.elapsed_s() / 3600.0;
                self.info.progress_ratio = learner.ratio();
                self.info.blocks = learner.blocks();
                self.info.dropped = learner.progress().dropped;
                self.info.bins = learner
                    .bins()
                    .into_iter()
                    .map(|b| {
                        metrics
                            .learning_blocks
                            .with_label_values(&[&self.machine, &b.label])
                            .set(b.blocks as f64);
                        LearningBin {
                            bin: b.label,
                            blocks: b.blocks,
                            need: b.need,
                        }
                    })
                    .collect();
                metrics
                    .learning_progress
                    .with_label_values(&[&self.machine])
                    .set(self.info.progress_ratio);
            }
            Phase::Calibrated { .. } => {
                self.info.progress_ratio = 1.0;
                metrics
                    .learning_progress
                    .with_label_values(&[&self.machine])
                    .set(1.0);
            }
        }
    }

    fn write_progress(&mut self) {
        let Phase::Learning { learner, .. } = &self.phase else {
            return;
        };
        let tmp = self
            .progress_path
            .with_file_name(format!(".{}.learning.tmp", self.machine));
        match write_atomic(&self.progress_path, &tmp, &encode(learner.progress())) {
            Ok(()) => {
                self.dirty = false;
                self.last_write = Some(Instant::now());
            }
            Err(e) => {
                // Tried again at the next block or tick, logged at most once a minute.
                self.last_write = Some(Instant::now());
                if self
                    .last_error_log
                    .is_none_or(|t| t.elapsed() >= Duration::from_secs(60))
                {
                    self.last_error_log = Some(Instant::now());
                    tracing::error!(machine = %self.machine, file = %self.progress_path.display(), error = %e, "Cannot write the commissioning progress: a restart now would lose what was collected since the last write.");
                }
            }
        }
    }
}

/// The bins blocks are counted in: the configured ones (the cache's).
fn bins_of(ps: &PipelineSettings) -> BinSpec {
    ps.cache.bins
}

/// Reads the learned file at `path`, checks it as `machines.ID.calibration` would be
/// checked (machine, drive, analysis), and switches `pipeline` to it.
fn use_file(
    path: &Path,
    ps: &PipelineSettings,
    pipeline: &mut MachinePipeline,
) -> Result<Arc<CalibrationFile>, String> {
    let shown = path.display().to_string();
    let f = CalibrationFile::read(path).map_err(|e| e.to_string())?;
    f.check_machine(&shown, &ps.machine.id)
        .map_err(|e| e.to_string())?;
    f.check_drive(&shown, &ps.machine.drive)
        .map_err(|e| e.to_string())?;
    f.check_analysis(&shown, &analysis_info(ps))
        .map_err(|e| e.to_string())?;
    let f = Arc::new(f);
    let new = ps
        .with_calibration_file(Arc::clone(&f), &shown)
        .map_err(|e| e.to_string())?;
    pipeline
        .use_settings_judging(&new)
        .map_err(|e| e.to_string())?;
    Ok(f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::monitor::calibration_file::AnalysisInfo;

    fn progress() -> LearningProgress {
        let mut p = LearningProgress::new(
            "m1",
            "fp",
            vec!["a".into()],
            AnalysisInfo {
                samples_per_rev: 512,
                revs_per_block: 87,
                overlap: 0.5,
                window: "hann".into(),
                band_bins: 1,
                average_alpha: 0.5,
            },
            BinSpec::default(),
            7,
        );
        p.segments.push(crate::monitor::learning::Segment {
            start_ns: 0,
            end_ns: 10,
            blocks: vec![crate::monitor::learning::LearnedBlock {
                speed_hz: 4.0,
                torque_nm: 20.0,
                values: vec![0.5],
            }],
        });
        p
    }

    #[test]
    fn a_progress_reads_back_and_a_damaged_one_is_refused_with_the_reason() {
        let p = progress();
        let bytes = encode(&p);
        let back = decode(&bytes).expect("reads back");
        assert_eq!(back.segments, p.segments);
        assert_eq!(back.sample_rate_hz, None);
        for cut in [1, bytes.len() / 2, bytes.len() - 3] {
            let e = decode(&bytes[..cut]).unwrap_err();
            assert!(
                e.contains("truncated") || e.contains("corrupt"),
                "{cut}: {e}"
            );
        }
        let mut flipped = bytes.clone();
        let k = bytes.len() - 10;
        flipped[k] ^= 0x01;
        let e = decode(&flipped).unwrap_err();
        assert!(e.contains("corrupt") || e.contains("not a progress"), "{e}");
        let text = String::from_utf8(bytes).unwrap();
        let e = decode(text.replace("\"version\":1", "\"version\":9").as_bytes()).unwrap_err();
        assert!(e.contains("version"), "{e}");
        let e = decode(b"{\"format\":\"cyclomon-state\",\"version\":1}\n{}\n").unwrap_err();
        assert!(e.contains("expected \"cyclomon-learning\""), "{e}");
    }
}
