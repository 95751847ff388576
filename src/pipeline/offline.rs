//! A whole recording through one [`MachinePipeline`], as `cyclomon analyze` and
//! `cyclomon calibrate` run it: the recording is cut into the batches its sensors would
//! have sent ([`super::feed`]), every calibration job runs as soon as a block asks for it
//! (in the daemon it runs on another thread, so the first block of a bin is judged
//! without limits in both), and the judged blocks come back in order.

use super::feed::{self, DEFAULT_BATCH_S, FeedError, RecordingSource, SampleSource};
use super::machine::{MachinePipeline, Outbox};
use super::record::BlockRecord;
use crate::io::recording::Recording;

/// Runs `recording` (one accelerometer channel named `channel`; the tacho with
/// `tacho_ppr` pulses per revolution when given, else the angle; the torque column as
/// the torque stream when `torque_stream`) through `pipeline`. Notes (failed
/// calibrations, rate changes) go to `note`. With `run_jobs` false the calibration
/// jobs are dropped (the caller wants the values, not the model's limits).
pub fn run_recording(
    pipeline: &mut MachinePipeline,
    recording: Recording,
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
pub fn run_recording_with_progress(
    pipeline: &mut MachinePipeline,
    recording: Recording,
    tacho_ppr: Option<u32>,
    torque_stream: bool,
    channel: &str,
    run_jobs: bool,
    note: &mut dyn FnMut(String),
    progress: &mut dyn FnMut(f64),
) -> Result<Vec<BlockRecord>, FeedError> {
    let fs = recording.sample_rate_hz;
    let total = recording.len().max(1) as f64;
    let mut source = RecordingSource::new(recording, false)?;
    if let Some(ppr) = tacho_ppr {
        source = source.with_tacho(ppr)?;
    }
    let batcher = feed::Batcher::new(&[channel.to_string()], "offline", torque_stream, fs, 0);
    let n = ((DEFAULT_BATCH_S * fs).round() as usize).max(1);
    let mut out = Outbox::default();
    let mut blocks = Vec::new();
    let (mut sequence, mut index) = (0u64, 0u64);
    while let Some(block) = source.next_block(n) {
        let end = index + block.len() as u64;
        let now = batcher.sample_ns(end);
        for ev in batcher.batches(sequence, index, &block) {
            pipeline.handle(ev, now, &mut out);
            for (job, src) in out.jobs.drain(..) {
                if !run_jobs {
                    continue;
                }
                let outcome = job.run(src.as_ref());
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
    Ok(blocks)
}
