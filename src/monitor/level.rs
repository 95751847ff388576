//! Alarm levels (docs/reference.md §4, §6).
//!
//! Three *condition* levels, `ok` → `alert` → `danger`, judged from an indicator's
//! amplitude against its thresholds, and two *machine* levels that say the
//! condition cannot be judged: `not_ok` (the data cannot be trusted: a sensor or
//! stream fault) and `inactive` (the speed is outside the monitored window).
//!
//! Ordering is by urgency, used wherever a "worst" level is taken (a machine's
//! diagnosis, a status summary):
//!
//! `inactive` < `ok` < `alert` < `danger` < `not_ok`
//!
//! `inactive` is least because there is nothing to judge and nothing wrong;
//! `not_ok` is greatest because it means the condition levels beside it cannot be
//! vouched for, and it is what an operator must act on first (fix the sensor).
//!
//! The metric value of `cyclomon_alarm_level` (docs/reference.md §8) is 0/1/2 for the
//! condition levels; the machine levels have none (they go to
//! `cyclomon_machine_state`).

use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::fmt;
use std::str::FromStr;

/// The level of one indicator, or of a whole machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Level {
    /// Below the alert threshold.
    Ok,
    /// Over the alert threshold.
    Alert,
    /// Over the danger threshold.
    Danger,
    /// The data cannot be trusted (sensor or stream fault); condition alarms are suppressed.
    NotOk,
    /// The speed is outside the monitored window; nothing is judged.
    Inactive,
}

impl Level {
    /// Every level, in declaration order.
    pub const ALL: [Level; 5] = [
        Level::Ok,
        Level::Alert,
        Level::Danger,
        Level::NotOk,
        Level::Inactive,
    ];

    /// The name used in JSON, logs and metric labels.
    pub fn as_str(self) -> &'static str {
        match self {
            Level::Ok => "ok",
            Level::Alert => "alert",
            Level::Danger => "danger",
            Level::NotOk => "not_ok",
            Level::Inactive => "inactive",
        }
    }

    /// The value of the `cyclomon_alarm_level` gauge: 0 ok, 1 alert, 2 danger;
    /// `None` for the machine levels `not_ok` and `inactive`.
    pub fn metric_value(self) -> Option<u8> {
        match self {
            Level::Ok => Some(0),
            Level::Alert => Some(1),
            Level::Danger => Some(2),
            Level::NotOk | Level::Inactive => None,
        }
    }

    /// True for `ok`, `alert` and `danger`.
    pub fn is_condition(self) -> bool {
        matches!(self, Level::Ok | Level::Alert | Level::Danger)
    }

    /// True for `alert` and `danger`: a condition alarm is raised.
    pub fn is_raised(self) -> bool {
        matches!(self, Level::Alert | Level::Danger)
    }

    /// Urgency rank behind the ordering (see the module docs).
    fn rank(self) -> u8 {
        match self {
            Level::Inactive => 0,
            Level::Ok => 1,
            Level::Alert => 2,
            Level::Danger => 3,
            Level::NotOk => 4,
        }
    }
}

impl PartialOrd for Level {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Level {
    fn cmp(&self, other: &Self) -> Ordering {
        self.rank().cmp(&other.rank())
    }
}

impl fmt::Display for Level {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Level {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Level::ALL
            .into_iter()
            .find(|l| l.as_str() == s)
            .ok_or_else(|| {
                format!("unknown level `{s}` (allowed: ok, alert, danger, not_ok, inactive)")
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ordering_by_urgency() {
        assert!(Level::Inactive < Level::Ok);
        assert!(Level::Ok < Level::Alert);
        assert!(Level::Alert < Level::Danger);
        assert!(Level::Danger < Level::NotOk);
        let worst = [Level::Ok, Level::Danger, Level::Alert, Level::Inactive]
            .into_iter()
            .max();
        assert_eq!(worst, Some(Level::Danger));
    }

    #[test]
    fn names_and_metric_values() {
        for l in Level::ALL {
            assert_eq!(l.as_str().parse::<Level>().unwrap(), l);
            assert_eq!(
                serde_json::to_string(&l).unwrap(),
                format!("\"{}\"", l.as_str())
            );
        }
        assert_eq!(Level::Ok.metric_value(), Some(0));
        assert_eq!(Level::Alert.metric_value(), Some(1));
        assert_eq!(Level::Danger.metric_value(), Some(2));
        assert_eq!(Level::NotOk.metric_value(), None);
        assert_eq!(Level::Inactive.metric_value(), None);
        assert!("warn".parse::<Level>().unwrap_err().contains("allowed"));
    }
}
