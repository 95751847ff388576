//! A whole recording through one [`MachinePipeline`], as `cyclomon analyze` and
//! `cyclomon calibrate` run it: the recording is cut into the batches its sensors would
//! have sent ([`super::feed`]), every calibration job runs as soon as a block asks for it
//! (in the daemon it runs on another thread, so the first block of a bin is judged
//! without limits in both), and the judged blocks come back in order.
//!
//! The recording may be owned or borrowed (`cyclomon analyze` reads its columns on another
//! thread meanwhile). One thread makes the batches and handles them: a feeder thread that
//! made them over a bounded queue was measured slower on the shared 2-core machine
//! (docs/operations.md, "analyze speed").

use std::borrow::Borrow;

use super::feed::{self, DEFAULT_BATCH_S, FeedError, RecordingSource};
use super::machine::{MachinePipeline, Outbox};
use super::record::BlockRecord;
use super::settings::TorqueSource;
use crate::io::recording::Recording;
use crate::monitor::ModelBaseline;
use crate::monitor::calibration::{BaselineSource, CalibrationOutcome};
use crate::monitor::error::CalibrationError;
use crate::monitor::motion::{ModelRun, round_model_speed};
use crate::monitor::operating_point::OperatingPoint;

/// Runs `recording` (owned or borrowed; one accelerometer channel named `channel`; the tacho with
/// `tacho_ppr` pulses per revolution when given, else the angle; the torque column as
/// the torque stream when `torque_stream`) through `pipeline`. Notes (failed
/// calibrations, rate changes) go to `note`. With `run_jobs` false the calibration
/// jobs are dropped (the caller wants the values, not the model's limits).
pub fn run_recording<R: Borrow<Recording>>(
    pipeline: &mut MachinePipeline,
    recording: R,
    tacho_ppr: Option<u32>,
    torque_stream: bool,
    channel: &str,
    run_jobs: bool,
    note: &mut dyn FnMut(String),
) -> Result<Vec<BlockRecord>, FeedError> {
    run_recording_with_progress(
        pipeline,
        recording,
        tacho_ppr,
        torque_stream,
        channel,
        run_jobs,
        note,
        &mut |_| {},
    )
}

/// [`run_recording`], telling `progress` the fraction of the record fed so far (0 to 1)
/// after every batch.
#[allow(clippy::too_many_arguments)]
pub fn run_recording_with_progress<R: Borrow<Recording>>(
    pipeline: &mut MachinePipeline,
    recording: R,
    tacho_ppr: Option<u32>,
    torque_stream: bool,
    channel: &str,
    run_jobs: bool,
    note: &mut dyn FnMut(String),
    progress: &mut dyn FnMut(f64),
) -> Result<Vec<BlockRecord>, FeedError> {
    let ahead = if run_jobs {
        AheadJob::guess(pipeline, recording.borrow(), torque_stream).and_then(AheadJob::spawn)
    } else {
        None
    };
    run(
        pipeline,
        recording,
        (tacho_ppr, torque_stream, channel),
        run_jobs,
        ahead,
        note,
        progress,
    )
    .map(|(blocks, _)| blocks)
}

/// [`run_recording_with_progress`] over a borrowed recording (the caller reads it on other
/// threads meanwhile), with the first block's model baseline computed by the caller ([`AheadJob::split`]: `cyclomon analyze` runs it on its second core before its
/// other side work), or none (`None`: every job runs here when a block asks).
#[allow(clippy::too_many_arguments)]
pub fn run_recording_ahead(
    pipeline: &mut MachinePipeline,
    recording: &Recording,
    tacho_ppr: Option<u32>,
    torque_stream: bool,
    channel: &str,
    ahead: Option<Ahead>,
    note: &mut dyn FnMut(String),
    progress: &mut dyn FnMut(f64),
) -> Result<Vec<BlockRecord>, FeedError> {
    run(
        pipeline,
        recording,
        (tacho_ppr, torque_stream, channel),
        true,
        ahead,
        note,
        progress,
    )
    .map(|(blocks, _)| blocks)
}

/// The loop of [`run_recording_with_progress`]; `ahead`: the first block's model
/// baseline run elsewhere ([`Ahead`]; the tests compare it with the job run here).
/// Also says whether a job took the baseline run ahead.
fn run<R: Borrow<Recording>>(
    pipeline: &mut MachinePipeline,
    recording: R,
    (tacho_ppr, torque_stream, channel): (Option<u32>, bool, &str),
    run_jobs: bool,
    ahead: Option<Ahead>,
    note: &mut dyn FnMut(String),
    progress: &mut dyn FnMut(f64),
) -> Result<(Vec<BlockRecord>, bool), FeedError> {
    let fs = recording.borrow().sample_rate_hz;
    let total = recording.borrow().len().max(1) as f64;
    let mut ahead = ahead.filter(|_| run_jobs);
    let mut source = RecordingSource::new(recording, false)?;
    if let Some(ppr) = tacho_ppr {
        source = source.with_tacho(ppr)?;
    }
    let batcher = feed::Batcher::new(&[channel.to_string()], "offline", torque_stream, fs, 0);
    let n = ((DEFAULT_BATCH_S * fs).round() as usize).max(1);
    let mut out = Outbox::default();
    let mut blocks = Vec::new();
    let mut took_ahead = false;
    let (mut sequence, mut index) = (0u64, 0u64);
    while let Some(block) = source.read_block(n) {
        let end = index + block.len() as u64;
        let now = batcher.sample_ns(end);
        for ev in batcher.into_batches(sequence, index, block) {
            pipeline.handle(ev, now, &mut out);
            for (job, src) in out.jobs.drain(..) {
                if !run_jobs {
                    continue;
                }
                let outcome = match ahead.take_if(|a| a.model == job.model) {
                    Some(a) => {
                        took_ahead = true;
                        CalibrationOutcome {
                            result: a
                                .result
                                .recv()
                                .unwrap_or_else(|_| src.baseline_along(&job.model)),
                            job,
                        }
                    }
                    None => job.run(src.as_ref()),
                };
                if let Err(e) = &outcome.result {
                    note(format!("calibration failed: {e}"));
                }
                if let Err(e) = pipeline.complete(outcome) {
                    note(format!("calibration not used: {e}"));
                }
            }
            for n in out.notes.drain(..) {
                note(n);
            }
            blocks.append(&mut out.blocks);
            out.alarms.clear();
        }
        sequence += 1;
        index = end;
        progress((index as f64 / total).min(1.0));
    }
    Ok((blocks, took_ahead))
}

/// The model baseline of the bin that the record's first block will most likely fall in,
/// computed on another core while this one runs the record through the pipeline (in
/// `cyclomon analyze` the model costs about as much as the record itself). The baseline
/// is a pure function of the model settings and the job's model run — for a steady first
/// block its speed on the 1 mHz grid at the bin's torque, which the record's angle tells
/// in advance — so a block is judged exactly as when the job runs here; a wrong guess (a
/// first block that swings asks for the model along its own trace) costs the other
/// core's time only. [`AheadJob`] makes one; the pipeline waits for its result when the
/// first block asks (and runs the job itself if it never comes).
pub struct Ahead {
    /// The guessed model: a steady first block at its speed, at its bin's torque.
    model: ModelRun,
    result: std::sync::mpsc::Receiver<Result<Vec<(String, f64)>, CalibrationError>>,
}

/// The work of an [`Ahead`]: the guessed model run and the model that computes it.
pub struct AheadJob {
    model: ModelRun,
    source: ModelBaseline,
}

impl AheadJob {
    /// The baseline of the first block's likely bin (`None` when the pipeline would not
    /// ask the model: a calibration file, or no guess from the record).
    pub fn guess(pipeline: &MachinePipeline, rec: &Recording, torque_stream: bool) -> Option<Self> {
        let settings = pipeline.settings();
        if settings.cache.file.is_some() {
            return None;
        }
        let fs = rec.sample_rate_hz;
        let point = first_block_point(
            rec,
            settings.revs_per_block,
            match settings.machine.torque {
                TorqueSource::Fixed { nm } => Some(nm),
                TorqueSource::Stream { .. } if torque_stream => None,
                TorqueSource::Stream { initial_nm } => Some(initial_nm),
            },
            ((DEFAULT_BATCH_S * fs).round() as usize).max(1),
        )?;
        let bins = &settings.cache.bins;
        let centre = bins.centre(&bins.bin_of(&point)?);
        let model = ModelRun::steady(OperatingPoint::new(
            round_model_speed(point.speed_hz),
            centre.torque_nm,
        ));
        Some(Self {
            model,
            source: settings.baseline(fs),
        })
    }

    /// The handle for [`run_recording_ahead`] and the work that fills it, to run on any
    /// thread (plain computation; dropped unrun, the pipeline runs the job itself).
    pub fn split(self) -> (Ahead, impl FnOnce() + Send + 'static) {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let Self { model, source } = self;
        let run = model.clone();
        let work = move || {
            let _ = tx.send(source.baseline_along(&run));
        };
        (Ahead { model, result: rx }, work)
    }

    /// [`AheadJob::split`] with the work on a thread of its own.
    fn spawn(self) -> Option<Ahead> {
        let (ahead, work) = self.split();
        std::thread::Builder::new()
            .name("baseline-ahead".into())
            .spawn(work)
            .ok()?;
        Some(ahead)
    }
}

/// The likely operating point of a record's first block of `revs` revolutions: the mean
/// speed (signed) over the record's revolutions 1 to `revs` + 1 of its encoder angle, and
/// the torque (`fixed`, else the mean of the torque column over the batch of `batch`
/// samples in which the block ends). `None` without an encoder angle or so many turns.
fn first_block_point(
    rec: &Recording,
    revs: usize,
    fixed: Option<f64>,
    batch: usize,
) -> Option<OperatingPoint> {
    let angle = rec.angle_rad.as_deref()?;
    let a0 = *angle.first()?;
    let rev = std::f64::consts::TAU;
    let reach = |r: f64| angle.iter().position(|a| (a - a0).abs() >= r * rev);
    let (i, j) = (reach(1.0)?, reach(revs as f64 + 1.0)?);
    let speed = (angle[j] - angle[i]) / rev * rec.sample_rate_hz / (j - i) as f64;
    let torque = match fixed {
        Some(nm) => nm,
        None => {
            let col = rec.torque_nm.as_deref()?;
            let from = j / batch * batch;
            let part = col.get(from..(from + batch).min(col.len()))?;
            // The pipeline receives the torque as f32, as the daemon does.
            part.iter().map(|&v| f64::from(v as f32)).sum::<f64>() / part.len().max(1) as f64
        }
    };
    Some(OperatingPoint::new(speed, torque))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::recording::AccelChannel;
    use crate::model::profile::MotionProfile;
    use crate::model::simulator::{SimConfig, Simulator};
    use crate::pipeline::{AngleSource, PipelineSettings};
    use crate::service::config::Settings;

    fn record(speed_hz: f64, seconds: f64) -> Recording {
        let fs = 5120.0;
        let cfg = SimConfig {
            fs_hz: fs,
            samples: (seconds * fs) as u64,
            profile: MotionProfile::Constant { speed_hz },
            torque_nm: 9.0,
            snr_db: Some(20.0),
            ..SimConfig::table2()
        };
        let drive = crate::drive::DriveGeometry::fca25g29();
        let mut s = Simulator::new(&drive, &cfg).expect("simulator");
        let n = cfg.samples as usize;
        let (mut x, mut a) = (vec![0.0; n], vec![0.0; n]);
        s.next_batch(n, &mut x, &mut a);
        Recording {
            sample_rate_hz: fs,
            start_s: 0.0,
            accel: vec![AccelChannel {
                name: "accel".into(),
                values: x,
            }],
            angle_rad: Some(a),
            tacho_v: None,
            torque_nm: Some(vec![9.0; n]),
        }
    }

    fn pipeline() -> MachinePipeline {
        let s = Settings::defaults().expect("defaults");
        let mut m = s.machines[0].clone();
        m.accel_channels = vec!["accel".into()];
        m.angle_source = AngleSource::Encoder;
        m.torque = TorqueSource::Stream { initial_nm: 9.0 };
        m.speed_min_hz = 2.0;
        let mut a = s.analysis.clone();
        a.revs_per_block = 16;
        let ps = PipelineSettings::new(&a, &s.thresholds, &s.alarms, &m).expect("settings");
        MachinePipeline::new(ps).expect("pipeline")
    }

    #[test]
    fn the_first_block_point_is_the_records_speed_and_torque() {
        let rec = record(-4.0, 6.0);
        let p = first_block_point(&rec, 16, None, 512).expect("a point");
        assert!((p.speed_hz + 4.0).abs() < 1e-3, "{p:?}");
        assert_eq!(p.torque_nm, 9.0);
        let p = first_block_point(&rec, 16, Some(3.0), 512).expect("a point");
        assert_eq!(p.torque_nm, 3.0);
        // Fewer turns than a block, or no encoder: no guess.
        assert!(first_block_point(&rec, 40, None, 512).is_none());
        let tacho = Recording {
            angle_rad: None,
            ..rec
        };
        assert!(first_block_point(&tacho, 16, None, 512).is_none());
    }

    /// The baseline run ahead judges every block as the job run in line does.
    #[test]
    fn the_baseline_run_ahead_judges_as_the_job_in_line() {
        let go = |ahead: bool| {
            let mut p = pipeline();
            let mut notes = Vec::new();
            let rec = record(4.0, 16.0);
            let job = ahead.then(|| AheadJob::guess(&p, &rec, true).expect("a guess"));
            let (blocks, took) = run(
                &mut p,
                rec,
                (None, true, "accel"),
                true,
                job.and_then(AheadJob::spawn),
                &mut |n| notes.push(n),
                &mut |_| {},
            )
            .expect("run");
            assert_eq!(took, ahead, "the first block's bin was guessed");
            // Every field, floats to the bit (Debug prints the shortest exact form).
            (format!("{blocks:?}"), blocks, notes)
        };
        let (text, inline, notes) = go(false);
        assert!(notes.is_empty(), "{notes:?}");
        assert!(inline.len() >= 3, "{} blocks", inline.len());
        // Judged with the model's limits from the second block on.
        assert!(
            inline[1..]
                .iter()
                .all(|b| b.indicators.iter().all(|i| i.alert.is_finite())),
            "{:?}",
            inline[1].indicators
        );
        let (ahead_text, _, ahead_notes) = go(true);
        assert_eq!((ahead_text, ahead_notes), (text, notes));
    }
}
