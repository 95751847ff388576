//! Identification of the SDOF kernel {f_n, ζ, k} of Eq. 15 from a healthy recording
//! (paper §2.3 and §4.2, Eq. 12–19; model-spec §6).
//!
//! The excitation is known: the recording's shaft angle and the drive give the event
//! skeleton x ([`healthy_skeleton`], the model's rotation and mesh events with the
//! simplified §4.1 weights, first-sample-after timing), so what is left to fit is the
//! kernel between x and the measured vibration c: minimise ‖c − x∗s(f_n, ζ, k)‖².
//!
//! **Frequency domain, exactly.** The sampled kernel `s_j = Re[G ρ^j]` (the simulator's
//! recursion, [`super::kernel`]) is a second-order digital filter:
//! `S(q) = (b₀ + b₁q)/(1 + a₁q + a₂q²)` with `q = e^{−iω}`, `a₁ = −2Re ρ`, `a₂ = |ρ|²`,
//! `b₀ = Re G`, `b₁ = −Re(Gρ̄)`. On the N-point DFT of the record (N = n, no padding)
//! the truncated convolution obeys, bin by bin and without approximation,
//!
//! ```text
//! C_k = S(q_k)·X_k + (t₀ + t₁ q_k)/A(q_k) + noise,     A(q) = 1 + a₁q + a₂q²,
//! ```
//!
//! where the real t₀, t₁ carry the filter states at the record's two ends (the
//! machine's ringing from before the record began, and the tail cut off at its end).
//! With s = g/k the model is linear in (1/k, t₀, t₁): for each (f_n, ζ) they are solved
//! by linear least squares (variable projection, model-spec §6), and only the projected
//! residual is searched over (f_n, ζ). A noise-free simulation is thus recovered to
//! rounding, and any record length and start state are handled.
//!
//! **Search** (fast, and safe from the spurious minima model-spec §6 warns of):
//! 1. *Locate*: the band-averaged transfer ratio Σ|C|²/Σ|X|² over excited bins
//!    (|X|² ≥ 10 % of the band's median), windows of ±0.05 % of the frequency. Its
//!    highest peaks, and those of the ratio over its own mean within ±10 % of the
//!    frequency (sharp resonances above a steep background), taking turns, give
//!    [`CANDIDATES`] f₀, each with its half-power width as a rough ζ. Steps 2 and 3 run
//!    for each; the fit with the largest F statistic (below) is kept.
//! 2. *Grid*: ζ log-spaced (4 per decade) from ζ₀/10 to 5ζ₀, f_n around f₀ in steps of
//!    ζf₀/2, on a fixed window of bins (decimated for wide resonances).
//! 3. *Levenberg–Marquardt* on (f_n, ln ζ) with the projected residual over all bins
//!    of f_n ± 15 half-widths (ζf_n), central-difference Jacobian; the window is
//!    re-centred and LM rerun until it stops moving (at most three rounds).
//!
//! **Uncertainty**: σ² = ‖r‖²/(2m − 5) over the m complex bins of the window; the
//! covariance of (f_n, ln ζ) is σ²(JᵀJ)⁻¹ with J the Jacobian of the projected residual
//! (which accounts for the linear parameters), that of k from the full five-parameter
//! Jacobian. `residual_rms` is the residual converted to a time-domain RMS,
//! √(‖r‖²/(m·n)): for white noise it estimates the noise σ of the record.
//!
//! **Identifiability** — the verdict is "not identifiable" with a reason, never a
//! wrong number, when: the skeleton has fewer than [`MIN_EVENTS`] events; no bin of the
//! band is excited; fewer than 3 excited bins lie within f_n ± 3ζf_n; the fitted
//! resonance is not significant (F = ‖fit‖²/(5σ²) < [`MIN_F_STATISTIC`]); f_n sits at
//! the band's lower edge (within two half-widths ζf_n of it); ζ sits at a limit of
//! [`ZETA_RANGE`]; 1/k ≤ 0; the record is shorter than one decay time constant
//! 1/(ζω_n) (the resonance is not resolved); the relative standard error of f_n
//! exceeds 0.1 % or that of ζ 10 %. A fit within two half-widths of the band's *upper*
//! edge is an error ([`IdentifyError::ResonanceAboveBand`]): the resonance lies above
//! what the sample rate can show.
//!
//! Conventions: frequencies in Hz, the band is [max(5 Hz, 20 bins), 0.45 f_s]; k in
//! N/m per the recording's acceleration unit (model units for simulated data: Eq. 14
//! has no Δt). The FFT is planned once per record length ([`Identifier::new`]). No I/O.

use std::f64::consts::TAU;
use std::sync::Arc;

use realfft::{RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex64;

use super::kernel::{KernelSign, Sdof};
use super::skeleton::{EventScanner, TrainTurns};
use super::weights::ReferenceForces;
use crate::drive::DriveGeometry;

/// Fewest samples of a record (one DFT block).
pub const MIN_SAMPLES: usize = 256;
/// Fewest events in the skeleton for the record to excite anything.
pub const MIN_EVENTS: usize = 10;
/// The lowest f_n searched [Hz] (and at least 20 bins).
pub const BAND_BOTTOM_HZ: f64 = 5.0;
/// The highest f_n searched, as a fraction of f_s (room for the resonance's upper skirt
/// below Nyquist).
pub const BAND_TOP_FRACTION: f64 = 0.45;
/// The damping ratios the fit may take.
pub const ZETA_RANGE: (f64, f64) = (1e-5, 0.5);
/// Smallest F statistic of the fitted model over the noise for a resonance to count.
pub const MIN_F_STATISTIC: f64 = 30.0;
/// Peaks of the transfer ratio fitted before the most significant fit is kept.
pub const CANDIDATES: usize = 6;
/// Largest relative standard errors of f_n and ζ of an identified fit.
pub const MAX_REL_STDERR: (f64, f64) = (1e-3, 0.1);

/// Why a record cannot be used at all (bad data; the CLI exits 65).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentifyError {
    #[error(
        "the recording is too short for one block: {samples} samples, identify needs at least {min}"
    )]
    TooShort { samples: usize, min: usize },
    #[error(
        "the skeleton has {skeleton} samples and the vibration {vibration}: they must be equally long"
    )]
    LengthMismatch { skeleton: usize, vibration: usize },
    #[error("sample {index} of the vibration is not a finite number")]
    NonFinite { index: usize },
    #[error("sample rate {fs_hz} Hz: must be finite and > 0")]
    BadRate { fs_hz: f64 },
    #[error(
        "the resonance lies at or above the band the sample rate allows: the best fit sits at the \
         band's top, {edge_hz:.1} Hz = {BAND_TOP_FRACTION}·f_s (f_s = {fs_hz} Hz); record at a \
         higher sample rate"
    )]
    ResonanceAboveBand { edge_hz: f64, fs_hz: f64 },
}

/// Torque of the skeleton's weights: one value, or one per sample.
#[derive(Debug, Clone, Copy)]
pub enum Torque<'a> {
    Constant(f64),
    PerSample(&'a [f64]),
}

/// The healthy model's skeleton on a measured angle: rotation and mesh events at their
/// exact angles (found as the simulator finds them, [`EventScanner`]), weighted by the
/// simplified §4.1 forces at the torque of each event's sample, on the first sample at
/// or after the crossing. Returns the skeleton and the number of events.
pub fn healthy_skeleton(
    drive: &DriveGeometry,
    angle_rad: &[f64],
    torque: Torque<'_>,
) -> (Vec<f64>, usize) {
    // The simplified weights are linear in |M_in|: per N·m, scaled per event.
    let unit = ReferenceForces::simplified(drive, 1.0);
    let per_nm = [unit.rotation_n, unit.max_pin_n];
    let trains = vec![
        TrainTurns::from_train(&drive.rotation_train()),
        TrainTurns::from_train(&drive.mesh_train()),
    ];
    let mut scanner = EventScanner::new(trains);
    let turns: Vec<f64> = angle_rad.iter().map(|a| a / TAU).collect();
    let mut x = vec![0.0; angle_rad.len()];
    let mut events = 0usize;
    scanner.scan_batch(&turns, |b, e| {
        let t = match torque {
            Torque::Constant(t) => t,
            Torque::PerSample(v) => v.get(b).copied().unwrap_or(0.0),
        };
        x[b] += per_nm[e.train] * t.abs();
        events += 1;
    });
    (x, events)
}

/// An identified SDOF with its uncertainties and fit statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    pub fn_hz: f64,
    pub zeta: f64,
    /// k [N/m per unit of the vibration]; ≤ 0 or infinite when 1/k came out ≤ 0.
    pub k_n_per_m: f64,
    pub fn_hz_stderr: f64,
    pub zeta_stderr: f64,
    pub k_n_per_m_stderr: f64,
    /// √(‖r‖²/(m·n)): the residual as a time-domain RMS (the noise σ for white noise).
    pub residual_rms: f64,
    /// ‖r‖/‖C‖ over the window.
    pub residual_relative: f64,
    /// F = ‖fit‖²/(5σ²): how far the fitted model stands above the noise.
    pub f_statistic: f64,
    /// The bins fitted [Hz].
    pub window_hz: (f64, f64),
    pub bins: usize,
    /// Residual evaluations spent (grid + LM).
    pub evaluations: usize,
}

/// Measured against fitted spectrum over the fitted window (single-sided peak
/// amplitudes 2|·|/n), for plots.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FitSpectrum {
    pub freq_hz: Vec<f64>,
    pub measured: Vec<f64>,
    pub fitted: Vec<f64>,
}

/// The outcome of [`Identifier::identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    /// True when `fit` passed every rule of the module docs.
    pub identifiable: bool,
    /// Why not, when not identifiable.
    pub reason: Option<String>,
    /// The best fit, when one was made (also when not identifiable, for diagnosis).
    pub fit: Option<Fit>,
    pub spectrum: FitSpectrum,
    /// Events in the skeleton (as counted by the caller, [`healthy_skeleton`]).
    pub events: usize,
}

impl Identification {
    fn not(reason: String, events: usize) -> Self {
        Self {
            identifiable: false,
            reason: Some(reason),
            fit: None,
            spectrum: FitSpectrum::default(),
            events,
        }
    }
}

/// A planned identification for records of one length and sample rate.
pub struct Identifier {
    n: usize,
    fs_hz: f64,
    fft: Arc<dyn RealToComplex<f64>>,
    time_buf: Vec<f64>,
    scratch: Vec<Complex64>,
    c_spec: Vec<Complex64>,
    x_spec: Vec<Complex64>,
}

impl std::fmt::Debug for Identifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Identifier")
            .field("n", &self.n)
            .field("fs_hz", &self.fs_hz)
            .finish()
    }
}

/// The bins of one fitting window and their data.
#[derive(Debug, Clone, Default)]
struct Window {
    freq: Vec<f64>,
    q: Vec<Complex64>,
    c: Vec<Complex64>,
    x: Vec<Complex64>,
    c_norm2: f64,
}

/// The three model columns at one bin: resonance g·X, transient 1/A and q/A.
type Columns = [Complex64; 3];

/// The second-order filter of the unit-stiffness kernel: (a₁, a₂, b₀, b₁).
fn filter_coefficients(fs_hz: f64, fn_hz: f64, zeta: f64) -> (f64, f64, f64, f64) {
    let sd = Sdof {
        natural_hz: fn_hz,
        damping_ratio: zeta,
        stiffness_n_per_m: 1.0,
        sign: KernelSign::Corrected,
    };
    let rho = sd.pole_step(fs_hz);
    let g = sd.residue();
    (-2.0 * rho.re, rho.norm_sqr(), g.re, -(g * rho.conj()).re)
}

fn columns_at(q: Complex64, x: Complex64, coef: (f64, f64, f64, f64)) -> Columns {
    let (a1, a2, b0, b1) = coef;
    let inv_a = 1.0 / (1.0 + q * (a1 + a2 * q));
    [(b0 + b1 * q) * inv_a * x, inv_a, q * inv_a]
}

/// Solves the 3×3 (symmetric) system `g θ = b` by Jacobi scaling and partial pivoting;
/// a negligible pivot sets its unknown to 0 (a degenerate column).
#[allow(
    clippy::needless_range_loop,
    reason = "small dense matrices read clearer by index"
)]
fn solve3(g: [[f64; 3]; 3], b: [f64; 3]) -> [f64; 3] {
    let d: Vec<f64> = (0..3)
        .map(|i| {
            if g[i][i] > 0.0 {
                1.0 / g[i][i].sqrt()
            } else {
                0.0
            }
        })
        .collect();
    let mut m = [[0.0; 4]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = g[i][j] * d[i] * d[j];
        }
        m[i][3] = b[i] * d[i];
    }
    let mut skip = [false; 3];
    for col in 0..3 {
        let piv = (col..3)
            .max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))
            .unwrap_or(col);
        m.swap(col, piv);
        if m[col][col].abs() < 1e-13 {
            skip[col] = true;
            continue;
        }
        for r in 0..3 {
            if r != col {
                let f = m[r][col] / m[col][col];
                for k in col..4 {
                    m[r][k] -= f * m[col][k];
                }
            }
        }
    }
    let mut theta = [0.0; 3];
    for i in 0..3 {
        if !skip[i] {
            theta[i] = m[i][3] / m[i][i] * d[i];
        }
    }
    theta
}

/// Inverts a small symmetric positive matrix (Gauss–Jordan); None if singular.
#[allow(
    clippy::needless_range_loop,
    reason = "small dense matrices read clearer by index"
)]
fn invert(a: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = a.len();
    let mut m: Vec<Vec<f64>> = a
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let mut r = row.clone();
            r.extend((0..n).map(|j| if i == j { 1.0 } else { 0.0 }));
            r
        })
        .collect();
    for col in 0..n {
        let piv = (col..n).max_by(|&x, &y| m[x][col].abs().total_cmp(&m[y][col].abs()))?;
        m.swap(col, piv);
        let p = m[col][col];
        if p.is_nan() || p.abs() <= 1e-300 {
            return None;
        }
        for v in &mut m[col] {
            *v /= p;
        }
        for r in 0..n {
            if r != col {
                let f = m[r][col];
                if f != 0.0 {
                    for k in 0..2 * n {
                        m[r][k] -= f * m[col][k];
                    }
                }
            }
        }
    }
    Some(m.into_iter().map(|r| r[n..].to_vec()).collect())
}

/// One evaluation of the projected problem at (f_n, ζ) on a window.
#[derive(Debug, Clone, Copy)]
struct Projection {
    theta: [f64; 3],
    cost: f64,
}

#[allow(
    clippy::needless_range_loop,
    reason = "small dense matrices read clearer by index"
)]
fn project(w: &Window, fs_hz: f64, fn_hz: f64, zeta: f64) -> Projection {
    let coef = filter_coefficients(fs_hz, fn_hz, zeta);
    let mut g = [[0.0; 3]; 3];
    let mut b = [0.0; 3];
    for ((&q, &x), &c) in w.q.iter().zip(&w.x).zip(&w.c) {
        let u = columns_at(q, x, coef);
        for i in 0..3 {
            for j in i..3 {
                g[i][j] += (u[i] * u[j].conj()).re;
            }
            b[i] += (u[i].conj() * c).re;
        }
    }
    for i in 0..3 {
        for j in 0..i {
            g[i][j] = g[j][i];
        }
    }
    let theta = solve3(g, b);
    let explained: f64 = (0..3).map(|i| theta[i] * b[i]).sum();
    Projection {
        theta,
        cost: (w.c_norm2 - explained).max(0.0),
    }
}

/// The projected residual (re, im per bin) at (f_n, ζ) into `out`; returns θ.
fn residual(w: &Window, fs_hz: f64, fn_hz: f64, zeta: f64, out: &mut Vec<f64>) -> [f64; 3] {
    let theta = project(w, fs_hz, fn_hz, zeta).theta;
    let coef = filter_coefficients(fs_hz, fn_hz, zeta);
    out.clear();
    for ((&q, &x), &c) in w.q.iter().zip(&w.x).zip(&w.c) {
        let u = columns_at(q, x, coef);
        let r = c - (u[0] * theta[0] + u[1] * theta[1] + u[2] * theta[2]);
        out.push(r.re);
        out.push(r.im);
    }
    theta
}

fn norm2(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum()
}

/// Limits of the search for one record.
#[derive(Debug, Clone, Copy)]
struct Band {
    lo_hz: f64,
    hi_hz: f64,
}

impl Band {
    fn clamp(&self, p: [f64; 2]) -> [f64; 2] {
        [
            p[0].clamp(self.lo_hz, self.hi_hz),
            p[1].clamp(ZETA_RANGE.0.ln(), ZETA_RANGE.1.ln()),
        ]
    }
}

/// Levenberg–Marquardt state and counters.
struct Solver<'a> {
    w: &'a Window,
    fs_hz: f64,
    band: Band,
    evaluations: usize,
    r: Vec<f64>,
    rp: Vec<f64>,
    rm: Vec<f64>,
}

impl<'a> Solver<'a> {
    fn new(w: &'a Window, fs_hz: f64, band: Band) -> Self {
        Self {
            w,
            fs_hz,
            band,
            evaluations: 0,
            r: Vec::new(),
            rp: Vec::new(),
            rm: Vec::new(),
        }
    }

    fn cost(&mut self, p: [f64; 2]) -> f64 {
        self.evaluations += 1;
        project(self.w, self.fs_hz, p[0], p[1].exp()).cost
    }

    /// Central-difference Jacobian of the projected residual, column-major (2 columns).
    fn jacobian(&mut self, p: [f64; 2]) -> [Vec<f64>; 2] {
        let zeta = p[1].exp();
        let steps = [(1e-3 * zeta * p[0]).max(1e-9 * p[0]), 1e-3];
        let mut cols = [Vec::new(), Vec::new()];
        for (j, col) in cols.iter_mut().enumerate() {
            let mut pp = p;
            let mut pm = p;
            pp[j] += steps[j];
            pm[j] -= steps[j];
            residual(self.w, self.fs_hz, pp[0], pp[1].exp(), &mut self.rp);
            residual(self.w, self.fs_hz, pm[0], pm[1].exp(), &mut self.rm);
            self.evaluations += 2;
            *col = self
                .rp
                .iter()
                .zip(&self.rm)
                .map(|(a, b)| (a - b) / (2.0 * steps[j]))
                .collect();
        }
        cols
    }

    /// Minimises from `p0`; returns the optimum.
    fn levenberg_marquardt(&mut self, p0: [f64; 2]) -> [f64; 2] {
        let mut p = self.band.clamp(p0);
        let mut cost = self.cost(p);
        let mut lambda = 1e-3;
        for _ in 0..100 {
            residual(self.w, self.fs_hz, p[0], p[1].exp(), &mut self.r);
            self.evaluations += 1;
            let j = self.jacobian(p);
            let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
            let a = [
                [dot(&j[0], &j[0]), dot(&j[0], &j[1])],
                [dot(&j[1], &j[0]), dot(&j[1], &j[1])],
            ];
            let g = [dot(&j[0], &self.r), dot(&j[1], &self.r)];
            if a[0][0].is_nan() || a[1][1].is_nan() || a[0][0] <= 0.0 || a[1][1] <= 0.0 {
                break;
            }
            let mut improved = false;
            for _ in 0..30 {
                let m00 = a[0][0] * (1.0 + lambda);
                let m11 = a[1][1] * (1.0 + lambda);
                let det = m00 * m11 - a[0][1] * a[1][0];
                if det.is_nan() || det == 0.0 {
                    lambda *= 4.0;
                    continue;
                }
                let d0 = -(m11 * g[0] - a[0][1] * g[1]) / det;
                let d1 = -(m00 * g[1] - a[1][0] * g[0]) / det;
                let trial = self.band.clamp([p[0] + d0, p[1] + d1]);
                let c = self.cost(trial);
                if c < cost {
                    let zeta = p[1].exp();
                    let small = ((trial[0] - p[0]) / (zeta * p[0])).abs() < 1e-9
                        && (trial[1] - p[1]).abs() < 1e-9;
                    let flat = cost - c <= 1e-15 * cost;
                    p = trial;
                    cost = c;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = true;
                    if small || flat {
                        return p;
                    }
                    break;
                }
                lambda *= 4.0;
                if lambda > 1e12 {
                    break;
                }
            }
            if !improved {
                break;
            }
        }
        p
    }
}

impl Identifier {
    /// Plans the DFT of records of `n` samples at `fs_hz`.
    pub fn new(n: usize, fs_hz: f64) -> Result<Self, IdentifyError> {
        if !(fs_hz.is_finite() && fs_hz > 0.0) {
            return Err(IdentifyError::BadRate { fs_hz });
        }
        if n < MIN_SAMPLES {
            return Err(IdentifyError::TooShort {
                samples: n,
                min: MIN_SAMPLES,
            });
        }
        let fft = RealFftPlanner::<f64>::new().plan_fft_forward(n);
        Ok(Self {
            n,
            fs_hz,
            time_buf: fft.make_input_vec(),
            scratch: fft.make_scratch_vec(),
            c_spec: fft.make_output_vec(),
            x_spec: fft.make_output_vec(),
            fft,
        })
    }

    fn window(&self, lo_hz: f64, hi_hz: f64, step: usize) -> Window {
        let df = self.fs_hz / self.n as f64;
        let k_lo = (lo_hz / df).ceil().max(1.0) as usize;
        let k_hi = ((hi_hz / df).floor() as usize).min(self.c_spec.len() - 1);
        let mut w = Window::default();
        let mut k = k_lo;
        while k <= k_hi {
            let phase = -TAU * k as f64 / self.n as f64;
            w.freq.push(k as f64 * df);
            w.q.push(Complex64::from_polar(1.0, phase));
            w.c.push(self.c_spec[k]);
            w.x.push(self.x_spec[k]);
            w.c_norm2 += self.c_spec[k].norm_sqr();
            k += step.max(1);
        }
        w
    }

    /// Identifies the kernel between skeleton `x` and vibration `c` (equally long, as
    /// planned). `events` is the skeleton's event count ([`healthy_skeleton`]).
    pub fn identify(
        &mut self,
        x: &[f64],
        c: &[f64],
        events: usize,
    ) -> Result<Identification, IdentifyError> {
        if x.len() != c.len() {
            return Err(IdentifyError::LengthMismatch {
                skeleton: x.len(),
                vibration: c.len(),
            });
        }
        if c.len() != self.n {
            return Err(IdentifyError::LengthMismatch {
                skeleton: self.n,
                vibration: c.len(),
            });
        }
        if let Some(index) = c.iter().position(|v| !v.is_finite()) {
            return Err(IdentifyError::NonFinite { index });
        }
        let n = self.n;
        let fs = self.fs_hz;
        let df = fs / n as f64;
        if events < MIN_EVENTS || x.iter().all(|&v| v == 0.0) {
            return Ok(Identification::not(
                format!(
                    "no events: the skeleton has {events} events (at least {MIN_EVENTS} needed); \
                     the shaft must turn during the record and the torque must not be 0"
                ),
                events,
            ));
        }
        // Spectra (the fft lengths match by construction).
        self.time_buf.copy_from_slice(c);
        let _ =
            self.fft
                .process_with_scratch(&mut self.time_buf, &mut self.c_spec, &mut self.scratch);
        self.time_buf.copy_from_slice(x);
        let _ =
            self.fft
                .process_with_scratch(&mut self.time_buf, &mut self.x_spec, &mut self.scratch);

        let band = Band {
            lo_hz: BAND_BOTTOM_HZ.max(20.0 * df),
            hi_hz: BAND_TOP_FRACTION * fs,
        };
        let k_lo = (band.lo_hz / df).ceil() as usize;
        let k_hi = ((band.hi_hz / df).floor() as usize).min(self.c_spec.len() - 1);
        if k_hi <= k_lo + 4 {
            return Ok(Identification::not(
                format!(
                    "too short: the band {:.1}–{:.1} Hz holds too few bins at {df:.3} Hz per bin",
                    band.lo_hz, band.hi_hz
                ),
                events,
            ));
        }

        // 1. Locate: band-averaged Σ|C|²/Σ|X|² over excited bins.
        let px: Vec<f64> = self.x_spec[k_lo..=k_hi]
            .iter()
            .map(|v| v.norm_sqr())
            .collect();
        let pc: Vec<f64> = self.c_spec[k_lo..=k_hi]
            .iter()
            .map(|v| v.norm_sqr())
            .collect();
        let mut sorted = px.clone();
        let mid = sorted.len() / 2;
        let median = *sorted.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1;
        let excited_floor = 0.1 * median;
        if median.is_nan() || median <= 0.0 {
            return Ok(Identification::not(
                "the events excite nothing in the band: the skeleton's spectrum is 0 there".into(),
                events,
            ));
        }
        let prefix = |v: &[f64]| {
            let mut p = Vec::with_capacity(v.len() + 1);
            p.push(0.0);
            let mut acc = 0.0;
            for &a in v {
                acc += a;
                p.push(acc);
            }
            p
        };
        let (sx, sc) = (prefix(&px), prefix(&pc));
        let m = px.len();
        let ratio: Vec<f64> = (0..m)
            .map(|i| {
                let h = (((k_lo + i) as f64 * 5e-4).round() as usize).max(1);
                let (a, b) = (i.saturating_sub(h), (i + h + 1).min(m));
                let x = sx[b] - sx[a];
                if x / (b - a) as f64 >= excited_floor {
                    (sc[b] - sc[a]) / x
                } else {
                    0.0
                }
            })
            .collect();
        // Several peaks compete: a strong line of C over a weak bin of X can outrank the
        // resonance, so the best few are fitted and the most significant fit wins.
        // Two rankings take turns: the ratio itself (broad resonances), and the ratio
        // over its mean within ±10 % of the frequency (sharp ones above a steep
        // background, e.g. the low-frequency lines of the static gain).
        let sr = prefix(&ratio);
        let peaked: Vec<f64> = (0..m)
            .map(|i| {
                let h = (((k_lo + i) as f64 * 0.1) as usize).max(100);
                let (a, b) = (i.saturating_sub(h), (i + h + 1).min(m));
                let mean = (sr[b] - sr[a]) / (b - a) as f64;
                if mean > 0.0 { ratio[i] / mean } else { 0.0 }
            })
            .collect();
        let mut scores = [ratio.clone(), peaked];
        let mut best: Option<(Fit, FitSpectrum, Window)> = None;
        let mut evaluations = 0usize;
        for round in 0..CANDIDATES {
            let (i0, &top) = scores[round % 2]
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap_or((0, &0.0));
            if top.is_nan() || top <= 0.0 {
                continue;
            }
            let peak = ratio[i0];
            let half = |dir: isize| {
                let mut i = i0 as isize;
                while i + dir >= 0
                    && ((i + dir) as usize) < m
                    && ratio[(i + dir) as usize] >= 0.5 * peak
                {
                    i += dir;
                }
                i
            };
            let (lo, hi) = (half(-1), half(1));
            let width_hz = ((hi - lo) as f64 + 1.0) * df;
            let f0 = (k_lo + i0) as f64 * df;
            let (fit, spectrum, w) = self.fit_around(f0, width_hz, band);
            evaluations += fit.evaluations;
            // Suppress this peak (and its skirts) for the next candidate.
            let guard = ((hi - lo) as usize).max(20) + (f0 / df * 5e-3) as usize;
            let (a, b) = (i0.saturating_sub(guard), (i0 + guard + 1).min(m));
            for sc in &mut scores {
                sc[a..b].fill(0.0);
            }
            if best
                .as_ref()
                .is_none_or(|(bf, _, _)| fit.f_statistic > bf.f_statistic)
            {
                best = Some((fit, spectrum, w));
            }
        }
        let Some((fit, spectrum, w)) = best else {
            return Ok(Identification::not(
                "the events excite nothing in the band: no bin of the skeleton rises to 10 % of \
                 its median"
                    .into(),
                events,
            ));
        };
        let fit = Fit { evaluations, ..fit };
        let verdict = self.judge(&fit, band, &w, excited_floor)?;
        Ok(Identification {
            identifiable: verdict.is_none(),
            reason: verdict,
            fit: Some(fit),
            spectrum,
            events,
        })
    }

    /// Grid and LM around a located peak `f0` of half-power width `width_hz`.
    fn fit_around(&self, f0: f64, width_hz: f64, band: Band) -> (Fit, FitSpectrum, Window) {
        let (fs, df) = (self.fs_hz, self.fs_hz / self.n as f64);
        let zeta0 = (width_hz / (2.0 * f0)).clamp(ZETA_RANGE.0, ZETA_RANGE.1);
        let smooth_hz = ((f0 / df * 5e-4).round().max(1.0)) * df;

        // 2. Grid around f0.
        let z_lo = (zeta0 / 10.0).max(ZETA_RANGE.0);
        let z_hi = (zeta0 * 5.0).min(ZETA_RANGE.1);
        let span = (1.5 * width_hz).max(2.0 * smooth_hz).max(2.0 * df);
        let half_w = (20.0 * df).max(4.0 * z_hi * f0 + smooth_hz);
        let decim = ((z_lo * f0 / (2.0 * df)).floor() as usize).max(1);
        let gw = self.window(
            (f0 - half_w).max(band.lo_hz - 10.0 * df),
            (f0 + half_w).min(band.hi_hz + 10.0 * df),
            decim,
        );
        let mut evaluations = 0usize;
        let mut best = (f64::INFINITY, f0, zeta0);
        let decades = (z_hi / z_lo).log10();
        let nz = ((decades * 4.0).ceil() as usize).max(1);
        for iz in 0..=nz {
            let zeta = z_lo * 10f64.powf(decades * iz as f64 / nz as f64);
            let step = (zeta * f0 / 2.0).max(1e-6 * f0);
            let steps = ((span / step).ceil() as usize).min(400);
            for s in 0..=2 * steps {
                let f = (f0 - span + s as f64 * span / steps as f64).clamp(band.lo_hz, band.hi_hz);
                let cost = project(&gw, fs, f, zeta).cost;
                evaluations += 1;
                if cost < best.0 {
                    best = (cost, f, zeta);
                }
            }
        }

        // 3. LM on a window that follows the estimate.
        let mut p = [best.1, best.2.ln()];
        let mut w = Window::default();
        let mut last_half = 0.0;
        for _ in 0..3 {
            let hw = (20.0 * df).max(15.0 * p[1].exp() * p[0]);
            if last_half > 0.0 && (hw / last_half - 1.0).abs() < 0.3 {
                break;
            }
            last_half = hw;
            w = self.window(
                (p[0] - hw).max(band.lo_hz - 10.0 * df),
                (p[0] + hw).min(band.hi_hz + 10.0 * df),
                1,
            );
            let mut solver = Solver::new(&w, fs, band);
            p = solver.levenberg_marquardt(p);
            evaluations += solver.evaluations;
        }
        let mut solver = Solver::new(&w, fs, band);
        let (fit, spectrum) = self.statistics(&mut solver, p);
        evaluations += solver.evaluations;
        (Fit { evaluations, ..fit }, spectrum, w)
    }

    /// Stderrs, residual and the fitted spectrum at the optimum `p`.
    fn statistics(&self, s: &mut Solver<'_>, p: [f64; 2]) -> (Fit, FitSpectrum) {
        let (fs, n) = (self.fs_hz, self.n as f64);
        let (f, zeta) = (p[0], p[1].exp());
        let w = s.w;
        let mut r = Vec::new();
        let theta = residual(w, fs, f, zeta, &mut r);
        s.evaluations += 1;
        let cost = norm2(&r);
        let m = w.c.len();
        let dof = (2 * m).saturating_sub(5).max(1) as f64;
        let sigma2 = cost / dof;
        let j = s.jacobian(p);
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let jtj = vec![
            vec![dot(&j[0], &j[0]), dot(&j[0], &j[1])],
            vec![dot(&j[1], &j[0]), dot(&j[1], &j[1])],
        ];
        let cov = invert(&jtj);
        let (fn_se, lz_se) = match &cov {
            Some(c) => (
                (sigma2 * c[0][0]).max(0.0).sqrt(),
                (sigma2 * c[1][1]).max(0.0).sqrt(),
            ),
            None => (f64::INFINITY, f64::INFINITY),
        };
        // k: the full Jacobian of the model in (f, ln ζ, θ₁, θ₂, θ₃), columns normalised.
        let coef = filter_coefficients(fs, f, zeta);
        let steps = [(1e-3 * zeta * f).max(1e-9 * f), 1e-3];
        let model_at = |pf: f64, pz: f64| -> Vec<Complex64> {
            let cf = filter_coefficients(fs, pf, pz.exp());
            w.q.iter()
                .zip(&w.x)
                .map(|(&q, &x)| {
                    let u = columns_at(q, x, cf);
                    u[0] * theta[0] + u[1] * theta[1] + u[2] * theta[2]
                })
                .collect()
        };
        let mut full: Vec<Vec<f64>> = Vec::with_capacity(5);
        for jn in 0..2 {
            let (mut pp, mut pm) = ([f, p[1]], [f, p[1]]);
            pp[jn] += steps[jn];
            pm[jn] -= steps[jn];
            let (a, b) = (model_at(pp[0], pp[1]), model_at(pm[0], pm[1]));
            full.push(
                a.iter()
                    .zip(&b)
                    .flat_map(|(x, y)| {
                        let d = (x - y) / (2.0 * steps[jn]);
                        [d.re, d.im]
                    })
                    .collect(),
            );
        }
        let cols: Vec<Columns> =
            w.q.iter()
                .zip(&w.x)
                .map(|(&q, &x)| columns_at(q, x, coef))
                .collect();
        for i in 0..3 {
            full.push(cols.iter().flat_map(|u| [u[i].re, u[i].im]).collect());
        }
        let scale: Vec<f64> = full
            .iter()
            .map(|c| {
                let v = norm2(c).sqrt();
                if v > 0.0 { 1.0 / v } else { 0.0 }
            })
            .collect();
        let gram: Vec<Vec<f64>> = (0..5)
            .map(|a| {
                (0..5)
                    .map(|b| dot(&full[a], &full[b]) * scale[a] * scale[b])
                    .collect()
            })
            .collect();
        let inv_k = theta[0];
        let k_se = match invert(&gram) {
            Some(c) if inv_k > 0.0 => {
                let var_inv_k = sigma2 * c[2][2] * scale[2] * scale[2];
                var_inv_k.max(0.0).sqrt() / (inv_k * inv_k)
            }
            _ => f64::INFINITY,
        };
        let fitted: Vec<f64> = cols
            .iter()
            .map(|u| (u[0] * theta[0] + u[1] * theta[1] + u[2] * theta[2]).norm())
            .collect();
        let fit_norm2: f64 = fitted.iter().map(|v| v * v).sum();
        let fit = Fit {
            fn_hz: f,
            zeta,
            k_n_per_m: if inv_k > 0.0 {
                1.0 / inv_k
            } else {
                f64::INFINITY
            },
            fn_hz_stderr: fn_se,
            zeta_stderr: zeta * lz_se,
            k_n_per_m_stderr: k_se,
            residual_rms: (cost / (m.max(1) as f64 * n)).sqrt(),
            residual_relative: if w.c_norm2 > 0.0 {
                (cost / w.c_norm2).sqrt()
            } else {
                0.0
            },
            f_statistic: if sigma2 > 0.0 {
                fit_norm2 / (5.0 * sigma2)
            } else {
                f64::INFINITY
            },
            window_hz: (
                w.freq.first().copied().unwrap_or(0.0),
                w.freq.last().copied().unwrap_or(0.0),
            ),
            bins: m,
            evaluations: 0,
        };
        let amp = 2.0 / n;
        let spectrum = FitSpectrum {
            freq_hz: w.freq.clone(),
            measured: w.c.iter().map(|v| v.norm() * amp).collect(),
            fitted: fitted.iter().map(|v| v * amp).collect(),
        };
        (fit, spectrum)
    }

    /// The identifiability rules of the module docs: None if identified, else the reason.
    fn judge(
        &self,
        fit: &Fit,
        band: Band,
        w: &Window,
        excited_floor: f64,
    ) -> Result<Option<String>, IdentifyError> {
        let (f, z) = (fit.fn_hz, fit.zeta);
        let df = self.fs_hz / self.n as f64;
        if fit.f_statistic.is_nan() || fit.f_statistic < MIN_F_STATISTIC {
            return Ok(Some(format!(
                "too noisy: no resonance stands above the noise (best fit at {f:.2} Hz has \
                 F = {:.1} < {MIN_F_STATISTIC}); use a longer or cleaner record",
                fit.f_statistic
            )));
        }
        // The resonance must lie inside the band with two half-widths (ζf_n) to spare.
        if f + 2.0 * z * f >= band.hi_hz * (1.0 - 1e-9) {
            return Err(IdentifyError::ResonanceAboveBand {
                edge_hz: band.hi_hz,
                fs_hz: self.fs_hz,
            });
        }
        if f - 2.0 * z * f <= band.lo_hz * (1.0 + 1e-9) {
            return Ok(Some(format!(
                "peak at the band's lower edge {:.2} Hz (fit: {f:.2} Hz, ζ = {z:.3}): the resonance \
                 lies below the band",
                band.lo_hz
            )));
        }
        if z <= ZETA_RANGE.0 * (1.0 + 1e-9) || z >= ZETA_RANGE.1 * (1.0 - 1e-9) {
            return Ok(Some(format!(
                "damping ratio at the limit of {}–{}: ζ = {z:.3e} is not determined",
                ZETA_RANGE.0, ZETA_RANGE.1
            )));
        }
        if !(fit.k_n_per_m.is_finite() && fit.k_n_per_m > 0.0) {
            return Ok(Some(
                "fitted 1/k ≤ 0: the vibration is not the model's response to the events".into(),
            ));
        }
        let near = (3.0 * z * f).max(2.0 * df);
        let excited = w
            .freq
            .iter()
            .zip(&w.x)
            .filter(|(fr, x)| (**fr - f).abs() <= near && x.norm_sqr() >= excited_floor)
            .count();
        if excited < 3 {
            return Ok(Some(format!(
                "too few excited bins near the peak: {excited} within {f:.2} ± {near:.2} Hz \
                 (at least 3)"
            )));
        }
        let duration = self.n as f64 / self.fs_hz;
        let tau = 1.0 / (z * TAU * f);
        if duration < tau {
            return Ok(Some(format!(
                "too short to resolve the resonance: {duration:.3} s < one decay time \
                 1/(ζω_n) = {tau:.3} s"
            )));
        }
        let (rf, rz) = (fit.fn_hz_stderr / f, fit.zeta_stderr / z);
        if rf.is_nan() || rz.is_nan() || rf > MAX_REL_STDERR.0 || rz > MAX_REL_STDERR.1 {
            return Ok(Some(format!(
                "too uncertain: stderr of f_n {:.3} % (at most {} %), of ζ {:.1} % (at most \
                 {} %)",
                100.0 * rf,
                100.0 * MAX_REL_STDERR.0,
                100.0 * rz,
                100.0 * MAX_REL_STDERR.1
            )));
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::profile::MotionProfile;
    use crate::model::simulator::{SimConfig, simulate};

    /// A speed that keeps changing and never repeats within the record: 4 ± 1.5 Hz at
    /// 0.37 Hz, so the mesh rate sweeps 150–330 Hz and no frequency is a fixed harmonic.
    fn varying() -> MotionProfile {
        MotionProfile::Sine {
            mean_hz: 4.0,
            amplitude_hz: 1.5,
            frequency_hz: 0.37,
        }
    }

    fn config(fn_hz: f64, zeta: f64, seconds: f64, snr_db: Option<f64>, seed: u64) -> SimConfig {
        let fs = 20_000.0;
        SimConfig {
            fs_hz: fs,
            samples: (seconds * fs) as u64,
            profile: varying(),
            sdof: Sdof {
                natural_hz: fn_hz,
                damping_ratio: zeta,
                stiffness_n_per_m: 2e13,
                sign: KernelSign::Corrected,
            },
            snr_db,
            seed,
            ..SimConfig::table2()
        }
    }

    fn run(cfg: &SimConfig) -> Identification {
        let drive = DriveGeometry::fca25g29();
        let sim = simulate(&drive, cfg).unwrap();
        let (x, events) = healthy_skeleton(&drive, &sim.angle_rad, Torque::Constant(cfg.torque_nm));
        let mut id = Identifier::new(x.len(), cfg.fs_hz).unwrap();
        id.identify(&x, &sim.accel, events).unwrap()
    }

    #[test]
    fn skeleton_equals_the_simulators() {
        let drive = DriveGeometry::fca25g29();
        let cfg = config(217.3, 5e-3, 1.0, None, 1);
        let sim = simulate(&drive, &cfg).unwrap();
        let mut s = crate::model::Simulator::new(&drive, &cfg).unwrap();
        let n = cfg.samples as usize;
        let (mut want, mut angle) = (vec![0.0; n], vec![0.0; n]);
        s.next_skeleton(n, &mut want, &mut angle);
        let (x, events) = healthy_skeleton(&drive, &sim.angle_rad, Torque::Constant(9.0));
        // 61 events per revolution (60 mesh + 1 rotation), plus the two at θ(0).
        let turns = sim.angle_rad[n - 1] / TAU;
        let expect = (turns * 61.0).floor() as usize + 2;
        assert!(events.abs_diff(expect) <= 1, "{events} vs {expect}");
        for (i, (a, b)) in x.iter().zip(&want).enumerate() {
            assert!(
                (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                "sample {i}: {a} vs {b}"
            );
        }
        // Per-sample torque at the same value gives the same skeleton.
        let t = vec![9.0; n];
        assert_eq!(
            healthy_skeleton(&drive, &sim.angle_rad, Torque::PerSample(&t)).0,
            x
        );
    }

    #[test]
    fn noise_free_records_are_recovered_to_rounding() {
        for &(f, z) in &[(217.3, 5e-3), (1000.0, 5e-4), (140.0, 2e-2)] {
            let cfg = config(f, z, 2.0, None, 1);
            let id = run(&cfg);
            let fit = id.fit.as_ref().unwrap();
            assert!(id.identifiable, "{f} Hz: {:?}", id.reason);
            assert!((fit.fn_hz / f - 1.0).abs() < 1e-8, "{f}: {fit:?}");
            assert!((fit.zeta / z - 1.0).abs() < 1e-6, "{f}: {fit:?}");
            assert!((fit.k_n_per_m / 2e13 - 1.0).abs() < 1e-6, "{f}: {fit:?}");
            assert!(fit.residual_relative < 1e-8, "{f}: {fit:?}");
        }
    }

    /// The stated accuracy at the stated conditions: 20 s at 20 kHz, varying speed,
    /// SNR 0 dB; f_n within 0.1 %, ζ within 10 %, for f_n on and off the mesh harmonics.
    #[test]
    fn accuracy_at_snr_0_db_over_fn_and_zeta() {
        let mut seed = 10;
        for &f in &[100.0, 217.3, 500.0, 1000.0, 2000.0] {
            for &z in &[5e-4, 5e-3, 2e-2] {
                seed += 1;
                let cfg = config(f, z, 20.0, Some(0.0), seed);
                let id = run(&cfg);
                assert!(
                    id.identifiable,
                    "f_n {f}, ζ {z}: {:?} {:?}",
                    id.reason, id.fit
                );
                let fit = id.fit.unwrap();
                let (ef, ez) = (fit.fn_hz / f - 1.0, fit.zeta / z - 1.0);
                eprintln!(
                    "f_n {f:7.1} ζ {z:.0e}: f_n err {:+.2e} (se {:.1e}), ζ err {:+.2e} (se {:.1e}), k err {:+.2e}, {} evals",
                    ef,
                    fit.fn_hz_stderr / f,
                    ez,
                    fit.zeta_stderr / z,
                    fit.k_n_per_m / 2e13 - 1.0,
                    fit.evaluations
                );
                assert!(
                    ef.abs() < 1e-3,
                    "f_n {f}, ζ {z}: f_n error {ef:e} ({fit:?})"
                );
                assert!(ez.abs() < 0.1, "f_n {f}, ζ {z}: ζ error {ez:e} ({fit:?})");
                // The stated uncertainties cover the errors (4σ).
                assert!(
                    ef.abs() * f < 4.0 * fit.fn_hz_stderr,
                    "f_n {f}, ζ {z}: {fit:?}"
                );
                assert!(
                    ez.abs() * z < 4.0 * fit.zeta_stderr,
                    "f_n {f}, ζ {z}: {fit:?}"
                );
                assert!(
                    (fit.k_n_per_m / 2e13 - 1.0).abs() < 0.2,
                    "f_n {f}, ζ {z}: {fit:?}"
                );
            }
        }
    }

    /// Periodic speeds put the skeleton's spectrum on lines: Table 2's constant 4 Hz
    /// (f_n = 140 Hz sits on a rotation harmonic) and Table 3's pattern (f_n = 1000 Hz
    /// falls between its 15 Hz lines), both 20 s at SNR 0 dB.
    #[test]
    fn periodic_speeds_at_snr_0_db() {
        let t3 = SimConfig {
            samples: 400_000,
            snr_db: Some(0.0),
            ..SimConfig::table3()
        };
        for (name, cfg) in [("table 2", SimConfig::table2()), ("table 3", t3)] {
            let id = run(&cfg);
            assert!(id.identifiable, "{name}: {:?} {:?}", id.reason, id.fit);
            let fit = id.fit.unwrap();
            let (f, z) = (cfg.sdof.natural_hz, cfg.sdof.damping_ratio);
            assert!((fit.fn_hz / f - 1.0).abs() < 1e-3, "{name}: {fit:?}");
            assert!((fit.zeta / z - 1.0).abs() < 0.1, "{name}: {fit:?}");
        }
    }

    fn noise(n: usize, sigma: f64, seed: u64) -> Vec<f64> {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let v: f64 = StandardNormal.sample(&mut rng);
                sigma * v
            })
            .collect()
    }

    #[test]
    fn pure_noise_is_not_identifiable() {
        let drive = DriveGeometry::fca25g29();
        let cfg = config(217.3, 5e-3, 5.0, None, 1);
        let sim = simulate(&drive, &cfg).unwrap();
        let (x, events) = healthy_skeleton(&drive, &sim.angle_rad, Torque::Constant(9.0));
        let c = noise(x.len(), 1.0, 3);
        let id = Identifier::new(x.len(), cfg.fs_hz)
            .unwrap()
            .identify(&x, &c, events)
            .unwrap();
        assert!(!id.identifiable, "{:?}", id.fit);
        let reason = id.reason.unwrap();
        assert!(
            reason.contains("noisy") || reason.contains("uncertain"),
            "{reason}"
        );
    }

    #[test]
    fn a_short_noisy_record_is_not_identifiable() {
        // 50 ms at SNR 0 dB: the resonance drowns; 0.3 s at 20 dB: a fit, but the
        // record is a fifth of the decay time 1/(ζω_n) = 1.46 s.
        for (seconds, zeta, snr, want) in [
            (0.05, 5e-3, 0.0, "too noisy"),
            (0.3, 5e-4, 20.0, "too short to resolve"),
        ] {
            let id = run(&config(217.3, zeta, seconds, Some(snr), 4));
            assert!(!id.identifiable, "{:?}", id.fit);
            let reason = id.reason.unwrap();
            assert!(reason.contains(want), "{seconds} s: {reason}");
        }
    }

    #[test]
    fn a_standing_shaft_has_no_events() {
        let drive = DriveGeometry::fca25g29();
        let angle = vec![0.3; 20_000];
        let (x, events) = healthy_skeleton(&drive, &angle, Torque::Constant(9.0));
        assert_eq!(events, 0);
        let c = noise(x.len(), 1.0, 5);
        let id = Identifier::new(x.len(), 2e4)
            .unwrap()
            .identify(&x, &c, events)
            .unwrap();
        assert!(!id.identifiable);
        assert!(id.reason.unwrap().starts_with("no events"));
        // No torque: events, but all of weight 0.
        let cfg = config(217.3, 5e-3, 1.0, None, 1);
        let sim = simulate(&drive, &cfg).unwrap();
        let (x, events) = healthy_skeleton(&drive, &sim.angle_rad, Torque::Constant(0.0));
        let id = Identifier::new(x.len(), 2e4)
            .unwrap()
            .identify(&x, &sim.accel, events)
            .unwrap();
        assert!(id.reason.unwrap().starts_with("no events"));
    }

    #[test]
    fn a_vibration_of_the_wrong_sign_has_no_positive_stiffness() {
        let drive = DriveGeometry::fca25g29();
        let cfg = config(500.0, 5e-3, 2.0, Some(10.0), 6);
        let sim = simulate(&drive, &cfg).unwrap();
        let (x, events) = healthy_skeleton(&drive, &sim.angle_rad, Torque::Constant(9.0));
        let c: Vec<f64> = sim.accel.iter().map(|v| -v).collect();
        let id = Identifier::new(x.len(), cfg.fs_hz)
            .unwrap()
            .identify(&x, &c, events)
            .unwrap();
        assert!(!id.identifiable);
        assert!(id.reason.unwrap().contains("1/k ≤ 0"));
    }

    #[test]
    fn a_resonance_below_the_band_is_not_identifiable() {
        let id = run(&config(2.0, 5e-2, 5.0, None, 1));
        assert!(!id.identifiable, "{:?}", id.fit);
        let reason = id.reason.unwrap();
        assert!(reason.contains("lower edge"), "{reason} {:?}", id.fit);
    }

    #[test]
    fn bad_data_is_an_error() {
        assert_eq!(
            Identifier::new(100, 2e4).unwrap_err(),
            IdentifyError::TooShort {
                samples: 100,
                min: MIN_SAMPLES
            }
        );
        assert!(matches!(
            Identifier::new(1000, f64::NAN),
            Err(IdentifyError::BadRate { .. })
        ));
        let mut id = Identifier::new(1000, 2e4).unwrap();
        let x = vec![1.0; 1000];
        let mut c = vec![0.0; 1000];
        c[7] = f64::NAN;
        assert_eq!(
            id.identify(&x, &c, 100).unwrap_err(),
            IdentifyError::NonFinite { index: 7 }
        );
        assert!(matches!(
            id.identify(&x[..999], &c, 100),
            Err(IdentifyError::LengthMismatch { .. })
        ));
        // A resonance between the band's top (0.45 f_s = 9 kHz) and Nyquist.
        let cfg = config(9_700.0, 2e-2, 2.0, Some(20.0), 7);
        let drive = DriveGeometry::fca25g29();
        let sim = simulate(&drive, &cfg).unwrap();
        let (x, events) = healthy_skeleton(&drive, &sim.angle_rad, Torque::Constant(9.0));
        let err = Identifier::new(x.len(), cfg.fs_hz)
            .unwrap()
            .identify(&x, &sim.accel, events)
            .unwrap_err();
        assert!(
            matches!(err, IdentifyError::ResonanceAboveBand { .. }),
            "{err}"
        );
        assert!(err.to_string().contains("higher sample rate"), "{err}");
    }
}
