//! Operating points and their bins (docs/reference.md §7).
//!
//! An [`OperatingPoint`] is the input-shaft speed [Hz = rev/s, signed: negative is
//! reversal] and the input torque [N·m, signed] of one analysis block. Thresholds
//! depend on both (the model's mesh amplitude grows with speed and load), so
//! calibrations are cached per *bin* of speed band × torque band.
//!
//! ## Bin edges
//!
//! Bins are *centred* on whole multiples of the band, so that a drive run at a
//! round speed (4.0 Hz) is calibrated at that speed and not at a bin edge:
//!
//! * speed: the direction (forward for `speed ≥ 0`, reverse for `speed < 0`) and the
//!   magnitude index `m = ⌊|speed| / speed_band + ½⌋`; bin `m` holds
//!   `|speed| ∈ [(m − ½)·band, (m + ½)·band)` (lower edge in, upper edge out) and its
//!   centre is `±m·band`. Reversal has its own bins, and no bin holds both
//!   directions: bin 0 forward is `[0, ½·band)`, bin 0 reverse `(−½·band, 0)`.
//! * torque: `n = ⌊torque / torque_band + ½⌋`, holding `[(n − ½)·band, (n + ½)·band)`,
//!   centre `n·band` (a braking, negative torque simply gets negative `n`).
//!
//! ## Hysteresis
//!
//! [`BinTracker`] keeps the current bin while the point stays within the bin widened
//! by `hysteresis × band` on each side (on the signed speed axis, so that also holds
//! across zero), and only then moves to the bin the point falls in. A point
//! jittering on an edge therefore does not flip bins every block.

use serde::{Deserialize, Serialize};
use std::fmt;

use super::error::SettingsError;

/// Speed and torque of one analysis block.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OperatingPoint {
    /// Input-shaft speed [Hz = rev/s]; negative for reversal.
    pub speed_hz: f64,
    /// Input torque [N·m].
    pub torque_nm: f64,
}

impl OperatingPoint {
    pub fn new(speed_hz: f64, torque_nm: f64) -> Self {
        Self {
            speed_hz,
            torque_nm,
        }
    }

    /// Both coordinates finite.
    pub fn is_finite(&self) -> bool {
        self.speed_hz.is_finite() && self.torque_nm.is_finite()
    }
}

/// The key of an operating-point bin (see the module docs for the edges).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct BinKey {
    /// True for reversal (negative speed).
    pub reverse: bool,
    /// Speed magnitude index: centre `|speed| = speed_index × speed_band_hz`.
    pub speed_index: u32,
    /// Torque index: centre `torque = torque_index × torque_band_nm`.
    pub torque_index: i32,
    /// The swing class [%] of the blocks the bin serves ([`super::motion::SwingSpec`]):
    /// 0 for steady blocks (and always for calibration files, which bin by speed and
    /// torque alone). Left out of files when 0, so keys written before still read.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub swing_percent: u32,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}

/// How operating points are binned: band widths and the hysteresis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinSpec {
    /// Width of a speed bin [Hz], > 0.
    pub speed_band_hz: f64,
    /// Width of a torque bin [N·m], > 0.
    pub torque_band_nm: f64,
    /// Fraction of a band by which the current bin is widened on each side before
    /// the tracker moves on, in `[0, 0.5)`.
    #[serde(default = "default_hysteresis")]
    pub hysteresis: f64,
}

fn default_hysteresis() -> f64 {
    0.1
}

impl Default for BinSpec {
    /// 0.5 Hz × 10 N·m bins, 10 % hysteresis.
    fn default() -> Self {
        Self {
            speed_band_hz: 0.5,
            torque_band_nm: 10.0,
            hysteresis: default_hysteresis(),
        }
    }
}

/// Largest speed or torque index a bin may have (keeps the indices in range).
const MAX_INDEX: f64 = 1.0e9;

impl BinSpec {
    /// Checks the bands (finite, > 0) and the hysteresis (`0 ≤ h < 0.5`).
    /// Keys in errors: `bins.speed_band_hz`, `bins.torque_band_nm`, `bins.hysteresis`.
    pub fn new(
        speed_band_hz: f64,
        torque_band_nm: f64,
        hysteresis: f64,
    ) -> Result<Self, SettingsError> {
        let s = Self {
            speed_band_hz,
            torque_band_nm,
            hysteresis,
        };
        s.validate()?;
        Ok(s)
    }

    /// Checks a spec that came from serde.
    pub fn validate(&self) -> Result<(), SettingsError> {
        if !(self.speed_band_hz.is_finite() && self.speed_band_hz > 0.0) {
            return Err(SettingsError::new(
                "bins.speed_band_hz",
                self.speed_band_hz,
                "a finite width > 0 Hz",
            ));
        }
        if !(self.torque_band_nm.is_finite() && self.torque_band_nm > 0.0) {
            return Err(SettingsError::new(
                "bins.torque_band_nm",
                self.torque_band_nm,
                "a finite width > 0 N·m",
            ));
        }
        if !(self.hysteresis >= 0.0 && self.hysteresis < 0.5) {
            return Err(SettingsError::new(
                "bins.hysteresis",
                self.hysteresis,
                "a fraction of a band in [0, 0.5)",
            ));
        }
        Ok(())
    }

    /// The bin a point falls in; `None` for a non-finite point or one beyond ±1e9 bands.
    pub fn bin_of(&self, p: &OperatingPoint) -> Option<BinKey> {
        if !p.is_finite() {
            return None;
        }
        let m = (p.speed_hz.abs() / self.speed_band_hz + 0.5).floor();
        let n = (p.torque_nm / self.torque_band_nm + 0.5).floor();
        if m > MAX_INDEX || n.abs() > MAX_INDEX {
            return None;
        }
        Some(BinKey {
            reverse: p.speed_hz < 0.0,
            speed_index: m as u32,
            torque_index: n as i32,
            swing_percent: 0,
        })
    }

    /// The centre of a bin: where the calibration simulates the drive.
    pub fn centre(&self, key: &BinKey) -> OperatingPoint {
        let s = f64::from(key.speed_index) * self.speed_band_hz;
        OperatingPoint {
            speed_hz: if key.reverse { -s } else { s },
            torque_nm: f64::from(key.torque_index) * self.torque_band_nm,
        }
    }

    /// The signed speed interval `[lo, hi)` of a bin (for reverse bins the open end is
    /// the one nearer zero; the difference does not matter for the margins used here).
    fn speed_interval(&self, key: &BinKey) -> (f64, f64) {
        let m = f64::from(key.speed_index);
        let lo = ((m - 0.5) * self.speed_band_hz).max(0.0);
        let hi = (m + 0.5) * self.speed_band_hz;
        if key.reverse { (-hi, -lo) } else { (lo, hi) }
    }

    /// True while `p` stays within `key`'s bin widened by the hysteresis.
    pub fn holds(&self, key: &BinKey, p: &OperatingPoint) -> bool {
        if !p.is_finite() {
            return false;
        }
        let (lo, hi) = self.speed_interval(key);
        let ms = self.hysteresis * self.speed_band_hz;
        let n = f64::from(key.torque_index);
        let t_lo = (n - 0.5) * self.torque_band_nm;
        let t_hi = (n + 0.5) * self.torque_band_nm;
        let mt = self.hysteresis * self.torque_band_nm;
        p.speed_hz >= lo - ms
            && p.speed_hz <= hi + ms
            && p.torque_nm >= t_lo - mt
            && p.torque_nm <= t_hi + mt
    }

    /// A short label of a bin's centre, e.g. `s4.0-t9.0` (reverse: `s-4.0-t9.0`), with the
    /// swing class of a varying bin: `s4.0-t9.0-w20`.
    pub fn label(&self, key: &BinKey) -> String {
        let c = self.centre(key);
        let s = if key.reverse && key.speed_index == 0 {
            "-0.0".to_owned()
        } else {
            short(c.speed_hz)
        };
        let w = if key.swing_percent > 0 {
            format!("-w{}", key.swing_percent)
        } else {
            String::new()
        };
        format!("s{s}-t{}{w}", short(c.torque_nm))
    }
}

/// A number rounded to 6 decimals with trailing zeros trimmed, keeping one decimal: `4.0`, `0.3`, `-12.25`.
fn short(x: f64) -> String {
    let mut s = format!("{x:.6}");
    while s.ends_with('0') && !s.ends_with(".0") {
        s.pop();
    }
    if s == "-0.0" { "0.0".to_owned() } else { s }
}

impl fmt::Display for BinKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let dir = if self.reverse { "rev" } else { "fwd" };
        write!(f, "{dir}/s{}/t{}", self.speed_index, self.torque_index)?;
        if self.swing_percent > 0 {
            write!(f, "/w{}", self.swing_percent)?;
        }
        Ok(())
    }
}

/// What [`BinTracker::update`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BinUpdate {
    /// The bin the machine is in now.
    pub key: BinKey,
    /// True when this is a different bin than before (or the first one).
    pub changed: bool,
}

/// Follows a machine's operating point from block to block, with hysteresis.
#[derive(Debug, Clone)]
pub struct BinTracker {
    spec: BinSpec,
    current: Option<BinKey>,
}

impl BinTracker {
    pub fn new(spec: BinSpec) -> Self {
        Self {
            spec,
            current: None,
        }
    }

    /// The binning in use.
    pub fn spec(&self) -> &BinSpec {
        &self.spec
    }

    /// The current bin, if any point was seen.
    pub fn current(&self) -> Option<BinKey> {
        self.current
    }

    /// Forgets the current bin (after a stream reset, say).
    pub fn reset(&mut self) {
        self.current = None;
    }

    /// Moves to the point's bin unless the current bin still holds it (with the
    /// hysteresis). `None` for a non-finite point; the current bin is kept then.
    /// The swing class is 0 (steady).
    pub fn update(&mut self, p: &OperatingPoint) -> Option<BinUpdate> {
        self.update_with_swing(p, 0.0)
    }

    /// [`Self::update`] for a block whose relative speed spread is `spread`
    /// ([`super::motion::BlockMotion::spread`]): the speed and torque move with their
    /// hysteresis, the swing class with its own ([`super::motion::SwingSpec`]). A spread
    /// that is not finite keeps the current class (0 for the first block).
    pub fn update_with_swing(&mut self, p: &OperatingPoint, spread: f64) -> Option<BinUpdate> {
        use super::motion::SwingSpec;
        let swing = match self.current {
            Some(cur) if !spread.is_finite() || SwingSpec::holds(cur.swing_percent, spread) => {
                cur.swing_percent
            }
            _ => SwingSpec::class_of(spread).unwrap_or(0),
        };
        let mut key = match self.current {
            Some(cur) if self.spec.holds(&cur, p) => cur,
            _ => self.spec.bin_of(p)?,
        };
        key.swing_percent = swing;
        let changed = self.current != Some(key);
        self.current = Some(key);
        Some(BinUpdate { key, changed })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn op(s: f64, t: f64) -> OperatingPoint {
        OperatingPoint::new(s, t)
    }

    fn spec() -> BinSpec {
        BinSpec::new(0.5, 10.0, 0.1).unwrap()
    }

    #[test]
    fn bins_are_centred_on_multiples_of_the_band() {
        let s = spec();
        let k = s.bin_of(&op(4.0, 9.0)).unwrap();
        assert_eq!(
            k,
            BinKey {
                reverse: false,
                speed_index: 8,
                torque_index: 1,
                swing_percent: 0
            }
        );
        assert_eq!(s.centre(&k), op(4.0, 10.0));
        assert_eq!(s.label(&k), "s4.0-t10.0");
        // Lower edge in, upper edge out.
        assert_eq!(s.bin_of(&op(3.75, 0.0)).unwrap().speed_index, 8);
        assert_eq!(s.bin_of(&op(3.7499, 0.0)).unwrap().speed_index, 7);
        assert_eq!(s.bin_of(&op(4.25, 0.0)).unwrap().speed_index, 9);
        assert_eq!(s.bin_of(&op(0.0, -5.0)).unwrap().torque_index, 0);
        assert_eq!(s.bin_of(&op(0.0, -5.0001)).unwrap().torque_index, -1);
        assert_eq!(s.bin_of(&op(0.0, 4.9999)).unwrap().torque_index, 0);
        assert!(s.bin_of(&op(f64::NAN, 0.0)).is_none());
        assert!(s.bin_of(&op(1.0, f64::INFINITY)).is_none());
        assert!(s.bin_of(&op(1e300, 0.0)).is_none());
        let odd = BinSpec::new(0.1, 2.5, 0.0).unwrap();
        assert_eq!(odd.label(&odd.bin_of(&op(0.3, 7.4)).unwrap()), "s0.3-t7.5");
    }

    #[test]
    fn reversal_has_its_own_bins() {
        let s = spec();
        let f = s.bin_of(&op(4.0, 9.0)).unwrap();
        let r = s.bin_of(&op(-4.0, 9.0)).unwrap();
        assert_ne!(f, r);
        assert!(r.reverse);
        assert_eq!(r.speed_index, 8);
        assert_eq!(s.centre(&r).speed_hz, -4.0);
        assert_eq!(s.label(&r), "s-4.0-t10.0");
        let f0 = s.bin_of(&op(0.0, 0.0)).unwrap();
        let r0 = s.bin_of(&op(-0.01, 0.0)).unwrap();
        assert_ne!(f0, r0);
        assert_ne!(s.label(&f0), s.label(&r0));
    }

    #[test]
    fn spec_validation() {
        assert_eq!(
            BinSpec::new(0.0, 10.0, 0.1).unwrap_err().key,
            "bins.speed_band_hz"
        );
        assert_eq!(
            BinSpec::new(1.0, f64::NAN, 0.1).unwrap_err().key,
            "bins.torque_band_nm"
        );
        assert_eq!(
            BinSpec::new(1.0, 1.0, 0.5).unwrap_err().key,
            "bins.hysteresis"
        );
        assert_eq!(
            BinSpec::new(1.0, 1.0, -0.1).unwrap_err().key,
            "bins.hysteresis"
        );
        let e = BinSpec::new(1.0, 1.0, 0.7)
            .unwrap_err()
            .with_prefix("monitor");
        assert_eq!(e.key, "monitor.bins.hysteresis");
        assert!(e.to_string().contains("[0, 0.5)"));
    }

    #[test]
    fn jitter_on_an_edge_does_not_flip_bins() {
        // 4.25 Hz is the edge between bins 8 and 9; jitter of ±0.04 Hz stays
        // within the 0.05 Hz hysteresis margin.
        let mut t = BinTracker::new(spec());
        let first = t.update(&op(4.26, 0.0)).unwrap();
        assert!(first.changed);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut changes = 0;
        for _ in 0..10_000 {
            let s = 4.25 + rng.random_range(-0.04..0.04);
            let tq = 5.0 + rng.random_range(-0.9..0.9);
            if t.update(&op(s, tq)).unwrap().changed {
                changes += 1;
            }
        }
        assert_eq!(changes, 0);
        assert_eq!(t.current(), Some(first.key));

        // Without hysteresis the same jitter flips all the time.
        let mut t0 = BinTracker::new(BinSpec::new(0.5, 10.0, 0.0).unwrap());
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut flips = 0;
        for _ in 0..1000 {
            let s = 4.25 + rng.random_range(-0.04..0.04);
            if t0.update(&op(s, 0.0)).unwrap().changed {
                flips += 1;
            }
        }
        assert!(flips > 100, "{flips}");
    }

    #[test]
    fn leaving_the_margin_moves_to_the_point_bin() {
        let mut t = BinTracker::new(spec());
        let a = t.update(&op(4.0, 0.0)).unwrap().key;
        // Inside the margin of bin 8 (upper edge 4.25 + 0.05).
        assert!(!t.update(&op(4.30, 0.0)).unwrap().changed);
        // Beyond it: bin 9.
        let u = t.update(&op(4.31, 0.0)).unwrap();
        assert!(u.changed);
        assert_eq!(u.key.speed_index, 9);
        // Back down to 4.21: bin 9 still holds (its lower edge 4.25 − 0.05).
        assert!(!t.update(&op(4.21, 0.0)).unwrap().changed);
        assert_eq!(t.update(&op(4.19, 0.0)).unwrap().key, a);
        // A far jump lands directly in the right bin.
        let far = t.update(&op(-2.0, 33.0)).unwrap();
        assert!(far.changed);
        assert_eq!(
            far.key,
            BinKey {
                reverse: true,
                speed_index: 4,
                torque_index: 3,
                swing_percent: 0
            }
        );
        // A NaN point changes nothing.
        assert!(t.update(&op(f64::NAN, 0.0)).is_none());
        assert_eq!(t.current(), Some(far.key));
    }

    /// A swinging block's bin is its own (`-w20`), its speed bin kept with the speed's
    /// hysteresis; the class moves only beyond its own hysteresis.
    #[test]
    fn the_swing_class_is_part_of_the_bin() {
        let s = spec();
        let mut t = BinTracker::new(s);
        let steady = t.update_with_swing(&op(4.0, 20.0), 0.001).unwrap().key;
        assert_eq!(steady.swing_percent, 0);
        assert_eq!(s.label(&steady), "s4.0-t20.0");
        // 4.29 Hz is held by the 4.0 Hz bin; a spread of 20 % is a new bin.
        let u = t.update_with_swing(&op(4.29, 20.0), 0.2).unwrap();
        assert!(u.changed);
        assert_eq!(u.key.speed_index, 8);
        assert_eq!(u.key.swing_percent, 20);
        assert_eq!(s.label(&u.key), "s4.0-t20.0-w20");
        assert_eq!(u.key.to_string(), "fwd/s8/t2/w20");
        // 17 % and 23 % stay in class 20; 16 % moves to 15.
        for w in [0.17, 0.23, 0.21] {
            assert!(!t.update_with_swing(&op(4.0, 20.0), w).unwrap().changed);
        }
        assert_eq!(
            t.update_with_swing(&op(4.0, 20.0), 0.16)
                .unwrap()
                .key
                .swing_percent,
            15
        );
        // A spread that cannot be measured keeps the class.
        assert_eq!(
            t.update_with_swing(&op(4.0, 20.0), f64::NAN)
                .unwrap()
                .key
                .swing_percent,
            15
        );
        // Keys written before the swing class read as steady ones.
        let old: BinKey =
            serde_json::from_str(r#"{"reverse":false,"speed_index":8,"torque_index":2}"#).unwrap();
        assert_eq!(old, steady);
        assert_eq!(
            serde_json::to_string(&steady).unwrap(),
            r#"{"reverse":false,"speed_index":8,"torque_index":2}"#
        );
    }

    #[test]
    fn every_point_is_held_by_its_own_bin() {
        let s = spec();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..10_000 {
            let p = op(
                rng.random_range(-20.0..20.0),
                rng.random_range(-200.0..200.0),
            );
            let k = s.bin_of(&p).unwrap();
            assert!(s.holds(&k, &p), "{p:?} {k}");
            let c = s.centre(&k);
            assert!((c.speed_hz.abs() - p.speed_hz.abs()).abs() <= 0.25 + 1e-12);
            assert!((c.torque_nm - p.torque_nm).abs() <= 5.0 + 1e-12);
        }
    }
}
