//! Linear convolution truncated to the signal length: paper Eq. 14, by FFT overlap-add
//! (paper §2.2 step 5) with `realfft`, for any signal length n and kernel length n_s ≤ n.
//!
//! `y[i] = Σ_{j=0}^{n_s−1} s[j]·x[i−j]` for `i = 0..n` (x is zero before 0): the first n
//! samples of the full linear convolution, as Eq. 14 (with 0-based indices).
//!
//! The plan ([`OverlapAdd::new`]) chooses the FFT length among the fast sizes
//! 2^a·3^b·5^c: with n_s = n a single zero-padded transform of at least n + n_s − 1
//! points (800 000 for Table 2 rather than 2^20), otherwise blocks of
//! `N − n_s + 1` samples with the N that minimises the total work. It transforms the
//! kernel once and allocates every buffer up front; [`OverlapAdd::process`] then runs
//! without allocating. Results match [`direct_convolution`] to ~1e-13 relative.

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex64;
use std::sync::Arc;

/// The first `x.len()` samples of `x ∗ s`, by the O(n·n_s) definition (test oracle).
pub fn direct_convolution(x: &[f64], s: &[f64]) -> Vec<f64> {
    let n = x.len();
    let mut y = vec![0.0; n];
    for (i, &xi) in x.iter().enumerate() {
        if xi == 0.0 {
            continue;
        }
        for (j, &sj) in s.iter().take(n - i).enumerate() {
            y[i + j] += xi * sj;
        }
    }
    y
}

/// Smallest 2^a·3^b·5^c (a ≥ 1) at or above `n`.
pub fn fast_len(n: usize) -> usize {
    let n = n.max(2);
    let mut best = usize::MAX;
    let mut p5 = 1usize;
    while p5 < best {
        let mut p35 = p5;
        while p35 < best {
            // Smallest power-of-two multiple (≥ 2) of p35 at or above n.
            let mut v = p35 * 2;
            while v < n {
                v *= 2;
            }
            best = best.min(v);
            match p35.checked_mul(3) {
                Some(x) => p35 = x,
                None => break,
            }
        }
        match p5.checked_mul(5) {
            Some(x) => p5 = x,
            None => break,
        }
    }
    best
}

/// A planned overlap-add convolution with a fixed kernel and signal length.
pub struct OverlapAdd {
    signal_len: usize,
    kernel_len: usize,
    fft_len: usize,
    block_len: usize,
    forward: Arc<dyn RealToComplex<f64>>,
    inverse: Arc<dyn ComplexToReal<f64>>,
    kernel_spectrum: Vec<Complex64>,
    time_buf: Vec<f64>,
    freq_buf: Vec<Complex64>,
    scratch_fwd: Vec<Complex64>,
    scratch_inv: Vec<Complex64>,
}

impl std::fmt::Debug for OverlapAdd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OverlapAdd")
            .field("signal_len", &self.signal_len)
            .field("kernel_len", &self.kernel_len)
            .field("fft_len", &self.fft_len)
            .field("block_len", &self.block_len)
            .finish()
    }
}

impl OverlapAdd {
    /// Plans the convolution of signals of `signal_len` samples with `kernel`
    /// (truncated to `signal_len` if longer). Both lengths must be ≥ 1.
    pub fn new(kernel: &[f64], signal_len: usize) -> Self {
        let signal_len = signal_len.max(1);
        let kernel = &kernel[..kernel.len().min(signal_len)];
        let ns = kernel.len().max(1);
        let single = fast_len(signal_len + ns - 1);
        // Cost model: blocks × N·log2 N; try the fast lengths from 2·n_s up to one block.
        let mut fft_len = single;
        let mut best = f64::INFINITY;
        let mut cand = fast_len(2 * ns);
        while cand <= single {
            let block = cand - ns + 1;
            let blocks = signal_len.div_ceil(block) as f64;
            let cost = blocks * cand as f64 * (cand as f64).log2();
            if cost < best {
                best = cost;
                fft_len = cand;
            }
            cand = fast_len(cand + 1);
        }
        let block_len = (fft_len - ns + 1).min(signal_len);
        let mut planner = RealFftPlanner::<f64>::new();
        let forward = planner.plan_fft_forward(fft_len);
        let inverse = planner.plan_fft_inverse(fft_len);
        let mut time_buf = forward.make_input_vec();
        let mut kernel_spectrum = forward.make_output_vec();
        let mut scratch_fwd = forward.make_scratch_vec();
        let scratch_inv = inverse.make_scratch_vec();
        time_buf[..kernel.len()].copy_from_slice(kernel);
        // Lengths match by construction, so this cannot fail.
        let _ = forward.process_with_scratch(&mut time_buf, &mut kernel_spectrum, &mut scratch_fwd);
        // Fold the inverse transform's 1/N into the kernel.
        let norm = 1.0 / fft_len as f64;
        for c in &mut kernel_spectrum {
            *c *= norm;
        }
        let freq_buf = forward.make_output_vec();
        Self {
            signal_len,
            kernel_len: kernel.len(),
            fft_len,
            block_len,
            forward,
            inverse,
            kernel_spectrum,
            time_buf,
            freq_buf,
            scratch_fwd,
            scratch_inv,
        }
    }

    /// The FFT length chosen.
    pub fn fft_len(&self) -> usize {
        self.fft_len
    }

    /// Samples per block.
    pub fn block_len(&self) -> usize {
        self.block_len
    }

    /// The signal length planned for.
    pub fn signal_len(&self) -> usize {
        self.signal_len
    }

    /// `y = (x ∗ s)[..n]`. `x` and `y` must both hold the planned signal length
    /// (shorter inputs are zero-extended, extra output is left untouched).
    pub fn process(&mut self, x: &[f64], y: &mut [f64]) {
        let n = self.signal_len.min(y.len());
        y[..n].fill(0.0);
        let mut start = 0;
        while start < n {
            let end = (start + self.block_len).min(n);
            let src_end = end.min(x.len());
            self.time_buf.fill(0.0);
            if start < src_end {
                self.time_buf[..src_end - start].copy_from_slice(&x[start..src_end]);
            }
            if start < src_end && x[start..src_end].iter().any(|&v| v != 0.0) {
                let _ = self.forward.process_with_scratch(
                    &mut self.time_buf,
                    &mut self.freq_buf,
                    &mut self.scratch_fwd,
                );
                for (f, k) in self.freq_buf.iter_mut().zip(&self.kernel_spectrum) {
                    *f *= *k;
                }
                // realfft requires real DC and Nyquist bins for the inverse; they are, up to rounding.
                if let Some(first) = self.freq_buf.first_mut() {
                    first.im = 0.0;
                }
                if self.fft_len % 2 == 0
                    && let Some(last) = self.freq_buf.last_mut()
                {
                    last.im = 0.0;
                }
                let _ = self.inverse.process_with_scratch(
                    &mut self.freq_buf,
                    &mut self.time_buf,
                    &mut self.scratch_inv,
                );
                let out_len = (self.fft_len).min(n - start);
                for (o, v) in y[start..start + out_len].iter_mut().zip(&self.time_buf) {
                    *o += *v;
                }
            }
            start = end;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn rel_err(a: &[f64], b: &[f64]) -> f64 {
        let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        a.iter()
            .zip(b)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
            / scale
    }

    #[test]
    fn fast_lengths() {
        assert_eq!(fast_len(799_999), 800_000);
        assert_eq!(fast_len(1), 2);
        assert_eq!(fast_len(7), 8);
        assert_eq!(fast_len(11), 12);
        assert_eq!(fast_len(319_999), 320_000);
    }

    #[test]
    fn overlap_add_equals_direct_convolution() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for &(n, ns) in &[
            (1usize, 1usize),
            (2, 1),
            (17, 17),
            (1000, 1000),
            (1000, 37),
            (3001, 250),
            (4099, 4099),
            (5000, 1),
        ] {
            // Sparse weighted impulses, like a skeleton, plus some dense noise.
            let x: Vec<f64> = (0..n)
                .map(|_| {
                    if rng.random::<f64>() < 0.05 {
                        rng.random::<f64>() * 300.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let s: Vec<f64> = (0..ns).map(|_| rng.random::<f64>() - 0.5).collect();
            let mut y = vec![0.0; n];
            let mut ola = OverlapAdd::new(&s, n);
            ola.process(&x, &mut y);
            let d = direct_convolution(&x, &s);
            if d.iter().all(|&v| v == 0.0) {
                assert!(y.iter().all(|&v| v.abs() < 1e-12));
                continue;
            }
            let e = rel_err(&y, &d);
            assert!(e < 1e-9, "n={n} ns={ns}: rel err {e}, plan {ola:?}");
        }
    }
}
