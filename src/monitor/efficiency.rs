//! Efficiency monitoring (paper §3.3): the running efficiency of the drive measured per
//! analysis block from its torques, against the model's η (docs/loads-and-efficiency.md
//! "Efficiency monitoring").
//!
//! # The estimate
//!
//! Power out over power in, with the output flange turning `1/i` as fast as the input
//! (against it: speed ratio −1/i, `DriveGeometry::speed_ratio`):
//!
//! `η = (T_out·ω_out)/(T_in·ω_in) = |T_out| / (i·|T_in|)`.
//!
//! Only magnitudes enter, so a transducer on the output signed like the input's (which
//! reads negative) gives the same η. Per block, [`estimate`] takes the *ratio of the
//! block means* — the output load over `i` times the mean input torque over the block's
//! samples — rather than the mean of the per-sample ratios: noise on the input torque
//! averages out of a mean, while it biases a mean of ratios upwards (Jensen, +σ²/T²).
//!
//! # Bias and limits
//!
//! * **Torque ripple.** The model's instantaneous efficiency varies over a crank
//!   revolution (0.8736–0.8769 on the FCA 25, Eq. 34). Blocks span whole input
//!   revolutions (the crank turns with the input), so the ripple averages out; what is
//!   left is the gap between the harmonic mean of η_i (what a constant output load
//!   gives) and its arithmetic mean (η_o, Eq. 35), about 1e-6 here.
//! * **Inertia.** While the speed changes, the input torque also accelerates the rotating
//!   masses: `T_in = J·dω/dt + |T_out|/(i·η)`. A 1 % speed rise over a 3 s block at
//!   10 Hz with J = 1e-3 kg·m² is 2e-3 N·m, a few hundredths of a point at 9 N·m, but
//!   a run-up is far more. Only near-steady blocks are judged: those whose speed stays
//!   within `steady_tolerance` of its mean ((max − min)/mean); other blocks give no
//!   value ([`Skip::NotSteady`]), which breaks the alarm's runs like any unjudged block.
//! * **Back-driving.** When the input torque opposes the input speed (the load drives
//!   the motor, or the drive brakes), power flows the other way and `|T_out|/(i·|T_in|)`
//!   is not the forward efficiency: such blocks are not judged ([`Skip::NotMotoring`]).
//! * **The reference.** The model's η (Eq. 33–35, [`crate::drive::efficiency`]) depends
//!   neither on speed nor on torque (every force is linear in the torque), so the
//!   reference at any operating point is the drive's η_o: 0.8748 with the default
//!   coefficients. A drop below it points at friction: worn parts or a degraded
//!   lubricant (the sliding coefficients f_s1, f_s2 weigh most).
//!
//! # The indicator
//!
//! [`INDICATOR`] = `efficiency`; its value is the drop in points,
//! `100·(η_model − η_measured)`, so that, like every other indicator, a larger value is
//! worse; its limits are the configured drops ([`EfficiencySettings`]). It goes through
//! the same alarm state as the order indicators ([`super::MachineAlarms`], limits given
//! by the caller), and names [`SUSPECT`] = `friction`.
//!
//! Units: torques in N·m, times in ns on the caller's clock, efficiencies as fractions
//! (0.8748), drops in points (percent of the input power).

use std::collections::VecDeque;

use super::error::SettingsError;
use crate::drive::DriveGeometry;
use crate::drive::efficiency::{DEFAULT_STEPS, efficiency};
use crate::drive::loads::LoadForm;

/// The indicator's name.
pub const INDICATOR: &str = "efficiency";

/// The suspect an efficiency alarm names: friction (worn parts, degraded lubricant).
pub const SUSPECT: &str = "friction";

/// Smallest part of a block's torque samples its estimate is made of.
pub const MIN_COVERAGE: f64 = 0.9;

/// Longest input-torque history kept [samples] (about 80 s at 25.6 kHz).
const MAX_SAMPLES: usize = 1 << 21;

/// The efficiency monitoring of a machine, validated (`machines.ID.efficiency`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EfficiencySettings {
    /// The known load on the output flange [N·m, magnitude].
    pub output_torque_nm: f64,
    /// Drop below the model's η that raises `alert` [points].
    pub alert_drop_points: f64,
    /// Drop that raises `danger` [points], above `alert_drop_points`.
    pub danger_drop_points: f64,
    /// Largest (max − min)/mean speed within a judged block.
    pub steady_tolerance: f64,
}

impl EfficiencySettings {
    /// Defaults for the drop limits and the steadiness: 3 and 6 points, 5 %.
    pub const DEFAULT_ALERT_DROP_POINTS: f64 = 3.0;
    pub const DEFAULT_DANGER_DROP_POINTS: f64 = 6.0;
    pub const DEFAULT_STEADY_TOLERANCE: f64 = 0.05;

    /// Monitoring of a drive under `output_torque_nm` with the default limits.
    pub fn new(output_torque_nm: f64) -> Self {
        Self {
            output_torque_nm,
            alert_drop_points: Self::DEFAULT_ALERT_DROP_POINTS,
            danger_drop_points: Self::DEFAULT_DANGER_DROP_POINTS,
            steady_tolerance: Self::DEFAULT_STEADY_TOLERANCE,
        }
    }

    /// Checks every value; keys are `efficiency.<field>`.
    pub fn validate(&self) -> Result<(), SettingsError> {
        let t = self.output_torque_nm;
        if !(t.is_finite() && t > 0.0 && t <= 1e7) {
            return Err(SettingsError::new(
                "efficiency.output_torque_nm",
                t,
                "a load torque above 0, up to 1e7 N·m",
            ));
        }
        let a = self.alert_drop_points;
        if !(a.is_finite() && a > 0.0 && a < 100.0) {
            return Err(SettingsError::new(
                "efficiency.alert_drop_points",
                a,
                "a drop above 0, below 100 points",
            ));
        }
        let d = self.danger_drop_points;
        if !(d.is_finite() && d > a && d < 100.0) {
            return Err(SettingsError::new(
                "efficiency.danger_drop_points",
                d,
                format!("a drop above alert_drop_points = {a}, below 100 points"),
            ));
        }
        let s = self.steady_tolerance;
        if !(s.is_finite() && s > 0.0 && s <= 1.0) {
            return Err(SettingsError::new(
                "efficiency.steady_tolerance",
                s,
                "a fraction above 0, up to 1 ((max − min)/mean speed in a block)",
            ));
        }
        Ok(())
    }
}

/// Why a block gave no efficiency.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Skip {
    /// The input torque does not cover the block (no stream, or a hole).
    NoTorque,
    /// The speed varied by more than `steady_tolerance` within the block.
    NotSteady,
    /// The input torque opposes the speed, or is zero: not forward power flow.
    NotMotoring,
}

impl Skip {
    /// The name used in JSON outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::NoTorque => "no_torque",
            Self::NotSteady => "not_steady",
            Self::NotMotoring => "not_motoring",
        }
    }
}

/// The efficiency of one block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EfficiencyEstimate {
    /// η measured (NaN when skipped).
    pub measured: f64,
    /// η of the model at the operating point.
    pub model: f64,
    /// `100·(model − measured)` [points] (NaN when skipped): the indicator's value.
    pub drop_points: f64,
    /// Mean input torque over the block [N·m, signed; NaN without torque].
    pub input_torque_nm: f64,
    /// The output load [N·m].
    pub output_torque_nm: f64,
    /// Why no value, if none.
    pub skipped: Option<Skip>,
}

/// η from the mean input torque [N·m], the output load [N·m] and the reduction ratio.
pub fn estimate(mean_input_nm: f64, output_nm: f64, ratio: f64) -> f64 {
    output_nm.abs() / (ratio * mean_input_nm.abs())
}

/// The model's overall efficiency of `drive` with its own coefficients (Eq. 35, corrected
/// loads, 0.1° grid).
pub fn model_efficiency(drive: &DriveGeometry) -> f64 {
    efficiency(drive, &drive.efficiency, LoadForm::Corrected, DEFAULT_STEPS).overall
}

/// The input torque as a time series, for the mean over a block's time span.
#[derive(Debug, Clone)]
pub struct TorqueSeries {
    /// Time of series sample 0 [ns].
    start_ns: i64,
    rate: f64,
    /// Series index of `values[0]`.
    first: u64,
    values: VecDeque<f64>,
}

impl Default for TorqueSeries {
    fn default() -> Self {
        Self {
            start_ns: 0,
            rate: f64::NAN,
            first: 0,
            values: VecDeque::new(),
        }
    }
}

impl TorqueSeries {
    /// Appends a batch; a new rate or a batch that does not follow the last one (by more
    /// than half a sample) starts the series again at it.
    pub fn push(&mut self, first_sample_ns: i64, rate_hz: f64, values: &[f32]) {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return;
        }
        let end = self.first + self.values.len() as u64;
        let expected = self.start_ns as f64 + end as f64 * 1e9 / self.rate;
        let follows = self.rate == rate_hz
            && !self.values.is_empty()
            && (first_sample_ns as f64 - expected).abs() <= 0.5e9 / rate_hz;
        if !follows {
            self.start_ns = first_sample_ns;
            self.rate = rate_hz;
            self.first = 0;
            self.values.clear();
        }
        self.values.extend(values.iter().map(|&v| f64::from(v)));
        if self.values.len() > MAX_SAMPLES {
            let drop = self.values.len() - MAX_SAMPLES;
            self.values.drain(..drop);
            self.first += drop as u64;
        }
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.values.clear();
        self.rate = f64::NAN;
    }

    /// Index range of the samples at times in `[from_ns, to_ns]`, unclipped.
    fn span(&self, from_ns: i64, to_ns: i64) -> (f64, f64) {
        let k = |t: i64| (t - self.start_ns) as f64 * self.rate * 1e-9;
        (k(from_ns).ceil(), k(to_ns).floor())
    }

    /// Mean of the samples at times in `[from_ns, to_ns]` that the series holds, if they
    /// are at least [`MIN_COVERAGE`] of the span's samples (the torque of a block's last
    /// moments may arrive after the block is judged).
    pub fn mean(&self, from_ns: i64, to_ns: i64) -> Option<f64> {
        if self.values.is_empty() || to_ns < from_ns {
            return None;
        }
        let (lo, hi) = self.span(from_ns, to_ns);
        let first = self.first as f64;
        let last = first + self.values.len() as f64 - 1.0;
        let (a, b) = (lo.max(first), hi.min(last));
        let wanted = hi - lo + 1.0;
        if !(b >= a && b - a + 1.0 >= MIN_COVERAGE * wanted) {
            return None;
        }
        let (a, b) = ((a - first) as usize, (b - first) as usize);
        let sum: f64 = self.values.range(a..=b).sum();
        Some(sum / (b - a + 1) as f64)
    }

    /// Drops the samples before `t_ns`.
    pub fn trim_before(&mut self, t_ns: i64) {
        if self.values.is_empty() {
            return;
        }
        let (lo, _) = self.span(t_ns, t_ns);
        let keep = (lo.max(0.0) as u64).min(self.first + self.values.len() as u64);
        while self.first < keep {
            self.values.pop_front();
            self.first += 1;
        }
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
}

/// One machine's efficiency monitoring: the input-torque history and the estimate per
/// block.
#[derive(Debug, Clone)]
pub struct EfficiencyMonitor {
    settings: EfficiencySettings,
    ratio: f64,
    model: f64,
    torque: TorqueSeries,
}

impl EfficiencyMonitor {
    /// Monitoring of `drive` (its reduction ratio and its model η).
    pub fn new(drive: &DriveGeometry, settings: EfficiencySettings) -> Result<Self, SettingsError> {
        settings.validate()?;
        Ok(Self {
            settings,
            ratio: drive.reduction_ratio(),
            model: model_efficiency(drive),
            torque: TorqueSeries::default(),
        })
    }

    pub fn settings(&self) -> &EfficiencySettings {
        &self.settings
    }

    /// New limits and load in place (a reload); the torque history is kept.
    pub fn set_settings(&mut self, settings: EfficiencySettings) -> Result<(), SettingsError> {
        settings.validate()?;
        self.settings = settings;
        Ok(())
    }

    /// The model's η (the healthy reference).
    pub fn model(&self) -> f64 {
        self.model
    }

    /// An input-torque batch [N·m].
    pub fn push_torque(&mut self, first_sample_ns: i64, rate_hz: f64, values: &[f32]) {
        self.torque.push(first_sample_ns, rate_hz, values);
    }

    /// Forgets the torque history (a gap).
    pub fn reset(&mut self) {
        self.torque.clear();
    }

    /// The efficiency of the block `[start_ns, end_ns]` at mean speed `speed_hz` (signed)
    /// with speeds between `speed_min_hz` and `speed_max_hz` (unsigned) in it. Drops
    /// the torque history before the block (the next blocks start later).
    pub fn judge(
        &mut self,
        start_ns: i64,
        end_ns: i64,
        speed_hz: f64,
        speed_min_hz: f64,
        speed_max_hz: f64,
    ) -> EfficiencyEstimate {
        let mean = self.torque.mean(start_ns, end_ns);
        self.torque.trim_before(start_ns);
        let mut e = EfficiencyEstimate {
            measured: f64::NAN,
            model: self.model,
            drop_points: f64::NAN,
            input_torque_nm: mean.unwrap_or(f64::NAN),
            output_torque_nm: self.settings.output_torque_nm,
            skipped: None,
        };
        let Some(t_in) = mean.filter(|t| t.is_finite()) else {
            e.skipped = Some(Skip::NoTorque);
            return e;
        };
        let speed = speed_hz.abs();
        let spread = (speed_max_hz - speed_min_hz).abs() / speed;
        if !(spread.is_finite() && spread <= self.settings.steady_tolerance) {
            e.skipped = Some(Skip::NotSteady);
            return e;
        }
        // Forward power flow: the input torque drives the input shaft (a NaN speed was
        // already not steady).
        if t_in * speed_hz <= 0.0 {
            e.skipped = Some(Skip::NotMotoring);
            return e;
        }
        e.measured = estimate(t_in, self.settings.output_torque_nm, self.ratio);
        e.drop_points = 100.0 * (self.model - e.measured);
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[track_caller]
    fn near(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (±{tol})");
    }

    fn monitor(load: f64) -> EfficiencyMonitor {
        EfficiencyMonitor::new(&DriveGeometry::fca25g29(), EfficiencySettings::new(load))
            .expect("valid")
    }

    /// η = T_out/(i·T_in): 228.3 N·m out of 9 N·m in through 29:1 is 0.8747…
    #[test]
    fn the_estimate_is_power_out_over_power_in() {
        near(estimate(9.0, 228.3, 29.0), 228.3 / 261.0, 1e-15);
        // Signs do not matter: the output turns against the input.
        near(estimate(-9.0, -228.3, 29.0), 228.3 / 261.0, 1e-15);
        near(estimate(10.0, 290.0, 29.0), 1.0, 1e-15);
    }

    #[test]
    fn the_model_reference_is_the_drive_eta() {
        near(monitor(200.0).model(), 0.8748, 5e-5);
    }

    /// A constant input torque over a block: the exact ratio, and the drop against the
    /// model in points.
    #[test]
    fn a_steady_block_gives_the_exact_efficiency() {
        let mut m = monitor(232.0);
        // 1 kHz for 4 s starting at t = 1 s, 8 N·m.
        let start = 1_000_000_000;
        for b in 0..40 {
            m.push_torque(start + b * 100_000_000, 1000.0, &[8.0; 100]);
        }
        let e = m.judge(start + 500_000_000, start + 3_500_000_000, 10.0, 9.9, 10.1);
        assert_eq!(e.skipped, None);
        near(e.measured, 1.0, 1e-12);
        near(e.input_torque_nm, 8.0, 1e-12);
        near(e.drop_points, 100.0 * (m.model() - 1.0), 1e-9);
    }

    /// The input torque of a drive under a constant load varies with the crank angle as
    /// 1/η_i(φ); with seeded Gaussian noise of 5 % on every sample the block over whole
    /// revolutions still gives η_o within 0.05 points (the contract asks for 1).
    #[test]
    fn ripple_and_noise_average_out_over_whole_revolutions() {
        use crate::drive::efficiency::instantaneous_efficiency;
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let g = DriveGeometry::fca25g29();
        let load = 228.0;
        let mut m = monitor(load);
        let fs = 2000.0;
        let speed = 5.0;
        let n = (fs * 8.0 / speed) as usize; // 8 revolutions
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.05).expect("σ");
        let clean: Vec<f64> = (0..n)
            .map(|k| {
                let phi = std::f64::consts::TAU * speed * k as f64 / fs;
                let eta = instantaneous_efficiency(&g, &g.efficiency, LoadForm::Corrected, phi).eta;
                load / (29.0 * eta)
            })
            .collect();
        let noisy: Vec<f32> = clean
            .iter()
            .map(|t| (t * (1.0 + noise.sample(&mut rng))) as f32)
            .collect();
        let exact: Vec<f32> = clean.iter().map(|&t| t as f32).collect();
        let end = ((n - 1) as f64 * 1e9 / fs) as i64;
        let mut clean_m = monitor(load);
        clean_m.push_torque(0, fs, &exact);
        let e = clean_m.judge(0, end, speed, speed, speed);
        near(e.measured, m.model(), 2e-5);
        m.push_torque(0, fs, &noisy);
        let e = m.judge(0, end, speed, speed, speed);
        near(e.measured, m.model(), 5e-4);
        assert!(e.drop_points.abs() < 0.05, "{}", e.drop_points);
    }

    #[test]
    fn unsteady_back_driven_or_uncovered_blocks_are_skipped() {
        let mut m = monitor(200.0);
        m.push_torque(0, 1000.0, &[8.0; 1000]);
        let skip = |m: &mut EfficiencyMonitor, s: f64, lo: f64, hi: f64, to: i64| {
            m.judge(0, to, s, lo, hi).skipped
        };
        assert_eq!(
            skip(&mut m, 10.0, 9.0, 11.0, 900_000_000),
            Some(Skip::NotSteady)
        );
        assert_eq!(
            skip(&mut m, -10.0, 10.0, 10.0, 900_000_000),
            Some(Skip::NotMotoring)
        );
        // The series holds 0…0.999 s: a block to 1.5 s is not covered (2/3 of it), one
        // to 1.05 s is (95 %).
        assert_eq!(
            skip(&mut m, 10.0, 10.0, 10.0, 1_500_000_000),
            Some(Skip::NoTorque)
        );
        assert_eq!(skip(&mut m, 10.0, 10.0, 10.0, 1_050_000_000), None);
        let e = m.judge(0, 900_000_000, 10.0, 10.0, 10.0);
        assert_eq!(e.skipped, None);
        assert!(e.measured.is_finite());
        m.reset();
        assert_eq!(
            skip(&mut m, 10.0, 10.0, 10.0, 900_000_000),
            Some(Skip::NoTorque)
        );
    }

    #[test]
    fn the_series_restarts_on_a_jump_and_trims() {
        let mut s = TorqueSeries::default();
        s.push(0, 100.0, &[1.0; 100]);
        s.push(1_000_000_000, 100.0, &[3.0; 100]);
        assert_eq!(s.len(), 200);
        near(
            s.mean(500_000_000, 1_490_000_000).expect("covered"),
            2.0,
            1e-12,
        );
        s.trim_before(1_000_000_000);
        assert_eq!(s.len(), 100);
        assert_eq!(s.mean(500_000_000, 1_490_000_000), None);
        near(
            s.mean(1_000_000_000, 2_050_000_000).expect("95 %"),
            3.0,
            1e-12,
        );
        // A batch 0.5 s late starts again.
        s.push(2_500_000_000, 100.0, &[5.0; 10]);
        assert_eq!(s.len(), 10);
        near(
            s.mean(2_500_000_000, 2_590_000_000).expect("covered"),
            5.0,
            1e-12,
        );
    }

    #[test]
    fn validation_names_the_key() {
        let bad = |f: fn(&mut EfficiencySettings)| {
            let mut s = EfficiencySettings::new(100.0);
            f(&mut s);
            s.validate().expect_err("invalid").to_string()
        };
        assert!(bad(|s| s.output_torque_nm = 0.0).contains("efficiency.output_torque_nm"));
        assert!(bad(|s| s.alert_drop_points = f64::NAN).contains("efficiency.alert_drop_points"));
        assert!(bad(|s| s.danger_drop_points = 2.0).contains("efficiency.danger_drop_points"));
        assert!(bad(|s| s.steady_tolerance = 0.0).contains("efficiency.steady_tolerance"));
        assert!(EfficiencySettings::new(100.0).validate().is_ok());
    }
}
