//! The daemon's per-machine pipeline on simulated data, with no network: the same
//! [`MachinePipeline`] the daemon runs on its worker threads, fed the ingest events the
//! daemon's subscribers would produce from `cyclomon simulate --publish`.
//!
//! Faults are injected at a severity that lifts their fault order by 6 dB at SNR 10 dB
//! (found for each family by the model itself, see `severity_for_rise`); each must be
//! raised within 10 blocks of its onset, naming the right suspect, and a healthy drive
//! must stay quiet over a long run.

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::FaultKind;
use cyclomon::dsp::analysis::{ChainSettings, OrderAnalysis};
use cyclomon::dsp::spectrum::Averaging;
use cyclomon::dsp::tracker::TrackerSettings;
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{FaultSpec, SimConfig, Simulator};
use cyclomon::monitor::Level;
use cyclomon::pipeline::{
    GapCause, MachinePipeline, Outbox, PipelineSettings, SensorEvent, StreamId,
};
use cyclomon::service::config::Settings;
use cyclomon::service::proto::{AngleBatch, Quantity, SampleBatch};

const FS: f64 = 25_600.0;
const SPEED: f64 = 4.0;
const TORQUE: f64 = 20.0;
const SNR_DB: f64 = 10.0;
const BATCH: usize = 2560;
const T0_NS: i64 = 1_700_000_000_000_000_000;

fn settings() -> PipelineSettings {
    let s = Settings::defaults().expect("defaults");
    let m = s.machines[0].clone();
    s.pipeline(&m).expect("pipeline settings")
}

fn sim_config(faults: Vec<FaultSpec>, seed: u64) -> SimConfig {
    SimConfig {
        fs_hz: FS,
        // σ of the noise is set from the first 20 s (healthy: every onset is later).
        samples: (20.0 * FS) as u64,
        profile: MotionProfile::Constant { speed_hz: SPEED },
        torque_nm: TORQUE,
        faults,
        snr_db: Some(SNR_DB),
        seed,
        ..SimConfig::table2()
    }
}

/// Everything a run produced.
#[derive(Default)]
struct Run {
    out: Outbox,
    /// (stream time of the block end [s], transitions of that step)
    blocks: Vec<(f64, Vec<cyclomon::pipeline::AlarmRecord>)>,
}

impl Run {
    /// Steps that completed a block (or published an alarm) at or after `t_s` of stream time.
    fn blocks_after(&self, t_s: f64) -> u64 {
        self.blocks.iter().filter(|(t, _)| *t >= t_s).count() as u64
    }
}

/// Streams `seconds` of the simulator into a pipeline, running calibration jobs inline.
/// `encoder(t, angle)` may alter the encoder angle (a stalled encoder).
fn run(
    p: &mut MachinePipeline,
    sim: &mut Simulator,
    seconds: f64,
    start_index: u64,
    encoder: impl FnMut(f64, f64) -> f64,
) -> Run {
    run_scaled(p, sim, seconds, start_index, 1.0, encoder)
}

/// [`run`] with the accelerometer multiplied by `gain` (a sensor in other units).
fn run_scaled(
    p: &mut MachinePipeline,
    sim: &mut Simulator,
    seconds: f64,
    start_index: u64,
    gain: f64,
    mut encoder: impl FnMut(f64, f64) -> f64,
) -> Run {
    let mut r = Run::default();
    let n_batches = (seconds * FS / BATCH as f64).ceil() as u64;
    let mut x = vec![0.0; BATCH];
    let mut a = vec![0.0; BATCH];
    for k in 0..n_batches {
        let seq = start_index / BATCH as u64 + k;
        let index = seq * BATCH as u64;
        let t_ns = T0_NS + (index as f64 * 1e9 / FS).round() as i64;
        sim.next_batch(BATCH, &mut x, &mut a);
        let t_s = index as f64 / FS;
        let angle: Vec<f64> = a
            .iter()
            .enumerate()
            .map(|(i, &v)| encoder(t_s + i as f64 / FS, v))
            .collect();
        let mut out = Outbox::default();
        let now = t_ns + (BATCH as f64 * 1e9 / FS) as i64;
        p.handle(
            SensorEvent::Accel {
                channel: 0,
                batch: SampleBatch {
                    sensor_id: "sim-accel-a1".into(),
                    sequence: seq,
                    first_sample_ns: t_ns,
                    sample_rate_hz: FS,
                    quantity: Quantity::AccelerationMS2 as i32,
                    values: x.iter().map(|&v| (v * gain) as f32).collect(),
                }
                .into(),
            },
            now,
            &mut out,
        );
        p.handle(
            SensorEvent::Angle(
                AngleBatch {
                    sensor_id: "sim-encoder".into(),
                    sequence: seq,
                    first_sample_ns: t_ns,
                    sample_rate_hz: FS,
                    angle_rad: angle,
                }
                .into(),
            ),
            now,
            &mut out,
        );
        p.tick(now, &mut out);
        for (job, src) in out.jobs.drain(..) {
            p.complete(job.run(src.as_ref())).expect("calibration");
        }
        if !out.blocks.is_empty() || !out.alarms.is_empty() {
            r.blocks.push((t_s, out.alarms.clone()));
        }
        r.out.alarms.append(&mut out.alarms);
        r.out.blocks.append(&mut out.blocks);
    }
    r
}

#[test]
fn a_healthy_drive_calibrates_and_stays_quiet() {
    let mut p = MachinePipeline::new(settings()).expect("pipeline");
    let drive = DriveGeometry::fca25g29();
    let mut sim = Simulator::new(&drive, &sim_config(vec![], 11)).expect("sim");
    // Half an hour of machine time: about 165 blocks.
    let r = run(&mut p, &mut sim, 1800.0, 0, |_, a| a);
    let blocks = &r.out.blocks;
    assert!(blocks.len() >= 160, "blocks: {}", blocks.len());
    // No finding, so no synchronous-average test was asked for.
    assert!(
        p.localisation_tests().iter().all(|(_, n)| *n == 0),
        "{:?}",
        p.localisation_tests()
    );
    // Every indicator judged, well under its alert limit on average.
    let last = blocks.last().expect("a block");
    for i in &last.indicators {
        assert!(
            i.alert.is_finite() && i.value < i.alert,
            "{}: {} vs {}",
            i.name,
            i.value,
            i.alert
        );
    }
    let raised: Vec<_> = r
        .out
        .alarms
        .iter()
        .filter(|t| t.level.is_raised())
        .collect();
    assert!(raised.is_empty(), "healthy drive raised {raised:#?}");
    let st = p.status();
    assert_eq!(st.level, Level::Ok);
    assert!(st.calibration_id.is_some());
}

/// Mean band power of every indicator over a run of `seconds` (linear average).
fn band_power(faults: Vec<FaultSpec>, snr: Option<f64>, seconds: f64, seed: u64) -> Vec<f64> {
    let ps = settings();
    let drive = DriveGeometry::fca25g29();
    let cfg = SimConfig {
        snr_db: snr,
        ..sim_config(faults, seed)
    };
    let mut sim = Simulator::new(&drive, &cfg).expect("sim");
    let chain = ChainSettings {
        tracker: TrackerSettings {
            min_speed_hz: ps.machine.speed_min_hz,
            ..TrackerSettings::new(FS, ps.samples_per_rev, ps.revs_per_block)
                .with_overlap(ps.overlap)
        },
        window: ps.window,
        averaging: Averaging::Linear,
        band_bins: ps.band_bins,
        envelope: ps.chain(FS, 0.0).envelope,
    };
    let mut an = OrderAnalysis::new(&chain, &ps.orders).expect("chain");
    let n = (seconds * FS) as usize;
    let mut x = vec![0.0; 8192];
    let mut a = vec![0.0; 8192];
    let mut left = n;
    // Skip the SDOF's start-up transient (3 time constants).
    let mut warm = (7.0 * FS) as usize;
    while warm > 0 {
        let m = warm.min(8192);
        sim.next_batch(m, &mut x, &mut a);
        warm -= m;
    }
    while left > 0 {
        let m = left.min(8192);
        sim.next_batch(m, &mut x, &mut a);
        an.push(&x[..m], &a[..m], |_, _| {});
        left -= m;
    }
    let amp = an.amplitude_rms();
    an.indicators_of(&amp)
        .iter()
        .map(|i| i.amplitude_rms.powi(2))
        .collect()
}

/// The severity at which the fault lifts the band RMS at its order by `rise_db` over
/// the healthy drive at SNR 10 dB. Per bin the spectrum is linear in the severity s,
/// so the noise-free band power is a quadratic a + b·s + c·s² (found from s = 0, 1, 2);
/// the noise adds its own power n², measured on the healthy noisy run.
fn severity_for_rise(kind: FaultKind, rise_db: f64) -> f64 {
    let ps = settings();
    let k = ps
        .orders
        .iter()
        .position(|o| o.name == kind.as_str())
        .expect("fault indicator");
    let fault = |severity: f64| FaultSpec {
        kind,
        discs: 1,
        severity,
        onset_s: 0.0,
        position: 1,
    };
    let secs = 120.0;
    let p0 = band_power(vec![], None, secs, 1)[k];
    let p1 = band_power(vec![fault(1.0)], None, secs, 1)[k];
    let p2 = band_power(vec![fault(2.0)], None, secs, 1)[k];
    let noisy = band_power(vec![], Some(SNR_DB), 4.0 * secs, 5)[k];
    let (_a, c) = (p0, (p2 - 2.0 * p1 + p0) / 2.0);
    let b = p1 - p0 - c;
    let target = 10f64.powf(rise_db / 10.0) * noisy;
    // a + b s + c s² + (noisy − a) = target
    let rhs = target - noisy;
    assert!(c > 0.0, "{kind:?}: fault power does not grow with severity");
    let s = (-b + (b * b + 4.0 * c * rhs).sqrt()) / (2.0 * c);
    assert!(s.is_finite() && s > 0.0, "{kind:?}: severity {s}");
    s
}

#[test]
fn each_fault_family_lifted_6_db_at_snr_10_db_is_raised_within_10_blocks() {
    let drive = DriveGeometry::fca25g29();
    let onset = 150.0;
    for kind in FaultKind::ALL {
        let severity = severity_for_rise(kind, 6.0);
        let mut p = MachinePipeline::new(settings()).expect("pipeline");
        let faults = vec![FaultSpec {
            kind,
            discs: 1,
            severity,
            onset_s: onset,
            position: 1,
        }];
        let mut sim = Simulator::new(&drive, &sim_config(faults, 21)).expect("sim");
        let r = run(&mut p, &mut sim, onset + 200.0, 0, |_, a| a);
        let onset_ns = T0_NS + (onset * 1e9) as i64;
        let early: Vec<_> = r
            .out
            .alarms
            .iter()
            .filter(|t| t.level.is_raised() && t.block_end_ns < onset_ns)
            .collect();
        assert!(
            early.is_empty(),
            "{kind:?}: raised before the onset: {early:#?}"
        );
        let blocks_after: Vec<_> = r
            .out
            .blocks
            .iter()
            .filter(|b| b.block_end_ns > onset_ns)
            .collect();
        // The component alarm naming the family (the disc lobe and the output roller
        // strike at the same angles on this drive: one alarm names both).
        let raised = r
            .out
            .alarms
            .iter()
            .find(|t| t.level.is_raised() && t.suspects.iter().any(|s| s == kind.as_str()));
        let Some(t) = raised else {
            let last = blocks_after.last().expect("blocks after onset");
            panic!(
                "{kind:?} (severity {severity:.3}) never raised; last block: {:#?}",
                last.indicators
            );
        };
        let within = blocks_after
            .iter()
            .position(|b| b.block_end_ns >= t.block_end_ns)
            .expect("the alarm's block")
            + 1;
        eprintln!(
            "{kind:?}: severity {severity:.3} raised {} {} in block {within} after the onset, \
             suspects {:?}, score {:.1} dB",
            t.indicator,
            t.level.as_str(),
            t.suspects,
            t.score
        );
        assert!(within <= 10, "{kind:?}: raised only in block {within}");
    }
}

#[test]
fn a_stalled_encoder_is_not_ok_and_suppresses_condition_alarms() {
    let drive = DriveGeometry::fca25g29();
    let mut p = MachinePipeline::new(settings()).expect("pipeline");
    // A strong disc-lobe fault from the start of the stall on: the encoder is the problem.
    let stall = 150.0;
    let faults = vec![FaultSpec {
        kind: FaultKind::DiscLobe,
        discs: 1,
        severity: 5.0,
        onset_s: stall,
        position: 1,
    }];
    let mut sim = Simulator::new(&drive, &sim_config(faults, 3)).expect("sim");
    let mut frozen = None;
    let r = run(&mut p, &mut sim, stall + 120.0, 0, |t, a| {
        if t < stall {
            a
        } else {
            *frozen.get_or_insert(a)
        }
    });
    let not_ok = r
        .out
        .alarms
        .iter()
        .find(|t| t.level == Level::NotOk)
        .expect("not_ok");
    assert_eq!(
        not_ok.reason,
        Some(cyclomon::monitor::NotOkReason::EncoderStalled)
    );
    let stall_ns = T0_NS + (stall * 1e9) as i64;
    assert!(not_ok.time_ns >= stall_ns && not_ok.time_ns < stall_ns + 1_000_000_000);
    assert!(
        !r.out.alarms.iter().any(|t| t.level.is_raised()),
        "condition alarms while the encoder is stalled"
    );
    assert_eq!(p.status().level, Level::NotOk);
}

#[test]
fn a_sequence_gap_restarts_the_block_without_an_alarm() {
    let drive = DriveGeometry::fca25g29();
    let mut p = MachinePipeline::new(settings()).expect("pipeline");
    let mut sim = Simulator::new(&drive, &sim_config(vec![], 4)).expect("sim");
    let first = run(&mut p, &mut sim, 120.0, 0, |_, a| a);
    let before = p.blocks();
    assert!(before >= 8);
    let mut out = Outbox::default();
    p.handle(
        SensorEvent::Gap {
            stream: StreamId::Accel(0),
            cause: GapCause::Sequence { lost: 3 },
        },
        T0_NS,
        &mut out,
    );
    // Three batches lost: skip them in the simulator too.
    let mut x = vec![0.0; BATCH];
    let mut a = vec![0.0; BATCH];
    for _ in 0..3 {
        sim.next_batch(BATCH, &mut x, &mut a);
    }
    let start = (120.0 * FS / BATCH as f64).ceil() as u64 * BATCH as u64 + 3 * BATCH as u64;
    let second = run(&mut p, &mut sim, 60.0, start, |_, a| a);
    assert!(out.alarms.is_empty() && first.out.alarms.iter().all(|t| !t.level.is_raised()));
    // A fresh block needs R revolutions after the gap: none within 87 / 4 Hz = 21.75 s.
    let first_after = second.out.blocks.first().expect("blocks after the gap");
    let gap_end_ns = T0_NS + (start as f64 * 1e9 / FS) as i64;
    assert!(first_after.block_start_ns >= gap_end_ns);
    assert!(second.out.alarms.iter().all(|t| !t.level.is_raised()));
}

/// The pipeline of `settings()` with a tacho of one pulse per revolution instead of the encoder.
fn tacho_settings() -> PipelineSettings {
    let mut ps = settings();
    ps.machine.angle_source = cyclomon::service::config::AngleSource::Tacho { pulses_per_rev: 1 };
    ps
}

#[test]
fn a_tacho_drives_the_same_analysis_as_the_encoder() {
    use cyclomon::service::proto::PulseBatch;
    let drive = DriveGeometry::fca25g29();
    let seconds = 300.0;
    let mut enc = MachinePipeline::new(settings()).expect("pipeline");
    let mut sim = Simulator::new(&drive, &sim_config(vec![], 8)).expect("sim");
    let by_encoder = run(&mut enc, &mut sim, seconds, 0, |_, a| a);

    let mut tacho = MachinePipeline::new(tacho_settings()).expect("pipeline");
    let mut sim = Simulator::new(&drive, &sim_config(vec![], 8)).expect("sim");
    let mut x = vec![0.0; BATCH];
    let mut a = vec![0.0; BATCH];
    let mut prev = f64::NAN;
    let mut blocks = Vec::new();
    let n_batches = (seconds * FS / BATCH as f64).ceil() as u64;
    for seq in 0..n_batches {
        let index = seq * BATCH as u64;
        let t_ns = T0_NS + (index as f64 * 1e9 / FS).round() as i64;
        sim.next_batch(BATCH, &mut x, &mut a);
        // A pulse on the first sample at or after each whole revolution.
        let mut pulses = Vec::new();
        for (i, &v) in a.iter().enumerate() {
            let rev = (v / std::f64::consts::TAU).floor();
            if prev.is_finite() && rev > (prev / std::f64::consts::TAU).floor() {
                pulses.push(i as u32);
            }
            prev = v;
        }
        let now = t_ns + (BATCH as f64 * 1e9 / FS) as i64;
        let mut out = Outbox::default();
        tacho.handle(
            SensorEvent::Accel {
                channel: 0,
                batch: SampleBatch {
                    sensor_id: "a1".into(),
                    sequence: seq,
                    first_sample_ns: t_ns,
                    sample_rate_hz: FS,
                    quantity: Quantity::AccelerationMS2 as i32,
                    values: x.iter().map(|&v| v as f32).collect(),
                }
                .into(),
            },
            now,
            &mut out,
        );
        tacho.handle(
            SensorEvent::Pulses(
                PulseBatch {
                    sensor_id: "tacho".into(),
                    sequence: seq,
                    first_sample_ns: t_ns,
                    sample_rate_hz: FS,
                    sample_count: BATCH as u32,
                    pulses_per_rev: 1,
                    pulse_sample_index: pulses,
                }
                .into(),
            ),
            now,
            &mut out,
        );
        for (job, src) in out.jobs.drain(..) {
            tacho.complete(job.run(src.as_ref())).expect("calibration");
        }
        blocks.append(&mut out.blocks);
    }
    assert!(blocks.len() >= 20, "tacho blocks: {}", blocks.len());
    assert_eq!(tacho.status().level, Level::Ok);
    // The mesh line (order 60) read through the tacho agrees with the encoder's within 1 dB:
    // a pulse sits up to one sample late, and the angle between pulses is interpolated.
    let mean = |bs: &[cyclomon::pipeline::BlockRecord]| {
        let v: Vec<f64> = bs
            .iter()
            .skip(5)
            .map(|b| {
                b.indicators
                    .iter()
                    .find(|i| i.name == "mesh_1")
                    .unwrap()
                    .value
            })
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let (e, t) = (mean(&by_encoder.out.blocks), mean(&blocks));
    let db = 20.0 * (t / e).log10();
    assert!(
        db.abs() < 1.0,
        "mesh_1: tacho {t:.4e}, encoder {e:.4e}, {db:.2} dB"
    );
}

#[test]
fn two_channels_are_judged_on_the_stronger_one() {
    let mut ps = settings();
    ps.machine.accel_channels = vec!["near".into(), "far".into()];
    let mut p = MachinePipeline::new(ps).expect("pipeline");
    let drive = DriveGeometry::fca25g29();
    let mut sim = Simulator::new(&drive, &sim_config(vec![], 9)).expect("sim");
    let mut x = vec![0.0; BATCH];
    let mut a = vec![0.0; BATCH];
    let mut blocks = Vec::new();
    for seq in 0..(200.0 * FS / BATCH as f64) as u64 {
        let index = seq * BATCH as u64;
        let t_ns = T0_NS + (index as f64 * 1e9 / FS).round() as i64;
        sim.next_batch(BATCH, &mut x, &mut a);
        let now = t_ns + (BATCH as f64 * 1e9 / FS) as i64;
        let mut out = Outbox::default();
        for (ch, gain) in [(0usize, 1.0f64), (1, 0.25)] {
            p.handle(
                SensorEvent::Accel {
                    channel: ch,
                    batch: SampleBatch {
                        sensor_id: format!("a{ch}"),
                        sequence: seq,
                        first_sample_ns: t_ns,
                        sample_rate_hz: FS,
                        quantity: Quantity::AccelerationMS2 as i32,
                        values: x.iter().map(|&v| (v * gain) as f32).collect(),
                    }
                    .into(),
                },
                now,
                &mut out,
            );
        }
        p.handle(
            SensorEvent::Angle(
                AngleBatch {
                    sensor_id: "enc".into(),
                    sequence: seq,
                    first_sample_ns: t_ns,
                    sample_rate_hz: FS,
                    angle_rad: a.clone(),
                }
                .into(),
            ),
            now,
            &mut out,
        );
        for (job, src) in out.jobs.drain(..) {
            p.complete(job.run(src.as_ref())).expect("calibration");
        }
        blocks.append(&mut out.blocks);
    }
    assert!(blocks.len() >= 14, "blocks: {}", blocks.len());
    let b = blocks.last().unwrap();
    assert_eq!(b.spectra.len(), 2, "a spectrum per channel");
    assert!(
        b.indicators.iter().all(|i| i.channel == "near"),
        "{:?}",
        b.indicators
    );
    // The machine's blocks are the channels' blocks, not twice as many.
    assert_eq!(p.blocks() as usize, blocks.len());
}

#[test]
fn a_learned_scale_judges_a_sensor_in_other_units() {
    use cyclomon::monitor::CalibrationState;
    use cyclomon::monitor::ScaleMode;
    let drive = DriveGeometry::fca25g29();
    let gain = 1000.0; // e.g. the sensor's m/s² against the model's units
    let onset = 250.0;
    let severity = severity_for_rise(FaultKind::DiscLobe, 6.0);
    let faults = vec![FaultSpec {
        kind: FaultKind::DiscLobe,
        discs: 1,
        severity,
        onset_s: onset,
        position: 1,
    }];
    // Judged in model units, the scaled healthy part alarms at once: the scale matters.
    let mut model_units = MachinePipeline::new(settings()).expect("pipeline");
    let mut sim = Simulator::new(&drive, &sim_config(faults.clone(), 12)).expect("sim");
    let r = run_scaled(&mut model_units, &mut sim, 120.0, 0, gain, |_, a| a);
    assert!(r.out.alarms.iter().any(|t| t.level.is_raised()));

    let mut ps = settings();
    ps.machine.amplitude_scale = ScaleMode::Learned { blocks: 6 };
    let s = Settings::defaults().expect("defaults");
    let mut m = s.machines[0].clone();
    m.amplitude_scale = ScaleMode::Learned { blocks: 6 };
    let ps2 = s.pipeline(&m).expect("settings");
    assert_eq!(
        ps2.cache.scale,
        cyclomon::monitor::ScaleMode::Learned { blocks: 6 }
    );
    ps.cache = ps2.cache;
    let mut p = MachinePipeline::new(ps).expect("pipeline");
    let mut sim = Simulator::new(&drive, &sim_config(faults, 12)).expect("sim");
    let r = run_scaled(&mut p, &mut sim, onset + 150.0, 0, gain, |_, a| a);
    let onset_ns = T0_NS + (onset * 1e9) as i64;
    assert!(
        r.out
            .alarms
            .iter()
            .all(|t| !t.level.is_raised() || t.block_end_ns > onset_ns),
        "a raised level before the onset"
    );
    let st = p.status();
    assert_eq!(st.calibration_state, Some(CalibrationState::Ready));
    let cal = p
        .monitor()
        .cache()
        .get(&p.monitor().bin().expect("bin"))
        .expect("cal");
    assert!(
        (cal.scale_factor / gain - 1.0).abs() < 0.3,
        "learned scale {} for a gain of {gain}",
        cal.scale_factor
    );
    assert!(
        r.out
            .alarms
            .iter()
            .any(|t| t.level.is_raised() && t.suspects.iter().any(|s| s == "disc_lobe")),
        "the fault is raised on the learned scale"
    );
}

/// A rising pin, lobe or roller alarm carries the part the machine's synchronous
/// averages locate (docs/localisation.md, "In the daemon"): the healthy reference is
/// learned in the bin's first judged blocks, the fault's revolutions are averaged over
/// the recent window, and the alarm names the index the simulator damaged — at the
/// demo's severity 20, SNR 10 dB, constant 4 Hz. The lobe and the roller strike at the
/// same angles on the FCA 25, so their one alarm carries a lobe and a roller index; the
/// damaged family's must be right.
#[test]
fn a_raised_pin_lobe_or_roller_alarm_names_the_damaged_part() {
    let drive = DriveGeometry::fca25g29();
    let onset = 150.0;
    for (kind, position, severity) in [
        (FaultKind::HousingPin, 7, 20.0),
        (FaultKind::DiscLobe, 13, 20.0),
        (FaultKind::OutputRoller, 5, 20.0),
    ] {
        let mut p = MachinePipeline::new(settings()).expect("pipeline");
        let faults = vec![FaultSpec {
            kind,
            discs: 1,
            severity,
            onset_s: onset,
            position,
        }];
        let mut sim = Simulator::new(&drive, &sim_config(faults, 31)).expect("sim");
        let r = run(&mut p, &mut sim, onset + 200.0, 0, |_, a| a);
        let raised = r
            .out
            .alarms
            .iter()
            .find(|t| t.level.is_raised() && t.suspects.iter().any(|s| s == kind.as_str()));
        let Some(t) = raised else {
            panic!("{kind:?} {position} (severity {severity}) never raised");
        };
        for a in &r.out.alarms {
            let parts: Vec<_> = a.locations.iter().map(|l| (&l.family, l.index)).collect();
            eprintln!(
                "  {} {} -> {} {:?} located {parts:?}",
                a.indicator, a.previous_level, a.level, a.suspects
            );
        }
        eprintln!(
            "{kind:?} {position}: alarm {} suspects {:?}, locations {:?}; outcomes {:?}",
            t.indicator,
            t.suspects,
            t.locations,
            p.locations()
        );
        // Each located suspect under its own family's hypothesis; the damaged family's
        // entry names the damaged part.
        for l in &t.locations {
            assert!(t.suspects.contains(&l.family), "{l:?} is not a suspect");
        }
        let Some(loc) = t.locations.iter().find(|l| l.family == kind.as_str()) else {
            panic!(
                "{kind:?} {position}: the alarm does not locate its family: {:?}",
                p.locations()
            );
        };
        assert!(
            loc.candidates.contains(&position) && loc.statistic > loc.limit,
            "{kind:?} {position}: located {loc:?}"
        );
    }
}

/// Issue 11 item 5: a pin fault is named a pin wherever the pin sits. At pins 2 and 60 the
/// strikes fall where the pin comb hardly rises over the crank's own impulse, so the
/// spectra alone named the rotation lines (`eccentric`); at pin 7 the resonance band's
/// envelope rose at the lobe's orders before the pin's (`disc_lobe`). The synchronous
/// average decides (docs/alarms.md, rule 6): every alarm names the pin, first and alone,
/// and locates it.
#[test]
fn a_pin_fault_is_named_the_pin_wherever_it_sits() {
    let drive = DriveGeometry::fca25g29();
    let onset = 150.0;
    for position in [2, 7, 60] {
        let mut p = MachinePipeline::new(settings()).expect("pipeline");
        let faults = vec![FaultSpec {
            kind: FaultKind::HousingPin,
            discs: 1,
            severity: 20.0,
            onset_s: onset,
            position,
        }];
        let mut sim = Simulator::new(&drive, &sim_config(faults, 31)).expect("sim");
        let r = run(&mut p, &mut sim, onset + 200.0, 0, |_, a| a);
        let raised: Vec<_> = r
            .out
            .alarms
            .iter()
            .filter(|a| a.level.is_raised())
            .collect();
        for a in &raised {
            eprintln!(
                "pin {position}: {} {} -> {} {:?} {:?} located {:?}",
                a.indicator,
                a.previous_level,
                a.level,
                a.suspects,
                a.explanation,
                a.locations
                    .iter()
                    .map(|l| (&l.family, l.index))
                    .collect::<Vec<_>>()
            );
        }
        assert!(!raised.is_empty(), "pin {position}: never raised");
        for a in &raised {
            assert_eq!(a.indicator, "housing_pin", "pin {position}: {a:?}");
            assert_eq!(a.suspects, ["housing_pin"], "pin {position}: {a:?}");
        }
        let first = raised[0];
        let loc = first
            .locations
            .iter()
            .find(|l| l.family == "housing_pin")
            .unwrap_or_else(|| panic!("pin {position}: not located: {first:?}"));
        assert!(
            loc.candidates.contains(&position) && loc.statistic > loc.limit,
            "pin {position}: located {loc:?}"
        );
        // The tests behind it: the pin's at least once, and no family more than once per
        // block, nor on any block before the fault (a healthy machine asks nothing).
        let tests = p.localisation_tests();
        eprintln!("pin {position}: tests {tests:?} over {} blocks", p.blocks());
        let after_onset = r.blocks_after(onset);
        for (family, n) in tests {
            assert!(
                n <= after_onset,
                "pin {position}: {family} tested {n} times in {after_onset} blocks after the onset"
            );
        }
        assert!(tests[0].1 >= 1, "pin {position}: {tests:?}");
        // Pins 2 and 60 rise as `eccentric` findings, which ask the pin's test alone: the
        // lobe's and roller's fits (29 times the pin's cost) are not paid. Pin 7's envelope
        // finding at the lobe's orders asks them too.
        if position != 7 {
            assert_eq!(
                (tests[1].1, tests[2].1),
                (0, 0),
                "pin {position}: {tests:?}"
            );
        }
    }
}
