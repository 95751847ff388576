//! Cost of the Zenoh edge per batch: protobuf decode + checks + queue push of one
//! accelerometer batch (2560 samples = 0.1 s at 25.6 kHz), as `Ingest::handle` does it in
//! the subscriber callback. 64 channels at 25.6 kHz are 640 such batches per second.
//!
//! `cargo bench --bench ingest -- --warm-up-time 1 --measurement-time 3`

use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use cyclomon::service::config::Settings;
use cyclomon::service::ingest::{Ingest, Outcome};
use cyclomon::service::metrics::Metrics;
use cyclomon::service::proto::{Quantity, SampleBatch};
use prost::Message;

fn ingest_accel_batch(c: &mut Criterion) {
    let settings = Settings::defaults().expect("defaults");
    let metrics = Arc::new(Metrics::new().expect("metrics"));
    let (ingest, queues) = Ingest::new(&settings, metrics);
    let n = 2560;
    let rate = 25_600.0;
    let period_ns = (n as f64 * 1e9 / rate) as i64;
    let mut seq = 0u64;
    let values: Vec<f32> = (0..n).map(|k| (k as f32 * 0.01).sin()).collect();
    let enc = "application/protobuf;cyclomon.v1.SampleBatch";
    let mut group = c.benchmark_group("ingest");
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function("accel_batch_2560", |b| {
        b.iter_batched(
            || {
                seq += 1;
                SampleBatch {
                    sensor_id: "bench".into(),
                    sequence: seq,
                    first_sample_ns: seq as i64 * period_ns,
                    sample_rate_hz: rate,
                    quantity: Quantity::AccelerationMS2 as i32,
                    values: values.clone(),
                }
                .encode_to_vec()
            },
            |payload| {
                let out = ingest.handle("cyclomon/drive1/accel/a1", enc, &payload);
                debug_assert!(matches!(out, Outcome::Accepted { .. }));
                // Keep the queue from filling: the consumer side.
                while queues[0].events.try_recv().is_ok() {}
                out
            },
            criterion::BatchSize::SmallInput,
        );
    });
    group.finish();
}

criterion_group!(benches, ingest_accel_batch);
criterion_main!(benches);
