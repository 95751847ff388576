//! Angular resampling: time samples → K samples per revolution, anti-aliased in
//! the angle domain so that it holds at every speed.
//!
//! Three steps, all streaming, sample by sample:
//!
//! 1. **Dense resampling.** The time signal is interpolated (4-point Lagrange,
//!    i.e. cubic) at the angles `j·2π/(U·K)` of a dense grid, U a power of two.
//!    The time of each grid angle comes from the encoder angle, linear between
//!    samples (the angle is smooth: its error is θ''·Δt²/8, ~1e-9 rad at 20 kHz).
//!    U is chosen from the lowest speed f_min the tracker must serve so that the
//!    dense grid never undersamples the time signal: `U·K·f_min ≥ fs/2 + 0.4·K·f_min`,
//!    which keeps anything the time signal can hold from folding into orders below
//!    0.4·K.
//! 2. **Angle-domain low-pass and decimation.** A cascade of log2(U) half-band FIR
//!    filters (Kaiser-windowed sinc designed for 100 dB, ≥ 85 dB checked, linear phase), each halving the rate.
//!    Every stage passes 0.4·K flat (ripple < 0.001 dB) and its stop band starts
//!    where a fold would land below 0.4·K; the last stage (2K → K) has its stop band
//!    from 0.6·K. So after decimation, orders in [0, 0.4·K] are clean: any order
//!    above the angular Nyquist K/2 (or in 0.4K..0.6K) that could fold below 0.4·K is
//!    attenuated by ≥ 85 dB (checked by a test), whatever the speed in the block.
//! 3. The output samples are labelled by their absolute angle index m (angle
//!    m·2π/K of the unwrapped, direction-corrected shaft angle) and the time at
//!    which the shaft passed that angle.
//!
//! Linear-phase filters delay by a whole number of dense samples, so labels are
//! exact. Below f_min the guarantee of step 1 weakens (the tracker reports the
//! block's minimum speed so that callers can flag such blocks).

use std::f64::consts::TAU;

/// Modified Bessel function of the first kind, order 0 (series; for the Kaiser window).
fn bessel_i0(x: f64) -> f64 {
    let mut sum = 1.0;
    let mut term = 1.0;
    let q = 0.25 * x * x;
    for k in 1..200 {
        term *= q / (k * k) as f64;
        sum += term;
        if term < sum * 1e-17 {
            break;
        }
    }
    sum
}

/// One half-band decimator: length 4m+3, centre tap ½, non-zero taps at odd offsets.
#[derive(Debug, Clone)]
pub struct HalfBand {
    /// Coefficients of offsets ±1, ±3, …, ±(2m+1).
    odd: Vec<f64>,
    len: usize,
    buf: Vec<f64>,
    pos: usize,
    filled: usize,
}

impl HalfBand {
    /// Designs a half-band filter with pass band up to `pass` (cycles per input
    /// sample, < 0.25) and `atten_db` of stop-band attenuation (Kaiser formulae).
    pub fn design(pass: f64, atten_db: f64) -> Self {
        let width = (0.5 - 2.0 * pass).max(0.01);
        let n_est = ((atten_db - 7.95) / (14.36 * width)).ceil() as usize + 1;
        let m = n_est.saturating_sub(3).div_ceil(4);
        let len = 4 * m + 3;
        let c = (2 * m + 1) as f64;
        let beta = if atten_db > 50.0 {
            0.1102 * (atten_db - 8.7)
        } else {
            0.5842 * (atten_db - 21.0).max(0.0).powf(0.4) + 0.07886 * (atten_db - 21.0).max(0.0)
        };
        let i0b = bessel_i0(beta);
        let mut odd: Vec<f64> = (0..=m)
            .map(|k| {
                let n = (2 * k + 1) as f64;
                let sinc = (std::f64::consts::FRAC_PI_2 * n).sin() / (std::f64::consts::PI * n);
                let r = n / c;
                let w = bessel_i0(beta * (1.0 - r * r).max(0.0).sqrt()) / i0b;
                sinc * w
            })
            .collect();
        // Exactly unit gain at DC: the odd taps (both sides) must sum to ½.
        let s: f64 = 2.0 * odd.iter().sum::<f64>();
        for h in &mut odd {
            *h *= 0.5 / s;
        }
        Self {
            odd,
            len,
            buf: vec![0.0; 2 * len],
            pos: 0,
            filled: 0,
        }
    }

    /// Filter length (taps).
    pub fn taps(&self) -> usize {
        self.len
    }

    /// Group delay in input samples.
    pub fn delay(&self) -> usize {
        self.len / 2
    }

    pub fn reset(&mut self) {
        self.filled = 0;
        self.pos = 0;
    }

    /// Frequency response magnitude at `f` cycles per input sample (for tests and docs).
    pub fn response(&self, f: f64) -> f64 {
        let mut h = 0.5;
        for (k, c) in self.odd.iter().enumerate() {
            h += 2.0 * c * (TAU * f * (2 * k + 1) as f64).cos();
        }
        h.abs()
    }

    /// Pushes input sample `x` with absolute index `idx`; returns the output
    /// `(value, output index)` when `idx` is odd and the filter is full. The output
    /// is centred on input index `idx − delay`, which is even; its index at the
    /// halved rate is half of that.
    #[inline]
    pub fn push(&mut self, x: f64, idx: i64) -> Option<(f64, i64)> {
        let n = self.len;
        self.buf[self.pos] = x;
        self.buf[self.pos + n] = x;
        self.pos += 1;
        if self.pos == n {
            self.pos = 0;
        }
        if self.filled < n {
            self.filled += 1;
        }
        if self.filled < n || idx & 1 == 0 {
            return None;
        }
        // The last n samples, oldest first.
        let w = &self.buf[self.pos..self.pos + n];
        let c = n / 2;
        let mut acc = 0.5 * w[c];
        for (k, h) in self.odd.iter().enumerate() {
            let o = 2 * k + 1;
            acc += h * (w[c - o] + w[c + o]);
        }
        Some((acc, (idx - c as i64).div_euclid(2)))
    }
}

/// The cascade of half-band decimators from U·K to K samples per revolution.
#[derive(Debug, Clone)]
pub struct DecimatorCascade {
    stages: Vec<HalfBand>,
    /// Largest delay, in dense samples, between a dense index and the moment the
    /// final output centred on it comes out.
    max_delay_dense: usize,
}

impl DecimatorCascade {
    /// `factor` = U (a power of two ≥ 2).
    pub fn new(factor: usize) -> Self {
        let nstages = factor.trailing_zeros() as usize;
        let mut stages = Vec::with_capacity(nstages);
        let mut max_delay = 0usize;
        for s in 0..nstages {
            // Input rate of stage s in units of K: factor / 2^s.
            let rate = (factor >> s) as f64;
            let hb = HalfBand::design(0.4 / rate, 100.0);
            max_delay += (hb.delay() + 2) << s;
            stages.push(hb);
        }
        Self {
            stages,
            max_delay_dense: max_delay,
        }
    }

    pub fn reset(&mut self) {
        for s in &mut self.stages {
            s.reset();
        }
    }

    pub fn stages(&self) -> &[HalfBand] {
        &self.stages
    }

    #[inline]
    pub fn push(&mut self, x: f64, idx: i64) -> Option<(f64, i64)> {
        let mut v = (x, idx);
        for s in &mut self.stages {
            v = s.push(v.0, v.1)?;
        }
        Some(v)
    }
}

/// The dense-grid oversampling factor U for sample rate `fs`, K samples per
/// revolution and lowest speed `min_speed_hz` (see the module docs).
pub fn dense_factor(fs: f64, k: usize, min_speed_hz: f64) -> usize {
    let need = fs / (2.0 * k as f64 * min_speed_hz) + 0.4;
    let mut u = 2usize;
    while (u as f64) < need && u < (1 << 20) {
        u *= 2;
    }
    u
}

/// Streaming angular resampler: (sample, direction-corrected angle) pairs in,
/// anti-aliased samples at K per revolution out.
#[derive(Debug, Clone)]
pub struct AngularResampler {
    factor: usize,
    dense_step: f64,
    x: [f64; 4],
    psi: [f64; 3],
    count: usize,
    next_j: i64,
    cascade: DecimatorCascade,
    times: Vec<(i64, f64)>,
    mask: usize,
}

impl AngularResampler {
    /// `k` samples per revolution out, dense factor `factor` (power of two ≥ 2).
    pub fn new(k: usize, factor: usize) -> Self {
        let cascade = DecimatorCascade::new(factor);
        let ring = (2 * cascade.max_delay_dense + 64).next_power_of_two();
        Self {
            factor,
            dense_step: TAU / (k * factor) as f64,
            x: [0.0; 4],
            psi: [0.0; 3],
            count: 0,
            next_j: 0,
            cascade,
            times: vec![(i64::MIN, f64::NAN); ring],
            mask: ring - 1,
        }
    }

    pub fn factor(&self) -> usize {
        self.factor
    }

    pub fn cascade(&self) -> &DecimatorCascade {
        &self.cascade
    }

    /// Forgets all history (the next sample starts afresh).
    pub fn reset(&mut self) {
        self.count = 0;
        self.cascade.reset();
    }

    /// Pushes consecutive samples: values `xs`, angles `psis` [rad] (non-decreasing
    /// apart from jitter), the first at sample index `n0` (time = `t0 + n·dt`).
    /// Calls `sink(value, m, time)` for every output sample at angle m·2π/K.
    /// The state lives in registers inside the loop; streaming equals batch because
    /// every sample goes through the same operations whatever the split.
    #[inline]
    pub fn push_slice<F: FnMut(f64, i64, f64)>(
        &mut self,
        xs: &[f64],
        psis: &[f64],
        n0: i64,
        t0: f64,
        dt: f64,
        sink: &mut F,
    ) {
        let [mut x0, mut x1, mut x2, mut x3] = self.x;
        let [mut p0, mut p1, mut p2] = self.psi;
        let step = self.dense_step;
        let mut phi = self.next_j as f64 * step;
        for (i, (&x, &psi)) in xs.iter().zip(psis).enumerate() {
            x0 = x1;
            x1 = x2;
            x2 = x3;
            x3 = x;
            p0 = p1;
            p1 = p2;
            p2 = psi;
            if self.count < 4 {
                self.count += 1;
                if self.count < 4 {
                    continue;
                }
                self.next_j = (p0 / step).ceil() as i64;
                phi = self.next_j as f64 * step;
            }
            // Interval between samples n−2 (p0, x1) and n−1 (p1, x2).
            if phi > p1 {
                continue;
            }
            let span = p1 - p0;
            let inv = if span > 0.0 { 1.0 / span } else { 0.0 };
            let base = (n0 + i as i64 - 2) as f64;
            while phi <= p1 {
                let u = ((phi - p0) * inv).clamp(0.0, 1.0);
                // 4-point Lagrange on nodes −1, 0, 1, 2.
                let um1 = u - 1.0;
                let um2 = u - 2.0;
                let up1 = u + 1.0;
                let y = -u * um1 * um2 * (1.0 / 6.0) * x0 + up1 * um1 * um2 * 0.5 * x1
                    - up1 * u * um2 * 0.5 * x2
                    + up1 * u * um1 * (1.0 / 6.0) * x3;
                let t = t0 + (base + u) * dt;
                let j = self.next_j;
                self.times[j as usize & self.mask] = (j, t);
                if let Some((v, m)) = self.cascade.push(y, j) {
                    let dj = m * self.factor as i64;
                    let (tj, tt) = self.times[dj as usize & self.mask];
                    sink(v, m, if tj == dj { tt } else { f64::NAN });
                }
                self.next_j += 1;
                phi = self.next_j as f64 * step;
            }
        }
        self.x = [x0, x1, x2, x3];
        self.psi = [p0, p1, p2];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_bands_meet_their_specification() {
        for u in [2usize, 4, 8, 16] {
            let c = DecimatorCascade::new(u);
            for (s, hb) in c.stages().iter().enumerate() {
                let rate = (u >> s) as f64;
                let pass = 0.4 / rate;
                for i in 0..=100 {
                    let f = pass * i as f64 / 100.0;
                    let db = 20.0 * hb.response(f).log10();
                    assert!(db.abs() < 0.001, "stage {s} of {u}: {db} dB at {f}");
                }
                for i in 0..=100 {
                    let f = (0.5 - pass) + (pass) * i as f64 / 100.0;
                    let db = 20.0 * hb.response(f).log10();
                    assert!(db < -85.0, "stage {s} of {u}: {db} dB at {f}");
                }
            }
        }
    }

    #[test]
    fn dense_factor_covers_the_time_band() {
        // 20 kHz, K = 512, 4 Hz: fs/(2·K·f) = 4.88 → U = 8.
        assert_eq!(dense_factor(20_000.0, 512, 4.0), 8);
        assert_eq!(dense_factor(1000.0, 512, 100.0), 2);
    }
}
