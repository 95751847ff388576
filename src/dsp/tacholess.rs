//! Tacholess order tracking: the shaft angle estimated from the vibration itself,
//! for recordings without an encoder or a tacho (most portable measurements).
//!
//! The user names a line that is always there and strong — the *reference order* N
//! (for a cycloidal drive the mesh order Z_HP; for any gearbox a mesh or a blade
//! order) — and a speed hint near which the shaft turns. Then:
//!
//! 1. **Ridge.** A short-time Fourier transform (Hann, zero-padded ×2) whose bins are
//!    a quarter of the lowest hinted speed apart, so that the reference line is told
//!    from its neighbours one order away. In the band `N·hint·(1 ± tolerance)` the
//!    ridge is the path through the frames that maximises the summed log power less a
//!    quadratic cost on the *change* of its step from hop to hop (the step is the
//!    shaft's acceleration, its change a change of acceleration; dynamic programming
//!    over (bin, step), a Viterbi search): a steady sweep costs nothing, a path that
//!    chases noise or a briefly louder neighbour order
//!    must turn and turn back and pays for each turn. A sweeping line smears over many
//!    bins of a long frame, so each frame is then de-chirped at the ridge's local rate
//!    and its peak taken again within a quarter of the neighbour spacing of the ridge,
//!    refined between bins by a parabola through the log power of three bins. The
//!    ridge's SNR is its power along the path over the band's median.
//! 2. **Coarse angle.** The ridge's frequency / N is the speed at the frame centres;
//!    interpolated linearly (held before the first and after the last centre) and
//!    integrated, it is a first shaft angle θ₀(t).
//! 3. **Phase refinement** (twice). The vibration is heterodyned by `exp(−i·N·θ₀(t))`:
//!    the reference line moves to near 0 Hz, with phase `N·(θ − θ₀) + ψ`, while its
//!    neighbours (orders N ± 1) sit at ± the shaft speed. A zero-phase low-pass (to
//!    0.5 × the lowest speed in the first pass, which tolerates a coarse angle; to 0.3 ×
//!    in the second) keeps the line alone; the unwrapped phase of what is left,
//!    divided by N, corrects the angle: `θ = θ₀ + (φ − φ(0))/N`. The angle is
//!    therefore as good as the line's phase — it does not drift, as an integrated
//!    speed does.
//!
//! The angle's zero is the first sample (there is no encoder reference), the
//! direction positive. The uncertainty comes from the line's signal-to-noise ratio in
//! the pass band, estimated from the noise between the line and its neighbours:
//! σ_φ = √(P_noise / (2·P_line)) rad of line phase, σ_θ = σ_φ / N, and the mean speed
//! over T seconds has σ = √2·σ_θ / (2π·T).
//!
//! What it cannot follow (docs/order-analysis.md, *Tacholess*): another order crossing
//! the reference line's band (the ridge may jump to it); a speed that changes by
//! more than the frequency resolution within one frame (≈ 4 revolutions), which
//! smears the line; a hint further than the tolerance from the true speed, or a
//! reference line weaker than its neighbours inside the band (the ridge locks on the
//! strongest line there, and a neighbour's order gives a speed off by 1/N); reversals
//! and standstill (the line folds through 0 Hz).

use std::f64::consts::{PI, TAU};

use realfft::RealFftPlanner;
use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;
use serde::Serialize;

use super::{DspError, out_of_range};

/// What tacholess tracking needs to know.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TacholessSettings {
    /// Approximate input-shaft speed [Hz], > 0.
    pub speed_hint_hz: f64,
    /// The order of the tracked line (events per input revolution), > 0.
    pub ref_order: f64,
    /// Relative search band around the hint, 0 < tolerance < 0.9.
    pub tolerance: f64,
}

/// Default relative search band around the speed hint.
pub const DEFAULT_TOLERANCE: f64 = 0.2;

impl TacholessSettings {
    pub fn new(speed_hint_hz: f64, ref_order: f64) -> Self {
        Self {
            speed_hint_hz,
            ref_order,
            tolerance: DEFAULT_TOLERANCE,
        }
    }

    fn validate(&self, fs: f64) -> Result<(), DspError> {
        if !(self.speed_hint_hz.is_finite() && self.speed_hint_hz > 0.0) {
            return Err(out_of_range(
                "speed hint",
                self.speed_hint_hz,
                "a speed > 0 Hz (the input shaft's approximate speed)",
            ));
        }
        if !(self.ref_order.is_finite() && self.ref_order > 0.0) {
            return Err(out_of_range(
                "reference order",
                self.ref_order,
                "an order > 0 (e.g. the mesh order)",
            ));
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0 && self.tolerance < 0.9) {
            return Err(out_of_range(
                "speed tolerance",
                self.tolerance,
                "a fraction in (0, 0.9)",
            ));
        }
        let hi = self.ref_order * self.speed_hint_hz * (1.0 + self.tolerance);
        if !(fs.is_finite() && fs > 0.0) || hi >= 0.45 * fs {
            return Err(DspError::Data(format!(
                "the reference line (order {} at up to {:.1} Hz) is above 0.45 × the sample rate \
                 {fs} Hz: take a lower --ref-order",
                self.ref_order, hi
            )));
        }
        Ok(())
    }
}

/// The estimated speed, per STFT frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpeedTrack {
    /// Frame centres [s from the first sample].
    pub time_s: Vec<f64>,
    /// Speed over each frame, from the refined angle [Hz].
    pub speed_hz: Vec<f64>,
    /// One standard deviation of a frame's speed [Hz].
    pub speed_sd_hz: f64,
    /// Frame length [s] (the time resolution of the track).
    pub frame_s: f64,
}

/// The shaft angle of every sample, and how good it is.
#[derive(Debug, Clone, PartialEq)]
pub struct TacholessEstimate {
    /// Unwrapped input-shaft angle of every sample [rad], 0 at the first.
    pub angle_rad: Vec<f64>,
    pub track: SpeedTrack,
    /// Mean speed over the record [Hz] and its standard deviation.
    pub mean_speed_hz: f64,
    pub mean_speed_sd_hz: f64,
    /// One standard deviation of the angle [rad].
    pub angle_sd_rad: f64,
    /// Median over frames of the ridge's power (along its path) over the band's median
    /// power [dB].
    pub ridge_snr_db: f64,
    /// The reference line's signal-to-noise ratio in the refinement's pass band [dB].
    pub line_snr_db: f64,
    /// What the user should know (the ridge at the search band's edge).
    pub warnings: Vec<String>,
}

/// A ridge below this many dB over the band's median is no line.
pub const MIN_RIDGE_SNR_DB: f64 = 6.0;
/// A line below this many dB over the noise in the refinement's pass band is none.
pub const MIN_LINE_SNR_DB: f64 = 3.0;

fn no_line(s: &TacholessSettings, db: f64, over: &str) -> DspError {
    DspError::Data(format!(
        "no line at order {} near {} Hz: it stands only {db:.1} dB {over}; give a closer \
         --speed-hint, a wider --speed-tolerance or another --ref-order",
        s.ref_order, s.speed_hint_hz
    ))
}

/// Estimates the shaft angle of `x` sampled at `fs` (see the module docs).
pub fn estimate_angle(
    x: &[f64],
    fs: f64,
    s: &TacholessSettings,
) -> Result<TacholessEstimate, DspError> {
    s.validate(fs)?;
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(DspError::Data(format!(
            "sample {i} is {}: tacholess tracking needs finite samples",
            x[i]
        )));
    }
    let n_ord = s.ref_order;
    let slowest = s.speed_hint_hz * (1.0 - s.tolerance);
    // Bins a quarter of the slowest speed apart: the line's neighbours (orders N ± 1)
    // are a whole speed away, four bins, outside the Hann main lobe (± 2 bins).
    let frame = ((4.0 * fs / slowest).ceil() as usize).next_power_of_two();
    if x.len() < frame + frame / 2 {
        return Err(DspError::Data(format!(
            "{} samples ({:.2} s): tacholess tracking at a speed near {} Hz needs at least \
             {:.2} s (frames of {:.2} s, a quarter-revolution resolution)",
            x.len(),
            x.len() as f64 / fs,
            s.speed_hint_hz,
            1.5 * frame as f64 / fs,
            frame as f64 / fs
        )));
    }
    let ridge = ridge(x, fs, frame, s)?;
    if ridge.snr_db < MIN_RIDGE_SNR_DB {
        return Err(no_line(s, ridge.snr_db, "over the band's median"));
    }
    let speed: Vec<f64> = ridge.freq_hz.iter().map(|f| f / n_ord).collect();
    let min_speed = speed.iter().copied().fold(f64::INFINITY, f64::min);
    if min_speed.is_nan() || min_speed <= 0.0 {
        return Err(DspError::Data(
            "the tracked line reached 0 Hz: tacholess tracking cannot follow a standstill or \
             a reversal"
                .into(),
        ));
    }
    let mut angle = integrate_speed(&ridge.time_s, &speed, x.len(), fs);
    let mut quality = (0.0, f64::INFINITY);
    // The first pass tolerates a coarse angle whose line is up to 0.35 × the speed off
    // in baseband; the second, from a near-exact angle, keeps less noise.
    for (pass, stop) in [(0.35, 0.5), (0.2, 0.3)] {
        let (refined, q) = refine(x, fs, &angle, n_ord, min_speed, pass, stop)?;
        angle = refined;
        quality = q;
    }
    let (sigma_phi, line_snr_db) = quality;
    if line_snr_db < MIN_LINE_SNR_DB {
        return Err(no_line(s, line_snr_db, "in the refinement's pass band"));
    }
    let angle_sd_rad = sigma_phi / n_ord;
    let frame_s = frame as f64 / fs;
    let half = frame / 2;
    let mut track = SpeedTrack {
        time_s: Vec::with_capacity(ridge.time_s.len()),
        speed_hz: Vec::with_capacity(ridge.time_s.len()),
        speed_sd_hz: 2f64.sqrt() * angle_sd_rad / (TAU * frame_s),
        frame_s,
    };
    for &t in &ridge.time_s {
        let c = (t * fs).round() as usize;
        let (a, b) = (c.saturating_sub(half), (c + half).min(angle.len() - 1));
        if b > a {
            track.time_s.push(t);
            track
                .speed_hz
                .push((angle[b] - angle[a]) / TAU * fs / (b - a) as f64);
        }
    }
    let total_s = (x.len() - 1) as f64 / fs;
    let mut warnings = Vec::new();
    if ridge.at_edge > 0 {
        warnings.push(format!(
            "the tracked line sits on the edge of its search band ({:.3} to {:.3} Hz of shaft \
             speed) in {} of {} frames: the speed may leave the band there; widen \
             --speed-tolerance or move --speed-hint",
            s.speed_hint_hz * (1.0 - s.tolerance),
            s.speed_hint_hz * (1.0 + s.tolerance),
            ridge.at_edge,
            ridge.time_s.len()
        ));
    }
    Ok(TacholessEstimate {
        warnings,
        mean_speed_hz: angle[angle.len() - 1] / TAU / total_s,
        mean_speed_sd_hz: 2f64.sqrt() * angle_sd_rad / (TAU * total_s),
        angle_sd_rad,
        ridge_snr_db: ridge.snr_db,
        line_snr_db,
        track,
        angle_rad: angle,
    })
}

/// The reference line's frequency per frame.
struct Ridge {
    time_s: Vec<f64>,
    freq_hz: Vec<f64>,
    snr_db: f64,
    /// Frames whose first-pass ridge sits on the search band's edge.
    at_edge: usize,
}

fn ridge(x: &[f64], fs: f64, frame: usize, s: &TacholessSettings) -> Result<Ridge, DspError> {
    let nfft = 2 * frame;
    let hop = frame / 8;
    let df = fs / nfft as f64;
    let centre = s.ref_order * s.speed_hint_hz;
    let lo = ((centre * (1.0 - s.tolerance) / df).floor() as usize).max(1);
    let hi = ((centre * (1.0 + s.tolerance) / df).ceil() as usize).min(nfft / 2 - 1);
    let width = hi - lo + 1;
    let window: Vec<f64> = (0..frame)
        .map(|i| 0.5 - 0.5 * (TAU * i as f64 / frame as f64).cos())
        .collect();
    let mut planner = RealFftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(nfft);
    let mut input = fft.make_input_vec();
    let mut spectrum = fft.make_output_vec();
    let mut scratch = fft.make_scratch_vec();
    let frames = (x.len() - frame) / hop + 1;
    // Log power in the band, frame by frame.
    let mut logp = vec![0.0; frames * width];
    let mut log_median = Vec::with_capacity(frames);
    let mut band = vec![0.0; width];
    for f in 0..frames {
        let seg = &x[f * hop..f * hop + frame];
        let mean = seg.iter().sum::<f64>() / frame as f64;
        for (i, v) in input.iter_mut().enumerate() {
            *v = if i < frame {
                (seg[i] - mean) * window[i]
            } else {
                0.0
            };
        }
        fft.process_with_scratch(&mut input, &mut spectrum, &mut scratch)
            .map_err(|e| DspError::Data(format!("tacholess FFT: {e}")))?;
        for (j, b) in band.iter_mut().enumerate() {
            *b = spectrum[lo + j].norm_sqr();
        }
        let floor = 1e-300 + band.iter().copied().fold(0.0, f64::max) * 1e-30;
        for (j, b) in band.iter().enumerate() {
            logp[f * width + j] = (b + floor).ln();
        }
        let mut sorted = band.clone();
        sorted.sort_by(f64::total_cmp);
        log_median.push(sorted[width / 2].max(floor).ln());
    }
    // Viterbi over (bin, step): maximise Σ log power − TURN_COST·(change of step)², steps
    // of at most J bins per hop. J: a 2 % change of the line per hop (≈ half a
    // revolution), at least 2 bins.
    // At most MAX_STEP_BINS: the ridge keeps (bins × steps) states per frame.
    let jmax = ((0.02 * centre / df).ceil() as usize).clamp(2, MAX_STEP_BINS);
    let path = slope_ridge(&logp, frames, width, jmax);
    let mut time_s = Vec::with_capacity(frames);
    let mut freq_hz = Vec::with_capacity(frames);
    for (f, &j) in path.iter().enumerate() {
        let row = &logp[f * width..(f + 1) * width];
        let delta = if j > 0 && j + 1 < width && row[j] >= row[j - 1] && row[j] >= row[j + 1] {
            let (a, b, c) = (row[j - 1], row[j], row[j + 1]);
            let den = a - 2.0 * b + c;
            if den < 0.0 {
                (0.5 * (a - c) / den).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        } else {
            0.0
        };
        time_s.push((f * hop) as f64 / fs + 0.5 * frame as f64 / fs);
        freq_hz.push((lo as f64 + j as f64 + delta) * df);
    }
    // The ridge's power over the band's median along the path, frame by frame (not the
    // frame's largest bin: every frame of plain noise has a bin ≈ 10 dB over its median,
    // but a smooth path through noise stays ≈ 5 dB over it).
    let mut snr: Vec<f64> = path
        .iter()
        .enumerate()
        .map(|(f, &j)| 10.0 / std::f64::consts::LN_10 * (logp[f * width + j] - log_median[f]))
        .collect();
    snr.sort_by(f64::total_cmp);
    // Second pass: a line that sweeps smears over many bins of a long frame. Each
    // frame is de-chirped at the ridge's local rate before its FFT, which gathers the
    // line back into its main lobe, and the peak is taken again near the ridge: within a
    // quarter of the spacing to the neighbouring orders at the slowest speed (at least
    // 2 bins), so that a frame alone cannot move onto a neighbour or a noise peak.
    let slowest = s.speed_hint_hz * (1.0 - s.tolerance);
    let reach = (0.25 * slowest / df).max(2.0).min(jmax as f64);
    let freq_hz = dechirped_peaks(x, fs, frame, hop, &window, &time_s, &freq_hz, reach * df);
    let at_edge = path.iter().filter(|&&j| j == 0 || j + 1 == width).count();
    Ok(Ridge {
        time_s,
        freq_hz,
        snr_db: snr[snr.len() / 2],
        at_edge,
    })
}

/// Cost of a change of the ridge's step by one bin per hop, in units of log power.
const TURN_COST: f64 = 1.0;
/// Largest change of the ridge's step per hop [bins].
const MAX_TURN_BINS: usize = 2;
/// Largest step of the ridge per hop [bins] (17 for the mesh order 60 at 20 kHz; a
/// reference order above ≈ 100 reaches it, and the ridge then follows less than a 2 %
/// change of speed per hop).
const MAX_STEP_BINS: usize = 31;

/// The ridge through `frames` rows of `width` log powers: the path that maximises the
/// sum of its log powers minus [`TURN_COST`]·(change of step)², with steps within
/// ± `jmax` bins per hop and changes of step within ± [`MAX_TURN_BINS`] (dynamic
/// programming over the state (bin, step into it)).
///
/// The cost is on the change of the line's slope (the slope is the shaft's
/// acceleration), not on the slope: a steady sweep costs nothing, while a path that chases noise or jumps to a
/// neighbouring order must turn and turn back, and pays for each turn. (A cost on the
/// step itself, with a step cap below the neighbour spacing, also stops the jumps but
/// lags behind a sweep.)
fn slope_ridge(logp: &[f64], frames: usize, width: usize, jmax: usize) -> Vec<usize> {
    let slopes = 2 * jmax + 1;
    let turn = MAX_TURN_BINS;
    // score[j·slopes + k]: the best path ending in bin j with step k − J into it.
    let mut score: Vec<f64> = (0..width * slopes).map(|i| logp[i / slopes]).collect();
    let mut next = vec![f64::NEG_INFINITY; width * slopes];
    // The previous state's step index, per (frame, bin, step).
    let mut from = vec![0u8; frames * width * slopes];
    for f in 1..frames {
        let row = &logp[f * width..(f + 1) * width];
        for (j, &lp) in row.iter().enumerate() {
            for k in 0..slopes {
                let idx = j * slopes + k;
                // The bin the step k − J came from.
                let Some(p) = (j + jmax).checked_sub(k).filter(|&p| p < width) else {
                    next[idx] = f64::NEG_INFINITY;
                    continue;
                };
                let (lo, hi) = (k.saturating_sub(turn), (k + turn).min(slopes - 1));
                let mut best = (f64::NEG_INFINITY, k);
                for q in lo..=hi {
                    let d = q as f64 - k as f64;
                    let v = score[p * slopes + q] - TURN_COST * d * d;
                    if v > best.0 {
                        best = (v, q);
                    }
                }
                next[idx] = best.0 + lp;
                from[(f * width + j) * slopes + k] = best.1 as u8;
            }
        }
        std::mem::swap(&mut score, &mut next);
    }
    let mut state = score
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i);
    let mut path = vec![0usize; frames];
    for f in (0..frames).rev() {
        let (j, k) = (state / slopes, state % slopes);
        path[f] = j;
        if f > 0 {
            let q = from[(f * width + j) * slopes + k] as usize;
            state = (j + jmax - k) * slopes + q;
        }
    }
    path
}

/// The peak of each frame after de-chirping it at the rate of the first-pass ridge
/// `f1` (central differences), searched within `reach` Hz of `f1` and refined by a
/// parabola through the log power of three bins.
#[allow(clippy::too_many_arguments)]
fn dechirped_peaks(
    x: &[f64],
    fs: f64,
    frame: usize,
    hop: usize,
    window: &[f64],
    time_s: &[f64],
    f1: &[f64],
    reach: f64,
) -> Vec<f64> {
    let nfft = 2 * frame;
    let df = fs / nfft as f64;
    let mut planner = FftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(nfft);
    let mut buf = vec![Complex64::new(0.0, 0.0); nfft];
    let frames = f1.len();
    let mut out = Vec::with_capacity(frames);
    for f in 0..frames {
        let (a, b) = (f.saturating_sub(1), (f + 1).min(frames - 1));
        let rate = if b > a {
            (f1[b] - f1[a]) / (time_s[b] - time_s[a])
        } else {
            0.0
        };
        let seg = &x[f * hop..f * hop + frame];
        let mean = seg.iter().sum::<f64>() / frame as f64;
        let half = 0.5 * frame as f64;
        for (i, c) in buf.iter_mut().enumerate() {
            *c = if i < frame {
                let t = (i as f64 - half) / fs;
                Complex64::from_polar((seg[i] - mean) * window[i], -PI * rate * t * t)
            } else {
                Complex64::new(0.0, 0.0)
            };
        }
        fft.process(&mut buf);
        let lo = (((f1[f] - reach) / df).floor() as usize).max(1);
        let hi = (((f1[f] + reach) / df).ceil() as usize).min(nfft / 2 - 2);
        if lo + 2 > hi {
            out.push(f1[f]);
            continue;
        }
        let lp = |k: usize| (buf[k].norm_sqr() + 1e-300).ln();
        let k = (lo..=hi)
            .max_by(|&p, &q| lp(p).total_cmp(&lp(q)))
            .unwrap_or(lo);
        let (l, c, r) = (lp(k - 1), lp(k), lp(k + 1));
        let den = l - 2.0 * c + r;
        let delta = if den < 0.0 {
            (0.5 * (l - r) / den).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        out.push((k as f64 + delta) * df);
    }
    out
}

/// The angle of every sample from the speed at the frame centres (linear between
/// them, held outside), integrated by the trapezoid rule from 0.
fn integrate_speed(t_c: &[f64], speed: &[f64], n: usize, fs: f64) -> Vec<f64> {
    let mut angle = Vec::with_capacity(n);
    let mut k = 0;
    let mut prev = 0.0;
    let mut acc = 0.0;
    for i in 0..n {
        let t = i as f64 / fs;
        while k + 1 < t_c.len() && t_c[k + 1] <= t {
            k += 1;
        }
        let v = if t <= t_c[0] {
            speed[0]
        } else if k + 1 >= t_c.len() {
            speed[t_c.len() - 1]
        } else {
            let u = (t - t_c[k]) / (t_c[k + 1] - t_c[k]);
            speed[k] + u * (speed[k + 1] - speed[k])
        };
        if i > 0 {
            acc += PI * (prev + v) / fs;
        }
        angle.push(acc);
        prev = v;
    }
    angle
}

/// One phase-refinement step (module docs, step 3): the corrected angle, and
/// (σ_φ [rad], line SNR [dB]).
fn refine(
    x: &[f64],
    fs: f64,
    angle: &[f64],
    n_ord: f64,
    min_speed: f64,
    pass: f64,
    stop: f64,
) -> Result<(Vec<f64>, (f64, f64)), DspError> {
    let n = x.len();
    let nfft = n.next_power_of_two() * 2;
    let mut z: Vec<Complex64> = Vec::with_capacity(nfft);
    z.extend(
        x.iter()
            .zip(angle)
            .map(|(&v, &a)| Complex64::from_polar(v, -n_ord * a)),
    );
    z.resize(nfft, Complex64::new(0.0, 0.0));
    let mut planner = FftPlanner::<f64>::new();
    planner.plan_fft_forward(nfft).process(&mut z);
    let df = fs / nfft as f64;
    // Pass |f| ≤ pass·s, cosine taper to 0 at stop·s (neighbours at ± s).
    let (pass, stop) = (pass * min_speed, stop * min_speed);
    // Noise reference band between the line and its neighbours: 0.4..0.6·s, both sides.
    let (nlo, nhi) = (0.4 * min_speed, 0.6 * min_speed);
    let mut noise = 0.0;
    let mut noise_bins = 0usize;
    let mut line = 0.0;
    for (k, c) in z.iter_mut().enumerate() {
        let f = if k <= nfft / 2 {
            k as f64 * df
        } else {
            (nfft - k) as f64 * df
        };
        if f >= nlo && f <= nhi {
            noise += c.norm_sqr();
            noise_bins += 1;
        }
        let g = if f <= pass {
            1.0
        } else if f < stop {
            0.5 + 0.5 * (PI * (f - pass) / (stop - pass)).cos()
        } else {
            0.0
        };
        line += g * g * c.norm_sqr();
        *c *= g;
    }
    let pass_bins = ((pass + stop) / df).max(1.0); // two-sided, taper counted half
    let noise_in_pass = if noise_bins > 0 {
        noise / noise_bins as f64 * pass_bins
    } else {
        0.0
    };
    let line_power = (line - noise_in_pass).max(line * 1e-12);
    let sigma_phi = (noise_in_pass / (2.0 * line_power)).sqrt();
    let line_snr_db = 10.0 * (line_power / noise_in_pass.max(1e-300)).log10();
    planner.plan_fft_inverse(nfft).process(&mut z);
    let mut out = Vec::with_capacity(n);
    let phi0 = z[0].arg();
    let mut prev = phi0;
    let mut unwrapped = 0.0;
    for (i, &a) in angle.iter().enumerate() {
        let p = z[i].arg();
        let mut d = p - prev;
        d -= TAU * (d / TAU).round();
        unwrapped += d;
        prev = p;
        out.push(a + unwrapped / n_ord);
    }
    if out
        .windows(2)
        .any(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
    {
        return Err(DspError::Data(
            "the estimated angle does not advance everywhere: no steady line at the reference \
             order (it vanishes, or the speed crosses zero); tacholess tracking cannot follow \
             this record"
                .into(),
        ));
    }
    Ok((out, (sigma_phi, line_snr_db)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    /// A line at order `n` (peak `a`) and its two neighbours at half the amplitude,
    /// on the angle `theta`, plus white noise of standard deviation `sd`.
    fn signal(theta: &[f64], n: f64, a: f64, sd: f64, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, sd).unwrap();
        theta
            .iter()
            .map(|&t| {
                a * (n * t + 0.3).cos()
                    + 0.5 * a * ((n - 1.0) * t).cos()
                    + 0.5 * a * ((n + 1.0) * t + 1.0).cos()
                    + noise.sample(&mut rng)
            })
            .collect()
    }

    #[test]
    fn constant_speed_is_found_to_a_part_in_ten_thousand() {
        let fs = 10_000.0;
        let speed = 7.3;
        let n = (20.0 * fs) as usize;
        let theta: Vec<f64> = (0..n).map(|i| TAU * speed * i as f64 / fs).collect();
        // SNR of the line alone over the whole band: 1² / 2 / 1² = −3 dB.
        let x = signal(&theta, 23.0, 1.0, 1.0, 1);
        let e = estimate_angle(&x, fs, &TacholessSettings::new(7.0, 23.0)).unwrap();
        let rel = (e.mean_speed_hz - speed).abs() / speed;
        assert!(rel < 1e-4, "mean {} vs {speed}: {rel:e}", e.mean_speed_hz);
        assert!(e.mean_speed_sd_hz < 1e-3 * speed && e.mean_speed_sd_hz > 0.0);
        // The angle (up to its arbitrary zero) follows the truth to a small fraction of a
        // revolution, away from the record's edges.
        let off = e.angle_rad[n / 2] - theta[n / 2];
        let worst = (n / 10..9 * n / 10)
            .map(|i| (e.angle_rad[i] - theta[i] - off).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.01, "angle error {worst} rad");
        assert!(e.ridge_snr_db > MIN_RIDGE_SNR_DB);
    }

    #[test]
    fn a_sweep_of_twenty_percent_is_followed() {
        let fs = 10_000.0;
        let n = 30 * fs as usize;
        // 10 Hz → 12 Hz → 8 Hz, smoothly: f(t) = 10 + 2·sin(2π t / 30).
        let theta: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / fs;
                TAU * (10.0 * t + 2.0 * 30.0 / TAU * (1.0 - (TAU * t / 30.0).cos()))
            })
            .collect();
        let x = signal(&theta, 15.0, 1.0, 0.5, 2);
        let s = TacholessSettings {
            tolerance: 0.25,
            ..TacholessSettings::new(10.0, 15.0)
        };
        let e = estimate_angle(&x, fs, &s).unwrap();
        assert!(e.warnings.is_empty(), "{:?}", e.warnings);
        let off = e.angle_rad[n / 2] - theta[n / 2];
        let worst = (n / 20..19 * n / 20)
            .map(|i| (e.angle_rad[i] - theta[i] - off).abs())
            .fold(0.0, f64::max);
        // 0.02 rad of the shaft = 0.3 rad at order 15: an order line keeps > 98 % of it.
        assert!(worst < 0.02, "angle error {worst} rad");
        for (t, v) in e.track.time_s.iter().zip(&e.track.speed_hz) {
            let truth = 10.0 + 2.0 * (TAU * t / 30.0).sin();
            assert!((v - truth).abs() < 0.05, "t {t}: {v} vs {truth}");
        }
    }

    #[test]
    fn a_speed_outside_the_band_is_warned_of() {
        let fs = 10_000.0;
        let n = 20 * fs as usize;
        // 6 → 9 Hz, a lone line at order 10: past 8.4 Hz it leaves 7 Hz ± 20 %, and the
        // ridge stays on the band's upper edge.
        let theta: Vec<f64> = (0..n)
            .map(|i| {
                let t = i as f64 / fs;
                TAU * (6.0 * t + 0.5 * 3.0 / 20.0 * t * t)
            })
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let noise = Normal::new(0.0, 0.3).unwrap();
        let x: Vec<f64> = theta
            .iter()
            .map(|&t| (10.0 * t).cos() + noise.sample(&mut rng))
            .collect();
        let e = estimate_angle(&x, fs, &TacholessSettings::new(7.0, 10.0)).unwrap();
        assert!(
            e.warnings
                .iter()
                .any(|w| w.contains("edge of its search band")),
            "{:?}",
            e.warnings
        );
        let wide = TacholessSettings {
            tolerance: 0.3,
            ..TacholessSettings::new(7.5, 10.0)
        };
        let ok = estimate_angle(&x, fs, &wide).unwrap();
        assert!(ok.warnings.is_empty(), "{:?}", ok.warnings);
    }

    #[test]
    fn noise_alone_is_no_line() {
        let fs = 10_000.0;
        let theta: Vec<f64> = (0..200_000).map(|i| i as f64 * 1e-3).collect();
        let x = signal(&theta, 20.0, 0.0, 1.0, 3);
        let e = estimate_angle(&x, fs, &TacholessSettings::new(7.0, 20.0)).unwrap_err();
        let e = e.to_string();
        assert!(
            e.contains("no line at order 20") || e.contains("no steady line"),
            "{e}"
        );
    }

    #[test]
    fn bad_settings_and_data_are_named() {
        let x = vec![0.0; 100_000];
        let fs = 10_000.0;
        let msg =
            |s: TacholessSettings, x: &[f64]| estimate_angle(x, fs, &s).unwrap_err().to_string();
        assert!(msg(TacholessSettings::new(0.0, 20.0), &x).contains("speed hint"));
        assert!(msg(TacholessSettings::new(7.0, -1.0), &x).contains("reference order"));
        assert!(msg(TacholessSettings::new(200.0, 20.0), &x).contains("above 0.45"));
        assert!(msg(TacholessSettings::new(7.0, 20.0), &x[..5000]).contains("needs at least"));
        let mut y = x.clone();
        y[17] = f64::NAN;
        assert!(msg(TacholessSettings::new(7.0, 20.0), &y).contains("sample 17"));
    }
}
