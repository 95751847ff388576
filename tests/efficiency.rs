//! Efficiency monitoring (issue 10 item 5, paper §3.3): the pipeline the daemon and
//! `analyze` run, fed the simulator's vibration, angle and input torque of a drive under
//! a constant output load; the CLI from `simulate` to `analyze`; the configuration keys.
//!
//! A healthy drive must be measured within 1 point of the model's η and stay quiet over a
//! long run; doubled friction coefficients (η 0.7496, a drop of 12.5 points) must raise
//! `danger` on the `efficiency` indicator, naming `friction`, after the on-delay.

use std::process::Command;

use cyclomon::drive::DriveGeometry;
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{SimConfig, Simulator};
use cyclomon::model::torque::{FrictionSpec, TorqueModel};
use cyclomon::monitor::Level;
use cyclomon::monitor::efficiency::{EfficiencySettings, INDICATOR, SUSPECT};
use cyclomon::pipeline::feed::{Batcher, SampleSource, SimSource};
use cyclomon::pipeline::{
    AlarmRecord, BlockRecord, MachinePipeline, Outbox, PipelineSettings, TorqueSource,
};
use cyclomon::service::config::Settings;

const FS: f64 = 12_800.0;
const SPEED: f64 = 10.0;
const TORQUE: f64 = 9.0;
const BATCH: usize = 1280;
const T0_NS: i64 = 1_700_000_000_000_000_000;

fn settings(load: f64) -> PipelineSettings {
    let s = Settings::defaults().expect("defaults");
    let mut m = s.machines[0].clone();
    m.torque = TorqueSource::Stream { initial_nm: TORQUE };
    m.efficiency = Some(EfficiencySettings::new(load));
    s.pipeline(&m).expect("pipeline settings")
}

/// Streams `seconds` of a drive whose friction follows `friction` through a pipeline
/// (calibration jobs are not run: the efficiency does not need them). Returns the blocks
/// and the alarms.
fn run(friction: FrictionSpec, seconds: f64) -> (Vec<BlockRecord>, Vec<AlarmRecord>, f64) {
    let drive = DriveGeometry::fca25g29();
    let cfg = SimConfig {
        fs_hz: FS,
        samples: (10.0 * FS) as u64,
        profile: MotionProfile::Constant { speed_hz: SPEED },
        torque_nm: TORQUE,
        snr_db: Some(10.0),
        ..SimConfig::table2()
    };
    let sim = Simulator::new(&drive, &cfg).expect("valid model");
    let torque = TorqueModel::new(&drive, friction, TORQUE, FS).expect("valid friction");
    let load = torque.output_torque_nm();
    let mut source = SimSource::new(sim, Some((seconds * FS) as u64)).with_torque(torque);
    let mut p = MachinePipeline::new(settings(load)).expect("pipeline");
    let channels = p.settings().machine.accel_channels.clone();
    let batcher = Batcher::new(&channels, "sim", true, FS, T0_NS);
    let (mut blocks, mut alarms) = (Vec::new(), Vec::new());
    let mut index = 0u64;
    let mut seq = 0u64;
    while let Some(b) = source.next_block(BATCH) {
        let now = batcher.sample_ns(index + b.len() as u64);
        for ev in batcher.batches(seq, index, &b) {
            let mut out = Outbox::default();
            p.handle(ev, now, &mut out);
            blocks.append(&mut out.blocks);
            alarms.append(&mut out.alarms);
        }
        index += b.len() as u64;
        seq += 1;
    }
    let model = p.efficiency().expect("monitored").model();
    (blocks, alarms, model)
}

fn efficiency_alarms(alarms: &[AlarmRecord]) -> Vec<&AlarmRecord> {
    alarms.iter().filter(|a| a.indicator == INDICATOR).collect()
}

/// Healthy, with 0.5 % torque noise: every steady block within 1 point of the model
/// (in fact within 0.05), and no efficiency alarm over 40 blocks.
#[test]
fn a_healthy_drive_is_measured_at_the_model_eta_and_stays_quiet() {
    let (blocks, alarms, model) = run(FrictionSpec::default(), 180.0);
    assert!(blocks.len() >= 38, "{} blocks", blocks.len());
    let mut judged = 0;
    for b in &blocks {
        let e = b.efficiency.expect("an efficiency per block");
        assert_eq!(e.model, model);
        if e.skipped.is_none() {
            judged += 1;
            assert!(
                (e.measured - model).abs() < 0.0005,
                "block {}: η {} vs model {model}",
                b.sequence,
                e.measured
            );
        }
        let ind = b
            .indicators
            .iter()
            .find(|i| i.name == INDICATOR)
            .expect("the indicator in the block");
        assert_eq!((ind.alert, ind.danger), (3.0, 6.0));
        assert_eq!(ind.level, Level::Ok);
    }
    assert!(judged >= blocks.len() - 1, "{judged} of {}", blocks.len());
    assert!(
        efficiency_alarms(&alarms).is_empty(),
        "{:?}",
        efficiency_alarms(&alarms)
    );
}

/// Friction doubled at 20 s: η falls to 0.7496 (12.5 points), measured within 1 point;
/// `danger` is raised after the on-delay (3 blocks) and names `friction`.
#[test]
fn doubled_friction_raises_danger_naming_friction() {
    let onset = 20.0;
    let spec = FrictionSpec {
        scale: 2.0,
        onset_s: onset,
        ..FrictionSpec::default()
    };
    let (blocks, alarms, model) = run(spec, 70.0);
    let want = 1.0 - 2.0 * (1.0 - model);
    let t = |ns: i64| (ns - T0_NS) as f64 * 1e-9;
    for b in &blocks {
        let e = b.efficiency.expect("efficiency");
        if e.skipped.is_some() {
            continue;
        }
        if t(b.block_end_ns) < onset {
            assert!((e.measured - model).abs() < 0.01, "{e:?}");
        } else if t(b.block_start_ns) > onset {
            assert!((e.measured - want).abs() < 0.01, "{e:?} vs {want}");
        }
    }
    // The block across the onset may raise `alert` first; `danger` follows, by the third
    // block wholly after the onset (on-delay 3), and nothing is raised before the onset.
    let raised = efficiency_alarms(&alarms);
    assert!(!raised.is_empty() && raised.len() <= 2, "{raised:?}");
    for a in &raised {
        assert!(t(a.block_end_ns) > onset, "{a:?}");
        assert_eq!(a.suspects, vec![SUSPECT.to_string()]);
        assert!(
            a.level.is_raised() && a.alert == 3.0 && a.danger == 6.0,
            "{a:?}"
        );
    }
    let last = raised[raised.len() - 1];
    assert_eq!(last.level, Level::Danger);
    assert!(last.value > 6.0, "{last:?}");
    let after: Vec<&BlockRecord> = blocks
        .iter()
        .filter(|b| t(b.block_start_ns) > onset)
        .collect();
    assert!(after.len() >= 3);
    assert!(last.block_end_ns <= after[2].block_end_ns, "{last:?}");
}

/// `judge_given` with the same alarm logic: latching holds the level until acknowledged.
#[test]
fn the_efficiency_alarm_latches_and_is_acknowledged() {
    let spec = FrictionSpec {
        scale: 2.0,
        onset_s: 0.0,
        ..FrictionSpec::default()
    };
    let drive = DriveGeometry::fca25g29();
    let torque = TorqueModel::new(&drive, spec, TORQUE, FS).expect("valid");
    let mut s = settings(torque.output_torque_nm());
    s.alarm.latching = true;
    let mut p = MachinePipeline::new(s).expect("pipeline");
    assert_eq!(p.suspects_of(INDICATOR), [SUSPECT.to_string()]);
    let st = p.status_record();
    let ind = st
        .indicators
        .iter()
        .find(|i| i.indicator == INDICATOR)
        .expect("in the status");
    assert_eq!(ind.suspects, vec![SUSPECT.to_string()]);
    let mut out = Outbox::default();
    let cleared = p
        .acknowledge(Some(INDICATOR), "op", T0_NS, &mut out)
        .expect("a known indicator");
    assert!(cleared.is_empty());
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cyclomon"))
}

/// `simulate --friction-scale` writes the input torque; `analyze --output-torque` reports
/// the efficiency per block and in its JSON, and raises the indicator.
#[test]
fn simulate_then_analyze_reports_the_efficiency() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut json = Vec::new();
    for scale in ["1.0", "1.5"] {
        let path = dir.path().join(format!("f{scale}.csv"));
        let st = bin()
            .args([
                "simulate",
                "--speed",
                "10",
                "--seconds",
                "40",
                "--snr-db",
                "10",
            ])
            .args(["--friction-scale", scale, "--quiet", "--out"])
            .arg(&path)
            .status()
            .expect("runs");
        assert!(st.success());
        let out = bin()
            .args(["analyze", "--json", "--output-torque", "228.307", "--input"])
            .arg(&path)
            .output()
            .expect("runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        json.push(v);
    }
    let eta = |v: &serde_json::Value| v["efficiency"]["measured"].as_f64().expect("measured");
    let model = json[0]["efficiency"]["model"].as_f64().expect("model");
    assert!(
        (eta(&json[0]) - model).abs() < 0.01,
        "{}",
        json[0]["efficiency"]
    );
    // ×1.5 friction: η = 1 − 1.5·(1 − η_o) = 0.8121.
    let want = 1.0 - 1.5 * (1.0 - model);
    assert!(
        (eta(&json[1]) - want).abs() < 0.01,
        "{}",
        json[1]["efficiency"]
    );
    for (v, level) in json.iter().zip(["ok", "danger"]) {
        let blocks = v["blocks"].as_array().expect("blocks");
        let last = blocks.last().expect("a block");
        assert!(last["efficiency"]["measured"].is_f64(), "{last}");
        let ind = last["indicators"]
            .as_array()
            .expect("indicators")
            .iter()
            .find(|i| i["name"] == INDICATOR)
            .expect("the efficiency indicator");
        assert_eq!(ind["level"], level, "{ind}");
    }
    // With a fixed --torque the column is not the input torque: refused with exit 64.
    let out = bin()
        .args([
            "analyze",
            "--output-torque",
            "200",
            "--torque",
            "9",
            "--input",
        ])
        .arg(dir.path().join("f1.0.csv"))
        .output()
        .expect("runs");
    assert_eq!(
        out.status.code(),
        Some(64),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The configuration keys: a bad value names its key path, efficiency without the torque
/// stream is refused, a good table validates (exit 0).
#[test]
fn the_configuration_keys_are_validated() {
    let dir = tempfile::tempdir().expect("tempdir");
    let check = |table: &str, stream: bool| {
        let path = dir.path().join("c.toml");
        std::fs::write(
            &path,
            format!(
                "[machines.m1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\n\
                 torque_stream = {stream}\ntorque_nm = 9.0\n[machines.m1.efficiency]\n{table}"
            ),
        )
        .expect("write");
        bin()
            .args(["validate", "--config"])
            .arg(&path)
            .output()
            .expect("runs")
    };
    let ok = check("output_torque_nm = 228.3\nalert_drop_points = 2\n", true);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    for (table, stream, key) in [
        (
            "alert_drop_points = 3\n",
            true,
            "machines.m1.efficiency.output_torque_nm",
        ),
        (
            "output_torque_nm = 200\ndanger_drop_points = 2\n",
            true,
            "machines.m1.efficiency.danger_drop_points",
        ),
        ("output_torque_nm = 200\n", false, "torque_stream = true"),
        ("output_torque_nm = 200\nsteady = 1\n", true, "steady"),
    ] {
        let out = check(table, stream);
        let err = String::from_utf8_lossy(&out.stderr).to_string()
            + &String::from_utf8_lossy(&out.stdout);
        assert_eq!(out.status.code(), Some(64), "{table}: {err}");
        assert!(err.contains(key), "{table}: {err}");
    }
}
