//! Spectral windows for order spectra (periodic, "DFT-even" forms).
//!
//! Periodic windows make a tone that completes a whole number of cycles in the
//! block fall exactly on a bin, with the Hann window's first zeros exactly ±2 bins
//! away. Amplitudes are corrected by the coherent gain Σw (so a tone reads its RMS
//! value at its bin); band RMS values are corrected by the equivalent noise
//! bandwidth (ENBW, in bins), so a band that holds the main lobe reads the tone's
//! RMS value whatever the scalloping.

use std::f64::consts::TAU;
use std::fmt;
use std::str::FromStr;

/// The window applied to each block before its FFT.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WindowKind {
    /// Hann (default): main lobe ±2 bins, ENBW 1.5 bins, scalloping −1.42 dB.
    #[default]
    Hann,
    /// Five-term flat-top (the coefficients of MATLAB's `flattopwin`): main lobe
    /// ±5 bins, ENBW ≈ 3.77 bins, scalloping < 0.01 dB.
    FlatTop,
    /// Rectangular (no window): main lobe ±1 bin, ENBW 1 bin.
    Rectangular,
}

impl WindowKind {
    /// The name used on the command line and in files.
    pub fn as_str(self) -> &'static str {
        match self {
            WindowKind::Hann => "hann",
            WindowKind::FlatTop => "flattop",
            WindowKind::Rectangular => "rectangular",
        }
    }

    /// Half-width of the main lobe in bins (distance to the first zero).
    pub fn main_lobe_half_width_bins(self) -> f64 {
        match self {
            WindowKind::Hann => 2.0,
            WindowKind::FlatTop => 5.0,
            WindowKind::Rectangular => 1.0,
        }
    }

    /// The `n` coefficients of the periodic window.
    pub fn coefficients(self, n: usize) -> Vec<f64> {
        let nf = n as f64;
        (0..n)
            .map(|i| {
                let x = TAU * i as f64 / nf;
                match self {
                    WindowKind::Hann => 0.5 - 0.5 * x.cos(),
                    WindowKind::FlatTop => {
                        0.215_578_95 - 0.416_631_58 * x.cos() + 0.277_263_158 * (2.0 * x).cos()
                            - 0.083_578_947 * (3.0 * x).cos()
                            + 0.006_947_368 * (4.0 * x).cos()
                    }
                    WindowKind::Rectangular => 1.0,
                }
            })
            .collect()
    }
}

impl fmt::Display for WindowKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for WindowKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "hann" => Ok(WindowKind::Hann),
            "flattop" | "flat-top" => Ok(WindowKind::FlatTop),
            "rectangular" | "rect" => Ok(WindowKind::Rectangular),
            other => Err(format!(
                "unknown window `{other}` (allowed: hann, flattop, rectangular)"
            )),
        }
    }
}

/// A window of fixed length with its gains.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    pub kind: WindowKind,
    pub coeffs: Vec<f64>,
    /// Coherent gain Σw.
    pub sum: f64,
    /// Σw².
    pub sum_sq: f64,
}

impl Window {
    pub fn new(kind: WindowKind, n: usize) -> Self {
        let coeffs = kind.coefficients(n);
        let sum = coeffs.iter().sum();
        let sum_sq = coeffs.iter().map(|w| w * w).sum();
        Self {
            kind,
            coeffs,
            sum,
            sum_sq,
        }
    }

    /// Equivalent noise bandwidth in bins, n·Σw²/(Σw)².
    pub fn enbw_bins(&self) -> f64 {
        self.coeffs.len() as f64 * self.sum_sq / (self.sum * self.sum)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enbw_of_known_windows() {
        assert!((Window::new(WindowKind::Hann, 1024).enbw_bins() - 1.5).abs() < 1e-12);
        assert!((Window::new(WindowKind::Rectangular, 100).enbw_bins() - 1.0).abs() < 1e-12);
        let ft = Window::new(WindowKind::FlatTop, 4096).enbw_bins();
        assert!((ft - 3.77).abs() < 0.01, "{ft}");
    }

    #[test]
    fn names_round_trip() {
        for k in [
            WindowKind::Hann,
            WindowKind::FlatTop,
            WindowKind::Rectangular,
        ] {
            assert_eq!(k.as_str().parse::<WindowKind>().unwrap(), k);
        }
        assert!(
            "kaiser"
                .parse::<WindowKind>()
                .unwrap_err()
                .contains("allowed")
        );
    }
}
