//! A daemon machine without an encoder (`angle_source = "tacholess"`, issue 14 item 2):
//! the same [`MachinePipeline`] the daemon runs, fed only accelerometer batches of the
//! simulator, against an encoder-fed pipeline on the very same signal. No network.
//!
//! * blocks come out, with a speed within 0.1 % of the truth and an order spectrum at
//!   the rotation and mesh orders within 1 dB of the encoder-fed pipeline's;
//! * a housing-pin fault that the encoder-fed pipeline raises is raised with the same
//!   first suspect;
//! * a signal without the reference line makes the machine `not_ok`/`speed_lost`, with
//!   the failures counted, and it gives blocks again within a bound after the line
//!   comes back;
//! * the configuration's tacholess keys are checked, with messages that name the key.

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::FaultKind;
use cyclomon::dsp::tacholess::TacholessSettings;
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{FaultSpec, SimConfig, Simulator};
use cyclomon::monitor::Level;
use cyclomon::monitor::quality::NotOkReason;
use cyclomon::pipeline::{
    AlarmRecord, AngleSource, BlockRecord, MachinePipeline, Outbox, PipelineSettings, SensorEvent,
};
use cyclomon::service::config::Settings;
use cyclomon::service::proto::{AngleBatch, Quantity, SampleBatch};

const FS: f64 = 20_000.0;
const SPEED: f64 = 4.0;
const BATCH: usize = 2000;
const T0_NS: i64 = 1_700_000_000_000_000_000;

fn settings(angle: Option<AngleSource>) -> PipelineSettings {
    let s = Settings::defaults().expect("defaults");
    let mut m = s.machines[0].clone();
    if let Some(a) = angle {
        m.angle_source = a;
    }
    s.pipeline(&m).expect("pipeline settings")
}

/// A hint 5 % off the truth, the drive's mesh order (its housing pins).
fn tacholess() -> AngleSource {
    let pins = f64::from(DriveGeometry::fca25g29().pins);
    AngleSource::Tacholess(TacholessSettings::new(1.05 * SPEED, pins))
}

fn sim(faults: Vec<FaultSpec>, snr_db: f64, seed: u64) -> Simulator {
    let cfg = SimConfig {
        fs_hz: FS,
        samples: (10.0 * FS) as u64,
        profile: MotionProfile::Constant { speed_hz: SPEED },
        torque_nm: 20.0,
        faults,
        snr_db: Some(snr_db),
        seed,
        ..SimConfig::table2()
    };
    Simulator::new(&DriveGeometry::fca25g29(), &cfg).expect("sim")
}

#[derive(Default)]
struct Run {
    blocks: Vec<BlockRecord>,
    alarms: Vec<AlarmRecord>,
    notes: Vec<String>,
}

/// Streams `seconds` of `sim` (from batch `first_batch`) into `encoder` (accelerometer and
/// angle) and `tless` (accelerometer only), calibrating inline; `gain(t)` scales the
/// accelerometer (0: the line gone), `noise` replaces the signal by white noise.
fn run(
    encoder: Option<&mut MachinePipeline>,
    tless: &mut MachinePipeline,
    sim: &mut Simulator,
    seconds: f64,
    first_batch: u64,
    mut noise: impl FnMut(f64) -> bool,
) -> (Run, Run) {
    let mut encoder = encoder;
    let (mut re, mut rt) = (Run::default(), Run::default());
    let mut x = vec![0.0; BATCH];
    let mut a = vec![0.0; BATCH];
    let mut rng = 0x9e37_79b9_7f4a_7c15u64;
    for k in 0..(seconds * FS / BATCH as f64).ceil() as u64 {
        let seq = first_batch + k;
        let index = seq * BATCH as u64;
        let t_ns = T0_NS + (index as f64 * 1e9 / FS).round() as i64;
        let now = t_ns + (BATCH as f64 * 1e9 / FS) as i64;
        sim.next_batch(BATCH, &mut x, &mut a);
        if noise(index as f64 / FS) {
            for v in &mut x {
                rng = rng
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                *v = ((rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2.0;
            }
        }
        let accel = || SensorEvent::Accel {
            channel: 0,
            batch: SampleBatch {
                sensor_id: "sim-accel-a1".into(),
                sequence: seq,
                first_sample_ns: t_ns,
                sample_rate_hz: FS,
                quantity: Quantity::AccelerationMS2 as i32,
                values: x.iter().map(|&v| v as f32).collect(),
            }
            .into(),
        };
        let step = |p: &mut MachinePipeline, evs: Vec<SensorEvent>, r: &mut Run| {
            let mut out = Outbox::default();
            for ev in evs {
                p.handle(ev, now, &mut out);
            }
            p.tick(now, &mut out);
            for (job, src) in out.jobs.drain(..) {
                p.complete(job.run(src.as_ref())).expect("calibration");
            }
            r.blocks.append(&mut out.blocks);
            r.alarms.append(&mut out.alarms);
            r.notes.append(&mut out.notes);
        };
        if let Some(p) = encoder.as_deref_mut() {
            let angle = SensorEvent::Angle(
                AngleBatch {
                    sensor_id: "sim-encoder".into(),
                    sequence: seq,
                    first_sample_ns: t_ns,
                    sample_rate_hz: FS,
                    angle_rad: a.clone(),
                }
                .into(),
            );
            step(p, vec![accel(), angle], &mut re);
        }
        step(tless, vec![accel()], &mut rt);
    }
    (re, rt)
}

/// RMS over ± 0.25 orders around `order` in a block's averaged spectrum: the line with
/// its close sidebands. (The tacholess angle follows the mesh line's own phase, so the
/// mesh line's peak bin stands about 1.5 dB higher than with the encoder: its phase
/// modulation goes into the line instead of its sidebands; the band holds both.)
fn band(b: &BlockRecord, order: f64) -> f64 {
    let s = &b.spectra[0].1;
    let k = (order / b.order_resolution).round() as usize;
    let w = (0.25 / b.order_resolution).round() as usize;
    s[k.saturating_sub(w)..=k + w]
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt()
}

/// The first raised component alarm's first suspect.
fn first_suspect(alarms: &[AlarmRecord]) -> Option<String> {
    alarms
        .iter()
        .find(|a| a.level.is_raised() && !a.suspects.is_empty())
        .map(|a| a.suspects[0].clone())
}

#[test]
fn accelerometer_only_blocks_match_the_encoder_fed_pipeline() {
    let mut enc = MachinePipeline::new(settings(None)).expect("pipeline");
    let mut tl = MachinePipeline::new(settings(Some(tacholess()))).expect("pipeline");
    let mut s = sim(vec![], 15.0, 3);
    let (re, rt) = run(Some(&mut enc), &mut tl, &mut s, 70.0, 0, |_| false);
    assert!(re.blocks.len() >= 4, "encoder blocks: {}", re.blocks.len());
    assert!(
        rt.blocks.len() >= 3,
        "tacholess blocks: {}",
        rt.blocks.len()
    );
    for b in &rt.blocks {
        let err = (b.speed_hz - SPEED).abs() / SPEED;
        assert!(err < 1e-3, "block {}: speed {} Hz", b.sequence, b.speed_hz);
    }
    // The last tacholess block against the encoder block ending nearest to it.
    let t = rt.blocks.last().expect("block");
    let e = re
        .blocks
        .iter()
        .min_by_key(|e| (e.block_end_ns - t.block_end_ns).abs())
        .expect("block");
    let pins = f64::from(DriveGeometry::fca25g29().pins);
    for order in [1.0, pins] {
        let db = 20.0 * (band(t, order) / band(e, order)).log10();
        assert!(db.abs() < 1.0, "order {order}: tacholess {db:+.2} dB");
    }
    let st = tl.tacholess_status().expect("tacholess status");
    assert!(st.locked && st.failures == 0, "{st:?}");
    // One window's mean (6.5 s): coarser than a block's.
    assert!((st.speed_hz - SPEED).abs() < 2e-2 * SPEED, "{st:?}");
    assert!(st.overlap_misfit_rad < 0.2, "{st:?}");
    assert!(st.speed_sd_hz > 0.0 && st.angle_sd_rad > 0.0);
    assert!(enc.tacholess_status().is_none());
    assert_eq!(tl.status_record().level, Level::Ok);
    assert_eq!(tl.backlog_dropped(), 0);
}

#[test]
fn a_housing_pin_fault_raises_the_same_first_suspect_without_an_encoder() {
    let fault = FaultSpec {
        kind: FaultKind::HousingPin,
        discs: 1,
        severity: 10.0,
        onset_s: 30.0,
        position: 1,
    };
    let mut enc = MachinePipeline::new(settings(None)).expect("pipeline");
    let mut tl = MachinePipeline::new(settings(Some(tacholess()))).expect("pipeline");
    // At 20 dB: a fault this strong is broadband enough to bury the mesh line at 15 dB.
    let mut s = sim(vec![fault], 20.0, 8);
    let (re, rt) = run(Some(&mut enc), &mut tl, &mut s, 120.0, 0, |_| false);
    let raised = |r: &Run| {
        r.alarms
            .iter()
            .filter(|a| a.level.is_raised())
            .map(|a| (a.indicator.clone(), a.suspects.clone()))
            .collect::<Vec<_>>()
    };
    let first = first_suspect(&re.alarms);
    assert_eq!(
        first.as_deref(),
        Some("housing_pin"),
        "encoder-fed: {:?}",
        raised(&re)
    );
    assert_eq!(
        first_suspect(&rt.alarms),
        first,
        "tacholess: {:?}",
        raised(&rt)
    );
    // Nothing before the onset in either.
    let onset_ns = T0_NS + 30_000_000_000;
    for r in [&re, &rt] {
        assert!(
            r.alarms
                .iter()
                .filter(|a| a.level.is_raised())
                .all(|a| a.block_end_ns > onset_ns),
            "{:?}",
            raised(r)
        );
    }
}

/// The bound on the time from the reference line's return to the end of the first block
/// made of it [s]: two block lengths at 4 Hz (21.75 s each).
const RELOCK_BOUND_S: f64 = 45.0;

#[test]
fn a_lost_reference_line_is_speed_lost_and_the_machine_goes_on_when_it_returns() {
    let mut tl = MachinePipeline::new(settings(Some(tacholess()))).expect("pipeline");
    let mut s = sim(vec![], 15.0, 4);
    // 40 s of the drive, 40 s of white noise, 70 s of the drive again.
    let (_, r1) = run(None, &mut tl, &mut s, 40.0, 0, |_| false);
    let b1 = r1.blocks.len();
    assert!(b1 >= 1, "no block before the loss");
    let n1 = (40.0 * FS / BATCH as f64) as u64;
    let n2 = (40.0 * FS / BATCH as f64) as u64;
    let (_, r2) = run(None, &mut tl, &mut s, 40.0, n1, |_| true);
    let st = tl.tacholess_status().expect("status").clone();
    assert!(!st.locked && st.failures >= 1, "{st:?}");
    assert!(!st.last_error.is_empty());
    assert!(
        r2.notes.iter().any(|n| n.contains("tacholess: no angle")),
        "{:?}",
        r2.notes
    );
    let rec = tl.status_record();
    assert_eq!(
        (rec.level, rec.reason),
        (Level::NotOk, Some(NotOkReason::SpeedLost))
    );
    let (_, r3) = run(None, &mut tl, &mut s, 90.0, n1 + n2, |_| false);
    // Blocks come back: the first block made of the returned line ends (in the data's
    // time) within RELOCK_BOUND_S of the return. A block needs 87 revolutions (21.75 s
    // at 4 Hz) of continuous angle, so one block length is the least possible (it is
    // emitted up to two estimator windows later, once the window after the return is
    // confirmed); at this line SNR (≈ 5 dB in the estimator's pass band) a window can
    // still fail and start the angle again, which costs another block length
    // (docs/order-analysis.md, "After the line was lost"). Measured: 22.1 s.
    let back_ns = T0_NS + 80_000_000_000;
    let first = r3
        .blocks
        .iter()
        .find(|b| b.block_start_ns >= back_ns)
        .unwrap_or_else(|| {
            panic!(
                "no block within 90 s of the line's return: {:?}",
                tl.tacholess_status()
            )
        });
    let after_s = (first.block_end_ns - back_ns) as f64 * 1e-9;
    eprintln!("the first block after the return ends {after_s:.1} s after it");
    assert!(after_s < RELOCK_BOUND_S, "{after_s:.1} s");
    assert!(tl.tacholess_status().expect("status").locked);
    assert!(
        r3.notes
            .iter()
            .any(|n| n.contains("reference line is back")),
        "{:?}",
        r3.notes
    );
    for b in &r3.blocks {
        assert!((b.speed_hz - SPEED).abs() < 1e-3 * SPEED, "{}", b.speed_hz);
    }
}

fn load(text: &str) -> Result<Settings, String> {
    cyclomon::service::config::load_from_str(
        text,
        std::path::Path::new("tacholess.toml"),
        &std::collections::HashMap::new(),
    )
    .map_err(|e| e.to_string())
}

#[test]
fn the_tacholess_keys_are_checked_with_messages_that_name_them() {
    let ok = load(
        "[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 20.0\nangle_source = \"tacholess\"\n\
         [machines.drive1.tacholess]\nspeed_hint_hz = 4.0\n",
    )
    .expect("valid");
    let pins = f64::from(DriveGeometry::fca25g29().pins);
    assert_eq!(
        ok.machines[0].angle_source,
        AngleSource::Tacholess(TacholessSettings::new(4.0, pins))
    );
    let bad = load(
        "[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 20.0\nangle_source = \"tacholess\"\n\
         [machines.drive1.tacholess]\nspeed_hint_hz = 0.0\nref_order = -3.0\n\
         speed_tolerance = 0.95\n",
    )
    .expect_err("invalid");
    for key in [
        "machines.drive1.tacholess.speed_hint_hz",
        "machines.drive1.tacholess.ref_order",
        "machines.drive1.tacholess.speed_tolerance",
    ] {
        assert!(bad.contains(key), "no error for {key}:\n{bad}");
    }
    let missing = load("[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 20.0\nangle_source = \"tacholess\"\n").expect_err("invalid");
    assert!(
        missing.contains("machines.drive1.tacholess") && missing.contains("speed_hint_hz"),
        "{missing}"
    );
    let both = load(
        "[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 20.0\nangle_source = \"encoder\"\n\
         [machines.drive1.tacholess]\nspeed_hint_hz = 4.0\n",
    )
    .expect_err("invalid");
    assert!(
        both.contains("machines.drive1.tacholess") && both.contains("one source"),
        "{both}"
    );
    let outside = load(
        "[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 20.0\nangle_source = \"tacholess\"\nspeed_max_hz = 10.0\n\
         [machines.drive1.tacholess]\nspeed_hint_hz = 20.0\n",
    )
    .expect_err("invalid");
    assert!(
        outside.contains("outside the monitored window"),
        "{outside}"
    );
}

/// `[machines.ID.tacholess] channel`: which of the machine's accelerometer channels the
/// estimator tracks (default the first); an unknown name is an error that names the key
/// and lists the channels.
#[test]
fn the_tacholess_channel_is_one_of_the_machines_accel_channels() {
    let machine = |extra: &str| {
        format!(
            "[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\", \"a2\"]\n\
             torque_nm = 20.0\nangle_source = \"tacholess\"\n[machines.drive1.tacholess]\n\
             speed_hint_hz = 4.0\n{extra}"
        )
    };
    let first = load(&machine("")).expect("valid");
    assert_eq!(first.machines[0].tacholess_channel, 0);
    let second = load(&machine("channel = \"a2\"\n")).expect("valid");
    assert_eq!(second.machines[0].tacholess_channel, 1);
    let bad = load(&machine("channel = \"a3\"\n")).expect_err("invalid");
    assert!(
        bad.contains("machines.drive1.tacholess.channel")
            && bad.contains("\"a3\"")
            && bad.contains("\"a1\", \"a2\""),
        "{bad}"
    );
}

/// A machine whose line is on its second channel (the first carries noise only) locks on
/// `channel = "a2"` and gives blocks for both channels at the truth; the status names the
/// channel.
#[test]
fn the_estimate_follows_the_configured_channel() {
    let text = "[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\", \"a2\"]\n\
                torque_nm = 20.0\nangle_source = \"tacholess\"\n[machines.drive1.tacholess]\n\
                speed_hint_hz = 4.2\nchannel = \"a2\"\n";
    let s = load(text).expect("valid");
    let mut p =
        MachinePipeline::new(s.pipeline(&s.machines[0]).expect("pipeline")).expect("pipeline");
    let mut sim = sim(vec![], 15.0, 5);
    let mut x = vec![0.0; BATCH];
    let mut a = vec![0.0; BATCH];
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut blocks = Vec::new();
    for seq in 0..(45.0 * FS / BATCH as f64) as u64 {
        let index = seq * BATCH as u64;
        let t_ns = T0_NS + (index as f64 * 1e9 / FS).round() as i64;
        let now = t_ns + (BATCH as f64 * 1e9 / FS) as i64;
        sim.next_batch(BATCH, &mut x, &mut a);
        let noise: Vec<f32> = (0..BATCH)
            .map(|_| {
                rng = rng
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                ((rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5) as f32
            })
            .collect();
        let mut out = Outbox::default();
        for (channel, (id, values)) in
            [("a1", noise), ("a2", x.iter().map(|&v| v as f32).collect())]
                .into_iter()
                .enumerate()
        {
            let batch = SampleBatch {
                sensor_id: format!("sim-accel-{id}"),
                sequence: seq,
                first_sample_ns: t_ns,
                sample_rate_hz: FS,
                quantity: Quantity::AccelerationMS2 as i32,
                values,
            };
            p.handle(
                SensorEvent::Accel {
                    channel,
                    batch: batch.into(),
                },
                now,
                &mut out,
            );
        }
        p.tick(now, &mut out);
        for (job, src) in out.jobs.drain(..) {
            p.complete(job.run(src.as_ref())).expect("calibration");
        }
        blocks.append(&mut out.blocks);
    }
    let st = p.tacholess_status().expect("status");
    assert!(st.locked && st.failures == 0, "{st:?}");
    assert!(!blocks.is_empty(), "no block");
    for b in &blocks {
        assert!((b.speed_hz - SPEED).abs() < 1e-3 * SPEED, "{}", b.speed_hz);
        assert_eq!(b.spectra.len(), 2, "both channels analysed");
    }
    let rec = p.status_record();
    assert_eq!(rec.tacholess.expect("tacholess").channel, "a2");
}

/// `cyclomon validate` names a tacholess machine as such, and refuses a bad hint with
/// exit 64 and the key.
#[test]
fn validate_says_tacholess_and_refuses_a_bad_hint_with_64() {
    let dir = std::env::temp_dir().join(format!("cyclomon-tl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let machine = "[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\n\
                   torque_nm = 20.0\nangle_source = \"tacholess\"\n[machines.drive1.tacholess]\n";
    let run = |hint: &str| {
        let name: String = hint
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect();
        let p = dir.join(format!("c{name}.toml"));
        std::fs::write(&p, format!("{machine}speed_hint_hz = {hint}\n")).expect("write");
        std::process::Command::new(env!("CARGO_BIN_EXE_cyclomon"))
            .args(["validate", "--config"])
            .arg(&p)
            .output()
            .expect("run")
    };
    let ok = run("4.0");
    assert_eq!(ok.status.code(), Some(0));
    let text = String::from_utf8_lossy(&ok.stdout);
    assert!(
        text.contains("tacholess: order 60 near 4 Hz ± 20 % on a1"),
        "{text}"
    );
    let bad = run("-1.0");
    assert_eq!(bad.status.code(), Some(64));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("machines.drive1.tacholess.speed_hint_hz"),
        "{err}"
    );
    let unknown = run("4.0\nchannel = \"b7\"");
    assert_eq!(unknown.status.code(), Some(64));
    let err = String::from_utf8_lossy(&unknown.stderr);
    assert!(
        err.contains("machines.drive1.tacholess.channel") && err.contains("\"a1\""),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
