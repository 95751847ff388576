//! Errors of the monitor seam: invalid settings and failed calibrations.
//!
//! Settings errors name the key (relative to the monitor's part of the daemon
//! config, e.g. `alarm.on_delay`; the config loader prefixes its section with
//! [`SettingsError::with_prefix`]), the value given and the allowed range.

use crate::error::{Classify, ExitCode};

/// A monitor setting out of its allowed range (exit code 64).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{key}` = {value} is not allowed (allowed: {allowed})")]
pub struct SettingsError {
    /// Key path of the setting, e.g. `thresholds.alert_factor`.
    pub key: String,
    /// The value given, as written.
    pub value: String,
    /// The allowed range or values.
    pub allowed: String,
}

impl SettingsError {
    pub(crate) fn new(
        key: impl Into<String>,
        value: impl ToString,
        allowed: impl Into<String>,
    ) -> Self {
        Self {
            key: key.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    /// Puts the caller's section in front of the key: `alarm.on_delay` → `monitor.alarm.on_delay`.
    pub fn with_prefix(mut self, prefix: &str) -> Self {
        if !prefix.is_empty() {
            self.key = format!("{prefix}.{}", self.key);
        }
        self
    }
}

impl Classify for SettingsError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::Usage
    }
}

/// A calibration that could not be made (exit code 1: a runtime failure of the
/// model or the analysis, or 64 when the settings make it impossible).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// The baseline source (model + analysis) failed at this operating point.
    #[error("calibration at {speed_hz} Hz, {torque_nm} N·m failed: {message}")]
    Source {
        speed_hz: f64,
        torque_nm: f64,
        message: String,
    },
    /// The baseline source returned no value for an indicator the machine monitors.
    #[error("calibration `{id}`: the baseline has no value for indicator `{indicator}`")]
    MissingIndicator { id: String, indicator: String },
    /// A baseline that is not a finite, non-negative amplitude.
    #[error(
        "calibration `{id}`: baseline of `{indicator}` is {value} (allowed: a finite amplitude ≥ 0, not all zero)"
    )]
    BadBaseline {
        id: String,
        indicator: String,
        value: f64,
    },
    /// A calibration file has no limits for the block's operating-point bin.
    #[error(
        "calibration file {file} does not cover the operating point {bin} (it covers {covered}): record the machine there and calibrate again"
    )]
    NotCovered {
        file: String,
        bin: String,
        covered: String,
    },
    /// The thresholds could not be made from the baseline.
    #[error("calibration `{id}`: {source}")]
    Settings {
        id: String,
        #[source]
        source: SettingsError,
    },
}

impl Classify for CalibrationError {
    fn exit_code(&self) -> ExitCode {
        match self {
            CalibrationError::Settings { .. } => ExitCode::Usage,
            CalibrationError::NotCovered { .. } => ExitCode::DataErr,
            _ => ExitCode::Runtime,
        }
    }
}
