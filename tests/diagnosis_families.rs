//! The demo tells the truth (issue 11 item 5), through the daemon's own pipeline with no
//! network: the simulator exactly as `cyclomon demo` configures it (the embedded default
//! machine, an FCA 25 at 4 Hz and 20 N·m, 25.6 kHz, SNR 20 dB, severity 20 from 120 s,
//! 300 s) fed to a [`MachinePipeline`] as the daemon's subscribers would.
//!
//! * a housing-pin fault raises component alarms naming `housing_pin` alone (not the
//!   eccentric, whose rotation lines it also raises, nor the mesh);
//! * a disc-lobe and an output-roller fault strike at the same angles on this drive
//!   (30/29 per input revolution): their alarms name both, with that reason, and
//!   nothing else;
//! * a healthy drive raises nothing;
//! * no two alarms of one block carry the same information, and the per-order
//!   indicators raise no alarm of their own (they stay in the blocks and the status).

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::FaultKind;
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{FaultSpec, SimConfig, Simulator};
use cyclomon::monitor::Level;
use cyclomon::pipeline::{AlarmRecord, MachinePipeline, Outbox, PipelineSettings, SensorEvent};
use cyclomon::service::config::Settings;
use cyclomon::service::proto::{AngleBatch, Quantity, SampleBatch};

const FS: f64 = 25_600.0;
const BATCH: usize = 2560;
const T0_NS: i64 = 1_700_000_000_000_000_000;
const COMPONENTS: [&str; 5] = [
    "housing_pin",
    "disc_lobe",
    "output_roller",
    "eccentric",
    "mesh",
];

fn settings() -> PipelineSettings {
    let s = Settings::defaults().expect("defaults");
    let m = s.machines[0].clone();
    s.pipeline(&m).expect("pipeline settings")
}

/// The demo's simulator (src/cli/demo.rs) with `fault` from 120 s.
fn demo_sim(fault: Option<FaultKind>, seed: u64) -> Simulator {
    let s = Settings::defaults().expect("defaults");
    let torque = s.machines[0].torque.initial_nm();
    let cfg = SimConfig {
        fs_hz: FS,
        samples: (20.0 * FS) as u64,
        profile: MotionProfile::Constant { speed_hz: 4.0 },
        torque_nm: torque,
        faults: fault
            .map(|kind| FaultSpec {
                kind,
                discs: 1,
                severity: 20.0,
                onset_s: 120.0,
                position: 1,
            })
            .into_iter()
            .collect(),
        snr_db: Some(20.0),
        seed,
        ..SimConfig::table2()
    };
    Simulator::new(&DriveGeometry::fca25g29(), &cfg).expect("sim")
}

/// Streams `seconds` into the pipeline; calibration jobs run inline. Returns every
/// alarm and block.
fn run(p: &mut MachinePipeline, sim: &mut Simulator, seconds: f64) -> Outbox {
    let mut all = Outbox::default();
    let mut x = vec![0.0; BATCH];
    let mut a = vec![0.0; BATCH];
    for seq in 0..(seconds * FS / BATCH as f64).ceil() as u64 {
        let index = seq * BATCH as u64;
        let t_ns = T0_NS + (index as f64 * 1e9 / FS).round() as i64;
        let now = t_ns + (BATCH as f64 * 1e9 / FS) as i64;
        sim.next_batch(BATCH, &mut x, &mut a);
        let mut out = Outbox::default();
        let accel = SampleBatch {
            sensor_id: "sim-accel-a1".into(),
            sequence: seq,
            first_sample_ns: t_ns,
            sample_rate_hz: FS,
            quantity: Quantity::AccelerationMS2 as i32,
            values: x.iter().map(|&v| v as f32).collect(),
        };
        p.handle(
            SensorEvent::Accel {
                channel: 0,
                batch: accel.into(),
            },
            now,
            &mut out,
        );
        let angle = AngleBatch {
            sensor_id: "sim-encoder".into(),
            sequence: seq,
            first_sample_ns: t_ns,
            sample_rate_hz: FS,
            angle_rad: a.clone(),
        };
        p.handle(SensorEvent::Angle(angle.into()), now, &mut out);
        p.tick(now, &mut out);
        for (job, src) in out.jobs.drain(..) {
            p.complete(job.run(src.as_ref())).expect("calibration");
        }
        all.alarms.append(&mut out.alarms);
        all.blocks.append(&mut out.blocks);
    }
    all
}

fn raised(out: &Outbox) -> Vec<&AlarmRecord> {
    out.alarms.iter().filter(|a| a.level.is_raised()).collect()
}

/// Only component alarms, each with its evidence, and never two of one block alike.
fn check_alarm_stream(out: &Outbox) {
    for a in &out.alarms {
        assert!(
            COMPONENTS.contains(&a.indicator.as_str()) || a.indicator == "machine",
            "an alarm on indicator {}: per-order and family indicators raise none",
            a.indicator
        );
        if a.level.is_raised() {
            assert!(!a.evidence.is_empty(), "{a:#?}");
            assert!(a.score.is_finite() && a.score > 0.0, "{a:#?}");
            assert_eq!(a.suspects.first(), Some(&a.indicator));
        }
    }
    for (i, a) in out.alarms.iter().enumerate() {
        for b in &out.alarms[i + 1..] {
            assert!(
                !(a.block_end_ns == b.block_end_ns
                    && a.level == b.level
                    && a.suspects == b.suspects),
                "two alarms of one block alike: {a:#?} {b:#?}"
            );
        }
    }
}

#[test]
fn a_housing_pin_fault_is_named_alone() {
    let mut p = MachinePipeline::new(settings()).expect("pipeline");
    let out = run(&mut p, &mut demo_sim(Some(FaultKind::HousingPin), 1), 300.0);
    check_alarm_stream(&out);
    let r = raised(&out);
    assert!(!r.is_empty(), "nothing raised");
    for a in &r {
        assert_eq!(a.indicator, "housing_pin", "{a:#?}");
        assert_eq!(a.suspects, ["housing_pin"], "{a:#?}");
        assert!(a.explanation.is_empty());
    }
    let onset = T0_NS + 120_000_000_000;
    assert!(
        r.iter().all(|a| a.block_end_ns > onset),
        "raised before the onset"
    );
    // The eccentric's rotation lines rose too: they show in the blocks and the status,
    // explained by the pin fault, and raise no alarm of their own.
    let st = p.status_record();
    assert_eq!(st.findings.len(), 1);
    assert_eq!(st.findings[0].component, "housing_pin");
    let last = out.blocks.last().expect("blocks");
    let rot = last
        .indicators
        .iter()
        .find(|i| i.name == "rotation_1")
        .expect("rotation_1");
    assert!(rot.value > rot.alert, "the rotation line rose: {rot:?}");
    // R = 87 resolves every family; the default window (0.5–50 Hz) is wider than the
    // envelope's (0.70–14 Hz for 140 Hz), which the status says.
    assert!(
        !st.warnings.iter().any(|w| w.contains("not resolved")),
        "{:?}",
        st.warnings
    );
    assert!(
        st.warnings
            .iter()
            .any(|w| w.contains("envelope indicators are judged only between 0.70 and 14.00 Hz")),
        "{:?}",
        st.warnings
    );
}

#[test]
fn lobe_and_roller_faults_name_both_with_the_reason_and_nothing_else() {
    for kind in [FaultKind::DiscLobe, FaultKind::OutputRoller] {
        let mut p = MachinePipeline::new(settings()).expect("pipeline");
        let out = run(&mut p, &mut demo_sim(Some(kind), 1), 300.0);
        check_alarm_stream(&out);
        let r = raised(&out);
        assert!(!r.is_empty(), "{kind:?}: nothing raised");
        for a in &r {
            assert_eq!(
                a.suspects,
                ["disc_lobe", "output_roller"],
                "{kind:?}: {a:#?}"
            );
            assert!(
                a.explanation.contains("same angles"),
                "{kind:?}: {}",
                a.explanation
            );
        }
    }
}

#[test]
fn a_healthy_drive_raises_nothing() {
    let mut p = MachinePipeline::new(settings()).expect("pipeline");
    let out = run(&mut p, &mut demo_sim(None, 7), 900.0);
    // 900 s at 4 Hz: 3600 revolutions, blocks of 87 with half overlap.
    assert!(out.blocks.len() >= 75, "blocks: {}", out.blocks.len());
    let r = raised(&out);
    assert!(r.is_empty(), "healthy drive raised {r:#?}");
    // Every family indicator judged, under its alert limit.
    let last = out.blocks.last().expect("a block");
    for i in last
        .indicators
        .iter()
        .filter(|i| i.name.starts_with("comb_") || i.name.starts_with("env_"))
    {
        assert!(
            i.alert.is_finite() && i.value < i.alert && i.level == Level::Ok,
            "{i:?}"
        );
    }
}

#[test]
fn blocks_too_short_for_the_lobe_order_are_reported() {
    let mut s = Settings::defaults().expect("defaults");
    s.analysis.revs_per_block = 29;
    let m = s.machines[0].clone();
    let ps = s.pipeline(&m).expect("settings");
    let p = MachinePipeline::new(ps).expect("pipeline");
    let w = p.status_record().warnings;
    assert!(
        w.iter()
            .any(|w| w.contains("housing_pin") && w.contains("disc_lobe") && w.contains("87")),
        "{w:?}"
    );
}

/// The figure of docs/alarms.md: each family indicator's rise over its healthy level
/// for the demo's faults (severity 20, SNR 20 dB, the last block of 300 s).
/// `cargo test --release --test diagnosis_families -- --ignored figure`
#[test]
#[ignore = "writes docs/img/family-evidence.png"]
fn figure() {
    use cyclomon::io::plot::{Chart, Marker, SeriesStyle, write_chart};
    let last_values = |fault: Option<FaultKind>| {
        let mut p = MachinePipeline::new(settings()).expect("pipeline");
        let out = run(&mut p, &mut demo_sim(fault, 1), 300.0);
        out.blocks
            .last()
            .expect("blocks")
            .indicators
            .iter()
            .filter(|i| {
                i.name.starts_with("comb_") || i.name.starts_with("env_") || i.name == "rotation_1"
            })
            .map(|i| (i.name.clone(), i.value))
            .collect::<Vec<_>>()
    };
    let healthy = last_values(None);
    let x: Vec<f64> = (0..healthy.len()).map(|i| i as f64).collect();
    let mut chart = Chart::new(
        "FCA 25 at 4 Hz, SNR 20 dB: rise of each indicator over the healthy drive",
        "indicator",
        "rise over healthy [dB]",
    );
    for fault in [
        FaultKind::HousingPin,
        FaultKind::DiscLobe,
        FaultKind::OutputRoller,
    ] {
        let v = last_values(Some(fault));
        let y: Vec<f64> = v
            .iter()
            .zip(&healthy)
            .map(|((_, f), (_, h))| 20.0 * (f / h).log10())
            .collect();
        eprintln!(
            "{fault:?}: {:?}",
            v.iter().map(|x| &x.0).zip(&y).collect::<Vec<_>>()
        );
        chart = chart.series(
            format!("{} fault, severity 20", fault.as_str()),
            x.clone(),
            y,
            SeriesStyle::LinePoints,
        );
    }
    chart.markers = healthy
        .iter()
        .enumerate()
        .map(|(i, (n, _))| Marker {
            x: i as f64,
            label: n.clone(),
        })
        .collect();
    chart.x_range = Some((-0.5, healthy.len() as f64 - 0.5));
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/img/family-evidence.png");
    write_chart(&path, &chart).expect("figure");
}
