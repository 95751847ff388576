//! Value parsers of the flags that take a number: a value of the wrong form or out of
//! range is refused where clap parses it, so every such error exits 64 with one message
//! shape, `invalid value 'X' for '--flag <V>': allowed …` (docs/reference.md §2).
//! Ranges that depend on a file (a drive's discs) are checked by the subcommand.

use std::ops::Bound::{self, Excluded, Included, Unbounded};

/// A finite number within `lo` and `hi`, e.g. `real(Excluded(0.0), Included(600.0))`.
pub(crate) fn real(
    lo: Bound<f64>,
    hi: Bound<f64>,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        let allowed = real_range(lo, hi);
        let v: f64 = s
            .trim()
            .parse()
            .map_err(|_| format!("not a number; allowed {allowed}"))?;
        let above = match lo {
            Included(l) => v >= l,
            Excluded(l) => v > l,
            Unbounded => true,
        };
        let below = match hi {
            Included(h) => v <= h,
            Excluded(h) => v < h,
            Unbounded => true,
        };
        if v.is_finite() && above && below {
            Ok(v)
        } else {
            Err(format!("allowed {allowed}"))
        }
    }
}

/// Any finite number.
pub(crate) fn finite() -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    real(Unbounded, Unbounded)
}

/// The range of [`real`] in words: `0 < value ≤ 600`, `0 to 0.95`, `value > 0`.
fn real_range(lo: Bound<f64>, hi: Bound<f64>) -> String {
    match (lo, hi) {
        (Included(l), Included(h)) => format!("{l} to {h}"),
        (Unbounded, Unbounded) => "a finite number".to_string(),
        (lo, hi) => {
            let left = match lo {
                Included(l) => format!("{l} ≤ "),
                Excluded(l) => format!("{l} < "),
                Unbounded => String::new(),
            };
            let right = match hi {
                Included(h) => format!(" ≤ {h}"),
                Excluded(h) => format!(" < {h}"),
                Unbounded => String::new(),
            };
            format!("{left}value{right}")
        }
    }
}

/// An integer from `lo` to `hi`, as the flag's type (`u32`, `u64`, `usize`).
pub(crate) fn int<T>(
    lo: u64,
    hi: u64,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static
where
    T: TryFrom<u64> + Clone + Send + Sync + 'static,
{
    move |s: &str| {
        let allowed = format!("an integer from {lo} to {hi}");
        let v: i128 = s
            .trim()
            .parse()
            .map_err(|_| format!("not an integer; allowed {allowed}"))?;
        u64::try_from(v)
            .ok()
            .filter(|v| (lo..=hi).contains(v))
            .and_then(|v| T::try_from(v).ok())
            .ok_or_else(|| format!("allowed {allowed}"))
    }
}

/// A plot range `LO:HI` of two finite numbers, 0 ≤ LO < HI (either may be left out:
/// `:100` is 0 to 100, `30:` is 30 to the end).
pub(crate) fn span() -> impl Fn(&str) -> Result<(f64, f64), String> + Clone + Send + Sync + 'static
{
    |s: &str| {
        let allowed = "LO:HI with 0 ≤ LO < HI, e.g. 0:100 (either may be left out)";
        let (lo, hi) = s
            .split_once(':')
            .ok_or_else(|| format!("no `:`; allowed {allowed}"))?;
        let num = |t: &str, empty: f64| -> Result<f64, String> {
            let t = t.trim();
            if t.is_empty() {
                return Ok(empty);
            }
            t.parse::<f64>()
                .ok()
                .filter(|v| !v.is_nan())
                .ok_or_else(|| format!("`{t}` is not a number; allowed {allowed}"))
        };
        let (lo, hi) = (num(lo, 0.0)?, num(hi, f64::INFINITY)?);
        if lo >= 0.0 && lo.is_finite() && hi > lo {
            Ok((lo, hi))
        } else {
            Err(format!("allowed {allowed}"))
        }
    }
}

/// An even integer from `lo` to `hi`.
pub(crate) fn even(
    lo: usize,
    hi: usize,
) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        let allowed = format!("an even integer from {lo} to {hi}");
        let v: usize =
            int::<usize>(lo as u64, hi as u64)(s).map_err(|_| format!("allowed {allowed}"))?;
        if v % 2 == 0 {
            Ok(v)
        } else {
            Err(format!("allowed {allowed}"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_checked_against_their_bounds() {
        let p = real(Excluded(0.0), Included(600.0));
        assert_eq!(p("600"), Ok(600.0));
        assert_eq!(p("0"), Err("allowed 0 < value ≤ 600".to_string()));
        assert_eq!(p("NaN"), Err("allowed 0 < value ≤ 600".to_string()));
        assert_eq!(
            p("ten"),
            Err("not a number; allowed 0 < value ≤ 600".to_string())
        );
        let p = real(Included(0.0), Included(0.95));
        assert_eq!(p("1.5"), Err("allowed 0 to 0.95".to_string()));
        assert_eq!(p("0"), Ok(0.0));
        assert_eq!(finite()("inf"), Err("allowed a finite number".to_string()));
        assert_eq!(finite()("-3"), Ok(-3.0));
    }

    #[test]
    fn spans_are_two_ordered_numbers() {
        let p = span();
        assert_eq!(p("0:100"), Ok((0.0, 100.0)));
        assert_eq!(p(" 30 : 31.5"), Ok((30.0, 31.5)));
        assert_eq!(p(":100"), Ok((0.0, 100.0)));
        assert_eq!(p("30:"), Ok((30.0, f64::INFINITY)));
        for bad in ["100", "5:5", "6:5", "-1:5", "a:5", "1:b", "nan:4"] {
            assert!(p(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn integers_are_checked_against_their_bounds() {
        let p = int::<u32>(1, 10_000);
        assert_eq!(p("1"), Ok(1));
        assert_eq!(
            p("0"),
            Err("allowed an integer from 1 to 10000".to_string())
        );
        assert_eq!(
            p("-1"),
            Err("allowed an integer from 1 to 10000".to_string())
        );
        assert_eq!(
            p("2.5"),
            Err("not an integer; allowed an integer from 1 to 10000".to_string())
        );
        let p = even(8, 65_536);
        assert_eq!(p("512"), Ok(512));
        assert_eq!(
            p("3"),
            Err("allowed an even integer from 8 to 65536".to_string())
        );
        assert_eq!(
            p("513"),
            Err("allowed an even integer from 8 to 65536".to_string())
        );
    }
}

/// The flags that describe a CSV recording that is not laid out as cyclomon's own
/// (docs/reference.md §3, `io::layout`). Flattened into the commands that read recordings.
#[derive(Debug, Clone, Default, clap::Args)]
pub(crate) struct CsvLayoutArgs {
    /// CSV delimiter: `,` `;` `|` or `tab`; default: detected from the header.
    #[arg(long, value_name = "CHAR", value_parser = cyclomon::io::layout::parse_delimiter)]
    delimiter: Option<u8>,
    /// CSV decimal mark: `.` or `,`; default: a comma when the delimiter is not one and
    /// the first row holds a comma.
    #[arg(long, value_name = "CHAR", value_parser = cyclomon::io::layout::parse_decimal)]
    decimal: Option<u8>,
    /// Column map, repeatable: ROLE=NAME[:UNIT] with ROLE time, accel, accel_<ch>, angle,
    /// tacho or torque, e.g. `accel=Ch1:g`, `angle=Winkel:deg`, `angle=Enc:counts:4096`,
    /// `time=t:ms`.
    #[arg(long = "column", value_name = "ROLE=NAME[:UNIT]")]
    columns: Vec<cyclomon::io::layout::ColumnMap>,
    /// Accelerometer sensitivity [mV/g], for accel columns in mV or V.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "MV_PER_G",
        value_parser = real(Excluded(0.0), Included(1e6))
    )]
    sensitivity: Option<f64>,
}

impl CsvLayoutArgs {
    /// The layout the flags give.
    pub(crate) fn layout(&self) -> cyclomon::io::layout::CsvLayout {
        cyclomon::io::layout::CsvLayout {
            delimiter: self.delimiter,
            decimal: self.decimal,
            columns: self.columns.clone(),
            sensitivity_mv_per_g: self.sensitivity,
        }
    }
}
