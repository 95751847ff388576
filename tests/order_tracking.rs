//! Order tracking against analytic oracles (issue 3, item 7): tones of known
//! amplitude at known orders under constant, ramped, wobbling and reversing speed,
//! through the encoder path and the tacho path; rejection above the angular
//! Nyquist; streaming equals batch; odd sizes.

use std::f64::consts::{PI, TAU};

use cyclomon::dsp::angle::{AngleUnit, unwrap_all};
use cyclomon::dsp::spectrum::{Averaging, OrderSpectrumAnalyzer, SpectrumAverager};
use cyclomon::dsp::tacho::{angle_from_pulses, pulse_times, smooth_count_angle};
use cyclomon::dsp::tracker::{OrderTracker, RevBlock, TrackerSettings};
use cyclomon::dsp::window::WindowKind;

const FS: f64 = 20_000.0;

/// A speed profile: angle θ(t) [rad] in closed form.
#[derive(Clone, Copy)]
enum Profile {
    Constant(f64),
    /// Linear ramp from f0 to f1 over `dur` seconds.
    Ramp {
        f0: f64,
        f1: f64,
        dur: f64,
    },
    /// f0 + a·sin(2π·fm·t).
    Wobble {
        f0: f64,
        a: f64,
        fm: f64,
    },
    /// f0·cos(2π t / period): forward, stop, backward, ...
    Reverse {
        f0: f64,
        period: f64,
    },
}

impl Profile {
    fn theta(self, t: f64) -> f64 {
        match self {
            Profile::Constant(f) => TAU * f * t,
            Profile::Ramp { f0, f1, dur } => TAU * (f0 * t + 0.5 * (f1 - f0) / dur * t * t),
            Profile::Wobble { f0, a, fm } => {
                TAU * (f0 * t + a / (TAU * fm) * (1.0 - (TAU * fm * t).cos()))
            }
            Profile::Reverse { f0, period } => TAU * f0 * period / TAU * (TAU * t / period).sin(),
        }
    }
}

struct Tone {
    order: f64,
    peak: f64,
    phase: f64,
}

fn record(p: Profile, secs: f64, tones: &[Tone]) -> (Vec<f64>, Vec<f64>) {
    let n = (secs * FS) as usize;
    let theta: Vec<f64> = (0..n).map(|i| p.theta(i as f64 / FS)).collect();
    let x = theta
        .iter()
        .map(|th| {
            tones
                .iter()
                .map(|t| t.peak * (t.order * th + t.phase).sin())
                .sum()
        })
        .collect();
    (x, theta)
}

fn blocks(settings: TrackerSettings, x: &[f64], angle: &[f64], batch: usize) -> Vec<RevBlock> {
    let mut tr = OrderTracker::new(settings).unwrap();
    let mut out = Vec::new();
    for (xs, a) in x.chunks(batch).zip(angle.chunks(batch)) {
        tr.push(xs, a, &mut out);
    }
    out
}

fn spectra(k: usize, r: usize, bl: &[RevBlock]) -> Vec<Vec<f64>> {
    let mut a = OrderSpectrumAnalyzer::new(k, r, WindowKind::Hann).unwrap();
    bl.iter()
        .map(|b| {
            let mut s = Vec::new();
            a.process(&b.samples, &mut s);
            s
        })
        .collect()
}

fn db(a: f64, b: f64) -> f64 {
    20.0 * (a / b).log10()
}

fn settings(k: usize, r: usize, min_speed: f64) -> TrackerSettings {
    TrackerSettings {
        min_speed_hz: min_speed,
        ..TrackerSettings::new(FS, k, r)
    }
}

#[test]
fn constant_speed_tone_reads_its_rms_value_at_its_bin() {
    let (k, r) = (256, 8);
    let tones = [
        Tone {
            order: 12.0,
            peak: 1.0,
            phase: 0.3,
        },
        Tone {
            order: 60.0,
            peak: 0.5,
            phase: 1.0,
        },
        Tone {
            order: 100.0,
            peak: 0.25,
            phase: 2.0,
        },
    ];
    let (x, th) = record(Profile::Constant(5.0), 10.0, &tones);
    let bl = blocks(settings(k, r, 4.0), &x, &th, 1000);
    assert!(bl.len() >= 5, "{}", bl.len());
    for s in spectra(k, r, &bl) {
        for t in &tones {
            let bin = (t.order * r as f64) as usize;
            let e = db(s[bin], t.peak / 2f64.sqrt());
            assert!(e.abs() < 0.01, "order {}: {e} dB", t.order);
        }
    }
    let b = &bl[1];
    assert!((b.speed.mean_hz - 5.0).abs() < 1e-6, "{:?}", b.speed);
    assert!((b.end_time_s - b.start_time_s - r as f64 / 5.0).abs() < 1e-6);
}

/// Max error [dB] over all blocks of tones read by band RMS (±2 bins, Hann).
fn worst_error_db(k: usize, r: usize, bl: &[RevBlock], tones: &[Tone]) -> f64 {
    let mut worst = 0.0f64;
    for s in spectra(k, r, bl) {
        for t in tones {
            let bin = (t.order * r as f64).round() as usize;
            let band = cyclomon::dsp::indicators::band_rms(
                &s,
                1.0 / r as f64,
                (bin - 2) as f64 / r as f64,
                (bin + 2) as f64 / r as f64,
                1.5,
            );
            let on_bin = s[bin];
            let e = db(on_bin, t.peak / 2f64.sqrt());
            assert!((db(band, on_bin)).abs() < 0.05);
            worst = worst.max(e.abs());
        }
    }
    worst
}

#[test]
fn two_to_one_sweep_keeps_tones_up_to_40_percent_of_k_within_0_05_db() {
    let (k, r) = (256, 4);
    // 40 % of K = 102.4: tones at 10, 60 and 102 orders; speed 3 → 6 Hz in 12 s.
    let tones = [
        Tone {
            order: 10.0,
            peak: 1.0,
            phase: 0.0,
        },
        Tone {
            order: 60.0,
            peak: 0.7,
            phase: 0.5,
        },
        Tone {
            order: 102.0,
            peak: 0.4,
            phase: 1.5,
        },
    ];
    let p = Profile::Ramp {
        f0: 3.0,
        f1: 6.0,
        dur: 12.0,
    };
    let (x, th) = record(p, 12.0, &tones);
    let bl = blocks(settings(k, r, 3.0), &x, &th, 4096);
    assert!(bl.len() >= 10);
    let b = &bl[bl.len() / 2];
    assert!(b.speed.max_hz > b.speed.min_hz);
    let e = worst_error_db(k, r, &bl, &tones);
    assert!(e <= 0.05, "worst {e} dB");
}

#[test]
fn wobbling_speed() {
    let (k, r) = (256, 8);
    let tones = [
        Tone {
            order: 7.0,
            peak: 1.0,
            phase: 0.0,
        },
        Tone {
            order: 95.0,
            peak: 0.3,
            phase: 0.5,
        },
    ];
    // 4 Hz ± 1.5 Hz at 0.7 Hz.
    let p = Profile::Wobble {
        f0: 4.0,
        a: 1.5,
        fm: 0.7,
    };
    let (x, th) = record(p, 12.0, &tones);
    let bl = blocks(settings(k, r, 2.5), &x, &th, 333);
    assert!(bl.len() >= 4);
    assert!(
        bl[1].speed.max_hz - bl[1].speed.min_hz > 1.0,
        "{:?}",
        bl[1].speed
    );
    let e = worst_error_db(k, r, &bl, &tones);
    assert!(e <= 0.05, "worst {e} dB");
}

#[test]
fn reversing_speed_gives_clean_blocks_in_both_directions() {
    let (k, r) = (128, 4);
    let tones = [Tone {
        order: 20.0,
        peak: 1.0,
        phase: 0.2,
    }];
    // ±6 Hz peak, reversing every 10 s: about 19 revolutions each way.
    let p = Profile::Reverse {
        f0: 6.0,
        period: 20.0,
    };
    let (x, th) = record(p, 20.0, &tones);
    let bl = blocks(settings(k, r, 0.5), &x, &th, 1000);
    let fwd = bl.iter().filter(|b| b.direction > 0).count();
    let back = bl.iter().filter(|b| b.direction < 0).count();
    assert!(fwd >= 3 && back >= 3, "{fwd} forward, {back} backward");
    let e = worst_error_db(k, r, &bl, &tones);
    assert!(e <= 0.05, "worst {e} dB");
}

#[test]
fn orders_above_the_angular_nyquist_are_rejected_by_60_db() {
    let (k, r) = (128, 4);
    // A reference tone at order 10 and tones at 0.62·K ... 1.3·K; speed 2 → 4 Hz.
    let mut tones = vec![Tone {
        order: 10.0,
        peak: 1.0,
        phase: 0.0,
    }];
    for o in [80.0, 97.5, 128.0, 150.3, 166.0] {
        tones.push(Tone {
            order: o,
            peak: 1.0,
            phase: o,
        });
    }
    let p = Profile::Ramp {
        f0: 2.0,
        f1: 4.0,
        dur: 12.0,
    };
    let (x, th) = record(p, 12.0, &tones);
    let bl = blocks(settings(k, r, 2.0), &x, &th, 777);
    let reference = 1.0 / 2f64.sqrt();
    for s in spectra(k, r, &bl) {
        for (b, &a) in s.iter().enumerate() {
            if (b as i64 - 40).abs() > 2 {
                assert!(db(a, reference) < -60.0, "bin {b}: {} dB", db(a, reference));
            }
        }
    }
}

#[test]
fn tacho_path_agrees_with_encoder_path_within_0_1_db() {
    let (k, r) = (256, 8);
    let tones = [
        Tone {
            order: 5.0,
            peak: 1.0,
            phase: 0.0,
        },
        Tone {
            order: 60.0,
            peak: 0.5,
            phase: 0.7,
        },
        Tone {
            order: 100.0,
            peak: 0.2,
            phase: 1.1,
        },
    ];
    for p in [
        Profile::Constant(4.0),
        Profile::Ramp {
            f0: 3.0,
            f1: 6.0,
            dur: 16.0,
        },
        Profile::Wobble {
            f0: 4.0,
            a: 1.0,
            fm: 0.5,
        },
    ] {
        let (x, th) = record(p, 16.0, &tones);
        // A 4-pulse-per-revolution tacho: a square wave from the true angle.
        let tacho: Vec<f64> = th
            .iter()
            .map(|a| {
                if (4.0 * a + 0.5).sin() > 0.0 {
                    5.0
                } else {
                    0.0
                }
            })
            .collect();
        let pulses = pulse_times(&tacho, FS, 0.0, None, None);
        let (first, angle) = angle_from_pulses(&pulses, 4, FS, 0.0, x.len()).unwrap();
        let enc = spectra(k, r, &blocks(settings(k, r, 2.5), &x, &th, 5000));
        let tac = spectra(
            k,
            r,
            &blocks(
                settings(k, r, 2.5),
                &x[first..first + angle.len()],
                &angle,
                5000,
            ),
        );
        let mut avg_e = SpectrumAverager::new(Averaging::Linear).unwrap();
        let mut avg_t = SpectrumAverager::new(Averaging::Linear).unwrap();
        enc.iter().for_each(|s| avg_e.add(s));
        tac.iter().for_each(|s| avg_t.add(s));
        let (e, t) = (avg_e.amplitude_rms(), avg_t.amplitude_rms());
        for tone in &tones {
            let b = (tone.order * r as f64) as usize;
            let d = db(t[b], e[b]);
            assert!(
                d.abs() < 0.1,
                "order {}: tacho vs encoder {d} dB",
                tone.order
            );
        }
    }
}

#[test]
fn streaming_equals_batch_for_any_batch_size() {
    let (k, r) = (128, 3);
    let tones = [
        Tone {
            order: 9.0,
            peak: 1.0,
            phase: 0.0,
        },
        Tone {
            order: 41.5,
            peak: 0.3,
            phase: 1.0,
        },
    ];
    let p = Profile::Wobble {
        f0: 5.0,
        a: 1.0,
        fm: 0.9,
    };
    let (x, th) = record(p, 4.0, &tones);
    let s = TrackerSettings {
        hop_revs: 1,
        ..settings(k, r, 3.0)
    };
    let whole = blocks(s, &x, &th, x.len());
    assert!(whole.len() >= 10);
    for batch in [1usize, 7, 1000] {
        let b = blocks(s, &x, &th, batch);
        assert_eq!(b.len(), whole.len(), "batch {batch}");
        for (p, q) in b.iter().zip(&whole) {
            assert_eq!(p.first_rev, q.first_rev);
            assert!((p.start_time_s - q.start_time_s).abs() <= 1e-12);
            for (u, v) in p.samples.iter().zip(&q.samples) {
                assert!((u - v).abs() <= 1e-12, "batch {batch}");
            }
        }
    }
}

#[test]
fn odd_sizes_and_gaps() {
    let (k, r) = (64, 16);
    let tones = [Tone {
        order: 3.0,
        peak: 1.0,
        phase: 0.0,
    }];
    // A record shorter than one block (10 revolutions) gives no block, no panic.
    let (x, th) = record(Profile::Constant(5.0), 2.0, &tones);
    assert!(blocks(settings(k, r, 3.0), &x, &th, 1).is_empty());
    // Empty input, mismatched lengths, NaN in the middle: no panic; a NaN is a gap.
    let mut tr = OrderTracker::new(settings(k, 2, 3.0)).unwrap();
    let mut out = Vec::new();
    tr.push(&[], &[], &mut out);
    tr.push(&x[..10], &th[..3], &mut out);
    let mut y = x.clone();
    y[5000] = f64::NAN;
    let bl = blocks(settings(k, 2, 3.0), &y, &th, 100);
    // Revolutions 0..2.5 → none after the restart overlapping the NaN.
    assert!(bl.iter().all(|b| b.samples.iter().all(|v| v.is_finite())));
    assert!(
        bl.iter()
            .all(|b| b.end_time_s <= 0.25 || b.start_time_s >= 0.25)
    );
    // An angle that never advances gives nothing.
    let still = vec![1.0; 5000];
    assert!(blocks(settings(k, 2, 3.0), &x[..5000], &still, 100).is_empty());
}

#[test]
fn rms_amplitude_is_analytic_for_every_window() {
    // A sinusoid of peak A at order o reads A/√2 at bin o, through the whole chain.
    let (k, r) = (128, 10);
    let tones = [Tone {
        order: 17.0,
        peak: 2.5,
        phase: PI / 3.0,
    }];
    let (x, th) = record(Profile::Constant(6.0), 6.0, &tones);
    let bl = blocks(settings(k, r, 5.0), &x, &th, 4096);
    for w in [
        WindowKind::Hann,
        WindowKind::FlatTop,
        WindowKind::Rectangular,
    ] {
        let mut a = OrderSpectrumAnalyzer::new(k, r, w).unwrap();
        let mut s = Vec::new();
        a.process(&bl[0].samples, &mut s);
        assert!(db(s[170], 2.5 / 2f64.sqrt()).abs() < 0.005, "{w}");
    }
}

#[test]
fn coarse_encoder_counts_are_smoothed_to_within_0_1_db() {
    let (k, r) = (256, 8);
    let tones = [
        Tone {
            order: 5.0,
            peak: 1.0,
            phase: 0.0,
        },
        Tone {
            order: 60.0,
            peak: 0.5,
            phase: 0.7,
        },
        Tone {
            order: 100.0,
            peak: 0.2,
            phase: 1.1,
        },
    ];
    let p = Profile::Ramp {
        f0: 3.0,
        f1: 6.0,
        dur: 16.0,
    };
    let (x, th) = record(p, 16.0, &tones);
    // A 256-count encoder in a 16-bit register.
    let counts: Vec<f64> = th
        .iter()
        .map(|a| ((a / TAU * 256.0).floor() as i64).rem_euclid(65536) as f64)
        .collect();
    let unit = AngleUnit::Counts {
        per_rev: 256.0,
        modulus: 65536.0,
    };
    let stairs = unwrap_all(&counts, unit).unwrap();
    let (first, smooth) = smooth_count_angle(&stairs, FS, 0.0).unwrap();
    let enc = spectra(k, r, &blocks(settings(k, r, 2.5), &x, &th, 5000));
    let cnt = spectra(
        k,
        r,
        &blocks(
            settings(k, r, 2.5),
            &x[first..first + smooth.len()],
            &smooth,
            5000,
        ),
    );
    let mut avg_e = SpectrumAverager::new(Averaging::Linear).unwrap();
    let mut avg_c = SpectrumAverager::new(Averaging::Linear).unwrap();
    enc.iter().for_each(|s| avg_e.add(s));
    cnt.iter().for_each(|s| avg_c.add(s));
    let (e, c) = (avg_e.amplitude_rms(), avg_c.amplitude_rms());
    for tone in &tones {
        let b = (tone.order * r as f64) as usize;
        let d = db(c[b], e[b]);
        assert!(
            d.abs() < 0.1,
            "order {}: counts vs exact {d} dB",
            tone.order
        );
    }
}

/// A robot joint (issue 14 item 1): S-curve moves of 12 revolutions out and back, 30 %
/// of the time at standstill. Blocks over the distance travelled span the reversals and
/// skip the dwells; a tone at a whole and at a fractional order reads its RMS value in
/// its band (± 3 bins, power over the window's ENBW) within 0.3 dB, averaged over the
/// blocks, as at constant speed. A block of R revolutions at a reversal says so.
#[test]
fn travel_blocks_span_reversals_and_skip_standstill() {
    use cyclomon::model::moves::MoveCycle;
    let (k, r) = (256, 8);
    let moves = MoveCycle::new(12.0, 4.0, 16.0, Some(160.0), 1.44, true).unwrap();
    assert!((moves.dwell_fraction() - 0.30).abs() < 0.005);
    let secs = 4.0 * moves.period_s();
    let n = (secs * FS) as usize;
    let theta: Vec<f64> = (0..n).map(|i| TAU * moves.turns(i as f64 / FS)).collect();
    let tones = [(12.0, 1.0, 0.3), (30.0 / 29.0 * 7.0, 0.5, 1.1)];
    let x: Vec<f64> = theta
        .iter()
        .map(|th| tones.iter().map(|(o, a, p)| a * (o * th + p).sin()).sum())
        .collect();
    let span = TrackerSettings {
        span_reversals: true,
        ..settings(k, r, 0.5)
    };
    let bl = blocks(span, &x, &theta, 4096);
    // 96 revolutions travelled: 8-revolution blocks every 4 (overlap 0) … at least 10.
    assert!(bl.len() >= 10, "{} blocks", bl.len());
    let spanning: Vec<&RevBlock> = bl.iter().filter(|b| b.speed.reversals > 0).collect();
    assert!(!spanning.is_empty());
    for b in &spanning {
        // The dwell at the reversal is skipped: not in the speed, said as standstill.
        assert!(b.speed.standstill_s > 1.3, "{:?}", b.speed);
        assert!(
            b.speed.mean_hz > 1.0 && b.speed.mean_hz < 4.01,
            "{:?}",
            b.speed
        );
    }
    assert!(bl.iter().any(|b| b.direction < 0));
    let sp = spectra(k, r, &bl);
    for &(order, peak, _) in &tones {
        let bin = (order * r as f64).round() as usize;
        let band = |s: &Vec<f64>| (bin - 3..=bin + 3).map(|b| s[b] * s[b]).sum::<f64>() / 1.5;
        let all = (sp.iter().map(band).sum::<f64>() / sp.len() as f64).sqrt();
        let at_rev: Vec<f64> = bl
            .iter()
            .zip(&sp)
            .filter(|(b, _)| b.speed.reversals > 0)
            .map(|(_, s)| band(s))
            .collect();
        let rev = (at_rev.iter().sum::<f64>() / at_rev.len() as f64).sqrt();
        let want = peak / 2f64.sqrt();
        eprintln!(
            "order {order:.4}: all blocks {:+.3} dB, blocks at a reversal {:+.3} dB",
            db(all, want),
            db(rev, want)
        );
        assert!(
            db(all, want).abs() < 0.3,
            "order {order}: {:+.3} dB",
            db(all, want)
        );
    }
    // Streaming equals batch across reversals too.
    let other = blocks(span, &x, &theta, 777);
    assert_eq!(other.len(), bl.len());
    for (a, b) in other.iter().zip(&bl) {
        assert_eq!(a.samples, b.samples);
        assert_eq!(a.speed, b.speed);
    }
    // Without travel blocks, a 12-revolution move gives blocks only within one move.
    let plain = blocks(settings(k, r, 0.5), &x, &theta, 4096);
    assert!(plain.iter().all(|b| b.speed.reversals == 0));
    assert!(plain.len() < bl.len());
}
