//! Tacho: an analog pulse channel → pulse times → a smooth shaft angle.
//!
//! * **Pulse detection** ([`PulseDetector`], streaming): a rising edge is counted
//!   when the signal, having been below `level − hysteresis/2`, reaches
//!   `level + hysteresis/2`; its time is where the signal crosses `level`, linear
//!   between the two samples that straddle it (sub-sample resolution).
//! * **Angle** ([`angle_from_pulses`]): pulse k is at angle 2π·k/N (N pulses per
//!   revolution, equally spaced); between pulses the angle is a monotone cubic
//!   (Fritsch–Carlson / Fritsch–Butland PCHIP), so it is smooth, never runs
//!   backwards and needs no speed model. A tacho cannot tell the direction:
//!   the angle always increases.
//! * **Streaming** ([`TachoAngle`]): the same angle from pulse times arriving in
//!   batches of any size, two pulses behind.
//! * **Coarse encoders** ([`smooth_count_angle`]): the same monotone cubic through
//!   the instants at which the count changes, instead of the count's staircase
//!   (which would put up to one count of phase jitter on every order).

use std::f64::consts::TAU;

use super::DspError;

/// Streaming rising-edge detector with hysteresis and sub-sample timing.
#[derive(Debug, Clone)]
pub struct PulseDetector {
    level: f64,
    low: f64,
    high: f64,
    armed: bool,
    prev: f64,
    /// Crossing of `level` seen since arming (sample index + fraction).
    crossing: Option<f64>,
    n: u64,
}

impl PulseDetector {
    /// `level` [V] and a hysteresis band [V] (≥ 0) around it.
    pub fn new(level: f64, hysteresis: f64) -> Self {
        let h = 0.5 * hysteresis.abs();
        Self {
            level,
            low: level - h,
            high: level + h,
            armed: false,
            prev: f64::NAN,
            crossing: None,
            n: 0,
        }
    }

    /// Pushes samples; appends the time of each pulse (in samples since the first
    /// pushed sample, fractional) to `out`.
    pub fn push(&mut self, v: &[f64], out: &mut Vec<f64>) {
        for &x in v {
            let n = self.n as f64;
            self.n += 1;
            if !x.is_finite() {
                self.armed = false;
                self.prev = f64::NAN;
                continue;
            }
            if x < self.low {
                self.armed = true;
                self.crossing = None;
            } else if self.armed {
                if self.prev < self.level && x >= self.level {
                    let f = (self.level - self.prev) / (x - self.prev);
                    self.crossing = Some(n - 1.0 + f);
                }
                if x >= self.high {
                    if let Some(c) = self.crossing {
                        out.push(c);
                    }
                    self.armed = false;
                    self.crossing = None;
                }
            }
            self.prev = x;
        }
    }
}

/// Pulse times [s] of a whole tacho record sampled at `fs` from `t0`; the level
/// and hysteresis default to the middle and 20 % of the signal's range.
pub fn pulse_times(
    v: &[f64],
    fs: f64,
    t0: f64,
    level: Option<f64>,
    hysteresis: Option<f64>,
) -> Vec<f64> {
    let (lo, hi) = v
        .iter()
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return Vec::new();
    }
    let level = level.unwrap_or(0.5 * (lo + hi));
    let h = hysteresis.unwrap_or(0.2 * (hi - lo));
    let mut d = PulseDetector::new(level, h);
    let mut out = Vec::new();
    d.push(v, &mut out);
    for t in &mut out {
        *t = t0 + *t / fs;
    }
    out
}

/// Fritsch–Butland slope at an interior knot from the two neighbouring intervals.
#[inline]
fn interior_slope(h0: f64, h1: f64, d0: f64, d1: f64) -> f64 {
    if d0 * d1 <= 0.0 {
        0.0
    } else {
        let w1 = 2.0 * h1 + h0;
        let w2 = h1 + 2.0 * h0;
        (w1 + w2) / (w1 / d0 + w2 / d1)
    }
}

/// Shape-preserving three-point slope at an end knot (h0, d0: the end interval).
#[inline]
fn end_slope(h0: f64, h1: f64, d0: f64, d1: f64) -> f64 {
    let s = ((2.0 * h0 + h1) * d0 - h0 * d1) / (h0 + h1);
    if s * d0 <= 0.0 {
        0.0
    } else if d0 * d1 <= 0.0 && s.abs() > 3.0 * d0.abs() {
        3.0 * d0
    } else {
        s
    }
}

/// PCHIP slopes at the knots (Fritsch–Butland weighted harmonic mean inside,
/// shape-preserving three-point formula at the ends).
fn pchip_slopes(t: &[f64], y: &[f64]) -> Vec<f64> {
    let n = t.len();
    let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let d: Vec<f64> = (0..n - 1).map(|k| (y[k + 1] - y[k]) / h[k]).collect();
    let mut m = vec![0.0; n];
    if n == 2 {
        m[0] = d[0];
        m[1] = d[0];
        return m;
    }
    for k in 1..n - 1 {
        m[k] = interior_slope(h[k - 1], h[k], d[k - 1], d[k]);
    }
    m[0] = end_slope(h[0], h[1], d[0], d[1]);
    m[n - 1] = end_slope(h[n - 2], h[n - 3], d[n - 2], d[n - 3]);
    m
}

/// Cubic Hermite value on a segment of length `h` at fraction `s`.
#[inline]
fn hermite(y0: f64, y1: f64, m0: f64, m1: f64, h: f64, s: f64) -> f64 {
    let s2 = s * s;
    let s3 = s2 * s;
    (2.0 * s3 - 3.0 * s2 + 1.0) * y0
        + (s3 - 2.0 * s2 + s) * h * m0
        + (-2.0 * s3 + 3.0 * s2) * y1
        + (s3 - s2) * h * m1
}

/// Streaming tacho angle: pulse times in (any batch sizes), the angle of every
/// sample out, as soon as it is known. The segment between pulses k−1 and k needs
/// the slope at k, hence pulse k+1: the angle runs up to two pulses behind.
/// It equals [`angle_from_pulses`] on every segment but the record's last.
#[derive(Debug, Clone)]
pub struct TachoAngle {
    step: f64,
    fs: f64,
    t0: f64,
    /// The last four pulse times, oldest first (valid: the last `seen.min(4)`).
    last: [f64; 4],
    seen: u64,
    next_sample: u64,
}

impl TachoAngle {
    /// `ppr` pulses per revolution, sample rate `fs`, time of sample 0 `t0`.
    pub fn new(ppr: u32, fs: f64, t0: f64) -> Result<Self, DspError> {
        if ppr == 0 || !(fs.is_finite() && fs > 0.0) || !t0.is_finite() {
            return Err(DspError::Data(format!(
                "tacho: pulses per revolution {ppr} must be ≥ 1 and the sample rate {fs} finite and > 0"
            )));
        }
        Ok(Self {
            step: TAU / f64::from(ppr),
            fs,
            t0,
            last: [f64::NAN; 4],
            seen: 0,
            next_sample: 0,
        })
    }

    /// Index of the sample whose angle comes next.
    pub fn next_sample(&self) -> u64 {
        self.next_sample
    }

    /// Adds pulse times [s] (increasing; a time not after the previous pulse is
    /// ignored) and appends the angles [rad] of samples `next_sample()..` that became
    /// known to `out`. Returns the index of the first sample appended.
    pub fn push_pulses(&mut self, pulses: &[f64], out: &mut Vec<f64>) -> u64 {
        let mut first = None;
        for &p in pulses {
            if !p.is_finite() || (self.seen > 0 && p <= self.last[3]) {
                continue;
            }
            self.last = [self.last[1], self.last[2], self.last[3], p];
            self.seen += 1;
            if self.seen < 3 {
                continue;
            }
            let [a, b, c, d] = self.last;
            // Knot indices: d is pulse seen-1. Emit the segment ending at pulse seen-2.
            let kend = self.seen - 2;
            let (t_lo, t_hi, m_lo, m_hi) = if self.seen == 3 {
                let (h0, h1) = (c - b, d - c);
                let (d0, d1) = (self.step / h0, self.step / h1);
                if self.next_sample == 0 {
                    // Start at the first pulse.
                    self.next_sample = ((b - self.t0) * self.fs).ceil().max(0.0) as u64;
                }
                (
                    b,
                    c,
                    end_slope(h0, h1, d0, d1),
                    interior_slope(h0, h1, d0, d1),
                )
            } else {
                let (h0, h1, h2) = (b - a, c - b, d - c);
                let (d0, d1, d2) = (self.step / h0, self.step / h1, self.step / h2);
                (
                    b,
                    c,
                    interior_slope(h0, h1, d0, d1),
                    interior_slope(h1, h2, d1, d2),
                )
            };
            let y_lo = (kend - 1) as f64 * self.step;
            let h = t_hi - t_lo;
            loop {
                let t = self.t0 + self.next_sample as f64 / self.fs;
                if t > t_hi {
                    break;
                }
                let s = ((t - t_lo) / h).clamp(0.0, 1.0);
                first.get_or_insert(self.next_sample);
                out.push(hermite(y_lo, y_lo + self.step, m_lo, m_hi, h, s));
                self.next_sample += 1;
            }
        }
        first.unwrap_or(self.next_sample)
    }
}

/// The shaft angle at samples `t0 + i/fs`, i in 0..n, from pulse times (N = `ppr`
/// pulses per revolution). Returns the index of the first sample at or after the
/// first pulse and the angles from there up to the last pulse.
pub fn angle_from_pulses(
    pulses: &[f64],
    ppr: u32,
    fs: f64,
    t0: f64,
    n: usize,
) -> Result<(usize, Vec<f64>), DspError> {
    if ppr == 0 {
        return Err(DspError::Data(
            "tacho pulses per revolution must be ≥ 1".into(),
        ));
    }
    if pulses.len() < 3 {
        return Err(DspError::Data(format!(
            "the tacho has {} pulses; at least 3 are needed (check the channel, --tacho-ppr and the signal level)",
            pulses.len()
        )));
    }
    let step = TAU / f64::from(ppr);
    let y: Vec<f64> = (0..pulses.len()).map(|k| k as f64 * step).collect();
    angle_from_knots(pulses, &y, fs, t0, n)
}

/// The angle at samples `t0 + i/fs` by PCHIP through knots `(times[k], angles[k])`
/// (times strictly increasing, at least 3). Returns the first sample index at or
/// after the first knot and the angles up to the last knot.
pub fn angle_from_knots(
    times: &[f64],
    angles: &[f64],
    fs: f64,
    t0: f64,
    n: usize,
) -> Result<(usize, Vec<f64>), DspError> {
    if times.len() < 3 || times.len() != angles.len() {
        return Err(DspError::Data(format!(
            "{} angle knots; at least 3 are needed",
            times.len()
        )));
    }
    if times
        .windows(2)
        .any(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater))
    {
        return Err(DspError::Data("tacho pulse times do not increase".into()));
    }
    let m = pchip_slopes(times, angles);
    let first = ((times[0] - t0) * fs).ceil().max(0.0) as usize;
    let last_t = times[times.len() - 1];
    let mut out = Vec::new();
    let mut seg = 0usize;
    for i in first..n {
        let t = t0 + i as f64 / fs;
        if t > last_t {
            break;
        }
        while seg + 2 < times.len() && t > times[seg + 1] {
            seg += 1;
        }
        let h = times[seg + 1] - times[seg];
        let s = ((t - times[seg]) / h).clamp(0.0, 1.0);
        out.push(hermite(
            angles[seg],
            angles[seg + 1],
            m[seg],
            m[seg + 1],
            h,
            s,
        ));
    }
    Ok((first, out))
}

/// A coarse encoder: the unwrapped angle (a staircase of counts, radians) →
/// a smooth angle. Each change of the count is a knot: the shaft crossed the new
/// count's angle between the two samples, taken at their midpoint (±½ sample).
/// Returns the first sample index and the angles, as [`angle_from_knots`].
pub fn smooth_count_angle(
    staircase: &[f64],
    fs: f64,
    t0: f64,
) -> Result<(usize, Vec<f64>), DspError> {
    let mut times = Vec::new();
    let mut values = Vec::new();
    for (i, w) in staircase.windows(2).enumerate() {
        if w[1] != w[0] {
            times.push(t0 + (i as f64 + 0.5) / fs);
            values.push(w[1]);
        }
    }
    if times.len() < 3 {
        return Err(DspError::Data(format!(
            "the encoder count changes {} times; at least 3 are needed",
            times.len()
        )));
    }
    angle_from_knots(&times, &values, fs, t0, staircase.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sub_sample_crossings() {
        // A 10 Hz square-ish wave with slow edges: sin, crossing 0 at k/10 s.
        let fs = 1000.0;
        let v: Vec<f64> = (0..1000)
            .map(|i| (TAU * 10.0 * (i as f64 / fs - 0.00037)).sin())
            .collect();
        let p = pulse_times(&v, fs, 0.0, Some(0.0), Some(0.2));
        assert_eq!(p.len(), 9, "{p:?}");
        for (k, t) in p.iter().enumerate() {
            let truth = (k + 1) as f64 / 10.0 + 0.00037;
            assert!((t - truth).abs() < 2e-6, "{t} vs {truth}");
        }
    }

    #[test]
    fn angle_between_pulses_is_monotone_and_exact_at_constant_speed() {
        let pulses: Vec<f64> = (0..20).map(|k| 0.01 + k as f64 * 0.05).collect();
        let (first, a) = angle_from_pulses(&pulses, 4, 1000.0, 0.0, 2000).unwrap();
        assert_eq!(first, 10);
        for (i, w) in a.windows(2).enumerate() {
            assert!(w[1] >= w[0], "at {i}");
        }
        // 4 pulses per rev every 50 ms: 5 rev/s.
        let t = (first + 123) as f64 / 1000.0;
        assert!((a[123] - TAU * 5.0 * (t - 0.01)).abs() < 1e-9);
        assert!(angle_from_pulses(&pulses[..2], 4, 1000.0, 0.0, 100).is_err());
    }

    #[test]
    fn streaming_tacho_angle_equals_batch() {
        // Pulses of an accelerating shaft, 3 per revolution.
        let pulses: Vec<f64> = (0..60)
            .map(|k| 0.013 + 0.04 * (k as f64).powf(0.8))
            .collect();
        let fs = 2000.0;
        let (first, batch) = angle_from_pulses(&pulses, 3, fs, 0.0, 100_000).unwrap();
        for size in [1usize, 7, 60] {
            let mut t = TachoAngle::new(3, fs, 0.0).unwrap();
            let mut out = Vec::new();
            let mut start = None;
            for c in pulses.chunks(size) {
                let s = t.push_pulses(c, &mut out);
                if start.is_none() && !out.is_empty() {
                    start = Some(s);
                }
            }
            assert_eq!(start, Some(first as u64));
            // Everything but the last segment, equal within 1e-12.
            assert!(out.len() + 200 > batch.len() && out.len() < batch.len());
            for (a, b) in out.iter().zip(&batch) {
                assert!((a - b).abs() <= 1e-12, "{a} vs {b}");
            }
        }
        assert!(TachoAngle::new(0, fs, 0.0).is_err());
    }
}
