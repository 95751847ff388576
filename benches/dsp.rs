//! Throughput of the order-tracking core: one accelerometer channel with a wrapped
//! encoder angle through unwrap → angular resampling (dense grid + half-band
//! cascade) → blocks → order spectrum → indicators. Elements = input samples.
//!
//! `family_evidence_block_k512_r87`: what the family evidence adds per block — the
//! envelope order spectrum of the band around the resonance (real FFT, inverse complex
//! FFT, window and FFT of the envelope) and every indicator (lines, combs, envelope
//! combs) of the FCA 25's family plan. Elements = block samples (K·R = 44 544).
//!
//! The `outputs` group times analyze's order tracks (three orders, frames of 8
//! revolutions) and the frequency × speed map on the same 82 s.
//! Also the synchronous averages of docs/localisation.md (average, residual, locate).
//!
//! `cargo bench --bench dsp -- --warm-up-time 1 --measurement-time 3`

use std::f64::consts::TAU;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use cyclomon::drive::DriveGeometry;
use cyclomon::drive::FaultKind;
use cyclomon::drive::families::FamilyPlan;
use cyclomon::drive::orders::OrderOptions;
use cyclomon::dsp::envelope::{EnvelopeAnalyzer, EnvelopeBand};
use cyclomon::dsp::indicators::IndicatorBank;
use cyclomon::dsp::ordertrack::order_tracks;
use cyclomon::dsp::plan::{default_revs_per_block, default_samples_per_rev};
use cyclomon::dsp::rpmmap::rpm_freq_map;
use cyclomon::dsp::spectrum::OrderSpectrumAnalyzer;
use cyclomon::dsp::tracker::{OrderTracker, TrackerSettings};
use cyclomon::dsp::tsa::{Healthy, SyncAverager, cancel_resonance, residual, spectral_peak_hz};
use cyclomon::dsp::window::WindowKind;
use cyclomon::monitor::localise::{LocaliseSettings, locate, locate_pulses, ring_order};

fn bench(c: &mut Criterion) {
    let fs = 25_600.0;
    let speed = 4.0;
    let n = 1 << 21; // 82 s: 327 revolutions, 3 blocks of 87
    let angle: Vec<f64> = (0..n)
        .map(|i| (TAU * speed * i as f64 / fs).rem_euclid(TAU))
        .collect();
    let accel: Vec<f64> = (0..n)
        .map(|i| {
            let th = TAU * speed * i as f64 / fs;
            (60.0 * th).sin() + 0.1 * (th * 30.0 / 29.0).sin() + 0.01 * (1234.5 * i as f64).sin()
        })
        .collect();
    let orders = DriveGeometry::fca25g29().characteristic_orders(&OrderOptions::default());
    let k = default_samples_per_rev(&orders);
    let r = default_revs_per_block(&orders, 2.0, 1);
    let settings = TrackerSettings {
        min_speed_hz: speed,
        ..TrackerSettings::new(fs, k, r)
    };
    let mut g = c.benchmark_group("order_tracking");
    g.throughput(Throughput::Elements(n as u64));
    g.sample_size(10);
    let mut tracker = OrderTracker::new(settings).unwrap();
    let mut analyzer = OrderSpectrumAnalyzer::new(k, r, WindowKind::Hann).unwrap();
    let bank = IndicatorBank::new(
        orders.clone(),
        1,
        analyzer.resolution(),
        analyzer.window().enbw_bins(),
    );
    let mut blocks = Vec::new();
    let mut spectrum = Vec::new();
    let mut values = Vec::new();
    g.bench_function("encoder_to_indicators_25k6_4hz_k512_r87", |b| {
        b.iter(|| {
            tracker.reset(0.0);
            let mut total = 0.0;
            for (x, a) in accel.chunks(4096).zip(angle.chunks(4096)) {
                tracker.push(x, a, &mut blocks);
                for blk in &blocks {
                    analyzer.process(&blk.samples, &mut spectrum);
                    bank.compute(&spectrum, &mut values);
                    total += values[3].amplitude_rms;
                }
                tracker.recycle(blocks.drain(..));
            }
            total
        })
    });
    g.finish();

    // The family evidence of one block.
    let drive = DriveGeometry::fca25g29();
    let plan = FamilyPlan::new(&drive, &OrderOptions::default(), k, r, 2.0, 1);
    let mut all = orders.clone();
    all.extend(plan.indicators());
    let bank = IndicatorBank::new(all, 1, analyzer.resolution(), analyzer.window().enbw_bins());
    let block: Vec<f64> = (0..k * r)
        .map(|q| {
            let th = TAU * q as f64 / k as f64;
            (35.0 * th).sin() * (1.0 + 0.3 * (th * 30.0 / 29.0).cos()) + 0.2 * (60.0 * th).sin()
        })
        .collect();
    let mut envelope = EnvelopeAnalyzer::new(k, r, WindowKind::Hann).unwrap();
    let band = EnvelopeBand::around(35.0, plan.envelope_half_width);
    let mut env = Vec::new();
    analyzer.process(&block, &mut spectrum);
    let mut g = c.benchmark_group("family_evidence");
    g.throughput(Throughput::Elements((k * r) as u64));
    g.sample_size(20);
    g.bench_function("family_evidence_block_k512_r87", |b| {
        b.iter(|| {
            envelope.process(&block, band, &mut env);
            bank.compute_with_envelope(&spectrum, &env, &mut values);
            values.iter().map(|v| v.amplitude_rms).sum::<f64>()
        })
    });
    g.bench_function("order_spectrum_block_k512_r87", |b| {
        b.iter(|| {
            analyzer.process(&block, &mut spectrum);
            spectrum[90]
        })
    });
    g.finish();

    let unwrapped: Vec<f64> = (0..n).map(|i| TAU * speed * i as f64 / fs).collect();
    let mut g = c.benchmark_group("outputs");
    g.throughput(Throughput::Elements(n as u64));
    g.sample_size(10);
    g.bench_function("order_tracks_3_orders", |b| {
        b.iter(|| {
            order_tracks(&accel, &unwrapped, fs, 0.0, &[1.0, 30.0 / 29.0, 60.0], 8.0)
                .map(|t| t.frames.len())
        })
    });
    g.bench_function("rpm_freq_map", |b| {
        b.iter(|| rpm_freq_map(&accel, &unwrapped, fs, 4096, 40).map(|m| m.rows.len()))
    });
    g.finish();
    tsa(c);
}

/// Synchronous averaging (docs/localisation.md): 1000 revolutions at K = 512 into the
/// 1- and 29-revolution averages, then each family's residual and located part.
/// Elements = angle-domain samples averaged.
fn tsa(c: &mut Criterion) {
    let k = 512;
    let revs = 1000i64;
    let drive = DriveGeometry::fca25g29();
    let rev: Vec<Vec<f64>> = (0..revs)
        .map(|r| {
            (0..k)
                .map(|q| {
                    let a = TAU * (r as f64 + q as f64 / k as f64);
                    (35.0 * a).sin() + 0.3 * (1234.5 * a).sin()
                })
                .collect()
        })
        .collect();
    let mut g = c.benchmark_group("synchronous_average");
    g.throughput(Throughput::Elements(revs as u64 * k as u64));
    g.sample_size(10);
    g.bench_function("average_1_and_29_rev_k512_1000rev", |b| {
        b.iter(|| {
            let mut one = SyncAverager::new(k, 1).unwrap();
            let mut lobe = SyncAverager::new(k, 29).unwrap();
            for (r, x) in rev.iter().enumerate() {
                one.push_rev(r as i64, x);
                lobe.push_rev(r as i64, x);
            }
            (one.finish().unwrap(), lobe.finish().unwrap())
        })
    });
    let mut lobe = SyncAverager::new(k, 29).unwrap();
    for (r, x) in rev.iter().enumerate() {
        lobe.push_rev(r as i64, x);
    }
    let avg = lobe.finish().unwrap();
    g.throughput(Throughput::Elements(avg.mean.len() as u64));
    g.bench_function("residual_and_locate_lobe_29rev_k512", |b| {
        b.iter(|| {
            let res = residual(&avg, Healthy::RevolutionPart, 1e-3).unwrap();
            locate(
                &drive,
                FaultKind::DiscLobe,
                &res.samples,
                &res.noise,
                ring_order(&avg.mean, 29),
                k,
                29,
                &LocaliseSettings::default(),
            )
        })
    });
    g.bench_function("residual_and_locate_pulses_lobe_29rev_k512", |b| {
        b.iter(|| {
            let res = residual(&avg, Healthy::RevolutionPart, 1e-3).unwrap();
            locate_pulses(
                &drive,
                FaultKind::DiscLobe,
                &res.samples,
                &res.noise,
                k,
                29,
                &LocaliseSettings::default(),
            )
        })
    });
    // The deringing pass and the resonance's estimate over a 163 s record at 5120 Hz
    // (the diagnostic-power study's trial). Elements = time samples.
    let fs = 5120.0;
    let x: Vec<f64> = (0..(163.0 * fs) as usize)
        .map(|i| {
            let t = i as f64 / fs;
            (TAU * 140.0 * t).sin() + 0.1 * (TAU * 917.0 * t).sin()
        })
        .collect();
    g.throughput(Throughput::Elements(x.len() as u64));
    g.bench_function("cancel_resonance_163s_5120hz", |b| {
        b.iter(|| cancel_resonance(&x, fs, 140.0))
    });
    g.bench_function("spectral_peak_163s_5120hz", |b| {
        b.iter(|| spectral_peak_hz(&x, fs, 12.0, 0.4 * fs, 0.5))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
