//! Thresholds from a baseline and two factors (docs/reference.md §7).
//!
//! `alert = baseline × alert_factor`, `danger = baseline × danger_factor`. The
//! indicators are RMS *amplitudes* (not powers), so a factor given in decibels is an
//! amplitude ratio: `factor = 10^(dB / 20)` (6.02 dB ≈ ×2, 20 dB = ×10). The factors
//! must satisfy `danger > alert > 1`: an alert at or below the healthy baseline would
//! fire on a healthy drive.
//!
//! In a settings file a factor is a plain number (`2.0`) or a string with a `dB`
//! suffix in any case (`"6 dB"`, `"6dB"`, `"6 db"`; `"-3 dB"` parses but fails validation).

use super::level::Level;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use super::error::SettingsError;

/// A threshold factor over the baseline, as a plain ratio or in amplitude dB.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "FactorRepr", into = "FactorRepr")]
pub enum Factor {
    /// A plain amplitude ratio, e.g. 2.0.
    Ratio(f64),
    /// Amplitude decibels: ratio = 10^(dB/20).
    Db(f64),
}

impl Factor {
    /// The amplitude ratio.
    pub fn ratio(self) -> f64 {
        match self {
            Factor::Ratio(r) => r,
            Factor::Db(db) => db_to_ratio(db),
        }
    }

    /// The same factor in amplitude dB (−∞ for a ratio of 0, NaN for a negative one).
    pub fn db(self) -> f64 {
        match self {
            Factor::Ratio(r) => ratio_to_db(r),
            Factor::Db(db) => db,
        }
    }
}

/// Amplitude dB → ratio: `10^(dB/20)`.
pub fn db_to_ratio(db: f64) -> f64 {
    10f64.powf(db / 20.0)
}

/// Amplitude ratio → dB: `20·log10(ratio)`.
pub fn ratio_to_db(ratio: f64) -> f64 {
    20.0 * ratio.log10()
}

impl fmt::Display for Factor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Factor::Ratio(r) => write!(f, "{r}"),
            Factor::Db(db) => write!(f, "{db} dB"),
        }
    }
}

impl FromStr for Factor {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        // The `dB` suffix in any case (`dB`, `db`, `DB`, `Db`).
        let split = t.len().checked_sub(2).filter(|&i| {
            t.get(i..)
                .is_some_and(|suffix| suffix.eq_ignore_ascii_case("db"))
        });
        let (num, db) = match split {
            Some(i) => (t[..i].trim(), true),
            None => (t, false),
        };
        let v: f64 = num.parse().map_err(|_| {
            format!(
                "`{s}` is not a factor (write a number such as 2.0, or decibels such as \"6 dB\")"
            )
        })?;
        Ok(if db { Factor::Db(v) } else { Factor::Ratio(v) })
    }
}

/// How a factor is written in settings: a number or a string (parsed by [`Factor`]'s
/// `FromStr`). Public so that a settings reader can take the text as written and report a
/// bad factor with its own key.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "expected a factor such as 2.0 or decibels such as \"6 dB\""
)]
pub enum FactorRepr {
    Number(f64),
    Text(String),
}

impl TryFrom<FactorRepr> for Factor {
    type Error = String;
    fn try_from(r: FactorRepr) -> Result<Self, Self::Error> {
        match r {
            FactorRepr::Number(v) => Ok(Factor::Ratio(v)),
            FactorRepr::Text(s) => s.parse(),
        }
    }
}

impl From<Factor> for FactorRepr {
    fn from(f: Factor) -> Self {
        match f {
            Factor::Ratio(r) => FactorRepr::Number(r),
            Factor::Db(_) => FactorRepr::Text(f.to_string()),
        }
    }
}

/// Validated alert and danger factors (ratios): `danger > alert > 1`, both finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThresholdFactors {
    alert: f64,
    danger: f64,
}

impl ThresholdFactors {
    /// Checks `danger > alert > 1`. Keys in errors: `thresholds.alert_factor`,
    /// `thresholds.danger_factor`.
    pub fn new(alert: Factor, danger: Factor) -> Result<Self, SettingsError> {
        let a = alert.ratio();
        let d = danger.ratio();
        if !(a.is_finite() && a > 1.0) {
            return Err(SettingsError::new(
                "thresholds.alert_factor",
                alert,
                "a ratio > 1 (or > 0 dB) and below danger_factor",
            ));
        }
        if !(d.is_finite() && d > a) {
            return Err(SettingsError::new(
                "thresholds.danger_factor",
                danger,
                format!(
                    "a finite ratio > alert_factor = {a} ({:.2} dB)",
                    ratio_to_db(a)
                ),
            ));
        }
        Ok(Self {
            alert: a,
            danger: d,
        })
    }

    /// The alert factor as a ratio.
    pub fn alert(&self) -> f64 {
        self.alert
    }

    /// The danger factor as a ratio.
    pub fn danger(&self) -> f64 {
        self.danger
    }
}

impl Default for ThresholdFactors {
    /// Alert at +6 dB (×1.995), danger at +12 dB (×3.98) over the healthy baseline.
    fn default() -> Self {
        Self {
            alert: db_to_ratio(6.0),
            danger: db_to_ratio(12.0),
        }
    }
}

/// The alert and danger limits of one indicator, in the indicator's unit (RMS amplitude).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Thresholds {
    pub alert: f64,
    pub danger: f64,
}

impl Thresholds {
    /// Limits given directly; checks `0 < alert < danger`, both finite.
    pub fn new(alert: f64, danger: f64) -> Option<Self> {
        (alert.is_finite() && danger.is_finite() && alert > 0.0 && danger > alert)
            .then_some(Self { alert, danger })
    }

    /// `baseline × factors`; `None` unless the baseline is finite and > 0.
    pub fn from_baseline(baseline: f64, factors: &ThresholdFactors) -> Option<Self> {
        if !(baseline.is_finite() && baseline > 0.0) {
            return None;
        }
        Self::new(baseline * factors.alert, baseline * factors.danger)
    }

    /// The level of one value against these limits, strictly over a limit (the rule the
    /// alarm state raises by, without its delays and hysteresis); `not_ok` for a value
    /// that is not finite.
    pub fn level_of(&self, value: f64) -> Level {
        if !value.is_finite() {
            Level::NotOk
        } else if value > self.danger {
            Level::Danger
        } else if value > self.alert {
            Level::Alert
        } else {
            Level::Ok
        }
    }
}

/// Thresholds per indicator name.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ThresholdSet {
    by_indicator: BTreeMap<String, Thresholds>,
}

impl ThresholdSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Thresholds for every `(indicator, baseline)`; `None` for the first baseline
    /// that is not finite and > 0 (with its name).
    pub fn from_baselines<'a>(
        baselines: impl IntoIterator<Item = (&'a str, f64)>,
        factors: &ThresholdFactors,
    ) -> Result<Self, (String, f64)> {
        let mut set = Self::new();
        for (name, b) in baselines {
            let t = Thresholds::from_baseline(b, factors).ok_or_else(|| (name.to_owned(), b))?;
            set.insert(name, t);
        }
        Ok(set)
    }

    /// Sets (or replaces) the thresholds of an indicator.
    pub fn insert(&mut self, indicator: &str, t: Thresholds) {
        self.by_indicator.insert(indicator.to_owned(), t);
    }

    /// The thresholds of an indicator.
    pub fn get(&self, indicator: &str) -> Option<Thresholds> {
        self.by_indicator.get(indicator).copied()
    }

    /// Number of indicators with thresholds.
    pub fn len(&self) -> usize {
        self.by_indicator.len()
    }

    /// True when no indicator has thresholds.
    pub fn is_empty(&self) -> bool {
        self.by_indicator.is_empty()
    }

    /// `(indicator, thresholds)` in name order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, Thresholds)> {
        self.by_indicator.iter().map(|(k, v)| (k.as_str(), *v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn db_conversions_are_amplitude_db() {
        assert!(close(db_to_ratio(20.0), 10.0, 1e-12));
        assert!(close(db_to_ratio(6.0), 1.995_262_314_968_879_5, 1e-12));
        assert!(close(db_to_ratio(0.0), 1.0, 1e-15));
        assert!(close(ratio_to_db(2.0), 6.020_599_913_279_624, 1e-12));
        assert!(close(
            Factor::Db(-6.0).ratio(),
            0.501_187_233_627_272_2,
            1e-12
        ));
        assert!(close(Factor::Ratio(10.0).db(), 20.0, 1e-12));
        for db in [-40.0, -3.0, 0.5, 6.0, 12.0, 33.3] {
            assert!(close(Factor::Ratio(Factor::Db(db).ratio()).db(), db, 1e-9));
        }
    }

    #[test]
    fn factor_parsing() {
        assert_eq!("2.5".parse::<Factor>().unwrap(), Factor::Ratio(2.5));
        assert_eq!("6 dB".parse::<Factor>().unwrap(), Factor::Db(6.0));
        assert_eq!(" 12dB ".parse::<Factor>().unwrap(), Factor::Db(12.0));
        assert!("six".parse::<Factor>().unwrap_err().contains("dB"));
        for text in ["6dB", "6 db", "6 DB", "6 Db"] {
            assert_eq!(text.parse::<Factor>().unwrap(), Factor::Db(6.0), "{text}");
        }
        assert!("6 d".parse::<Factor>().is_err());
        assert!("dB".parse::<Factor>().is_err());
        #[derive(Deserialize)]
        struct T {
            a: Factor,
            b: Factor,
        }
        let t: T = toml::from_str("a = 2.0\nb = \"12 dB\"").unwrap();
        assert_eq!(t.a, Factor::Ratio(2.0));
        assert_eq!(t.b, Factor::Db(12.0));
        assert!(toml::from_str::<T>("a = 2.0\nb = \"lots\"").is_err());
        let e = toml::from_str::<T>("a = 2.0\nb = true").err().unwrap();
        assert!(e.to_string().contains("decibels such as"), "{e}");
        // An integer is a ratio too; a string number (an environment override) as well.
        let t: T = toml::from_str("a = 2\nb = \"4.5\"").unwrap();
        assert_eq!((t.a, t.b), (Factor::Ratio(2.0), Factor::Ratio(4.5)));
        assert_eq!(serde_json::to_string(&Factor::Db(6.0)).unwrap(), "\"6 dB\"");
    }

    #[test]
    fn factors_are_validated() {
        let f = ThresholdFactors::new(Factor::Db(6.0), Factor::Ratio(4.0)).unwrap();
        assert!(close(f.alert(), 1.995_262_314_968_879_5, 1e-12));
        assert_eq!(f.danger(), 4.0);
        let e = ThresholdFactors::new(Factor::Ratio(1.0), Factor::Ratio(4.0)).unwrap_err();
        assert_eq!(e.key, "thresholds.alert_factor");
        let e = ThresholdFactors::new(Factor::Db(-3.0), Factor::Ratio(4.0)).unwrap_err();
        assert_eq!(e.key, "thresholds.alert_factor");
        let e = ThresholdFactors::new(Factor::Ratio(3.0), Factor::Ratio(3.0)).unwrap_err();
        assert_eq!(e.key, "thresholds.danger_factor");
        assert!(e.to_string().contains("alert_factor = 3"));
        let e = ThresholdFactors::new(Factor::Ratio(2.0), Factor::Ratio(f64::INFINITY));
        assert!(e.is_err());
        let e = ThresholdFactors::new(Factor::Ratio(f64::NAN), Factor::Ratio(4.0));
        assert!(e.is_err());
    }

    #[test]
    fn thresholds_from_baseline() {
        let f = ThresholdFactors::new(Factor::Ratio(2.0), Factor::Db(20.0)).unwrap();
        let t = Thresholds::from_baseline(0.21, &f).unwrap();
        assert!(close(t.alert, 0.42, 1e-15));
        assert!(close(t.danger, 2.1, 1e-12));
        assert!(Thresholds::from_baseline(0.0, &f).is_none());
        assert!(Thresholds::from_baseline(-1.0, &f).is_none());
        assert!(Thresholds::from_baseline(f64::NAN, &f).is_none());
        let set =
            ThresholdSet::from_baselines([("mesh_1", 0.2), ("rotation_1", 0.01)], &f).unwrap();
        assert_eq!(set.len(), 2);
        assert!(close(set.get("rotation_1").unwrap().alert, 0.02, 1e-15));
        assert!(set.get("mesh_2").is_none());
        let bad = ThresholdSet::from_baselines([("mesh_1", 0.2), ("mesh_2", f64::NAN)], &f);
        assert_eq!(bad.unwrap_err().0, "mesh_2");
    }
}
