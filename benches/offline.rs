//! The offline pipeline of `cyclomon analyze` without the model: a 30 s record at 20 kHz
//! (4 Hz, encoder, torque stream) cut into the daemon's 0.1 s batches and run through one
//! [`MachinePipeline`] (alignment, order tracking, block spectra, indicators, judging) —
//! the part of `analyze` that runs on one core after the parse.
//!
//! * `borrowed`: [`offline::run_recording`] over the borrowed record (what `analyze` runs);
//! * `copied_first`: the same after a copy of the record's columns (what `analyze` did
//!   before: `prepare` copied vibration and torque, the pipeline took the copy);
//! * `feeder_thread`: the batches made on a second thread and handed over a bounded queue
//!   of 4 rounds, the pipeline handling them on this one (tried for `analyze` and not
//!   kept: in the whole process, alternating with `borrowed`, no faster and more CPU on
//!   the 2-core machine, whose second core the side work of `analyze` already uses).
//!
//! All three give the same blocks (the bench checks it once).
//!
//! `cargo bench --bench offline -- --warm-up-time 1 --measurement-time 5`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use cyclomon::drive::DriveGeometry;
use cyclomon::io::recording::{AccelChannel, Recording};
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{SimConfig, Simulator};
use cyclomon::pipeline::feed::{Batcher, DEFAULT_BATCH_S, RecordingSource};
use cyclomon::pipeline::offline;
use cyclomon::pipeline::{
    AngleSource, BlockRecord, MachinePipeline, Outbox, PipelineSettings, SensorEvent, TorqueSource,
};
use cyclomon::service::config::Settings;

const FS: f64 = 20_000.0;
const SECONDS: f64 = 30.0;

fn record() -> Recording {
    let cfg = SimConfig {
        fs_hz: FS,
        samples: (SECONDS * FS) as u64,
        profile: MotionProfile::Constant { speed_hz: 4.0 },
        torque_nm: 20.0,
        snr_db: Some(20.0),
        ..SimConfig::table2()
    };
    let drive = DriveGeometry::fca25g29();
    let mut s = Simulator::new(&drive, &cfg).expect("simulator");
    let n = cfg.samples as usize;
    let (mut x, mut a) = (vec![0.0; n], vec![0.0; n]);
    s.next_batch(n, &mut x, &mut a);
    Recording {
        sample_rate_hz: FS,
        start_s: 0.0,
        accel: vec![AccelChannel {
            name: "accel".into(),
            values: x,
        }],
        angle_rad: Some(a),
        tacho_v: None,
        torque_nm: Some(vec![20.0; n]),
    }
}

/// The machine `analyze` builds for such a record (default analysis, R = 87).
fn pipeline() -> MachinePipeline {
    let s = Settings::defaults().expect("defaults");
    let mut m = s.machines[0].clone();
    m.accel_channels = vec!["accel".into()];
    m.angle_source = AngleSource::Encoder;
    m.torque = TorqueSource::Stream { initial_nm: 20.0 };
    m.speed_min_hz = 3.9;
    let ps = PipelineSettings::new(&s.analysis, &s.thresholds, &s.alarms, &m).expect("settings");
    MachinePipeline::new(ps).expect("pipeline")
}

fn borrowed(rec: &Recording) -> Vec<BlockRecord> {
    let mut p = pipeline();
    offline::run_recording(&mut p, rec, None, true, "accel", false, &mut |_| {}).expect("run")
}

fn copied_first(rec: &Recording) -> Vec<BlockRecord> {
    let mut p = pipeline();
    let copy = rec.clone();
    offline::run_recording(&mut p, copy, None, true, "accel", false, &mut |_| {}).expect("run")
}

/// A feeder thread makes the rounds of batches; this one handles them.
fn feeder_thread(rec: &Recording) -> Vec<BlockRecord> {
    let mut p = pipeline();
    let (mut out, mut blocks) = (Outbox::default(), Vec::new());
    std::thread::scope(|s| {
        let (tx, rx) = std::sync::mpsc::sync_channel::<(Vec<SensorEvent>, i64)>(4);
        s.spawn(move || {
            let mut source = RecordingSource::new(rec, false).expect("source");
            let batcher = Batcher::new(&["accel".to_string()], "offline", true, FS, 0);
            let n = (DEFAULT_BATCH_S * FS).round() as usize;
            let (mut sequence, mut index) = (0u64, 0u64);
            while let Some(block) = source.read_block(n) {
                let end = index + block.len() as u64;
                let round = (
                    batcher.batches(sequence, index, &block),
                    batcher.sample_ns(end),
                );
                if tx.send(round).is_err() {
                    return;
                }
                sequence += 1;
                index = end;
            }
        });
        for (events, now) in rx {
            for ev in events {
                p.handle(ev, now, &mut out);
                out.jobs.clear();
                out.notes.clear();
                out.alarms.clear();
                blocks.append(&mut out.blocks);
            }
        }
    });
    blocks
}

fn offline_pipeline(c: &mut Criterion) {
    let rec = record();
    let a = borrowed(&rec);
    assert!(!a.is_empty(), "the record gives blocks");
    let same = format!("{a:?}");
    assert_eq!(format!("{:?}", copied_first(&rec)), same, "the same blocks");
    assert_eq!(
        format!("{:?}", feeder_thread(&rec)),
        same,
        "the same blocks"
    );
    let mut g = c.benchmark_group("offline_pipeline_30s_20kHz");
    g.sample_size(20);
    g.throughput(Throughput::Elements(rec.len() as u64));
    g.bench_function("borrowed", |b| b.iter(|| borrowed(&rec)));
    g.bench_function("copied_first", |b| b.iter(|| copied_first(&rec)));
    g.bench_function("feeder_thread", |b| b.iter(|| feeder_thread(&rec)));
    g.finish();
}

criterion_group!(benches, offline_pipeline);
criterion_main!(benches);
