//! Default analysis parameters derived from the drive (docs/reference.md §7).
//!
//! * **Revolutions per block R.** Two characteristic orders o₁ ≠ o₂ are resolved
//!   when their main lobes stay out of each other's indicator band: the lines are
//!   `|o₁ − o₂|·R` bins apart, so `R ≥ (L + b)/min|o₁ − o₂|`, with L the window's
//!   main-lobe half-width (Hann: 2 bins) and b the indicator half-band in bins.
//!   For the FCA 25 (disc-lobe and output-roller orders 30/29 = 1.0345, 0.0345 from
//!   the rotation line), Hann and b = 1: R = 3·29 = 87 revolutions (resolution
//!   0.0115; both fault orders then sit exactly on bin 90). Orders that coincide
//!   (within 1e-9) are one line and do not count.
//! * **Samples per revolution K.** The smallest power of two whose anti-aliased
//!   band 0.4·K holds the highest characteristic order plus 10 % (for sidebands):
//!   180 × 1.1 / 0.4 = 495 → K = 512 for the FCA 25 (band up to order 204.8).

use crate::drive::orders::CharacteristicOrder;

/// Default R for the given orders, window main-lobe half-width and band half-width.
pub fn default_revs_per_block(
    orders: &[CharacteristicOrder],
    main_lobe_bins: f64,
    band_bins: usize,
) -> usize {
    let mut sep = f64::INFINITY;
    for (i, a) in orders.iter().enumerate() {
        for b in &orders[i + 1..] {
            let d = (a.order - b.order).abs();
            if d > 1e-9 {
                sep = sep.min(d);
            }
        }
    }
    if !sep.is_finite() {
        return 16;
    }
    let r = ((main_lobe_bins + band_bins as f64) / sep - 1e-6).ceil();
    r.clamp(4.0, 100_000.0) as usize
}

/// Default K: the smallest power of two ≥ 16 with 0.4·K ≥ 1.1 × the highest order.
pub fn default_samples_per_rev(orders: &[CharacteristicOrder]) -> usize {
    let top = orders.iter().map(|o| o.order).fold(0.0f64, f64::max);
    let need = (top * 1.1 / 0.4).ceil().max(16.0);
    let mut k = 16usize;
    while (k as f64) < need && k < 65_536 {
        k *= 2;
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::DriveGeometry;
    use crate::drive::orders::OrderOptions;

    #[test]
    fn fca25_defaults() {
        let o = DriveGeometry::fca25g29().characteristic_orders(&OrderOptions::default());
        assert_eq!(default_revs_per_block(&o, 2.0, 1), 87);
        assert_eq!(default_revs_per_block(&o, 2.0, 0), 58);
        assert_eq!(default_samples_per_rev(&o), 512);
    }
}
