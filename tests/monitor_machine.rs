//! One machine end to end without the network: calibration jobs off the block
//! path, pending → ready, learned scale, a fault raised with its suspects.

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::{CharacteristicOrder, OrderOptions};
use cyclomon::monitor::{
    AlarmConfig, BaselineSource, BlockInput, CacheConfig, CalibrationError, CalibrationOutcome,
    CalibrationState, Level, MachineMonitor, OperatingPoint, QualityVerdict, ScaleMode, Transition,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::sync::Arc;
use std::sync::mpsc;

fn orders() -> Vec<CharacteristicOrder> {
    DriveGeometry::fca25g29().characteristic_orders(&OrderOptions::default())
}

/// A toy model: mesh lines grow with speed², the rest are small and flat.
struct Model;

impl Model {
    fn healthy(name: &str, p: &OperatingPoint) -> f64 {
        let s = p.speed_hz.abs();
        if name.starts_with("mesh") {
            0.02 * s * s
        } else {
            0.01
        }
    }
}

impl BaselineSource for Model {
    fn baseline(&self, p: &OperatingPoint) -> Result<Vec<(String, f64)>, CalibrationError> {
        Ok(orders()
            .iter()
            .map(|o| (o.name.clone(), Self::healthy(&o.name, p)))
            .collect())
    }
}

struct Drive {
    m: MachineMonitor,
    k: i64,
    rng: ChaCha8Rng,
    transitions: Vec<Transition>,
}

impl Drive {
    fn new(scale: ScaleMode) -> Self {
        let o = orders();
        let mut cache = CacheConfig::new("fca25g29", vec![]);
        cache.scale = scale;
        Self {
            m: MachineMonitor::new("m1", &o, AlarmConfig::default(), cache).unwrap(),
            k: 0,
            rng: ChaCha8Rng::seed_from_u64(5),
            transitions: Vec::new(),
        }
    }

    /// A block at `p` whose values are `gain ×` the healthy model with 0.5 dB scatter,
    /// `fault_gain` on `disc_lobe`.
    fn block(
        &mut self,
        p: OperatingPoint,
        gain: f64,
        fault_gain: f64,
    ) -> Option<cyclomon::monitor::CalibrationJob> {
        self.k += 1;
        let n = Normal::new(0.0, 0.5).unwrap();
        let values: Vec<f64> = orders()
            .iter()
            .map(|o| {
                let g = if o.name == "disc_lobe" {
                    gain * fault_gain
                } else {
                    gain
                };
                g * Model::healthy(&o.name, &p) * 10f64.powf(n.sample(&mut self.rng) / 20.0)
            })
            .collect();
        let b = BlockInput {
            block_start_ns: self.k * 1_000_000_000,
            block_end_ns: self.k * 1_000_000_000 + 999_999_999,
            time_ns: self.k * 1_000_000_000 + 1_000_000,
            point: p,
            quality: QualityVerdict::Good,
            values: &values,
            noise_floor: &[],
        };
        self.m.process_block(&b, &mut self.transitions)
    }
}

const AT4: OperatingPoint = OperatingPoint {
    speed_hz: 4.0,
    torque_nm: 10.0,
};

#[test]
fn calibration_runs_on_a_worker_and_blocks_keep_flowing() {
    let mut d = Drive::new(ScaleMode::ModelUnits);
    let (job_tx, job_rx) = mpsc::channel::<cyclomon::monitor::CalibrationJob>();
    let (done_tx, done_rx) = mpsc::channel::<CalibrationOutcome>();
    let source: Arc<dyn BaselineSource + Send + Sync> = Arc::new(Model);
    let worker = std::thread::spawn(move || {
        for job in job_rx {
            if done_tx.send(job.run(source.as_ref())).is_err() {
                break;
            }
        }
    });
    // The first block starts exactly one job; a fault is present from the start,
    // but nothing is judged while the job is pending.
    let job = d.block(AT4, 1.0, 10.0).expect("a new bin starts a job");
    assert_eq!(job.id, "fca25g29-s4.0-t10.0-v1");
    for _ in 0..20 {
        assert!(d.block(AT4, 1.0, 10.0).is_none());
    }
    assert!(d.transitions.is_empty());
    job_tx.send(job).unwrap();
    let outcome = done_rx
        .recv_timeout(std::time::Duration::from_secs(10))
        .unwrap();
    assert_eq!(
        d.m.complete(outcome).unwrap(),
        Some(CalibrationState::Ready)
    );
    // Now judged: the lobe fault at +20 dB goes to danger after on_delay = 3 blocks.
    for _ in 0..2 {
        d.block(AT4, 1.0, 10.0);
        assert!(d.transitions.is_empty());
    }
    d.block(AT4, 1.0, 10.0);
    assert_eq!(d.transitions.len(), 1);
    let t = &d.transitions[0];
    assert_eq!(
        (t.indicator.as_str(), t.level, t.suspect),
        ("disc_lobe", Level::Danger, "disc_lobe")
    );
    assert_eq!(t.calibration_id, "fca25g29-s4.0-t10.0-v1");
    let diag = d.m.diagnosis(0.01);
    assert_eq!(diag.suspects, ["disc_lobe", "output_roller"]);
    // Moving to 8 Hz: a new job for the new bin, and nothing judged there until it is done.
    let job8 = d
        .block(OperatingPoint::new(8.0, 10.0), 1.0, 1.0)
        .expect("new bin");
    assert_eq!(job8.id, "fca25g29-s8.0-t10.0-v1");
    job_tx.send(job8).unwrap();
    let outcome = done_rx
        .recv_timeout(std::time::Duration::from_secs(10))
        .unwrap();
    d.m.complete(outcome).unwrap();
    // Healthy at 8 Hz: the danger clears after off_delay = 5 blocks.
    for _ in 0..5 {
        d.block(OperatingPoint::new(8.0, 10.0), 1.0, 1.0);
    }
    let last = d.transitions.last().unwrap();
    assert_eq!(
        (last.indicator.as_str(), last.previous_level, last.level),
        ("disc_lobe", Level::Danger, Level::Ok)
    );
    assert_eq!(last.calibration_id, "fca25g29-s8.0-t10.0-v1");
    drop(job_tx);
    worker.join().unwrap();
}

#[test]
fn learned_scale_then_a_fault() {
    // The sensor reads 250× the model. Model units would raise everything; the
    // learned scale does not.
    let mut d = Drive::new(ScaleMode::Learned { blocks: 16 });
    let job = d.block(AT4, 250.0, 1.0).unwrap();
    d.m.complete(job.run(&Model)).unwrap();
    for k in 0..16 {
        d.block(AT4, 250.0, 1.0);
        let state = d.m.status().calibration_state;
        if k < 15 {
            assert!(
                matches!(state, Some(CalibrationState::Learning { .. })),
                "{state:?}"
            );
        }
    }
    assert_eq!(
        d.m.status().calibration_state,
        Some(CalibrationState::Ready)
    );
    let bin = d.m.bin().unwrap();
    let cal = d.m.cache().get(&bin).unwrap();
    assert!(
        (cal.scale_factor / 250.0 - 1.0).abs() < 0.05,
        "{}",
        cal.scale_factor
    );
    // A long healthy stretch: nothing.
    for _ in 0..500 {
        d.block(AT4, 250.0, 1.0);
    }
    assert!(d.transitions.is_empty(), "{:?}", d.transitions.first());
    // The lobe fault at +9 dB: alert (alert +6 dB, danger +12 dB).
    for _ in 0..3 {
        d.block(AT4, 250.0, 2.8);
    }
    assert_eq!(d.transitions.len(), 1);
    assert_eq!(d.transitions[0].level, Level::Alert);
    assert_eq!(d.transitions[0].suspect, "disc_lobe");
}

#[test]
fn model_units_on_a_mis_scaled_sensor_would_alarm() {
    // The counterpart of the learned-scale test: the same data against model units.
    let mut d = Drive::new(ScaleMode::ModelUnits);
    let job = d.block(AT4, 250.0, 1.0).unwrap();
    d.m.complete(job.run(&Model)).unwrap();
    for _ in 0..5 {
        d.block(AT4, 250.0, 1.0);
    }
    assert!(d.transitions.len() >= 9);
}

#[test]
fn standstill_and_bad_blocks_start_no_job() {
    let mut d = Drive::new(ScaleMode::ModelUnits);
    assert!(d.block(OperatingPoint::new(0.0, 0.0), 1.0, 1.0).is_none());
    assert!(d.block(OperatingPoint::new(0.2, 0.0), 1.0, 1.0).is_none());
    assert!(d.m.cache().is_empty());
    assert_eq!(d.transitions.len(), 1);
    assert_eq!(d.transitions[0].level, Level::Inactive);
    // Running again: a job, and the machine is active.
    assert!(d.block(AT4, 1.0, 1.0).is_some());
    assert_eq!(d.m.alarms().machine_level(), Level::Ok);
}

#[test]
fn a_silent_stream_is_reported_without_a_block() {
    let mut d = Drive::new(ScaleMode::ModelUnits);
    let job = d.block(AT4, 1.0, 1.0).unwrap();
    d.m.complete(job.run(&Model)).unwrap();
    d.block(AT4, 1.0, 1.0);
    let mut out = Vec::new();
    d.m.report_fault(cyclomon::monitor::NotOkReason::NoData, 42, &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(
        (out[0].level, out[0].reason, out[0].time_ns),
        (
            Level::NotOk,
            Some(cyclomon::monitor::NotOkReason::NoData),
            42
        )
    );
    assert_eq!((out[0].speed_hz, out[0].torque_nm), (4.0, 10.0));
    // Data again: back to ok after quality_off_delay = 2 good blocks.
    d.block(AT4, 1.0, 1.0);
    assert_eq!(d.m.alarms().machine_level(), Level::NotOk);
    d.block(AT4, 1.0, 1.0);
    assert_eq!(d.m.alarms().machine_level(), Level::Ok);
}

#[test]
fn a_failed_calibration_is_visible_and_can_be_retried() {
    struct Broken;
    impl BaselineSource for Broken {
        fn baseline(&self, p: &OperatingPoint) -> Result<Vec<(String, f64)>, CalibrationError> {
            Err(CalibrationError::Source {
                speed_hz: p.speed_hz,
                torque_nm: p.torque_nm,
                message: "the simulation diverged".into(),
            })
        }
    }
    let mut d = Drive::new(ScaleMode::ModelUnits);
    let job = d.block(AT4, 1.0, 10.0).unwrap();
    assert!(d.m.complete(job.run(&Broken)).is_err());
    for _ in 0..10 {
        assert!(d.block(AT4, 1.0, 10.0).is_none());
    }
    assert!(d.transitions.is_empty());
    assert!(
        d.m.calibration_failure()
            .unwrap()
            .to_string()
            .contains("diverged")
    );
    d.m.retry_calibration();
    let job = d.block(AT4, 1.0, 10.0).expect("retried");
    d.m.complete(job.run(&Model)).unwrap();
    assert!(d.m.calibration_failure().is_none());
    for _ in 0..3 {
        d.block(AT4, 1.0, 10.0);
    }
    assert_eq!(d.transitions.len(), 1);
}

/// Commissioning (`machines.ID.learn`): while a machine learns, its condition levels are
/// not judged and no model calibration starts, but a stopped or out-of-window drive is
/// still `inactive`; once judging resumes the first block starts its bin's calibration.
#[test]
fn a_learning_machine_judges_no_condition_but_still_its_speed_window() {
    let mut d = Drive::new(ScaleMode::ModelUnits);
    d.m.set_judging(false);
    assert!(!d.m.is_judging());
    for _ in 0..10 {
        assert!(d.block(AT4, 1.0, 10.0).is_none(), "no job while learning");
    }
    assert!(d.transitions.is_empty(), "{:?}", d.transitions);
    assert!(d.m.status().calibration_id.is_none());
    let far = OperatingPoint {
        speed_hz: 80.0,
        torque_nm: 10.0,
    };
    d.block(far, 1.0, 1.0);
    assert_eq!(d.m.status().level, Level::Inactive);
    d.block(AT4, 1.0, 1.0);
    assert_eq!(d.m.status().level, Level::Ok);
    d.transitions.clear();
    d.m.set_judging(true);
    let job = d
        .block(AT4, 1.0, 10.0)
        .expect("judging again starts the bin's job");
    assert_eq!(job.id, "fca25g29-s4.0-t10.0-v1");
}
