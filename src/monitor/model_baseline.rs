//! The model baseline: [`BaselineSource`] from the paper's signal model run through
//! the same analysis as the measured data (docs/reference.md §7, issue 4 items 3 and 5).
//!
//! For a [`ModelRun`] — the bin's torque and either a constant speed (a steady block's
//! measured speed, or the bin centre) or a varying block's own speed trace
//! ([`super::motion`]) — [`ModelBaseline`] streams the simulator
//! ([`crate::model::Simulator`]) for a *healthy* drive — the configured healthy
//! families (rotation and mesh), no faults, no noise, otherwise the caller's model
//! settings (SDOF, f_s, event timing, load weighting) — through
//! [`crate::dsp::analysis::OrderAnalysis`] with the caller's K, R, overlap, window,
//! averaging and band bins, and returns the indicator values of the averaged spectrum.
//! Pure, synchronous and deterministic (no noise, so no seed enters): the same settings
//! give the same numbers.
//!
//! * **Along a trace** ([`along_trace`]) the model plays the block's trace forwards,
//!   then backwards, then forwards …: the speed is continuous at every turn, the
//!   warm-up is the trace's first seconds played backwards (so the SDOF has rung along
//!   the kind of motion it will be analysed in, not at a constant speed), and the
//!   analysed blocks see the block's own variation — its swing, its reversals and
//!   standstills as the tracker measured them. Why: near the SDOF resonance the healthy
//!   amplitudes depend on the speed far more finely than a bin (docs/calibration.md).
//!
//! * The SDOF starts at rest; its free response decays as `e^(−ζ ω_n t)`, so the
//!   first `warmup_time_constants / (ζ ω_n)` seconds are simulated and dropped
//!   (default 3 time constants: −26 dB), capped at `max_warmup_s`.
//! * `blocks` blocks are averaged (default 2: with a noise-free model at constant
//!   speed the blocks are alike; two check that the warm-up was long enough).
//! * Reverse bins are simulated at |speed|: the healthy amplitudes do not depend on
//!   the direction in this model (the event pattern is mirrored, not changed).
//!
//! What a fault-order threshold means: the healthy model has (almost) nothing at a
//! fault order that is not a harmonic of the rotation or mesh line (e.g. the disc-lobe
//! / output-roller order 30/29 with blocks long enough to part it from order 1), so its
//! band holds only window leakage from the neighbouring lines. The calibration
//! raises every baseline to `baseline_floor_ratio` (default 1e-3, −60 dB) × the largest
//! one ([`super::calibration`]); such a threshold then says "a line at this order
//! stronger than alert factor × 10⁻³ × the strongest healthy line", i.e. a fault is
//! flagged once its line is within ~54 dB (6 dB alert) of the mesh/rotation line.
//! A housing-pin fault touching all three discs sits on order 3, a rotation harmonic;
//! its threshold is the healthy `rotation_3` line × the factor.
//!
//! The model's amplitudes are in model units (k scales them); a site's sensor needs a
//! scale (see [`super::calibration::ScaleSource`]).

use super::calibration::BaselineSource;
use super::error::CalibrationError;
use super::motion::{ModelRun, SpeedTrace};
use super::operating_point::OperatingPoint;
use crate::drive::DriveGeometry;
use crate::drive::orders::CharacteristicOrder;
use crate::dsp::analysis::{ChainSettings, OrderAnalysis};
use crate::model::profile::{MotionProfile, PiecewiseLinear, ProfileError};
use crate::model::simulator::{SimConfig, Simulator};

/// An averaged RMS order spectrum and the `(name, RMS)` indicators of it.
pub type SpectrumAndIndicators = (Vec<f64>, Vec<(String, f64)>);

/// Samples per simulator batch.
const BATCH: usize = 8192;

/// The healthy model analysed like the data.
#[derive(Debug, Clone)]
pub struct ModelBaseline {
    drive: DriveGeometry,
    model: SimConfig,
    chain: ChainSettings,
    orders: Vec<CharacteristicOrder>,
    /// Blocks averaged (≥ 1).
    pub blocks: u64,
    /// Warm-up in SDOF time constants 1/(ζ ω_n).
    pub warmup_time_constants: f64,
    /// Longest warm-up [s].
    pub max_warmup_s: f64,
}

impl ModelBaseline {
    /// `model`: the model settings (its speed profile, torque, faults, noise and
    /// record length are replaced per bin); `chain`: the analysis of the data (its
    /// sample rate and minimum speed are set from the model per bin).
    pub fn new(
        drive: DriveGeometry,
        model: SimConfig,
        chain: ChainSettings,
        orders: Vec<CharacteristicOrder>,
    ) -> Self {
        Self {
            drive,
            model,
            chain,
            orders,
            blocks: 2,
            warmup_time_constants: 3.0,
            max_warmup_s: 60.0,
        }
    }

    /// The model along `profile`: healthy, noise-free, at `torque_nm`.
    fn model_at(&self, profile: MotionProfile, torque_nm: f64, samples: u64) -> SimConfig {
        let mut cfg = self.model.clone();
        cfg.profile = profile;
        cfg.torque_nm = torque_nm;
        cfg.faults.clear();
        cfg.snr_db = None;
        cfg.samples = samples.max(1);
        cfg.filter_samples = None;
        cfg
    }

    /// The averaged RMS order spectrum and the indicators at `p`, constant speed (also
    /// for tests and benches).
    pub fn analyse(&self, p: &OperatingPoint) -> Result<SpectrumAndIndicators, CalibrationError> {
        self.analyse_run(&ModelRun::steady(*p))
    }

    /// The averaged RMS order spectrum and the indicators of the model run as `run`
    /// says: at constant |speed|, or along its speed trace played back and forth
    /// ([`along_trace`]). Also for tests and benches.
    pub fn analyse_run(&self, run: &ModelRun) -> Result<SpectrumAndIndicators, CalibrationError> {
        let fail = |message: String| CalibrationError::Source {
            speed_hz: run.speed_hz,
            torque_nm: run.torque_nm,
            message,
        };
        if !run.torque_nm.is_finite() {
            return Err(fail("the model needs a finite torque".into()));
        }
        let fs = self.model.fs_hz;
        let t = &self.chain.tracker;
        let blocks = self.blocks.max(1);
        let hop = t.hop_revs.max(1) as f64;
        let revs = t.revs_per_block as f64 + (blocks - 1) as f64 * hop + 2.0;
        let zeta_wn =
            self.model.sdof.damping_ratio * std::f64::consts::TAU * self.model.sdof.natural_hz;
        let warmup_s = (self.warmup_time_constants / zeta_wn)
            .min(self.max_warmup_s)
            .max(0.0);
        // Profile, the mean |speed| that sets the length, the slowest speed the dense
        // grid must serve, and a margin on the body's length.
        let (profile, mean_hz, min_speed_hz, margin) = match &run.trace {
            None => {
                let speed = run.speed_hz.abs();
                if !(speed.is_finite() && speed > 0.0) {
                    return Err(fail("the model needs a finite speed ≠ 0 Hz".into()));
                }
                // The model turns at exactly |speed|: the dense grid needs to serve that
                // speed only (a margin of 10 % for the start of the first revolution). A
                // lower minimum would only multiply the dense points (×8 for speed / 8)
                // for the same numbers.
                (
                    MotionProfile::Constant { speed_hz: speed },
                    speed,
                    0.9 * speed,
                    1.0,
                )
            }
            Some(trace) => {
                // A backward block's model runs forward (the model's healthy amplitudes
                // do not depend on the direction), its reversals stay.
                let trace = if run.speed_hz < 0.0 {
                    trace.mirrored()
                } else {
                    (**trace).clone()
                };
                let mean = trace.mean_abs_hz();
                if !(mean.is_finite() && mean > 0.0 && trace.span_s() > 0.0) {
                    return Err(fail("the speed trace of the block does not move".into()));
                }
                let body_s = 1.25 * revs / mean;
                let profile = along_trace(&trace, warmup_s, body_s)
                    .map_err(|e| fail(format!("the speed trace: {e}")))?;
                // Anti-aliasing down to the trace's slowest moving revolution (no lower
                // than the data's own chain guarantees).
                let min = (0.9 * trace.min_moving_hz()).max(t.min_speed_hz);
                (profile, mean, min, 1.25)
            }
        };
        let warmup = (warmup_s * fs).ceil();
        let body = (margin * revs / mean_hz * fs).ceil();
        let total = warmup + body;
        if !(total.is_finite() && total <= 1e10) {
            return Err(fail(format!(
                "{total:.3e} samples to simulate: lower the sample rate or R, or raise the speed"
            )));
        }
        let cfg = self.model_at(profile, run.torque_nm, total as u64);
        let mut sim = Simulator::new(&self.drive, &cfg).map_err(|e| fail(e.to_string()))?;
        let mut chain = self.chain.clone();
        chain.tracker.sample_rate_hz = fs;
        chain.tracker.min_speed_hz = min_speed_hz;
        chain.tracker.start_time_s = 0.0;
        let mut analysis =
            OrderAnalysis::new(&chain, &self.orders).map_err(|e| fail(e.to_string()))?;
        let mut x = vec![0.0; BATCH];
        let mut a = vec![0.0; BATCH];
        let mut left = warmup as u64;
        while left > 0 {
            let n = (left as usize).min(BATCH);
            sim.next_batch(n, &mut x, &mut a);
            left -= n as u64;
        }
        let mut left = body as u64 + (2.0 * fs / mean_hz).ceil() as u64;
        while left > 0 && analysis.blocks() < blocks {
            let n = (left as usize).min(BATCH);
            sim.next_batch(n, &mut x, &mut a);
            analysis.push(&x[..n], &a[..n], |_, _| {});
            left -= n as u64;
        }
        if analysis.blocks() == 0 {
            return Err(fail("the model gave no complete block".into()));
        }
        let amp = analysis.amplitude_rms();
        let ind = analysis
            .indicators_of(&amp)
            .into_iter()
            .map(|i| (i.name, i.amplitude_rms))
            .collect();
        Ok((amp, ind))
    }
}

/// A block's speed trace as a profile for the model: the trace played forwards and
/// backwards in turn (a palindrome: the speed stays continuous at every turn), so that
/// the last `warmup_s` seconds before the body are the trace's first seconds played
/// backwards and the body, from `warmup_s` on, starts with the trace itself. Covers
/// `warmup_s + body_s` seconds.
pub fn along_trace(
    trace: &SpeedTrace,
    warmup_s: f64,
    body_s: f64,
) -> Result<MotionProfile, ProfileError> {
    let pts = trace.points();
    let span = trace.span_s();
    let n = pts.len();
    if !(span > 0.0 && warmup_s.is_finite() && body_s.is_finite()) || n < 2 {
        return Err(ProfileError::Invalid(
            "a trace to follow needs a span > 0 s".into(),
        ));
    }
    let first = (-warmup_s / span).floor() as i64;
    let last = (body_s / span).ceil() as i64;
    let mut knots: Vec<(f64, f64)> = Vec::with_capacity(((last - first + 1) as usize) * n);
    for j in first..=last {
        let forward = j.rem_euclid(2) == 0;
        let base = j as f64 * span + warmup_s;
        for k in 0..n {
            let (t, v) = if forward {
                let (tau, v) = pts[k];
                (base + tau, v)
            } else {
                let (tau, v) = pts[n - 1 - k];
                (base + span - tau, v)
            };
            // Each turn's knot is shared by the two passes.
            if knots.last().is_none_or(|l| t > l.0 + 1e-9) {
                knots.push((t, v));
            }
        }
    }
    Ok(MotionProfile::Piecewise(PiecewiseLinear::new(&knots)?))
}

impl BaselineSource for ModelBaseline {
    fn baseline(
        &self,
        bin_centre: &OperatingPoint,
    ) -> Result<Vec<(String, f64)>, CalibrationError> {
        self.analyse(bin_centre).map(|(_, ind)| ind)
    }

    fn baseline_along(&self, run: &ModelRun) -> Result<Vec<(String, f64)>, CalibrationError> {
        self.analyse_run(run).map(|(_, ind)| ind)
    }
}
