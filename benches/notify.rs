//! Cost of the watchdog feed: one `Heartbeat::beat` (a worker calls it after every block
//! and on every idle tick, so it must be negligible next to a block) and one
//! `WatchdogFeed::healthy` check over 64 workers (once per half `WatchdogSec`).
//!
//! `cargo bench --bench notify -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use cyclomon::service::notify::WatchdogFeed;

fn watchdog_feed(c: &mut Criterion) {
    let feed = WatchdogFeed::new();
    let beats: Vec<_> = (0..64).map(|k| feed.register(format!("m{k}"))).collect();
    let mut group = c.benchmark_group("watchdog_feed");
    group.bench_function("beat", |b| b.iter(|| black_box(&beats[0]).beat()));
    let now = Instant::now();
    group.bench_function("healthy_64_workers", |b| {
        b.iter(|| feed.healthy(black_box(now), Duration::from_secs(15)))
    });
    group.finish();
}

criterion_group!(benches, watchdog_feed);
criterion_main!(benches);
