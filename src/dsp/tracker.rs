//! The streaming front end: accelerometer + encoder batches of any size → blocks
//! of R whole revolutions sampled at K points per revolution ([`RevBlock`]).
//!
//! This is what the daemon runs per machine on a worker thread and what
//! `cyclomon analyze` runs over a file. [`OrderTracker::new`] validates and
//! allocates; [`OrderTracker::push`] never fails and, once the block pool is warm
//! (hand emitted blocks back with [`OrderTracker::recycle`]), never allocates.
//!
//! * **Angle**: raw encoder values are unwrapped ([`AngleUnwrapper`]).
//! * **Direction**: the tracker follows the shaft's direction with a hysteresis of
//!   two output samples of angle. By default a reversal ends the current block (a block
//!   never straddles a reversal: the phase of every order would jump there); a block
//!   turning backwards is analysed in the backward angle, so orders stay positive.
//! * **Travel** ([`TrackerSettings::span_reversals`], what the daemon's pipeline runs):
//!   blocks are R revolutions of the *distance the shaft travels*, whatever the
//!   direction, so a robot joint that moves a few revolutions, stops and comes back keeps
//!   all its data. An order stays at its order in the distance (a backward stretch is an
//!   order's line traversed the other way round); only its phase jumps at a reversal,
//!   which spreads a little of the line's power into the neighbouring bins. A block's
//!   direction is that of most of its samples, and its speed statistics say how many
//!   reversals it spans.
//! * **Standstill** is skipped: a shaft that does not turn produces no angle samples.
//!   The time between two output samples that the shaft took longer than at
//!   [`STANDSTILL_HZ`] is counted as standstill (`SpeedStats::standstill_s`), not as
//!   time in the block's speed.
//! * **Blocks** start at whole revolutions of the shaft angle (angle index a
//!   multiple of K) and follow each other every `hop_revs` revolutions (overlap).
//! * **Gaps**: a NaN or infinite value in either stream, or [`OrderTracker::reset`],
//!   drops the partial block and starts afresh.
//! * **Streaming equals batch**: the state is carried sample by sample, so any split
//!   of the input gives bit-identical blocks.

use super::angle::{AngleUnit, AngleUnwrapper};
use super::resample::{AngularResampler, dense_factor};
use super::{DspError, out_of_range};

/// Validated settings of an [`OrderTracker`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerSettings {
    /// Sample rate of both streams [Hz].
    pub sample_rate_hz: f64,
    /// K: samples per revolution of the resampled signal (even, 8 to 65 536).
    pub samples_per_rev: usize,
    /// R: revolutions per block (1 to 100 000); order resolution 1/R.
    pub revs_per_block: usize,
    /// Revolutions between block starts (1 to R; R − hop is the overlap).
    pub hop_revs: usize,
    /// Lowest speed [Hz] at which anti-aliasing is guaranteed; sets the dense grid.
    pub min_speed_hz: f64,
    /// Encoding of the angle stream.
    pub angle_unit: AngleUnit,
    /// Time of the first sample [s].
    pub start_time_s: f64,
    /// Blocks over the distance travelled, across reversals (see the module docs);
    /// false: a reversal ends the block.
    pub span_reversals: bool,
}

/// Below this speed [Hz] the shaft is taken as standing still: the time between two
/// output samples that is longer than one sample at this speed counts as standstill.
pub const STANDSTILL_HZ: f64 = 0.05;

impl TrackerSettings {
    /// Settings without overlap, angles in radians, starting at t = 0.
    pub fn new(sample_rate_hz: f64, samples_per_rev: usize, revs_per_block: usize) -> Self {
        Self {
            sample_rate_hz,
            samples_per_rev,
            revs_per_block,
            hop_revs: revs_per_block,
            min_speed_hz: 0.5,
            angle_unit: AngleUnit::Radians,
            start_time_s: 0.0,
            span_reversals: false,
        }
    }

    /// Hop from an overlap fraction in [0, 0.95].
    pub fn with_overlap(mut self, overlap: f64) -> Self {
        let o = if overlap.is_finite() {
            overlap.clamp(0.0, 0.95)
        } else {
            0.0
        };
        self.hop_revs = ((self.revs_per_block as f64 * (1.0 - o)).round() as usize).max(1);
        self
    }

    pub fn validate(&self) -> Result<(), DspError> {
        if !(self.sample_rate_hz.is_finite() && self.sample_rate_hz > 0.0) {
            return Err(out_of_range(
                "sample rate [Hz]",
                self.sample_rate_hz,
                "must be finite and > 0",
            ));
        }
        let k = self.samples_per_rev;
        if !(8..=65_536).contains(&k) || k % 2 != 0 {
            return Err(out_of_range(
                "samples per revolution K",
                k,
                "allowed: an even number from 8 to 65536",
            ));
        }
        if !(1..=100_000).contains(&self.revs_per_block) {
            return Err(out_of_range(
                "revolutions per block R",
                self.revs_per_block,
                "allowed: 1 to 100000",
            ));
        }
        if k * self.revs_per_block > 1 << 26 {
            return Err(out_of_range(
                "block length K·R",
                k * self.revs_per_block,
                "allowed: at most 67108864 samples; lower K or R",
            ));
        }
        if !(1..=self.revs_per_block).contains(&self.hop_revs) {
            return Err(out_of_range(
                "hop [revolutions]",
                self.hop_revs,
                format!("allowed: 1 to R = {}", self.revs_per_block),
            ));
        }
        if !(self.min_speed_hz.is_finite() && self.min_speed_hz > 0.0) {
            return Err(out_of_range(
                "minimum speed [Hz]",
                self.min_speed_hz,
                "must be finite and > 0",
            ));
        }
        if dense_factor(self.sample_rate_hz, k, self.min_speed_hz) > 4096 {
            return Err(out_of_range(
                "minimum speed [Hz]",
                self.min_speed_hz,
                format!(
                    "too low for fs = {} Hz and K = {k}: the dense grid would need more than \
                     4096·K points per revolution; raise the minimum speed or K",
                    self.sample_rate_hz
                ),
            ));
        }
        self.angle_unit.validate()?;
        Ok(())
    }
}

/// Speed statistics of a block [Hz, rev/s, always ≥ 0], over the time the shaft moved.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct SpeedStats {
    pub mean_hz: f64,
    pub min_hz: f64,
    pub max_hz: f64,
    /// Time within the block at standstill, not counted in the speeds [s].
    pub standstill_s: f64,
    /// Reversals of the direction within the block (0 unless it spans reversals).
    pub reversals: u32,
}

/// How the shaft made one revolution of a block (the block's speed trace, one entry per
/// revolution: what the model baseline follows, docs/calibration.md).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RevMotion {
    /// When the shaft passed the revolution's first angle [s, the tracker's clock].
    pub start_time_s: f64,
    /// Time the shaft moved during the revolution [s].
    pub moving_s: f64,
    /// Time at standstill within the revolution [s] (see [`STANDSTILL_HZ`]).
    pub standstill_s: f64,
    /// +1 forward, −1 backward: the direction of most of the revolution's samples.
    pub direction: i8,
}

/// R whole revolutions of acceleration sampled at K points per revolution.
#[derive(Debug, Clone, PartialEq)]
pub struct RevBlock {
    /// Blocks emitted since the tracker was made (counts across resets).
    pub index: u64,
    /// K·R samples, sample q at angle (first_rev + q/K) revolutions.
    pub samples: Vec<f64>,
    /// Revolution index (of the direction-corrected angle) of the first sample.
    pub first_rev: i64,
    /// +1 forward, −1 backward.
    pub direction: i8,
    /// Time at which the shaft passed the block's first and end angle [s].
    pub start_time_s: f64,
    pub end_time_s: f64,
    /// Speed from the durations of the block's revolutions.
    pub speed: SpeedStats,
    /// The block's R revolutions one by one (its speed trace).
    pub revs: Vec<RevMotion>,
}

#[derive(Debug, Clone)]
struct BlockAssembler {
    k: usize,
    r: usize,
    hop: usize,
    ring: Vec<f64>,
    rev_times: Vec<f64>,
    /// Per revolution slot: time moving, time at standstill [s], net direction of its
    /// samples, reversals that start within it.
    rev_moving: Vec<f64>,
    rev_still: Vec<f64>,
    rev_signed: Vec<i64>,
    rev_flips: Vec<u32>,
    /// Time and direction of the run's last sample.
    last: Option<(f64, i8)>,
    /// Longest time between two output samples that still counts as moving [s].
    still_after_s: f64,
    run: Option<(i64, i64)>, // (first rev of the run, next expected angle index)
    pool: Vec<Vec<f64>>,
    rev_pool: Vec<Vec<RevMotion>>,
    emitted: u64,
}

impl BlockAssembler {
    fn reset(&mut self) {
        self.run = None;
        self.last = None;
    }

    #[inline]
    fn accept(&mut self, v: f64, m: i64, t: f64, direction: i8, out: &mut Vec<RevBlock>) {
        let k = self.k as i64;
        let slots = self.r as i64 + 1;
        let (r0, expected) = match self.run {
            Some((r0, e)) if e == m => (r0, e),
            _ => {
                // Start (or restart) a run at a whole revolution.
                self.last = None;
                if m.rem_euclid(k) != 0 {
                    self.run = None;
                    return;
                }
                (m / k, m)
            }
        };
        // The interval from the previous sample belongs to the revolution it lies in.
        if let Some((t_prev, d_prev)) = self.last {
            let q = (m - 1).div_euclid(k).rem_euclid(slots) as usize;
            let dt = t - t_prev;
            if dt.is_finite() {
                if dt <= self.still_after_s {
                    self.rev_moving[q] += dt;
                } else {
                    self.rev_still[q] += dt;
                }
            }
            if d_prev != direction {
                self.rev_flips[q] += 1;
            }
        }
        self.last = Some((t, direction));
        if m.rem_euclid(k) == 0 {
            let rev = m.div_euclid(k);
            let slot = rev.rem_euclid(slots) as usize;
            self.rev_times[slot] = t;
            let done = rev - r0;
            if done >= self.r as i64 && (done - self.r as i64) % self.hop as i64 == 0 {
                self.emit(rev, r0, out);
            }
            self.rev_moving[slot] = 0.0;
            self.rev_still[slot] = 0.0;
            self.rev_signed[slot] = 0;
            self.rev_flips[slot] = 0;
        }
        self.rev_signed[m.div_euclid(k).rem_euclid(slots) as usize] += i64::from(direction);
        let pos = (m - r0 * k).rem_euclid((self.k * self.r) as i64) as usize;
        self.ring[pos] = v;
        self.run = Some((r0, expected + 1));
    }

    fn emit(&mut self, end_rev: i64, r0: i64, out: &mut Vec<RevBlock>) {
        let n = self.k * self.r;
        let first = end_rev - self.r as i64;
        let start = ((first - r0) * self.k as i64).rem_euclid(n as i64) as usize;
        let mut samples = self.pool.pop().unwrap_or_else(|| Vec::with_capacity(n));
        samples.clear();
        samples.extend_from_slice(&self.ring[start..]);
        samples.extend_from_slice(&self.ring[..start]);
        let slot = |rev: i64| rev.rem_euclid(self.r as i64 + 1) as usize;
        let (t_start, t_end) = (self.rev_times[slot(first)], self.rev_times[slot(end_rev)]);
        let mut min_dt = f64::INFINITY;
        let mut max_dt = 0.0f64;
        let (mut moving, mut still, mut signed, mut flips) = (0.0, 0.0, 0i64, 0u32);
        let mut revs = self
            .rev_pool
            .pop()
            .unwrap_or_else(|| Vec::with_capacity(self.r));
        revs.clear();
        for q in first..end_rev {
            let s = slot(q);
            let dt = self.rev_moving[s];
            revs.push(RevMotion {
                start_time_s: self.rev_times[s],
                moving_s: dt,
                standstill_s: self.rev_still[s],
                direction: if self.rev_signed[s] < 0 { -1 } else { 1 },
            });
            min_dt = min_dt.min(dt);
            max_dt = max_dt.max(dt);
            moving += dt;
            still += self.rev_still[s];
            signed += self.rev_signed[s];
            flips += self.rev_flips[s];
        }
        let direction = if signed < 0 { -1 } else { 1 };
        out.push(RevBlock {
            index: self.emitted,
            samples,
            first_rev: first,
            direction,
            start_time_s: t_start,
            end_time_s: t_end,
            speed: SpeedStats {
                mean_hz: self.r as f64 / moving,
                min_hz: 1.0 / max_dt,
                max_hz: 1.0 / min_dt,
                standstill_s: still,
                reversals: flips,
            },
            revs,
        });
        self.emitted += 1;
    }
}

/// Streaming computed order tracking (see the module docs).
#[derive(Debug, Clone)]
pub struct OrderTracker {
    settings: TrackerSettings,
    unwrap: AngleUnwrapper,
    resampler: AngularResampler,
    blocks: BlockAssembler,
    dt: f64,
    t0: f64,
    n: i64,
    direction: i8,
    anchor: f64,
    hysteresis: f64,
    /// Distance travelled [rad] (with `span_reversals`).
    travel: f64,
}

impl OrderTracker {
    pub fn new(settings: TrackerSettings) -> Result<Self, DspError> {
        settings.validate()?;
        let k = settings.samples_per_rev;
        let r = settings.revs_per_block;
        let factor = dense_factor(settings.sample_rate_hz, k, settings.min_speed_hz);
        Ok(Self {
            settings,
            unwrap: AngleUnwrapper::new(settings.angle_unit)?,
            resampler: AngularResampler::new(k, factor),
            blocks: BlockAssembler {
                k,
                r,
                hop: settings.hop_revs,
                ring: vec![0.0; k * r],
                rev_times: vec![f64::NAN; r + 1],
                rev_moving: vec![0.0; r + 1],
                rev_still: vec![0.0; r + 1],
                rev_signed: vec![0; r + 1],
                rev_flips: vec![0; r + 1],
                last: None,
                still_after_s: 1.0 / (k as f64 * STANDSTILL_HZ),
                run: None,
                pool: Vec::new(),
                rev_pool: Vec::new(),
                emitted: 0,
            },
            dt: 1.0 / settings.sample_rate_hz,
            t0: settings.start_time_s,
            n: 0,
            direction: 0,
            anchor: f64::NAN,
            hysteresis: 2.0 * std::f64::consts::TAU / k as f64,
            travel: 0.0,
        })
    }

    pub fn settings(&self) -> &TrackerSettings {
        &self.settings
    }

    /// The dense-grid factor U in use.
    pub fn dense_factor(&self) -> usize {
        self.resampler.factor()
    }

    /// Hands emitted blocks back so that their buffers are reused.
    pub fn recycle(&mut self, blocks: impl IntoIterator<Item = RevBlock>) {
        for b in blocks {
            if b.samples.capacity() >= self.blocks.k * self.blocks.r && self.blocks.pool.len() < 8 {
                self.blocks.pool.push(b.samples);
            }
            if b.revs.capacity() >= self.blocks.r && self.blocks.rev_pool.len() < 8 {
                self.blocks.rev_pool.push(b.revs);
            }
        }
    }

    /// Starts afresh after a gap; the next pushed sample is at `next_time_s`.
    pub fn reset(&mut self, next_time_s: f64) {
        self.restart();
        self.unwrap.reset();
        self.t0 = next_time_s;
        self.n = 0;
    }

    fn restart(&mut self) {
        self.resampler.reset();
        self.blocks.reset();
        self.direction = 0;
        self.anchor = f64::NAN;
    }

    /// Consumes one batch: `accel[i]` and `angle[i]` are sampled at the same time
    /// (the shorter slice sets the batch length). Completed blocks are appended to `out`.
    #[allow(unused_assignments)] // the last flush! resets a counter no one reads
    pub fn push(&mut self, accel: &[f64], angle: &[f64], out: &mut Vec<RevBlock>) {
        const CHUNK: usize = 256;
        let span = self.settings.span_reversals;
        let mut psi = [0.0f64; CHUNK];
        let len = accel.len().min(angle.len());
        // Pending run of samples for the resampler: accel[start..start + m] from sample n_start.
        let mut start = 0usize;
        let mut m = 0usize;
        let mut n_start = self.n;
        macro_rules! flush {
            () => {
                if m > 0 {
                    let dir = self.direction;
                    let blocks = &mut self.blocks;
                    self.resampler.push_slice(
                        &accel[start..start + m],
                        &psi[..m],
                        n_start,
                        self.t0,
                        self.dt,
                        &mut |v, idx, t| blocks.accept(v, idx, t, dir, out),
                    );
                    m = 0;
                }
            };
        }
        for i in 0..len {
            let (x, raw) = (accel[i], angle[i]);
            let n = self.n;
            self.n += 1;
            if !(x.is_finite() && raw.is_finite()) {
                flush!();
                self.restart();
                self.unwrap.reset();
                continue;
            }
            let theta = self.unwrap.next(raw);
            if self.direction == 0 {
                if self.anchor.is_nan() {
                    self.anchor = theta;
                    continue;
                }
                let d = theta - self.anchor;
                if d.abs() <= self.hysteresis {
                    continue;
                }
                self.direction = if d > 0.0 { 1 } else { -1 };
                self.anchor = theta;
            } else {
                let ahead = f64::from(self.direction) * (theta - self.anchor);
                if ahead > 0.0 {
                    self.anchor = theta;
                    self.travel += ahead;
                } else if -ahead > self.hysteresis {
                    // Reversal: follow the new direction; the block goes on over the
                    // distance travelled, or ends.
                    flush!();
                    if span {
                        self.travel -= ahead;
                    } else {
                        self.resampler.reset();
                        self.blocks.reset();
                    }
                    self.direction = -self.direction;
                    self.anchor = theta;
                }
            }
            if m == 0 {
                start = i;
                n_start = n;
            }
            psi[m] = if span {
                self.travel
            } else {
                f64::from(self.direction) * theta
            };
            m += 1;
            if m == CHUNK {
                flush!();
            }
        }
        flush!();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_settings() {
        assert!(OrderTracker::new(TrackerSettings::new(1000.0, 7, 4)).is_err());
        assert!(OrderTracker::new(TrackerSettings::new(1000.0, 64, 0)).is_err());
        assert!(OrderTracker::new(TrackerSettings::new(f64::NAN, 64, 4)).is_err());
        let e = OrderTracker::new(TrackerSettings::new(1000.0, 64, 4)).unwrap();
        assert_eq!(e.settings().hop_revs, 4);
    }
}
