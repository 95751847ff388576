//! Tacholess operation of a daemon machine (`angle_source = "tacholess"`): the shaft
//! angle estimated from a stream of accelerometer batches, window by window, and handed
//! to the normal order tracker as if an encoder had measured it.
//!
//! The estimator ([`crate::dsp::tacholess::estimate_angle`]) works on a whole record: a
//! time–frequency ridge, a phase refinement by zero-phase filters, an angle whose zero is
//! the record's first sample. Made streaming, it runs on **overlapping windows** of one
//! accelerometer channel (`machines.ID.tacholess.channel`, default the first):
//!
//! ```text
//!  window k      |M|  A  |        H         |M|
//!  window k+1             |M|  A  |        H         |M|
//!                 ^ emitted by k ^  ^ emitted by k+1 ^
//! ```
//!
//! Each window is W = H + A + 2·M samples, with M = A = one estimator frame (the time
//! resolution of its ridge, ≈ 4 revolutions at the lowest hinted speed) and H = 4 frames
//! emitted per run. The first and last M samples of a window are never emitted (the
//! estimator's filters and its held ridge are worst at a record's ends); the A samples
//! after the leading margin were emitted by the previous window, and the new window's
//! angle is shifted by the mean difference over them, so that the angle stays
//! continuous from window to window (the shift is the only freedom: the estimator's
//! angle is 0 at its own first sample). A window that fails (no ridge, a line too weak,
//! a speed outside hint ± tolerance) emits nothing and breaks the continuity: the next
//! good window starts a new angle (the order tracker sees it as a new segment, as after a
//! gap). Every run costs one estimate over W samples for H new ones (W / H = 7/4).
//!
//! The buffer holds at most W samples (a run empties it down to W − H): bounded without
//! drops. An accelerometer sample gets its angle at most W samples after it arrived;
//! the pipeline's wait for the angle is sized for that.
//!
//! Plain synchronous Rust; the daemon runs it on the machine's worker thread.

use std::collections::VecDeque;

use serde::Serialize;

use crate::dsp::tacholess::{TacholessSettings, estimate_angle};

/// Estimator frames emitted per window.
pub const EMIT_FRAMES: usize = 4;

/// Largest RMS difference of the reference line's phase [rad] between two consecutive
/// windows over their overlap (after the constant shift): a real line gives the same
/// angle twice (a few hundredths of a radian at 10 dB), a ridge through noise does not.
pub const MAX_OVERLAP_MISFIT_RAD: f64 = 1.0;

/// What one window gave.
#[derive(Debug, Clone, PartialEq)]
pub enum TacholessOutput {
    /// Angles [rad] of the segment samples `first ..`, continuous with the previous
    /// output unless `restart`.
    Angle {
        first: u64,
        values: Vec<f64>,
        restart: bool,
    },
    /// No angle for this window's samples: why (one sentence, the fix in it).
    Failed(String),
    /// A first window after a start or a failure, held until the next confirms it
    /// (the two angles agree over their overlap): then both come out as one `Angle`.
    Held,
}

/// How the estimator does (status and metrics). Its default is the state before the
/// first window: nothing estimated, the measurements NaN (not known, rather than 0).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TacholessStatus {
    /// Windows estimated, and of them failed, since start.
    pub estimates: u64,
    pub failures: u64,
    /// Whether the last window gave an angle (false before the first).
    pub locked: bool,
    /// The last good window's mean speed [Hz] and its standard deviation.
    pub speed_hz: f64,
    pub speed_sd_hz: f64,
    /// The last good window's angle uncertainty [rad] (one standard deviation).
    pub angle_sd_rad: f64,
    /// The last good window's reference-line SNR [dB].
    pub line_snr_db: f64,
    /// The line's phase misfit between the last two windows over their overlap [rad
    /// RMS] (a window is refused above [`MAX_OVERLAP_MISFIT_RAD`]).
    pub overlap_misfit_rad: f64,
    /// Why the last window failed (empty while locked).
    pub last_error: String,
}

impl Default for TacholessStatus {
    fn default() -> Self {
        Self {
            estimates: 0,
            failures: 0,
            locked: false,
            speed_hz: f64::NAN,
            speed_sd_hz: f64::NAN,
            angle_sd_rad: f64::NAN,
            line_snr_db: f64::NAN,
            overlap_misfit_rad: f64::NAN,
            last_error: String::new(),
        }
    }
}

/// The windowed estimator of one machine.
#[derive(Debug)]
pub struct TacholessTracker {
    settings: TacholessSettings,
    fs: f64,
    /// Window, emitted part, margin and alignment length [samples].
    window: usize,
    hop: usize,
    margin: usize,
    align: usize,
    buf: VecDeque<f64>,
    /// Segment index of `buf[0]`.
    buf_first: u64,
    /// Segment index after the last emitted angle, while continuous.
    emitted_end: Option<u64>,
    /// The last `align` emitted angles (ending at `emitted_end`).
    tail: VecDeque<f64>,
    /// A first window's angles waiting for confirmation: (first index, values).
    held: Option<(u64, Vec<f64>)>,
    status: TacholessStatus,
}

impl TacholessTracker {
    /// The tracker of a stream sampled at `fs` [Hz].
    pub fn new(settings: TacholessSettings, fs: f64) -> Self {
        let slowest = settings.speed_hint_hz * (1.0 - settings.tolerance);
        // The estimator's own frame (dsp::tacholess): bins a quarter of the slowest speed.
        let frame = if slowest > 0.0 && fs.is_finite() && fs > 0.0 {
            ((4.0 * fs / slowest).ceil().min(1e9) as usize)
                .max(16)
                .next_power_of_two()
        } else {
            1 << 12
        };
        let hop = EMIT_FRAMES * frame;
        Self {
            settings,
            fs,
            window: hop + 3 * frame,
            hop,
            margin: frame,
            align: frame,
            buf: VecDeque::new(),
            buf_first: 0,
            emitted_end: None,
            tail: VecDeque::new(),
            held: None,
            status: TacholessStatus::default(),
        }
    }

    pub fn settings(&self) -> &TacholessSettings {
        &self.settings
    }

    /// Window length [s]: the longest an accelerometer sample waits for its angle.
    pub fn window_s(&self) -> f64 {
        self.window as f64 / self.fs
    }

    pub fn status(&self) -> &TacholessStatus {
        &self.status
    }

    /// Forgets the buffered samples and the continuity (a gap); counts are kept.
    pub fn reset(&mut self) {
        self.buf.clear();
        self.emitted_end = None;
        self.tail.clear();
        self.held = None;
        self.status.locked = false;
    }

    /// Samples `x` of segment indices `first ..` arrived; every full window is
    /// estimated and its output appended to `out`. A skip in the indices restarts.
    pub fn push(&mut self, first: u64, x: &[f64], out: &mut Vec<TacholessOutput>) {
        if self.buf.is_empty() || self.buf_first + self.buf.len() as u64 != first {
            self.reset();
            self.buf_first = first;
        }
        for &v in x {
            self.buf.push_back(v);
            if self.buf.len() >= self.window {
                out.push(self.run());
                self.buf.drain(..self.hop);
                self.buf_first += self.hop as u64;
            }
        }
    }

    /// Estimates the full window in the buffer.
    fn run(&mut self) -> TacholessOutput {
        self.status.estimates += 1;
        let x = self.buf.make_contiguous();
        let s = self.settings;
        let (lo, hi) = (
            s.speed_hint_hz * (1.0 - s.tolerance),
            s.speed_hint_hz * (1.0 + s.tolerance),
        );
        let est = estimate_angle(x, self.fs, &s)
            // The estimator speaks of `analyze`'s flags; a daemon machine has keys.
            .map_err(|e| {
                e.to_string()
                    .replace("--speed-hint", "speed_hint_hz")
                    .replace("--speed-tolerance", "speed_tolerance")
                    .replace("--ref-order", "ref_order")
            })
            .and_then(|e| {
                if (lo..=hi).contains(&e.mean_speed_hz) {
                    Ok(e)
                } else {
                    Err(format!(
                        "the estimated speed {:.3} Hz is outside the search band {lo:.3} to \
                         {hi:.3} Hz (speed_hint_hz ± speed_tolerance): move speed_hint_hz or \
                         widen speed_tolerance",
                        e.mean_speed_hz
                    ))
                }
            });
        let to = self.window - self.margin;
        let step = match est {
            Err(msg) => Err(msg),
            Ok(e) => match self.emitted_end {
                // Continuous: shift by the mean difference over the samples emitted
                // before; a line that is really there gives the same angle twice.
                Some(prev_end) if prev_end > self.buf_first + self.margin as u64 => {
                    let from = (prev_end - self.buf_first) as usize;
                    let n = self.tail.len().min(from - self.margin).max(1);
                    let diff: Vec<f64> = (0..n)
                        .map(|k| self.tail[self.tail.len() - n + k] - e.angle_rad[from - n + k])
                        .collect();
                    let offset = diff.iter().sum::<f64>() / n as f64;
                    let misfit =
                        (diff.iter().map(|d| (d - offset).powi(2)).sum::<f64>() / n as f64).sqrt()
                            * s.ref_order;
                    self.status.overlap_misfit_rad = misfit;
                    if misfit > MAX_OVERLAP_MISFIT_RAD {
                        Err(format!(
                            "the estimated angle does not continue the previous window's \
                             (the line's phase {misfit:.2} rad RMS apart over their overlap): \
                             no steady line at order {} near {} Hz; check ref_order and \
                             speed_hint_hz",
                            s.ref_order, s.speed_hint_hz
                        ))
                    } else {
                        Ok((e, from, offset))
                    }
                }
                // A first window: held until the next one confirms it.
                _ => Ok((e, self.margin, 0.0)),
            },
        };
        let (e, from, offset) = match step {
            Ok(v) => v,
            Err(msg) => {
                self.status.failures += 1;
                self.status.locked = false;
                self.status.last_error = msg.clone();
                self.emitted_end = None;
                self.tail.clear();
                self.held = None;
                return TacholessOutput::Failed(msg);
            }
        };
        let values: Vec<f64> = e.angle_rad[from..to].iter().map(|a| a + offset).collect();
        self.tail.extend(values.iter().copied());
        while self.tail.len() > self.align {
            self.tail.pop_front();
        }
        self.emitted_end = Some(self.buf_first + to as u64);
        let first = self.buf_first + from as u64;
        if values.len() > 1 {
            self.status.speed_hz = (values[values.len() - 1] - values[0])
                / std::f64::consts::TAU
                / ((values.len() - 1) as f64 / self.fs);
        }
        self.status.speed_sd_hz = e.mean_speed_sd_hz;
        self.status.angle_sd_rad = e.angle_sd_rad;
        self.status.line_snr_db = e.line_snr_db;
        let Some((held_first, mut held)) = self.held.take() else {
            if !self.status.locked && self.emitted_end.is_some() && from == self.margin {
                // Not confirmed yet.
                self.held = Some((first, values));
                return TacholessOutput::Held;
            }
            self.status.locked = true;
            self.status.last_error.clear();
            return TacholessOutput::Angle {
                first,
                values,
                restart: false,
            };
        };
        self.status.locked = true;
        self.status.last_error.clear();
        held.extend(values);
        TacholessOutput::Angle {
            first: held_first,
            values: held,
            restart: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::TAU;

    use super::*;

    /// A line at order 10 of a shaft at 4 Hz, plus a weaker neighbour, sampled at 4 kHz.
    fn signal(n: usize, fs: f64, speed: f64) -> Vec<f64> {
        (0..n)
            .map(|k| {
                let th = TAU * speed * k as f64 / fs;
                (10.0 * th).sin() + 0.3 * (9.0 * th + 0.4).sin()
            })
            .collect()
    }

    fn angles(out: &[TacholessOutput]) -> Vec<(u64, Vec<f64>, bool)> {
        out.iter()
            .filter_map(|o| match o {
                TacholessOutput::Angle {
                    first,
                    values,
                    restart,
                } => Some((*first, values.clone(), *restart)),
                TacholessOutput::Failed(_) | TacholessOutput::Held => None,
            })
            .collect()
    }

    /// Batch by batch, the emitted angle is contiguous, continuous across windows and
    /// follows the true angle (up to its constant) within a milliradian.
    #[test]
    fn windows_give_a_continuous_angle_that_follows_the_truth() {
        let fs = 4000.0;
        let x = signal(200_000, fs, 4.0);
        let mut t = TacholessTracker::new(TacholessSettings::new(4.2, 10.0), fs);
        let mut out = Vec::new();
        for (b, chunk) in x.chunks(400).enumerate() {
            t.push((b * 400) as u64, chunk, &mut out);
        }
        let a = angles(&out);
        assert!(a.len() >= 3, "{} windows", a.len());
        assert!(a[0].2 && a[1..].iter().all(|w| !w.2));
        let first = a[0].0;
        let mut all = Vec::new();
        for (f, v, _) in &a {
            assert_eq!(*f, first + all.len() as u64, "contiguous");
            all.extend(v.iter().copied());
        }
        let c = all[0] - TAU * 4.0 * first as f64 / fs;
        let worst = all
            .iter()
            .enumerate()
            .map(|(k, v)| (v - c - TAU * 4.0 * (first + k as u64) as f64 / fs).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-3, "angle error {worst} rad");
        let st = t.status();
        assert!(st.locked && st.failures == 0 && (st.speed_hz - 4.0).abs() < 1e-4);
    }

    /// Noise alone fails (no ridge) without a panic, and the tracker locks again when the
    /// line comes back, with a new angle.
    #[test]
    fn a_lost_line_fails_and_the_next_window_restarts() {
        let fs = 4000.0;
        let mut t = TacholessTracker::new(TacholessSettings::new(4.0, 10.0), fs);
        let w = t.window;
        let mut rng = 12345u64;
        let noise: Vec<f64> = (0..2 * w)
            .map(|_| {
                rng = rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect();
        let mut out = Vec::new();
        t.push(0, &noise, &mut out);
        assert!(
            out.iter().any(|o| matches!(o, TacholessOutput::Failed(_))) && angles(&out).is_empty(),
            "{out:?}"
        );
        assert!(!t.status().locked && t.status().failures >= 1);
        assert!(!t.status().last_error.is_empty());
        out.clear();
        t.push(noise.len() as u64, &signal(2 * w, fs, 4.0), &mut out);
        let a = angles(&out);
        assert!(!a.is_empty() && a[0].2, "{out:?}");
        assert!(t.status().locked);
    }
}
