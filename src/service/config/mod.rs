//! Daemon configuration: raw TOML layers → one validated [`Settings`].
//!
//! Layers, later ones win (docs/reference.md §9):
//!
//! 1. `configs/cyclomon.toml`, embedded in the binary: the documented defaults, with one
//!    example machine `drive1` (what `cyclomon demo` and a bare `cyclomon run` monitor);
//! 2. the file given by `--config FILE` (if it has a `[machines]` section, that section
//!    replaces the example machine instead of adding to it);
//! 3. environment variables `CYCLOMON__SECTION__KEY` (`__` separates the levels, names are
//!    lower-cased), e.g. `CYCLOMON__MACHINES__DRIVE1__TORQUE_NM=45`. A value is text by
//!    nature and is parsed as the TOML type of its key in the embedded defaults (an integer,
//!    a number, `true`/`false`, a string, or a comma-separated list); a value of the wrong
//!    form, or a variable that names no key, is an error naming the variable.
//!
//! Types are strict: a string is not a number, a number is not a boolean, `4096.5` is not
//! an integer, a table is not a value (an integer is a number where a number is expected).
//! The merged tree is deserialised section by section into the `Raw*` types (serde,
//! `deny_unknown_fields`), then every value is checked. Every problem found is collected
//! with its key path and the allowed values, so `cyclomon validate` can list all of them at
//! once ([`ConfigError::Invalid`], exit code 64). Serde stops at the first structural error
//! of a table and does not name the key, so a table that fails is probed key by key on top
//! of its documented defaults: each unknown key and each wrongly typed value is reported with
//! its full path (`zenoh.prefx`, `machines.m1.speed_min_hz`) and both TOML types, and the
//! table's good keys still get their value checks.
//!
//! Units are in the names: `_hz` (Hz), `_s` (seconds), `_nm` (N·m); thresholds are factors on
//! the model-calibrated healthy baseline (amplitude ratios; `"6 dB"` = ×10^(6/20)).
//!
//! | file | what it holds |
//! |------|---------------|
//! | `raw.rs` | the `Raw*` serde types, as written, with the serde defaults of the optional machine keys |
//! | `settings.rs` | the validated service-side types and [`Settings`] (the pipeline's sections are the core's, re-exported here) |
//! | `load.rs` | merging the layers (TOML trees; environment values typed by the defaults), section-by-section deserialisation, probing and repair of failed tables |
//! | `validate.rs` | the value checks: one validator per section and [`validate`] |

use std::collections::HashMap;
use std::fmt;
use std::path::PathBuf;

use crate::error::{Classify, ExitCode};

mod load;
mod raw;
mod settings;
mod validate;

pub use crate::pipeline::settings::{
    AlarmSettings, AnalysisSettings, AngleSource, MachineSettings, ThresholdSettings, TorqueSource,
};
pub use load::{load, load_from_str, load_raw, load_with_env};
pub use raw::{
    RawAlarms, RawAnalysis, RawConfig, RawIngest, RawLogging, RawMachine, RawMetrics, RawPublish,
    RawQueues, RawState, RawThresholds, RawZenoh,
};
pub use settings::{
    AlarmEncoding, IngestSettings, LoggingSettings, MetricsSettings, PublishSettings,
    QueueSettings, Settings, StateDir, StateSettings, ZenohMode, ZenohSettings,
};
pub use validate::{endpoint_is_loopback, parse_factor, validate};

/// The embedded defaults (`configs/cyclomon.toml`).
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../../configs/cyclomon.toml");

/// Prefix of the environment overrides (`CYCLOMON__SECTION__KEY`).
pub const ENV_PREFIX: &str = "CYCLOMON";

impl Settings {
    /// The embedded defaults, validated (what `cyclomon demo` runs on).
    pub fn defaults() -> Result<Self, ConfigError> {
        load_with_env(None, &HashMap::new())
    }
}

/// One problem in a configuration: the key path (`analysis.overlap`,
/// `machines.drive1.drive`, or `<file>` for a syntax error) and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub key: String,
    pub message: String,
}

impl Problem {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
        }
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{}: cannot read the config file: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// One or more problems; all of them.
    #[error("{origin}: {} error(s):\n{}", problems.len(), problems.iter().map(|p| format!("  {p}")).collect::<Vec<_>>().join("\n"))]
    Invalid {
        origin: String,
        problems: Vec<Problem>,
    },
}

impl Classify for ConfigError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::Usage
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_state_directory_is_the_configured_one_or_the_service_managers_first() {
        use std::ffi::OsStr;
        use std::path::PathBuf;
        let s = Settings::defaults().expect("defaults valid");
        assert_eq!(s.state.dir, StateDir::FromServiceManager);
        assert_eq!(s.state.resolve(None), None);
        assert_eq!(
            s.state.resolve(Some(OsStr::new("/srv/a:/srv/b"))),
            Some(PathBuf::from("/srv/a"))
        );
        let env = |v: &str| HashMap::from([("CYCLOMON__STATE__DIR".to_string(), v.to_string())]);
        let off = load_with_env(None, &env("none")).expect("valid");
        assert_eq!(off.state.resolve(Some(OsStr::new("/srv/a"))), None);
        let mine = load_with_env(None, &env("kept")).expect("valid");
        assert_eq!(
            mine.state.resolve(Some(OsStr::new("/srv/a"))),
            Some(PathBuf::from("./kept"))
        );
        let Err(ConfigError::Invalid { problems, .. }) = load_with_env(None, &env("a\u{7}b"))
        else {
            panic!("a control character is refused")
        };
        assert!(
            problems.iter().any(|p| p.key == "state.dir"),
            "{problems:?}"
        );
    }

    #[test]
    fn embedded_defaults_are_valid() {
        let s = Settings::defaults().expect("defaults valid");
        assert_eq!(s.zenoh.prefix, "cyclomon");
        assert_eq!(s.zenoh.listen, vec!["tcp/127.0.0.1:7447".to_string()]);
        assert_eq!(s.metrics.bind.to_string(), "127.0.0.1:9464");
        assert_eq!(s.machines.len(), 1);
        assert!((s.thresholds.alert_factor - 10f64.powf(0.15)).abs() < 1e-12);
        assert!((s.thresholds.danger_factor - 10f64.powf(0.6)).abs() < 1e-12);
    }
}
