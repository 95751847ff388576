//! The largest peaks of a spectrum: strict local maxima, largest first.

use serde::Serialize;

/// One peak of an order spectrum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Peak {
    /// Order (or frequency in Hz for a frequency spectrum) of the peak's bin.
    pub position: f64,
    /// RMS amplitude at the bin.
    pub amplitude_rms: f64,
}

/// The `count` largest local maxima of `amplitude` (bin b at `b·resolution`),
/// ignoring bins below `min_position` (e.g. DC), largest first. A maximum is a bin
/// greater than its left neighbour and not smaller than its right one.
pub fn largest_peaks(
    amplitude: &[f64],
    resolution: f64,
    min_position: f64,
    count: usize,
) -> Vec<Peak> {
    let mut peaks: Vec<Peak> = Vec::new();
    let n = amplitude.len();
    for b in 0..n {
        let a = amplitude[b];
        if !a.is_finite() || (b as f64) * resolution < min_position {
            continue;
        }
        let left = if b > 0 {
            amplitude[b - 1]
        } else {
            f64::NEG_INFINITY
        };
        let right = if b + 1 < n {
            amplitude[b + 1]
        } else {
            f64::NEG_INFINITY
        };
        if a > left && a >= right && a > 0.0 {
            peaks.push(Peak {
                position: b as f64 * resolution,
                amplitude_rms: a,
            });
        }
    }
    peaks.sort_by(|p, q| q.amplitude_rms.total_cmp(&p.amplitude_rms));
    peaks.truncate(count);
    peaks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_maxima_largest_first() {
        let a = [5.0, 1.0, 3.0, 2.0, 2.0, 4.0, 4.0, 0.5];
        let p = largest_peaks(&a, 0.5, 0.1, 10);
        let pos: Vec<f64> = p.iter().map(|p| p.position).collect();
        assert_eq!(pos, [2.5, 1.0]);
        assert_eq!(largest_peaks(&a, 1.0, 0.0, 1)[0].position, 0.0);
    }
}
