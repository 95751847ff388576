//! How a CSV recording is laid out when it is not cyclomon's own: its delimiter and decimal
//! mark, and a column map that names the file's columns and their units
//! (docs/reference.md §3).
//!
//! * `--delimiter` is one of `,` `;` `|` or a tab (`tab`, `\t`); without it the header's
//!   most frequent of those is taken (a header without any is one column).
//! * `--decimal` is `.` or `,`; without it a decimal comma is taken when the delimiter is
//!   not a comma and the first data row holds a comma. A comma cannot be both.
//! * `--column ROLE=NAME[:UNIT]` names the column of a role: `time`, `accel` (or
//!   `accel_<ch>` for one of several accelerometers), `angle`, `tacho`, `torque`. A column
//!   map replaces the default name of its role (`time_s`, `accel_m_s2`, …); roles it does
//!   not name keep their default names. Units convert to the units cyclomon computes in:
//!
//! | role | units (default first) |
//! |---|---|
//! | time | `s`, `ms`, `us` |
//! | accel | `m/s2` (also `m/s^2`, `m_s2`), `g` (× 9.80665), `mV` and `V` (with `--sensitivity` in mV/g) |
//! | angle | `rad`, `deg`, `rev`, `counts:N` (encoder counts, N a revolution, wrapping every N) |
//! | tacho | `V` |
//! | torque | `Nm` (also `N.m`, `N·m`) |
//!
//! A name may not hold `:` (it separates the unit). Parsing a flag never looks at a file;
//! the reader checks that the named columns exist ([`super::read`]).

use std::fmt;
use std::str::FromStr;

/// Standard gravity [m/s² per g].
pub const STANDARD_GRAVITY: f64 = 9.806_65;

/// What a column holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ColumnRole {
    Time,
    /// An accelerometer: the channel name (empty for the single `accel`).
    Accel(String),
    Angle,
    Tacho,
    Torque,
}

impl ColumnRole {
    /// The cyclomon column this role is by default: `time_s`, `accel_<ch>_m_s2`, ….
    pub fn default_column(&self) -> String {
        match self {
            ColumnRole::Time => "time_s".into(),
            ColumnRole::Accel(ch) if ch.is_empty() => "accel_m_s2".into(),
            ColumnRole::Accel(ch) => format!("accel_{ch}_m_s2"),
            ColumnRole::Angle => "angle_rad".into(),
            ColumnRole::Tacho => "tacho_v".into(),
            ColumnRole::Torque => "torque_nm".into(),
        }
    }
}

impl fmt::Display for ColumnRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ColumnRole::Time => f.write_str("time"),
            ColumnRole::Accel(ch) if ch.is_empty() => f.write_str("accel"),
            ColumnRole::Accel(ch) => write!(f, "accel_{ch}"),
            ColumnRole::Angle => f.write_str("angle"),
            ColumnRole::Tacho => f.write_str("tacho"),
            ColumnRole::Torque => f.write_str("torque"),
        }
    }
}

/// The unit of a mapped column.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Unit {
    Seconds,
    Milliseconds,
    Microseconds,
    MetresPerSecond2,
    G,
    /// Millivolts of an accelerometer of `--sensitivity` mV/g.
    Millivolts,
    /// Volts: of an accelerometer of `--sensitivity` mV/g, or of a tacho.
    Volts,
    Radians,
    Degrees,
    Revolutions,
    /// Encoder counts, this many a revolution.
    Counts(f64),
    NewtonMetres,
}

impl Unit {
    /// The unit a role has when the map names none.
    fn default_of(role: &ColumnRole) -> Unit {
        match role {
            ColumnRole::Time => Unit::Seconds,
            ColumnRole::Accel(_) => Unit::MetresPerSecond2,
            ColumnRole::Angle => Unit::Radians,
            ColumnRole::Tacho => Unit::Volts,
            ColumnRole::Torque => Unit::NewtonMetres,
        }
    }

    /// The units allowed for `role`, as the flag spells them.
    fn allowed(role: &ColumnRole) -> &'static str {
        match role {
            ColumnRole::Time => "s, ms, us",
            ColumnRole::Accel(_) => "m/s2, g, mV, V (mV and V need --sensitivity)",
            ColumnRole::Angle => "rad, deg, rev, counts:N",
            ColumnRole::Tacho => "V",
            ColumnRole::Torque => "Nm",
        }
    }

    /// A unit as the flag (or a TDMS `unit_string`) spells it, if it is one of `role`'s.
    pub(crate) fn parse(text: &str, role: &ColumnRole) -> Option<Unit> {
        let u = match text {
            "s" => Unit::Seconds,
            "ms" => Unit::Milliseconds,
            "us" | "µs" => Unit::Microseconds,
            "m/s2" | "m/s^2" | "m/s²" | "m_s2" => Unit::MetresPerSecond2,
            "g" => Unit::G,
            "mV" | "mv" => Unit::Millivolts,
            "V" | "v" => Unit::Volts,
            "rad" => Unit::Radians,
            "deg" => Unit::Degrees,
            "rev" => Unit::Revolutions,
            "Nm" | "N.m" | "N·m" | "nm" => Unit::NewtonMetres,
            t => {
                let n = t.strip_prefix("counts:")?;
                let n: f64 = n.trim().parse().ok()?;
                if !(n.is_finite() && n >= 1.0) {
                    return None;
                }
                Unit::Counts(n)
            }
        };
        let fits = matches!(
            (role, u),
            (
                ColumnRole::Time,
                Unit::Seconds | Unit::Milliseconds | Unit::Microseconds
            ) | (
                ColumnRole::Accel(_),
                Unit::MetresPerSecond2 | Unit::G | Unit::Millivolts | Unit::Volts
            ) | (
                ColumnRole::Angle,
                Unit::Radians | Unit::Degrees | Unit::Revolutions | Unit::Counts(_)
            ) | (ColumnRole::Tacho, Unit::Volts)
                | (ColumnRole::Torque, Unit::NewtonMetres)
        );
        fits.then_some(u)
    }
}

/// One `--column ROLE=NAME[:UNIT]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ColumnMap {
    pub role: ColumnRole,
    /// The column's name in the file's header.
    pub name: String,
    pub unit: Unit,
    /// Whether the flag named the unit (`NAME:UNIT`); without one a TDMS channel's own
    /// `unit_string` applies.
    pub unit_given: bool,
}

impl FromStr for ColumnMap {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (role, rest) = s
            .split_once('=')
            .ok_or_else(|| "expected ROLE=NAME[:UNIT], e.g. accel=Ch1:g".to_string())?;
        let role = match role.trim() {
            "time" => ColumnRole::Time,
            "accel" => ColumnRole::Accel(String::new()),
            "angle" => ColumnRole::Angle,
            "tacho" => ColumnRole::Tacho,
            "torque" => ColumnRole::Torque,
            r => match r.strip_prefix("accel_") {
                Some(ch)
                    if !ch.is_empty()
                        && ch
                            .chars()
                            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') =>
                {
                    ColumnRole::Accel(ch.to_owned())
                }
                _ => {
                    return Err(format!(
                        "unknown role `{r}`; allowed: time, accel, accel_<channel>, angle, tacho, torque"
                    ));
                }
            },
        };
        let (name, unit, unit_given) = match rest.split_once(':') {
            Some((name, unit)) => {
                let u = Unit::parse(unit.trim(), &role).ok_or_else(|| {
                    format!(
                        "unit `{unit}` is not one of {role}'s: {}",
                        Unit::allowed(&role)
                    )
                })?;
                (name, u, true)
            }
            None => (rest, Unit::default_of(&role), false),
        };
        let name = name.trim();
        if name.is_empty() {
            return Err(format!(
                "no column name for {role}; expected {role}=NAME[:UNIT]"
            ));
        }
        Ok(ColumnMap {
            role,
            name: name.to_owned(),
            unit,
            unit_given,
        })
    }
}

/// A delimiter flag: `,` `;` `|` or a tab (`tab`, `\t`).
pub fn parse_delimiter(s: &str) -> Result<u8, String> {
    match s {
        "," => Ok(b','),
        ";" => Ok(b';'),
        "|" => Ok(b'|'),
        "\t" | "\\t" | "tab" => Ok(b'\t'),
        _ => Err("allowed: , ; | tab".into()),
    }
}

/// A decimal-mark flag: `.` or `,`.
pub fn parse_decimal(s: &str) -> Result<u8, String> {
    match s {
        "." => Ok(b'.'),
        "," => Ok(b','),
        _ => Err("allowed: . ,".into()),
    }
}

/// The layout of a CSV recording; the default is cyclomon's own (detected delimiter and
/// decimal mark, default column names).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CsvLayout {
    /// `None`: detected from the header.
    pub delimiter: Option<u8>,
    /// `None`: detected from the first data row.
    pub decimal: Option<u8>,
    pub columns: Vec<ColumnMap>,
    /// Accelerometer sensitivity [mV/g], for columns in mV or V.
    pub sensitivity_mv_per_g: Option<f64>,
}

impl CsvLayout {
    /// The flags together: two maps for one role, a comma for both marks, or a column in
    /// mV or V without a sensitivity are refused (as flag errors: exit 64).
    pub fn check(&self) -> Result<(), String> {
        for (i, a) in self.columns.iter().enumerate() {
            if let Some(b) = self.columns[..i].iter().find(|b| b.role == a.role) {
                return Err(format!(
                    "--column {}: {} is mapped twice (`{}` and `{}`)",
                    a.role, a.role, b.name, a.name
                ));
            }
            if matches!(a.unit, Unit::Millivolts | Unit::Volts)
                && matches!(a.role, ColumnRole::Accel(_))
                && self.sensitivity_mv_per_g.is_none()
            {
                return Err(format!(
                    "--column {}={}: a column in {} needs the accelerometer's --sensitivity (mV/g)",
                    a.role,
                    a.name,
                    if a.unit == Unit::Volts { "V" } else { "mV" }
                ));
            }
        }
        if self.delimiter == Some(b',') && self.decimal == Some(b',') {
            return Err(
                "--decimal ,: the delimiter is a comma too; give --delimiter ';' (or tab)".into(),
            );
        }
        Ok(())
    }

    /// The map of `role`, if the flags give one.
    pub fn map_of(&self, role: &ColumnRole) -> Option<&ColumnMap> {
        self.columns.iter().find(|c| &c.role == role)
    }

    /// The counts a revolution of a mapped angle column in `counts:N`.
    pub fn angle_counts_per_rev(&self) -> Option<f64> {
        match self.map_of(&ColumnRole::Angle)?.unit {
            Unit::Counts(n) => Some(n),
            _ => None,
        }
    }

    /// The factor that takes a mapped column's values to cyclomon's units (s, m/s², rad,
    /// V, N·m). Encoder counts become radians (2π / N a count).
    pub fn factor(&self, unit: Unit) -> f64 {
        let sens = self.sensitivity_mv_per_g.unwrap_or(f64::NAN);
        match unit {
            Unit::Seconds | Unit::MetresPerSecond2 | Unit::Radians | Unit::NewtonMetres => 1.0,
            Unit::Milliseconds => 1e-3,
            Unit::Microseconds => 1e-6,
            Unit::G => STANDARD_GRAVITY,
            Unit::Millivolts => STANDARD_GRAVITY / sens,
            Unit::Volts => 1.0,
            Unit::Degrees => std::f64::consts::PI / 180.0,
            Unit::Revolutions => std::f64::consts::TAU,
            Unit::Counts(n) => std::f64::consts::TAU / n,
        }
    }

    /// Like [`CsvLayout::factor`], knowing the role (a volt is a tacho's own unit, but an
    /// accelerometer's volts are 1000 mV of its sensitivity).
    pub fn factor_for(&self, map: &ColumnMap) -> f64 {
        match (&map.role, map.unit) {
            (ColumnRole::Accel(_), Unit::Volts) => 1000.0 * self.factor(Unit::Millivolts),
            (_, u) => self.factor(u),
        }
    }
}

/// The delimiter of a header line: the most frequent of `,` `;` tab `|` (a comma when none).
pub fn detect_delimiter(header: &[u8]) -> u8 {
    let mut best = (0usize, b',');
    for d in [b',', b';', b'\t', b'|'] {
        let n = header.iter().filter(|&&b| b == d).count();
        if n > best.0 {
            best = (n, d);
        }
    }
    best.1
}

/// The decimal mark of the data: a comma when the delimiter is not one and `first_row`
/// holds a comma, else a point.
pub fn detect_decimal(delimiter: u8, first_row: &[u8]) -> u8 {
    if delimiter != b',' && first_row.contains(&b',') {
        b','
    } else {
        b'.'
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(s: &str) -> ColumnMap {
        s.parse().unwrap_or_else(|e| panic!("{s}: {e}"))
    }

    #[test]
    fn column_maps_parse_with_and_without_units() {
        let m = map("accel=Ch1:g");
        assert_eq!(m.role, ColumnRole::Accel(String::new()));
        assert_eq!((m.name.as_str(), m.unit), ("Ch1", Unit::G));
        assert_eq!(map("angle=Winkel:deg").unit, Unit::Degrees);
        assert_eq!(map("angle=Enc:counts:4096").unit, Unit::Counts(4096.0));
        assert_eq!(map("time=t").unit, Unit::Seconds);
        assert_eq!(
            map("accel_a2=Kanal 2:mV").role,
            ColumnRole::Accel("a2".into())
        );
        assert_eq!(map("accel_a2=Kanal 2:mV").name, "Kanal 2");
        assert_eq!(map("torque=M:N·m").unit, Unit::NewtonMetres);
    }

    #[test]
    fn bad_maps_say_what_is_allowed() {
        for (s, says) in [
            ("accel", "ROLE=NAME"),
            ("speed=x", "unknown role `speed`"),
            ("accel=Ch1:furlong", "unit `furlong`"),
            ("angle=Enc:g", "rad, deg, rev, counts:N"),
            ("angle=Enc:counts:0", "counts:N"),
            ("angle=Enc:counts:many", "counts:N"),
            ("time=:s", "no column name"),
            ("accel_=x", "unknown role"),
        ] {
            let e = s.parse::<ColumnMap>().unwrap_err();
            assert!(e.contains(says), "{s}: {e}");
        }
    }

    #[test]
    fn units_convert_to_si() {
        let l = CsvLayout {
            sensitivity_mv_per_g: Some(100.0),
            ..CsvLayout::default()
        };
        assert_eq!(l.factor(Unit::G), 9.806_65);
        // 100 mV/g: 100 mV is 1 g.
        assert!((100.0 * l.factor(Unit::Millivolts) - 9.806_65).abs() < 1e-12);
        assert!((0.1 * l.factor_for(&map("accel=x:V")) - 9.806_65).abs() < 1e-12);
        assert_eq!(l.factor_for(&map("tacho=x:V")), 1.0);
        assert!((180.0 * l.factor(Unit::Degrees) - std::f64::consts::PI).abs() < 1e-15);
        assert!((4096.0 * l.factor(Unit::Counts(4096.0)) - std::f64::consts::TAU).abs() < 1e-12);
        assert_eq!(l.factor(Unit::Milliseconds), 1e-3);
    }

    #[test]
    fn layouts_are_checked_as_a_whole() {
        let mut l = CsvLayout {
            columns: vec![map("accel=a:mV")],
            ..CsvLayout::default()
        };
        assert!(l.check().unwrap_err().contains("--sensitivity"));
        l.sensitivity_mv_per_g = Some(10.0);
        assert!(l.check().is_ok());
        l.columns.push(map("accel=b"));
        assert!(l.check().unwrap_err().contains("mapped twice"));
        let l = CsvLayout {
            delimiter: Some(b','),
            decimal: Some(b','),
            ..CsvLayout::default()
        };
        assert!(l.check().unwrap_err().contains("--delimiter"));
    }

    #[test]
    fn delimiter_and_decimal_are_detected() {
        assert_eq!(detect_delimiter(b"time_s,accel_m_s2"), b',');
        assert_eq!(detect_delimiter(b"Zeit;Kanal 1;Winkel"), b';');
        assert_eq!(detect_delimiter(b"t\ta\tb"), b'\t');
        assert_eq!(detect_delimiter(b"accel_m_s2"), b',');
        assert_eq!(detect_decimal(b';', b"0,001;1,5"), b',');
        assert_eq!(detect_decimal(b';', b"0.001;1.5"), b'.');
        assert_eq!(detect_decimal(b',', b"0.001,1.5"), b'.');
    }
}
