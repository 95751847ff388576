//! The SDOF acceleration kernel: paper Eq. 11, 15 and 16, with Eq. 16's sign corrected
//! (model-spec §3, §8.6–8.7).
//!
//! The impulse response of a single-degree-of-freedom oscillator of mass m, damping
//! ratio ζ and stiffness k (Eq. 11) is `h(t) = e^{−ζω_n t} sin(ω_d t) / (m ω_d)`, with
//! `m = k/ω_n²` and `ω_d = ω_n √(1 − ζ²)`. Its classical second derivative for t > 0 is
//! Eq. 15:
//!
//! ```text
//! s(t) = A e^{−ζ ω_n t} [B sin(ω_d t) + C cos(ω_d t)],
//! A = ω_n³/k,  B = (2ζ² − 1)/√(1 − ζ²),  C = −2ζ
//! ```
//!
//! **Departure from the paper.** Eq. 16 prints C = +2ζ; differentiating Eq. 11 twice
//! gives C = −2ζ, and so does the physics (s(0⁺) = −c/m² = −2ζω_n³/k). The printed sign
//! is available as [`KernelSign::Paper`]. It changes spectra by about 1e-4, so the tests
//! check s(0) itself: −3.4033e-8 for Table 2.
//!
//! Conventions and caveats:
//! * Sample j (0-based) of the discrete kernel is `s(j/f_s)`, so the paper's s(1) = s(0).
//! * Eq. 15 is the classical part of h'' only; the distributional derivative also has a
//!   `(1/m)·δ(t)` term, which the paper leaves out. Eq. 15 is therefore a low-pass with a
//!   resonance (DC gain −1/m), not true accelerance. The δ term is an option of the
//!   simulator ([`Sdof::delta_gain`]), off by default as in the paper.
//! * Eq. 14 has no Δt factor: amplitudes are in model units, and k is only a scale.
//! * For the exact recursion, `s(t) = Re[G e^{p t}]` with the pole
//!   `p = −ζω_n + iω_d` and the residue `G = A(C − iB)`.

use rustfft::num_complex::Complex64;
use std::f64::consts::TAU;

/// Which sign of Eq. 16's C to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum KernelSign {
    /// C = −2ζ, the second derivative of Eq. 11 (default).
    #[default]
    Corrected,
    /// C = +2ζ, as Eq. 16 is printed.
    Paper,
}

/// A single-degree-of-freedom oscillator: natural frequency, damping ratio, stiffness.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sdof {
    /// Undamped natural frequency f_n [Hz], > 0.
    pub natural_hz: f64,
    /// Damping ratio ζ, in (0, 1).
    pub damping_ratio: f64,
    /// Stiffness k [N/m], > 0 (only a scale of the model's amplitudes).
    pub stiffness_n_per_m: f64,
    /// Sign of Eq. 16's C.
    pub sign: KernelSign,
}

impl Sdof {
    /// Table 2 of the paper: f_n = 140 Hz, ζ = 5e-4, k = 2e13 N/m.
    pub fn table2() -> Self {
        Self {
            natural_hz: 140.0,
            damping_ratio: 5e-4,
            stiffness_n_per_m: 2e13,
            sign: KernelSign::Corrected,
        }
    }

    /// ω_n [rad/s].
    pub fn omega_n(&self) -> f64 {
        TAU * self.natural_hz
    }

    /// Damped angular frequency ω_d = ω_n √(1 − ζ²) [rad/s].
    pub fn omega_d(&self) -> f64 {
        self.omega_n() * (1.0 - self.damping_ratio * self.damping_ratio).sqrt()
    }

    /// Modal mass m = k/ω_n² [kg].
    pub fn mass_kg(&self) -> f64 {
        self.stiffness_n_per_m / (self.omega_n() * self.omega_n())
    }

    /// Eq. 16's (A, B, C), with C's sign as chosen.
    pub fn coefficients(&self) -> (f64, f64, f64) {
        let z = self.damping_ratio;
        let wn = self.omega_n();
        let a = wn * wn * wn / self.stiffness_n_per_m;
        let b = (2.0 * z * z - 1.0) / (1.0 - z * z).sqrt();
        let c = match self.sign {
            KernelSign::Corrected => -2.0 * z,
            KernelSign::Paper => 2.0 * z,
        };
        (a, b, c)
    }

    /// Eq. 15 at time `t_s` ≥ 0 [s] (model units per N of impulse weight).
    pub fn s(&self, t_s: f64) -> f64 {
        let (a, b, c) = self.coefficients();
        let wd = self.omega_d();
        a * (-self.damping_ratio * self.omega_n() * t_s).exp()
            * (b * (wd * t_s).sin() + c * (wd * t_s).cos())
    }

    /// The first `len` kernel samples `s(j/f_s)`, j = 0, 1, …, computed by the same
    /// complex recursion the simulator uses (so both paths share one kernel).
    pub fn samples(&self, fs_hz: f64, len: usize) -> Vec<f64> {
        let rho = self.pole_step(fs_hz);
        let mut g = self.residue();
        let mut out = Vec::with_capacity(len);
        for j in 0..len {
            // Re-anchor every 4096 samples to keep the product's rounding from drifting.
            if j % 4096 == 0 {
                g = self.residue() * (self.pole() * (j as f64 / fs_hz)).exp();
            }
            out.push(g.re);
            g *= rho;
        }
        out
    }

    /// The pole p = −ζω_n + iω_d [1/s].
    pub fn pole(&self) -> Complex64 {
        Complex64::new(-self.damping_ratio * self.omega_n(), self.omega_d())
    }

    /// The residue G = A(C − iB), so that s(t) = Re[G e^{pt}].
    pub fn residue(&self) -> Complex64 {
        let (a, b, c) = self.coefficients();
        Complex64::new(a * c, -a * b)
    }

    /// ρ = e^{pΔt}, the one-sample step of the recursion at `fs_hz`.
    pub fn pole_step(&self, fs_hz: f64) -> Complex64 {
        (self.pole() / fs_hz).exp()
    }

    /// Gain of the optional δ term of h'' for a weight landing on one sample:
    /// the impulse (1/m)·δ(t) spread over one sample interval, `1/(m Δt) = f_s ω_n²/k`.
    pub fn delta_gain(&self, fs_hz: f64) -> f64 {
        fs_hz / self.mass_kg()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eq. 11: the SDOF displacement impulse response.
    fn h(sd: &Sdof, t: f64) -> f64 {
        let wd = sd.omega_d();
        (-sd.damping_ratio * sd.omega_n() * t).exp() * (wd * t).sin() / (sd.mass_kg() * wd)
    }

    #[test]
    fn s0_matches_reference_numbers() {
        let s0 = Sdof::table2().s(0.0);
        assert!((s0 / -3.4033e-8 - 1.0).abs() < 1e-4, "{s0}");
        let t3 = Sdof {
            natural_hz: 1000.0,
            ..Sdof::table2()
        };
        assert!((t3.s(0.0) / -1.2402e-5 - 1.0).abs() < 1e-4, "{}", t3.s(0.0));
        // s(0⁺) = −c/m² = −2ζω_n³/k.
        let sd = Sdof::table2();
        let c_damp = 2.0 * sd.damping_ratio * sd.omega_n() * sd.mass_kg();
        assert!((s0 + c_damp / sd.mass_kg().powi(2)).abs() < 1e-20);
    }

    #[test]
    fn eq15_is_the_second_derivative_of_eq11() {
        // A stiffer damping makes the C term visible above the differencing error.
        for sd in [
            Sdof::table2(),
            Sdof {
                damping_ratio: 0.05,
                ..Sdof::table2()
            },
        ] {
            let dt = 1e-6;
            let scale = sd.s(0.0).abs().max(sd.coefficients().0 * 0.01);
            for &t in &[1e-4, 7.3e-4, 2.1e-3, 1.0e-2, 0.1234] {
                let num = (h(&sd, t + dt) - 2.0 * h(&sd, t) + h(&sd, t - dt)) / (dt * dt);
                let ana = sd.s(t);
                let amp = sd.coefficients().0;
                assert!(
                    (num - ana).abs() < 1e-6 * amp,
                    "ζ={} t={t}: numeric {num} vs Eq. 15 {ana} (scale {scale})",
                    sd.damping_ratio
                );
            }
        }
    }

    #[test]
    fn paper_sign_fails_the_derivative_check() {
        // The printed C = +2ζ is off by 2·A·2ζ·cos at t → 0, far above the differencing error.
        let sd = Sdof {
            damping_ratio: 0.05,
            sign: KernelSign::Paper,
            ..Sdof::table2()
        };
        let t = 1e-4;
        let dt = 1e-6;
        let num = (h(&sd, t + dt) - 2.0 * h(&sd, t) + h(&sd, t - dt)) / (dt * dt);
        assert!((num - sd.s(t)).abs() > 1e-3 * sd.coefficients().0);
        assert!(sd.s(0.0) > 0.0);
    }

    #[test]
    fn recursion_form_equals_eq15() {
        let sd = Sdof::table2();
        let fs = 2e4;
        let v = sd.samples(fs, 20_000);
        for (j, &x) in v.iter().enumerate().step_by(997) {
            let t = j as f64 / fs;
            assert!((x - sd.s(t)).abs() < 1e-12 * sd.coefficients().0, "{j}");
        }
    }
}
