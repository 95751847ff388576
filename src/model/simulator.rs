//! The simulator: motion profile → event skeleton → load weights → SDOF kernel → noise
//! (paper §2.2 steps 1–5, Eq. 14–16; model-spec §3).
//!
//! Two ways to run the same model:
//!
//! * [`simulate`] — one record of `samples` samples. The convolution of Eq. 14 is done
//!   either by FFT overlap-add ([`Engine::Fft`], any kernel length n_s ≤ n) or by the
//!   exact recursion ([`Engine::Recursion`], n_s = n). [`Engine::Auto`] takes the
//!   recursion when n_s = n (same result to ~1e-12, and faster) and the FFT otherwise.
//! * [`Simulator`] — a stream without end for the daemon and the demo:
//!   [`Simulator::next_batch`] carries the filter state, the event counters and the noise
//!   generator across calls, so any split into batches gives the same bytes as one call,
//!   and the same samples as [`simulate`] with the recursion engine.
//!
//! **The recursion** (model-spec §3): with `s(t) = Re[G e^{pt}]` and `ρ = e^{pΔt}`,
//! `z_i = ρ z_{i−1} + G·x_i` and `y_i = Re z_i`; an event at an exact time t_k inside
//! `(t_{i−1}, t_i]` enters as `w_k G e^{p(t_i − t_k)}`. O(1) per sample, unbounded streams.
//!
//! **Noise**: white Gaussian, `SNR_dB = 10·log10(mean(y²)/σ²)` over the clean record
//! (model-spec §8.17), from a ChaCha8 generator seeded with `seed`: the same seed gives
//! the same samples on every run and machine. A stream ([`Simulator`]) fixes σ from a
//! clean pass over the configured record length.
//!
//! **Faults**: any number at once, each with its kind, the number of discs the damage
//! spans, a severity (see [`super::weights`]) and an onset time before which it makes no
//! events. Their trains come from [`DriveGeometry::fault_trains`] in the chosen
//! kinematics (corrected by default, the paper's print as an option).
//!
//! Units: time s, angle rad of the input shaft (unwrapped, θ(0) = 0), acceleration in
//! model units (Eq. 14 has no Δt; k only scales; model-spec §8.8).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rustfft::num_complex::Complex64;

use super::convolve::OverlapAdd;
use super::kernel::Sdof;
use super::profile::MotionProfile;
use super::skeleton::{Event, EventScanner, EventTiming, TrainTurns};
use super::weights::{EventSource, LoadWeighting, ReferenceForces, full_weight};
use crate::drive::{DriveGeometry, FaultKind, FaultKinematics, RollerDefect};

/// Largest record [samples] a one-shot simulation accepts (about 83 min at 20 kHz).
pub const MAX_SAMPLES: u64 = 100_000_000;

/// How Eq. 14's convolution is computed in [`simulate`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Engine {
    /// The recursion when n_s = n, the FFT otherwise.
    #[default]
    Auto,
    /// FFT overlap-add (paper §2.2 step 5).
    Fft,
    /// The exact recursion (model-spec §3); needs n_s = n.
    Recursion,
}

impl std::str::FromStr for Engine {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Self::Auto),
            "fft" => Ok(Self::Fft),
            "recursion" => Ok(Self::Recursion),
            o => Err(format!(
                "unknown engine `{o}` (allowed: auto, fft, recursion)"
            )),
        }
    }
}

/// One localised fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultSpec {
    pub kind: FaultKind,
    /// Discs the damage spans, 1..=Z_D (a disc-lobe fault always touches one).
    pub discs: u32,
    /// Impact force as a fraction of the reference force (see [`super::weights`]), ≥ 0.
    pub severity: f64,
    /// No events of this fault before this time [s], ≥ 0.
    pub onset_s: f64,
    /// Which pin, lobe or roller is damaged, 1-based, counted from the reference of
    /// [`DriveGeometry::part_angle_rad`] (docs/localisation.md); 1 by default.
    pub position: u32,
}

impl FaultSpec {
    /// The key that names the position of this kind of fault: `pin`, `lobe` or `roller`.
    pub fn position_key(kind: FaultKind) -> &'static str {
        match kind {
            FaultKind::HousingPin => "pin",
            FaultKind::DiscLobe => "lobe",
            FaultKind::OutputRoller => "roller",
        }
    }
}

/// The healthy event families to include.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Families {
    /// Once per input revolution (crank).
    pub rotation: bool,
    /// Pin–lobe meshing, Z_HP per revolution.
    pub mesh: bool,
}

impl Default for Families {
    fn default() -> Self {
        Self {
            rotation: true,
            mesh: true,
        }
    }
}

/// Everything the simulator needs besides the drive. Build it, then [`SimConfig::validate`].
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Sample rate [Hz].
    pub fs_hz: f64,
    /// Record length n [samples].
    pub samples: u64,
    /// Kernel length n_s [samples], None: n_s = n.
    pub filter_samples: Option<u64>,
    pub profile: MotionProfile,
    /// Input torque M_in [N·m].
    pub torque_nm: f64,
    pub sdof: Sdof,
    /// Add the δ term of h'' (model-spec §3); off as in the paper.
    pub delta_term: bool,
    pub timing: EventTiming,
    pub weighting: LoadWeighting,
    pub families: Families,
    pub faults: Vec<FaultSpec>,
    pub kinematics: FaultKinematics,
    pub roller_defect: RollerDefect,
    /// Signal-to-noise ratio [dB]; None: no noise.
    pub snr_db: Option<f64>,
    pub seed: u64,
    pub engine: Engine,
}

impl SimConfig {
    /// The paper's Table 2: 4 Hz, 9 N·m, f_n = 140 Hz, ζ = 5e-4, k = 2e13 N/m,
    /// n = n_s = 4e5, f_s = 20 kHz, rotation and mesh events, SNR 0 dB.
    pub fn table2() -> Self {
        Self {
            fs_hz: 2e4,
            samples: 400_000,
            filter_samples: None,
            profile: MotionProfile::Constant { speed_hz: 4.0 },
            torque_nm: 9.0,
            sdof: Sdof::table2(),
            delta_term: false,
            timing: EventTiming::FirstAfter,
            weighting: LoadWeighting::Simplified,
            families: Families::default(),
            faults: Vec::new(),
            kinematics: FaultKinematics::Kinematic,
            roller_defect: RollerDefect::Fixed,
            snr_db: Some(0.0),
            seed: 1,
            engine: Engine::Auto,
        }
    }

    /// The paper's Table 3: Table 2 with f_n = 1000 Hz, n = n_s = 1.6e5, no noise, and
    /// the speed pattern repeated 5 times per revolution (model-spec §7).
    pub fn table3() -> Self {
        Self {
            samples: 160_000,
            profile: MotionProfile::table3(),
            sdof: Sdof {
                natural_hz: 1000.0,
                ..Sdof::table2()
            },
            snr_db: None,
            ..Self::table2()
        }
    }

    /// n_s.
    pub fn kernel_len(&self) -> u64 {
        self.filter_samples.unwrap_or(self.samples)
    }

    /// Checks every value; the error names the key (as in a scenario file) and the range.
    pub fn validate(&self, drive: &DriveGeometry) -> Result<(), InvalidValue> {
        let bad = |key: &'static str, value: String, allowed: String| InvalidValue {
            key,
            value,
            allowed,
        };
        if !(self.fs_hz.is_finite() && self.fs_hz > 0.0) {
            return Err(bad(
                "fs_hz",
                format!("{:?}", self.fs_hz),
                "allowed: a finite rate > 0 Hz".into(),
            ));
        }
        if self.samples < 1 || self.samples > MAX_SAMPLES {
            return Err(bad(
                "samples",
                format!("{:?}", self.samples),
                format!("allowed: 1 to {MAX_SAMPLES}"),
            ));
        }
        if let Some(ns) = self.filter_samples
            && (ns < 1 || ns > self.samples)
        {
            return Err(bad(
                "filter_samples",
                format!("{:?}", ns),
                format!("allowed: 1 to samples = {} (n_s ≤ n)", self.samples),
            ));
        }
        let sd = &self.sdof;
        if !(sd.natural_hz.is_finite() && sd.natural_hz > 0.0 && sd.natural_hz < self.fs_hz / 2.0) {
            return Err(bad(
                "sdof.natural_hz",
                format!("{:?}", sd.natural_hz),
                format!("allowed: 0 < f_n < f_s/2 = {} Hz", self.fs_hz / 2.0),
            ));
        }
        if !(sd.damping_ratio.is_finite() && sd.damping_ratio > 0.0 && sd.damping_ratio < 1.0) {
            return Err(bad(
                "sdof.damping_ratio",
                format!("{:?}", sd.damping_ratio),
                "allowed: 0 < ζ < 1 (Eq. 15 is the underdamped response)".into(),
            ));
        }
        if !(sd.stiffness_n_per_m.is_finite()
            && sd.stiffness_n_per_m > 0.0
            && sd.coefficients().0.is_finite())
        {
            return Err(bad(
                "sdof.stiffness_n_per_m",
                format!("{:?}", sd.stiffness_n_per_m),
                "allowed: a finite stiffness > 0 N/m with ω_n³/k finite".into(),
            ));
        }
        if !(self.torque_nm.is_finite() && self.torque_nm.abs() <= 1e9) {
            return Err(bad(
                "torque_nm",
                format!("{:?}", self.torque_nm),
                "allowed: a finite torque, |M_in| ≤ 1e9 N·m".into(),
            ));
        }
        let vmax = self.profile.max_abs_speed_hz();
        if !(vmax.is_finite() && vmax <= 1e5) {
            return Err(bad(
                "profile",
                format!("{:?}", vmax),
                "allowed: speeds of at most 1e5 Hz in magnitude".into(),
            ));
        }
        if let Some(snr) = self.snr_db
            && !(snr.is_finite() && snr.abs() <= 300.0)
        {
            return Err(bad(
                "noise.snr_db",
                format!("{:?}", snr),
                "allowed: −300 to 300 dB, or `inf` for no noise".into(),
            ));
        }
        for f in &self.faults {
            if f.discs < 1 || f.discs > drive.discs {
                return Err(bad(
                    "faults.discs",
                    format!("{:?}", f.discs),
                    format!("allowed: 1 to Z_D = {}", drive.discs),
                ));
            }
            if !(f.severity.is_finite() && f.severity >= 0.0 && f.severity <= 1e6) {
                return Err(bad(
                    "faults.severity",
                    format!("{:?}", f.severity),
                    "allowed: 0 to 1e6 (1 = the largest contact force)".into(),
                ));
            }
            let parts = drive.part_count(f.kind);
            if !(1..=parts).contains(&f.position) {
                return Err(bad(
                    match f.kind {
                        FaultKind::HousingPin => "faults.pin",
                        FaultKind::DiscLobe => "faults.lobe",
                        FaultKind::OutputRoller => "faults.roller",
                    },
                    format!("{:?}", f.position),
                    format!(
                        "allowed: 1 to {parts} (the drive's {}s)",
                        FaultSpec::position_key(f.kind)
                    ),
                ));
            }
            if !(f.onset_s.is_finite() && f.onset_s >= 0.0) {
                return Err(bad(
                    "faults.onset_s",
                    format!("{:?}", f.onset_s),
                    "allowed: a time ≥ 0 s".into(),
                ));
            }
        }
        let full = self.kernel_len() == self.samples;
        if self.engine == Engine::Recursion && !full {
            return Err(bad(
                "engine",
                "recursion".into(),
                "the recursion computes n_s = n only: drop `filter_samples` or use engine = fft"
                    .into(),
            ));
        }
        if self.timing == EventTiming::Exact && (self.engine == Engine::Fft || !full) {
            return Err(bad(
                "timing",
                "exact".into(),
                "exact event times need the recursion (engine = auto or recursion, n_s = n)".into(),
            ));
        }
        Ok(())
    }
}

/// A value out of range; `key` is the scenario key (the CLI maps it to its flag).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{key}` = {value}: {allowed}")]
pub struct InvalidValue {
    pub key: &'static str,
    pub value: String,
    pub allowed: String,
}

/// A simulated record.
#[derive(Debug, Clone, PartialEq)]
pub struct Simulation {
    pub fs_hz: f64,
    /// Acceleration [model units], noise included.
    pub accel: Vec<f64>,
    /// Input-shaft angle [rad], unwrapped, θ(0) = 0.
    pub angle_rad: Vec<f64>,
    /// Input torque [N·m] (constant).
    pub torque_nm: f64,
    /// Mean square of the clean signal.
    pub clean_mean_square: f64,
    /// Standard deviation of the added noise (0 without noise).
    pub noise_sigma: f64,
    /// The engine that ran.
    pub engine: Engine,
}

/// How one train's events are weighted.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Source {
    /// The simplified weight, or the severity factor under the full weighting.
    weight_n: f64,
    onset_s: f64,
    what: EventSource,
}

/// The event trains and weights of a configuration.
fn sources(drive: &DriveGeometry, cfg: &SimConfig) -> (Vec<TrainTurns>, Vec<Source>) {
    let full = cfg.weighting == LoadWeighting::Full;
    let f = ReferenceForces::simplified(drive, cfg.torque_nm);
    // Under the full weighting the per-event force is computed at the event's angle
    // and `weight_n` is only the severity factor.
    let pick = |simplified: f64, factor: f64| if full { factor } else { simplified * factor };
    let mut trains = Vec::new();
    let mut src = Vec::new();
    if cfg.families.rotation {
        trains.push(TrainTurns::from_train(&drive.rotation_train()));
        src.push(Source {
            weight_n: pick(f.rotation_n, 1.0),
            onset_s: 0.0,
            what: EventSource::Rotation,
        });
    }
    if cfg.families.mesh {
        trains.push(TrainTurns::from_train(&drive.mesh_train()));
        src.push(Source {
            weight_n: pick(f.max_pin_n, 1.0),
            onset_s: 0.0,
            what: EventSource::Mesh,
        });
    }
    for fault in &cfg.faults {
        for t in drive.fault_trains_at(
            fault.kind,
            fault.discs,
            cfg.kinematics,
            cfg.roller_defect,
            fault.position,
        ) {
            let disc = t.disc.unwrap_or(0);
            let (reference, what) = match fault.kind {
                FaultKind::HousingPin | FaultKind::DiscLobe => {
                    (f.max_pin_n, EventSource::PinContact { disc })
                }
                FaultKind::OutputRoller => (f.max_roller_n, EventSource::RollerContact { disc }),
            };
            trains.push(TrainTurns::from_train(&t));
            src.push(Source {
                weight_n: pick(reference, fault.severity),
                onset_s: fault.onset_s,
                what,
            });
        }
    }
    (trains, src)
}

/// Weighted events placed on samples: the part landing on the sample that ends the
/// interval (`at_end`) and on the sample that starts it (`at_start`, timing b and c),
/// plus for exact timing the complex recursion input at the end sample.
#[derive(Debug, Default, Clone, Copy)]
struct Placed {
    at_start: f64,
    at_end: f64,
    exact: Complex64,
}

/// The force of one event: constant (simplified), or the §3 loads at its crank angle.
fn event_weight(full: Option<&DriveGeometry>, torque_nm: f64, s: &Source, e: &Event) -> f64 {
    match full {
        None => s.weight_n,
        Some(g) => s.weight_n * full_weight(g, torque_nm, s.what, std::f64::consts::TAU * e.turns),
    }
}

fn place(timing: EventTiming, e: &Event, w: f64, g: Complex64, pole_dt: Complex64, p: &mut Placed) {
    match timing {
        EventTiming::FirstAfter => p.at_end += w,
        EventTiming::Nearest => {
            if e.frac >= 0.5 {
                p.at_end += w
            } else {
                p.at_start += w
            }
        }
        EventTiming::Linear => {
            p.at_end += w * e.frac;
            p.at_start += w * (1.0 - e.frac);
        }
        EventTiming::Exact => {
            // The δ-term (if on) still uses the first-after sample.
            p.at_end += w;
            p.exact += g * w * (pole_dt * (1.0 - e.frac)).exp();
        }
    }
}

/// A streaming simulator: state carried across [`Simulator::next_batch`] calls.
#[derive(Debug, Clone)]
pub struct Simulator {
    fs_hz: f64,
    /// The drive, for the full load weighting (None: simplified constant weights).
    full_loads: Option<DriveGeometry>,
    profile: MotionProfile,
    torque_nm: f64,
    timing: EventTiming,
    scanner: EventScanner,
    sources: Vec<Source>,
    rho: Complex64,
    g: Complex64,
    pole_dt: Complex64,
    delta_gain: f64,
    z: Complex64,
    /// Index of the next sample to emit.
    next: u64,
    /// Time of sample `next` is `(next + shift)/fs`: negative while a running start
    /// ([`Simulator::new_running`]) plays the time before sample 0, else 0.
    shift: i64,
    /// Angle of sample `next` [rev].
    turns_next: f64,
    /// Weight already placed on sample `next` and its exact-time input.
    carry: f64,
    carry_exact: Complex64,
    rng: ChaCha8Rng,
    noise_sigma: f64,
    x_buf: Vec<f64>,
    exact_buf: Vec<Complex64>,
    turns_buf: Vec<f64>,
    end_buf: Vec<f64>,
    start_buf: Vec<f64>,
}

impl Simulator {
    /// A stream of the configured model. With `snr_db` set, σ is fixed from a clean pass
    /// over `cfg.samples` samples, so the stream's first `samples` equal [`simulate`]'s
    /// with the recursion engine.
    pub fn new(drive: &DriveGeometry, cfg: &SimConfig) -> Result<Self, InvalidValue> {
        cfg.validate(drive)?;
        let mut sim = Self::build(drive, cfg);
        if let Some(snr) = cfg.snr_db {
            let mut clean = Self::build(drive, cfg);
            let ms = clean.mean_square(cfg.samples as usize);
            sim.noise_sigma = (ms / 10f64.powf(snr / 10.0)).sqrt();
        }
        Ok(sim)
    }

    /// A stream of a drive that **has been running** before sample 0: the structure is
    /// in the steady state of its excitation, not at rest. [`Simulator::new`] starts the
    /// SDOF at rest (as the paper's records do), so its first seconds carry the free
    /// decay of the resonance: with the table-2 ζ = 5e-4 (τ = 1/(ζ·ω_n) = 2.3 s) a
    /// ringing at f_n that, at a speed where f_n/speed is not an integer order, lies
    /// between the drive's lines for about five time constants. Here the time before
    /// sample 0 is played first (the profile held at its start, faults present from
    /// the start included) until that free response is under 1e-9 of its start
    /// ([`Simulator::settle_samples`]), without noise; the stream then starts at t = 0
    /// with the same angles, events and noise as [`Simulator::new`]'s.
    pub fn new_running(drive: &DriveGeometry, cfg: &SimConfig) -> Result<Self, InvalidValue> {
        cfg.validate(drive)?;
        let mut sim = Self::build_running(drive, cfg);
        if let Some(snr) = cfg.snr_db {
            let mut clean = Self::build_running(drive, cfg);
            let ms = clean.mean_square(cfg.samples as usize);
            sim.noise_sigma = (ms / 10f64.powf(snr / 10.0)).sqrt();
        }
        Ok(sim)
    }

    /// Samples after which the SDOF's free response has decayed to 1e-9 of its start
    /// (|ρ|^n ≤ 1e-9), at most 2^24.
    pub fn settle_samples(cfg: &SimConfig) -> u64 {
        let r = cfg.sdof.pole_step(cfg.fs_hz).norm();
        if !(r > 0.0 && r < 1.0) {
            return 1 << 24;
        }
        ((1e-9f64).ln() / r.ln())
            .ceil()
            .clamp(0.0, (1u64 << 24) as f64) as u64
    }

    fn build_running(drive: &DriveGeometry, cfg: &SimConfig) -> Self {
        let p = Self::settle_samples(cfg);
        let mut sim = Self::build_at(drive, cfg, -(p as i64));
        let mut x = vec![0.0; 8192];
        let mut a = vec![0.0; 8192];
        let mut left = p;
        while left > 0 {
            let m = (left as usize).min(x.len());
            sim.next_batch(m, &mut x[..m], &mut a[..m]);
            left -= m as u64;
        }
        sim.next = 0;
        sim.shift = 0;
        sim
    }

    fn build(drive: &DriveGeometry, cfg: &SimConfig) -> Self {
        Self::build_at(drive, cfg, 0)
    }

    /// A stream whose sample 0 is at time `shift/fs` (shift ≤ 0).
    fn build_at(drive: &DriveGeometry, cfg: &SimConfig, shift: i64) -> Self {
        let (trains, sources) = sources(drive, cfg);
        let mut scanner = EventScanner::new(trains);
        let g = cfg.sdof.residue();
        let pole_dt = cfg.sdof.pole() / cfg.fs_hz;
        let turns0 = cfg.profile.turns(shift as f64 / cfg.fs_hz);
        let full_loads = (cfg.weighting == LoadWeighting::Full).then(|| drive.clone());
        let torque = cfg.torque_nm;
        let mut start = Placed::default();
        scanner.push(turns0, |e| {
            let s = &sources[e.train];
            if s.onset_s <= 0.0 {
                // Events on sample 0 itself: frac = 1 puts them on sample 0 for every rule.
                let w = event_weight(full_loads.as_ref(), torque, s, &e);
                place(cfg.timing, &e, w, g, pole_dt, &mut start);
            }
        });
        Self {
            fs_hz: cfg.fs_hz,
            full_loads,
            profile: cfg.profile.clone(),
            torque_nm: cfg.torque_nm,
            timing: cfg.timing,
            scanner,
            sources,
            rho: cfg.sdof.pole_step(cfg.fs_hz),
            g,
            pole_dt,
            delta_gain: if cfg.delta_term {
                cfg.sdof.delta_gain(cfg.fs_hz)
            } else {
                0.0
            },
            z: Complex64::new(0.0, 0.0),
            next: 0,
            shift,
            turns_next: turns0,
            carry: start.at_end,
            carry_exact: start.exact,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            noise_sigma: 0.0,
            x_buf: Vec::new(),
            exact_buf: Vec::new(),
            turns_buf: Vec::new(),
            end_buf: Vec::new(),
            start_buf: Vec::new(),
        }
    }

    fn mean_square(&mut self, n: usize) -> f64 {
        let mut acc = 0.0;
        let mut y = vec![0.0; 8192.min(n.max(1))];
        let mut a = vec![0.0; y.len()];
        let mut left = n;
        while left > 0 {
            let m = left.min(y.len());
            self.next_batch(m, &mut y[..m], &mut a[..m]);
            acc += chunked_sum_sq(&y[..m]);
            left -= m;
        }
        acc / n.max(1) as f64
    }

    /// σ of the added noise.
    pub fn noise_sigma(&self) -> f64 {
        self.noise_sigma
    }

    /// Sets σ of the added noise (0: none).
    pub fn set_noise_sigma(&mut self, sigma: f64) {
        self.noise_sigma = if sigma.is_finite() {
            sigma.max(0.0)
        } else {
            0.0
        };
    }

    /// Sample rate [Hz].
    pub fn fs_hz(&self) -> f64 {
        self.fs_hz
    }

    /// Input torque [N·m].
    pub fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Index of the next sample `next_batch` will write.
    pub fn position(&self) -> u64 {
        self.next
    }

    /// Writes the next `n` samples: acceleration and unwrapped shaft angle [rad].
    /// Both slices must hold at least `n` values; fewer are written otherwise.
    pub fn next_batch(&mut self, n: usize, out_accel: &mut [f64], out_angle: &mut [f64]) {
        let n = n.min(out_accel.len()).min(out_angle.len());
        self.fill_skeleton(n, out_angle);
        let use_x = self.timing != EventTiming::Exact;
        let (rho, g, dg) = (self.rho, self.g, self.delta_gain);
        let mut z = self.z;
        if use_x {
            for ((y, &x), _) in out_accel[..n].iter_mut().zip(&self.x_buf).zip(0..n) {
                z = rho * z + g * x;
                *y = z.re + dg * x;
            }
        } else {
            for ((y, &x), &ex) in out_accel[..n]
                .iter_mut()
                .zip(&self.x_buf)
                .zip(&self.exact_buf)
            {
                z = rho * z + ex;
                *y = z.re + dg * x;
            }
        }
        self.z = z;
        if self.noise_sigma > 0.0 {
            for y in &mut out_accel[..n] {
                let v: f64 = StandardNormal.sample(&mut self.rng);
                *y += self.noise_sigma * v;
            }
        }
    }

    /// Angles of the next `n` samples into `out_angle`, the skeleton into `x_buf`
    /// (and `exact_buf`); advances the event state by `n` samples.
    ///
    /// Sample `next + b` collects the part of the events of the interval that ends on it
    /// (`end_buf[b]`, the first entry being the carry from the previous call) and the
    /// part of the interval that starts on it (`start_buf[b]`, timing b and c). Both are
    /// summed train by train, so the bits do not depend on how a stream is batched.
    fn fill_skeleton(&mut self, n: usize, out_angle: &mut [f64]) {
        let exact = self.timing == EventTiming::Exact;
        self.turns_buf.resize(n, 0.0);
        self.profile.fill_turns_at(
            self.next as i64 + self.shift + 1,
            self.fs_hz,
            &mut self.turns_buf[..n],
        );
        self.end_buf.clear();
        self.end_buf.resize(n + 1, 0.0);
        self.end_buf[0] = self.carry;
        self.start_buf.clear();
        self.start_buf.resize(n, 0.0);
        self.exact_buf.clear();
        if exact {
            self.exact_buf.resize(n + 1, Complex64::new(0.0, 0.0));
            self.exact_buf[0] = self.carry_exact;
        }
        let (g, pole_dt, timing) = (self.g, self.pole_dt, self.timing);
        let fs = self.fs_hz;
        let first = self.next;
        let shift = self.shift;
        let sources = &self.sources;
        let full = self.full_loads.as_ref();
        let torque = self.torque_nm;
        let (end_buf, start_buf, exact_buf) =
            (&mut self.end_buf, &mut self.start_buf, &mut self.exact_buf);
        self.scanner.scan_batch(&self.turns_buf[..n], |b, e| {
            let s = &sources[e.train];
            // Interval (t_i, t_{i+1}] with i = first + b.
            if s.onset_s > 0.0
                && (((first + b as u64) as i64 + shift) as f64 + e.frac) / fs < s.onset_s
            {
                return;
            }
            let w = event_weight(full, torque, s, &e);
            let mut p = Placed::default();
            place(timing, &e, w, g, pole_dt, &mut p);
            start_buf[b] += p.at_start;
            end_buf[b + 1] += p.at_end;
            if exact {
                exact_buf[b + 1] += p.exact;
            }
        });
        self.x_buf.clear();
        self.x_buf.extend(
            self.end_buf[..n]
                .iter()
                .zip(&self.start_buf)
                .map(|(e, s)| e + s),
        );
        if n > 0 {
            out_angle[0] = std::f64::consts::TAU * self.turns_next;
            for (o, t) in out_angle[1..n].iter_mut().zip(&self.turns_buf) {
                *o = std::f64::consts::TAU * t;
            }
            self.turns_next = self.turns_buf[n - 1];
        }
        self.carry = self.end_buf[n];
        if exact {
            self.carry_exact = self.exact_buf[n];
        }
        self.next = first + n as u64;
    }

    /// The weighted event skeleton x (Eq. 14's input) of the next `n` samples, and their
    /// angles; advances the stream without filtering (for the FFT engine and tests).
    pub fn next_skeleton(&mut self, n: usize, out_x: &mut [f64], out_angle: &mut [f64]) {
        let n = n.min(out_x.len()).min(out_angle.len());
        self.fill_skeleton(n, out_angle);
        out_x[..n].copy_from_slice(&self.x_buf[..n]);
    }
}

/// Σy², summed per 8192-sample chunk in the same order as a stream's clean pass, so
/// the one-shot and the stream derive bit-identical noise levels.
fn chunked_sum_sq(y: &[f64]) -> f64 {
    y.chunks(8192)
        .map(|c| c.iter().map(|v| v * v).sum::<f64>())
        .fold(0.0, |a, b| a + b)
}

/// Runs the exact recursion over a given skeleton: `y_i = Re z_i`,
/// `z_i = ρ z_{i−1} + G x_i`, starting from (and updating) `state`.
pub fn recursive_filter(sdof: &Sdof, fs_hz: f64, x: &[f64], y: &mut [f64], state: &mut Complex64) {
    let rho = sdof.pole_step(fs_hz);
    let g = sdof.residue();
    let mut z = *state;
    for (yi, &xi) in y.iter_mut().zip(x) {
        z = rho * z + g * xi;
        *yi = z.re;
    }
    *state = z;
}

/// Simulates one record (see the module docs).
pub fn simulate(drive: &DriveGeometry, cfg: &SimConfig) -> Result<Simulation, InvalidValue> {
    cfg.validate(drive)?;
    let n = cfg.samples as usize;
    let ns = cfg.kernel_len() as usize;
    let engine = match cfg.engine {
        Engine::Auto if ns == n => Engine::Recursion,
        Engine::Auto => Engine::Fft,
        e => e,
    };
    let mut sim = Simulator::build(drive, cfg);
    let mut accel = vec![0.0; n];
    let mut angle = vec![0.0; n];
    // Work in cache-sized batches; a stream's bits do not depend on the batching.
    const BATCH: usize = 8192;
    match engine {
        Engine::Fft => {
            let mut x = vec![0.0; n];
            for (xs, a) in x.chunks_mut(BATCH).zip(angle.chunks_mut(BATCH)) {
                sim.next_skeleton(xs.len(), xs, a);
            }
            let kernel = cfg.sdof.samples(cfg.fs_hz, ns);
            let mut ola = OverlapAdd::new(&kernel, n);
            ola.process(&x, &mut accel);
            if cfg.delta_term {
                let dg = cfg.sdof.delta_gain(cfg.fs_hz);
                for (y, xi) in accel.iter_mut().zip(&x) {
                    *y += dg * xi;
                }
            }
        }
        _ => {
            for (y, a) in accel.chunks_mut(BATCH).zip(angle.chunks_mut(BATCH)) {
                sim.next_batch(y.len(), y, a);
            }
        }
    }
    let ms = chunked_sum_sq(&accel) / n as f64;
    let mut sigma = 0.0;
    if let Some(snr) = cfg.snr_db {
        sigma = (ms / 10f64.powf(snr / 10.0)).sqrt();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        for y in &mut accel {
            let v: f64 = StandardNormal.sample(&mut rng);
            *y += sigma * v;
        }
    }
    Ok(Simulation {
        fs_hz: cfg.fs_hz,
        accel,
        angle_rad: angle,
        torque_nm: cfg.torque_nm,
        clean_mean_square: ms,
        noise_sigma: sigma,
        engine,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use realfft::RealFftPlanner;

    fn drive() -> DriveGeometry {
        DriveGeometry::fca25g29()
    }

    fn clean_table2() -> SimConfig {
        SimConfig {
            snr_db: None,
            ..SimConfig::table2()
        }
    }

    /// Single-sided peak amplitudes 2|Y_k|/n.
    fn amplitudes(y: &[f64]) -> Vec<f64> {
        let n = y.len();
        let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
        let mut inp = y.to_vec();
        let mut out = fft.make_output_vec();
        fft.process(&mut inp, &mut out).unwrap();
        out.iter().map(|c| 2.0 * c.norm() / n as f64).collect()
    }

    fn rel(a: &[f64], b: &[f64]) -> f64 {
        let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter()
            .zip(b)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
            / scale
    }

    #[test]
    fn table2_spectrum_matches_model_spec() {
        let sim = simulate(&drive(), &clean_table2()).unwrap();
        assert_eq!(sim.engine, Engine::Recursion);
        let amp = amplitudes(&sim.accel);
        let df = 2e4 / 4e5;
        for (hz, want) in [
            (4.0, 8.298e-4),
            (8.0, 8.319e-4),
            (140.0, 0.8293),
            (240.0, 3.301e-3),
            (480.0, 5.953e-4),
            (720.0, 2.518e-4),
        ] {
            let got = amp[(hz / df) as usize];
            assert!((got / want - 1.0).abs() < 0.01, "{hz} Hz: {got} vs {want}");
        }
        let rms = sim.clean_mean_square.sqrt();
        assert!((rms / 0.6008 - 1.0).abs() < 1e-3, "rms {rms}");
        let mean = sim.accel.iter().sum::<f64>() / sim.accel.len() as f64;
        assert!((mean / -3.20e-3 - 1.0).abs() < 0.01, "mean {mean}");
        // Lines at the rotation and mesh orders stand above the bins beside them.
        for hz in [4.0, 240.0, 480.0, 720.0] {
            let k = (hz / df) as usize;
            assert!(
                amp[k] > 5.0 * amp[k + 3] && amp[k] > 5.0 * amp[k - 3],
                "{hz} Hz"
            );
        }
    }

    #[test]
    fn table3_order_spectrum_matches_model_spec() {
        // Model-spec §7: linear resampling at 4096 points/rev over revolutions 2–23
        // (1-based, i.e. angle 1..23 rev), single-sided amplitudes, ±5%.
        let sim = simulate(&drive(), &SimConfig::table3()).unwrap();
        let turns: Vec<f64> = sim
            .angle_rad
            .iter()
            .map(|a| a / std::f64::consts::TAU)
            .collect();
        let (r0, revs, per_rev) = (1usize, 22usize, 4096usize);
        let mut res = Vec::with_capacity(revs * per_rev);
        let mut j = 0;
        for q in 0..revs * per_rev {
            let t = r0 as f64 + q as f64 / per_rev as f64;
            while turns[j + 1] < t {
                j += 1;
            }
            let f = (t - turns[j]) / (turns[j + 1] - turns[j]);
            res.push(sim.accel[j] + f * (sim.accel[j + 1] - sim.accel[j]));
        }
        let amp = amplitudes(&res);
        for (order, want, tol) in [
            (1.0, 0.0111, 0.10),
            (5.0, 0.0536, 0.05),
            (10.0, 0.0230, 0.05),
            (55.0, 0.064, 0.05),
            (60.0, 0.306, 0.05),
            (65.0, 0.063, 0.05),
            (120.0, 0.406, 0.05),
            (180.0, 1.03, 0.05),
        ] {
            let got = amp[(order * revs as f64) as usize];
            assert!(
                (got / want - 1.0).abs() < tol,
                "order {order}: {got} vs {want}"
            );
        }
        // The pattern line at order 5 stands out of its neighbourhood.
        let k5 = 5 * revs;
        assert!(amp[k5] > 5.0 * amp[k5 + 11] && amp[k5] > 5.0 * amp[k5 - 11]);
    }

    #[test]
    fn fft_engine_equals_recursion() {
        let rec = simulate(&drive(), &clean_table2()).unwrap();
        let fft = simulate(
            &drive(),
            &SimConfig {
                engine: Engine::Fft,
                ..clean_table2()
            },
        )
        .unwrap();
        assert_eq!(fft.engine, Engine::Fft);
        let e = rel(&fft.accel, &rec.accel);
        assert!(e < 1e-9, "relative error {e}");
        assert_eq!(fft.angle_rad, rec.angle_rad);
    }

    #[test]
    fn truncated_kernel_equals_direct_convolution() {
        let cfg = SimConfig {
            samples: 6000,
            filter_samples: Some(700),
            faults: vec![FaultSpec {
                kind: FaultKind::DiscLobe,
                discs: 1,
                severity: 2.0,
                onset_s: 0.05,
                position: 1,
            }],
            ..clean_table2()
        };
        let sim = simulate(&drive(), &cfg).unwrap();
        assert_eq!(sim.engine, Engine::Fft);
        let mut s = Simulator::build(&drive(), &cfg);
        let mut x = vec![0.0; 6000];
        let mut a = vec![0.0; 6000];
        s.next_skeleton(6000, &mut x, &mut a);
        let kernel = cfg.sdof.samples(cfg.fs_hz, 700);
        let d = super::super::convolve::direct_convolution(&x, &kernel);
        assert!(rel(&sim.accel, &d) < 1e-9);
    }

    /// The running start (issue 11, the first blocks' false alarms): at 8 Hz the table-2
    /// resonance (140 Hz, ζ = 5e-4) is order 17.5, between the lines. Started at rest,
    /// the first second carries the resonance's free decay (τ = 2.3 s); started running,
    /// it is the steady state: its energy equals a later second's, and the angles, the
    /// events and the noise are those of the stream started at rest.
    #[test]
    fn a_running_start_is_in_the_steady_state_from_sample_0() {
        let fs = 5120.0;
        let cfg = SimConfig {
            fs_hz: fs,
            samples: (60.0 * fs) as u64,
            profile: MotionProfile::Constant { speed_hz: 8.0 },
            snr_db: None,
            ..SimConfig::table2()
        };
        let second = |sim: &mut Simulator| {
            let n = fs as usize;
            let (mut x, mut a) = (vec![0.0; n], vec![0.0; n]);
            let mut ms = Vec::new();
            for _ in 0..40 {
                sim.next_batch(n, &mut x, &mut a);
                ms.push(x.iter().map(|v| v * v).sum::<f64>() / n as f64);
            }
            ms
        };
        let rest = second(&mut Simulator::new(&drive(), &cfg).unwrap());
        let run = second(&mut Simulator::new_running(&drive(), &cfg).unwrap());
        let steady = run[39];
        assert!(
            rest[0] > 1.5 * steady,
            "at rest: {:.3e} vs steady {steady:.3e}",
            rest[0]
        );
        for (k, m) in run.iter().enumerate() {
            assert!(
                (m / steady - 1.0).abs() < 1e-3,
                "second {k}: {m:.4e} vs {steady:.4e}"
            );
        }
        // After the free decay both starts agree; the angles and the noise always do.
        assert!((rest[39] / steady - 1.0).abs() < 1e-6);
        let noisy = SimConfig {
            snr_db: Some(10.0),
            samples: 5000,
            ..cfg.clone()
        };
        let (mut a, mut b) = (
            Simulator::new(&drive(), &noisy).unwrap(),
            Simulator::new_running(&drive(), &noisy).unwrap(),
        );
        let (mut xa, mut aa, mut xb, mut ab) = (
            vec![0.0; 5000],
            vec![0.0; 5000],
            vec![0.0; 5000],
            vec![0.0; 5000],
        );
        a.next_batch(5000, &mut xa, &mut aa);
        b.next_batch(5000, &mut xb, &mut ab);
        assert_eq!(aa, ab);
        assert_eq!(b.position(), 5000);
        // σ is set on the steady signal: lower than on one that starts ringing.
        assert!(b.noise_sigma() > 0.0 && b.noise_sigma() < a.noise_sigma());
    }

    #[test]
    fn stream_in_batches_equals_one_shot() {
        let cfg = SimConfig {
            samples: 50_000,
            snr_db: Some(10.0),
            profile: MotionProfile::table3(),
            faults: vec![FaultSpec {
                kind: FaultKind::OutputRoller,
                discs: 2,
                severity: 0.7,
                onset_s: 0.5,
                position: 1,
            }],
            ..SimConfig::table2()
        };
        let one = simulate(&drive(), &cfg).unwrap();
        let mut st = Simulator::new(&drive(), &cfg).unwrap();
        assert_eq!(st.noise_sigma(), one.noise_sigma);
        let mut acc = vec![0.0; 50_000];
        let mut ang = vec![0.0; 50_000];
        let mut at = 0;
        for chunk in [1usize, 2, 999, 4096, 7, 30_000].iter().cycle() {
            let m = (*chunk).min(50_000 - at);
            if m == 0 {
                break;
            }
            st.next_batch(m, &mut acc[at..at + m], &mut ang[at..at + m]);
            at += m;
        }
        assert_eq!(acc, one.accel);
        assert_eq!(ang, one.angle_rad);
        // The FFT engine on the same scenario agrees with the stream.
        let fft = simulate(
            &drive(),
            &SimConfig {
                engine: Engine::Fft,
                snr_db: None,
                ..cfg.clone()
            },
        )
        .unwrap();
        let rec = simulate(
            &drive(),
            &SimConfig {
                snr_db: None,
                ..cfg
            },
        )
        .unwrap();
        assert!(rel(&fft.accel, &rec.accel) < 1e-9);
    }

    #[test]
    fn snr_is_met_within_a_tenth_of_a_db_and_seeded() {
        let clean = simulate(&drive(), &clean_table2()).unwrap();
        for snr in [0.0, 20.0, -10.0] {
            let cfg = SimConfig {
                snr_db: Some(snr),
                seed: 42,
                ..SimConfig::table2()
            };
            let noisy = simulate(&drive(), &cfg).unwrap();
            let noise_power = noisy
                .accel
                .iter()
                .zip(&clean.accel)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                / clean.accel.len() as f64;
            let got = 10.0 * (clean.clean_mean_square / noise_power).log10();
            assert!((got - snr).abs() < 0.1, "asked {snr} dB, got {got}");
            let again = simulate(&drive(), &cfg).unwrap();
            assert_eq!(noisy.accel, again.accel);
            let other = simulate(&drive(), &SimConfig { seed: 43, ..cfg }).unwrap();
            assert_ne!(noisy.accel, other.accel);
        }
    }

    /// Events of a fault alone, counted over `revs` revolutions at 4 Hz.
    fn fault_events(
        kind: FaultKind,
        discs: u32,
        kin: FaultKinematics,
        revs: f64,
    ) -> Vec<(u64, f64)> {
        let n = (revs / 4.0 * 2e4) as usize;
        let cfg = SimConfig {
            samples: n as u64,
            families: Families {
                rotation: false,
                mesh: false,
            },
            faults: vec![FaultSpec {
                kind,
                discs,
                severity: 1.0,
                onset_s: 0.0,
                position: 1,
            }],
            kinematics: kin,
            ..clean_table2()
        };
        let mut s = Simulator::build(&drive(), &cfg);
        let mut x = vec![0.0; n];
        let mut a = vec![0.0; n];
        s.next_skeleton(n, &mut x, &mut a);
        x.iter()
            .enumerate()
            .filter(|(_, v)| **v != 0.0)
            .map(|(i, v)| (i as u64, *v))
            .collect()
    }

    #[test]
    fn fault_event_orders_follow_model_spec_section_2() {
        let k = FaultKinematics::Kinematic;
        let w_pin = ReferenceForces::simplified(&drive(), 9.0).max_pin_n;
        // Events per revolution over 58 revolutions (+ the one at θ = 0).
        let per_rev = |kind, discs, kin| {
            let ev = fault_events(kind, discs, kin, 58.0);
            let total: f64 = ev.iter().map(|e| e.1).sum();
            (total / w_pin_or_q(kind) - 1.0) / 58.0
        };
        fn w_pin_or_q(kind: FaultKind) -> f64 {
            let f = ReferenceForces::simplified(&DriveGeometry::fca25g29(), 9.0);
            if kind == FaultKind::OutputRoller {
                f.max_roller_n
            } else {
                f.max_pin_n
            }
        }
        let close = |a: f64, b: f64| (a - b).abs() < 1.5 / 58.0;
        assert!(close(per_rev(FaultKind::HousingPin, 1, k), 1.0));
        assert!(close(per_rev(FaultKind::HousingPin, 3, k), 3.0));
        assert!(close(per_rev(FaultKind::DiscLobe, 1, k), 60.0 / 58.0));
        assert!(close(per_rev(FaultKind::OutputRoller, 1, k), 30.0 / 29.0));
        assert!(close(per_rev(FaultKind::OutputRoller, 3, k), 90.0 / 29.0));
        // Exactly 60 lobe events in 58 revolutions, 348° apart: sample 5000·58·k/60.
        let lobe = fault_events(FaultKind::DiscLobe, 1, k, 58.0);
        assert_eq!(lobe.len(), 60);
        for (j, e) in lobe.iter().enumerate() {
            let at = (5000 * 58 * j as u64).div_ceil(60);
            assert_eq!(e.0, at, "lobe event {j}");
            assert!((e.1 - w_pin).abs() < 1e-9);
        }
        // The paper's printed Eq. 10: 29/30 per revolution.
        assert!(close(
            per_rev(FaultKind::DiscLobe, 1, FaultKinematics::Paper),
            29.0 / 30.0
        ));
        // Pin fault on 3 discs: events 120° apart.
        let pin3 = fault_events(FaultKind::HousingPin, 3, k, 2.0);
        let idx: Vec<u64> = pin3.iter().map(|e| e.0).collect();
        assert_eq!(idx, [0, 1667, 3334, 5000, 6667, 8334]);
    }

    #[test]
    fn onset_and_several_faults() {
        let cfg = SimConfig {
            samples: 40_000,
            families: Families {
                rotation: false,
                mesh: false,
            },
            faults: vec![
                FaultSpec {
                    kind: FaultKind::HousingPin,
                    discs: 1,
                    severity: 1.0,
                    onset_s: 0.9,
                    position: 1,
                },
                FaultSpec {
                    kind: FaultKind::OutputRoller,
                    discs: 1,
                    severity: 0.5,
                    onset_s: 0.0,
                    position: 1,
                },
            ],
            ..clean_table2()
        };
        let mut s = Simulator::build(&drive(), &cfg);
        let mut x = vec![0.0; 40_000];
        let mut a = vec![0.0; 40_000];
        s.next_skeleton(40_000, &mut x, &mut a);
        let f = ReferenceForces::simplified(&drive(), 9.0);
        // Pin events at 1.0 s and 1.5 s only (onset 0.9 s), rollers from the start.
        for (i, &v) in x.iter().enumerate() {
            let pin = i % 5000 == 0 && i >= 18_000;
            let w = if pin { f.max_pin_n } else { 0.0 };
            let roller = v - w;
            assert!(
                roller.abs() < 1e-9 || (roller - 0.5 * f.max_roller_n).abs() < 1e-9,
                "sample {i}: {v}"
            );
        }
        let pins = x
            .iter()
            .filter(|&&v| v > 0.9 * f.max_pin_n && v < 1.1 * f.max_pin_n)
            .count();
        assert!(pins >= 4, "{pins}");
        assert!(
            x[..18_000]
                .iter()
                .all(|&v| v == 0.0 || (v - 0.5 * f.max_roller_n).abs() < 1e-9)
        );
    }

    #[test]
    fn timing_rules_agree_on_table2_lines() {
        let base = simulate(&drive(), &clean_table2()).unwrap();
        let a0 = amplitudes(&base.accel);
        for timing in [
            EventTiming::Nearest,
            EventTiming::Exact,
            EventTiming::Linear,
        ] {
            let sim = simulate(
                &drive(),
                &SimConfig {
                    timing,
                    ..clean_table2()
                },
            )
            .unwrap();
            let a = amplitudes(&sim.accel);
            for hz in [4.0, 140.0, 240.0, 480.0, 720.0] {
                let k = (hz / 0.05) as usize;
                let tol = if timing == EventTiming::Linear {
                    0.01
                } else {
                    1e-3
                };
                assert!(
                    (a[k] / a0[k] - 1.0).abs() < tol,
                    "{timing:?} at {hz} Hz: {} vs {}",
                    a[k],
                    a0[k]
                );
            }
        }
    }

    #[test]
    fn exact_timing_of_a_single_event() {
        // Rotation events at t = 0 and t = 0.2469134 s (between samples 4938 and 4939):
        // the response must be w·s(t) + w·s(t − t_k), sampled.
        let cfg = SimConfig {
            samples: 8000,
            profile: MotionProfile::Piecewise(
                crate::model::profile::PiecewiseLinear::new(&[(0.0, 1.0 / 0.1234567 * 0.5)])
                    .unwrap(),
            ),
            families: Families {
                rotation: true,
                mesh: false,
            },
            timing: EventTiming::Exact,
            ..clean_table2()
        };
        // Speed f: events at t = k/f = k·0.2469134; the first (k=0) at t = 0.
        let sim = simulate(&drive(), &cfg).unwrap();
        let f = ReferenceForces::simplified(&drive(), 9.0).rotation_n;
        let tk = 0.1234567 * 2.0;
        for i in [0usize, 1, 2000, 4938, 4939, 4940, 6000, 7999] {
            let t = i as f64 / 2e4;
            let mut want = f * cfg.sdof.s(t);
            if t >= tk {
                want += f * cfg.sdof.s(t - tk);
            }
            assert!(
                (sim.accel[i] - want).abs() < 1e-9 * f * cfg.sdof.coefficients().0,
                "{i}"
            );
        }
    }

    #[test]
    fn reversal_is_simulated() {
        // 4 Hz → −4 Hz → 4 Hz: one revolution forward, two back, one forward.
        let prof = MotionProfile::Piecewise(
            crate::model::profile::PiecewiseLinear::new(&[(0.0, 4.0), (1.0, -4.0), (2.0, 4.0)])
                .unwrap(),
        );
        let cfg = SimConfig {
            samples: 40_001,
            profile: prof,
            families: Families {
                rotation: false,
                mesh: true,
            },
            ..clean_table2()
        };
        let sim = simulate(&drive(), &cfg).unwrap();
        assert!(
            sim.angle_rad[40_000].abs() < 1e-9,
            "{}",
            sim.angle_rad[40_000]
        );
        assert!((sim.angle_rad[10_000] - TAU_).abs() < 1e-9);
        assert!((sim.angle_rad[30_000] + TAU_).abs() < 1e-9);
        assert!(sim.accel.iter().all(|v| v.is_finite()));
        // Every crossing counts: 60 + 120 + 60 mesh events, plus the one at θ = 0 (the
        // turning points sit exactly on event angles and may add one each).
        let mut s = Simulator::build(&drive(), &cfg);
        let mut x = vec![0.0; 40_001];
        let mut a = vec![0.0; 40_001];
        s.next_skeleton(40_001, &mut x, &mut a);
        let w = ReferenceForces::simplified(&drive(), 9.0).max_pin_n;
        let events = x.iter().sum::<f64>() / w;
        assert!((241.0..=244.0).contains(&events.round()), "{events}");
    }
    const TAU_: f64 = std::f64::consts::TAU;

    #[test]
    fn full_load_weighting_uses_the_crank_angle_of_each_event() {
        let cfg = SimConfig {
            samples: 10_000,
            weighting: LoadWeighting::Full,
            faults: vec![FaultSpec {
                kind: FaultKind::DiscLobe,
                discs: 1,
                severity: 2.0,
                onset_s: 0.0,
                position: 1,
            }],
            ..clean_table2()
        };
        let mut s = Simulator::build(&drive(), &cfg);
        let mut x = vec![0.0; 10_000];
        let mut a = vec![0.0; 10_000];
        s.next_skeleton(10_000, &mut x, &mut a);
        let g = drive();
        // Sample 0: rotation |R| + mesh max P + the lobe fault (2 × max P), all at φ = 0.
        let want0 = full_weight(&g, 9.0, EventSource::Rotation, 0.0) + 3.0 * 299.93;
        assert!((x[0] - want0).abs() < 0.05, "{} vs {want0}", x[0]);
        assert!((x[0] - (4726.9 + 3.0 * 299.93)).abs() < 5.0);
        // The lobe fault's second event is at 348°, a multiple of 6°: max P again; the
        // mesh event there coincides with it.
        let i = (5000.0f64 * 348.0 / 360.0).ceil() as usize;
        assert!((x[i] - 3.0 * 299.93).abs() < 0.05, "{}", x[i]);
        // Simplified and full agree for the mesh at constant torque.
        let simple = SimConfig {
            weighting: LoadWeighting::Simplified,
            ..cfg.clone()
        };
        let mut s2 = Simulator::build(&drive(), &simple);
        let mut x2 = vec![0.0; 10_000];
        s2.next_skeleton(10_000, &mut x2, &mut a);
        assert!((x2[84] - x[84]).abs() < 1e-6 && x[84] > 0.0);
        assert!((x2[0] - (3000.0 + 3.0 * 299.93)).abs() < 0.05);
    }

    #[test]
    fn invalid_configs_are_refused() {
        let d = drive();
        let bad = |c: SimConfig| c.validate(&d).unwrap_err().key;
        assert_eq!(
            bad(SimConfig {
                fs_hz: 0.0,
                ..SimConfig::table2()
            }),
            "fs_hz"
        );
        assert_eq!(
            bad(SimConfig {
                samples: 0,
                ..SimConfig::table2()
            }),
            "samples"
        );
        let mut c = SimConfig::table2();
        c.sdof.natural_hz = 1e4;
        assert_eq!(bad(c), "sdof.natural_hz");
        let mut c = SimConfig::table2();
        c.sdof.damping_ratio = 1.0;
        assert_eq!(bad(c), "sdof.damping_ratio");
        assert_eq!(
            bad(SimConfig {
                filter_samples: Some(10),
                timing: EventTiming::Exact,
                ..SimConfig::table2()
            }),
            "timing"
        );
        assert!(
            Simulator::new(
                &d,
                &SimConfig {
                    samples: 0,
                    ..SimConfig::table2()
                }
            )
            .is_err()
        );
    }
}
