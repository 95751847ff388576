//! Daemon configuration: raw TOML layers → one validated [`Settings`].
//!
//! Layers, later ones win (docs/reference.md §9):
//!
//! 1. `configs/cyclomon.toml`, embedded in the binary: the documented defaults, with one
//!    example machine `drive1` (what `cyclomon demo` and a bare `cyclomon run` monitor);
//! 2. the file given by `--config FILE` (if it has a `[machines]` section, that section
//!    replaces the example machine instead of adding to it);
//! 3. environment variables `CYCLOMON__SECTION__KEY` (`__` separates the levels, names are
//!    lower-cased, lists are comma-separated), e.g. `CYCLOMON__MACHINES__DRIVE1__TORQUE_NM=45`.
//!
//! The merged tree is deserialised section by section into the `Raw*` types (serde,
//! `deny_unknown_fields`), then every value is checked. Every problem found is collected
//! with its key path and the allowed values, so `cyclomon validate` can list all of them at
//! once ([`ConfigError::Invalid`], exit code 64). Serde stops at the first structural error
//! of a table and does not name the key, so a table that fails is probed key by key on top
//! of its documented defaults: each unknown key and each wrongly typed value is reported with
//! its full path (`zenoh.prefx`, `machines.m1.speed_min_hz`), and the table's good keys still
//! get their value checks.
//!
//! Units are in the names: `_hz` (Hz), `_s` (seconds), `_nm` (N·m); thresholds are factors on
//! the model-calibrated healthy baseline (amplitude ratios; `"6 dB"` = ×10^(6/20)).

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::drive::DriveGeometry;
use crate::drive::orders::OrderOptions;
use crate::dsp::window::WindowKind;
use crate::error::{Classify, ExitCode};
use crate::monitor::ScaleMode;
use crate::monitor::SettingsError;
use crate::pipeline::PipelineSettings;
pub use crate::pipeline::settings::{
    AlarmSettings, AnalysisSettings, AngleSource, MachineSettings, ThresholdSettings, TorqueSource,
};

/// The embedded defaults (`configs/cyclomon.toml`).
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../configs/cyclomon.toml");

/// Prefix of the environment overrides (`CYCLOMON__SECTION__KEY`).
pub const ENV_PREFIX: &str = "CYCLOMON";

/// Sections of the top level.
const SECTIONS: [&str; 9] = [
    "zenoh",
    "ingest",
    "analysis",
    "thresholds",
    "alarms",
    "queues",
    "metrics",
    "logging",
    "machines",
];

/// Keys whose environment values are comma-separated lists.
const LIST_KEYS: [&str; 3] = ["zenoh.listen", "zenoh.connect", "accel_channels"];

// ---------------------------------------------------------------------------------------
// Raw layer (serde)

/// `[zenoh]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawZenoh {
    pub prefix: String,
    pub mode: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub zenoh_config: String,
    pub alarm_encoding: String,
    pub instance: String,
}

/// `[ingest]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawIngest {
    pub max_batch_samples: u64,
    pub reject_log_interval_s: f64,
}

/// `[analysis]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawAnalysis {
    pub samples_per_rev: u64,
    pub revs_per_block: u64,
    pub overlap: f64,
    pub window: String,
    pub band_bins: u64,
    pub average_alpha: f64,
}

/// A factor written as a number (`2.0`) or as amplitude decibels (`"6 dB"`).
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum RawFactor {
    Number(f64),
    Text(String),
}

/// `[thresholds]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawThresholds {
    pub alert: RawFactor,
    pub danger: RawFactor,
    pub speed_bin_hz: f64,
    pub torque_bin_nm: f64,
}

/// `[alarms]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawAlarms {
    pub on_delay_blocks: u64,
    pub off_delay_blocks: u64,
    pub hysteresis: f64,
    pub latching: bool,
    pub no_data_timeout_s: f64,
    pub history_len: u64,
}

/// `[queues]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawQueues {
    pub ingest: u64,
    pub spectrum: u64,
    pub alarm: u64,
}

/// `[metrics]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMetrics {
    pub enabled: bool,
    pub bind: String,
}

/// `[logging]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLogging {
    pub level: String,
    pub json: bool,
}

fn default_angle_source() -> String {
    "encoder".into()
}
fn default_tacho_ppr() -> u64 {
    1
}
fn default_speed_min_hz() -> f64 {
    0.5
}
fn default_speed_max_hz() -> f64 {
    50.0
}
fn default_pin_fault_discs() -> u64 {
    1
}
fn default_amplitude_scale() -> String {
    "model_units".into()
}
fn default_learn_blocks() -> u64 {
    8
}

/// `[machines.ID]` as written. The optional keys' defaults are those documented in
/// `configs/cyclomon.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMachine {
    pub drive: String,
    pub accel_channels: Vec<String>,
    #[serde(default = "default_angle_source")]
    pub angle_source: String,
    #[serde(default = "default_tacho_ppr")]
    pub tacho_ppr: u64,
    #[serde(default)]
    pub torque_stream: bool,
    #[serde(default)]
    pub torque_nm: Option<f64>,
    #[serde(default = "default_speed_min_hz")]
    pub speed_min_hz: f64,
    #[serde(default = "default_speed_max_hz")]
    pub speed_max_hz: f64,
    #[serde(default = "default_pin_fault_discs")]
    pub pin_fault_discs: u64,
    #[serde(default = "default_amplitude_scale")]
    pub amplitude_scale: String,
    #[serde(default = "default_learn_blocks")]
    pub learn_blocks: u64,
}

/// The whole file as written (each section already deserialised).
#[derive(Debug, Clone)]
pub struct RawConfig {
    pub zenoh: RawZenoh,
    pub ingest: RawIngest,
    pub analysis: RawAnalysis,
    pub thresholds: RawThresholds,
    pub alarms: RawAlarms,
    pub queues: RawQueues,
    pub metrics: RawMetrics,
    pub logging: RawLogging,
    /// By machine id, sorted.
    pub machines: BTreeMap<String, RawMachine>,
    /// Directory relative paths are taken from (the config file's, or `.`).
    pub base_dir: PathBuf,
}

// ---------------------------------------------------------------------------------------
// Validated layer

/// Zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohMode {
    Peer,
    Client,
}

impl ZenohMode {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
        }
    }
}

/// Encoding of alarms and status replies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlarmEncoding {
    Protobuf,
    Json,
}

/// `[zenoh]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSettings {
    pub prefix: String,
    pub mode: ZenohMode,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// A Zenoh JSON5 file that replaces mode/listen/connect (absolute or base-dir relative).
    pub zenoh_config: Option<PathBuf>,
    pub alarm_encoding: AlarmEncoding,
    pub instance: String,
}

/// `[ingest]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct IngestSettings {
    pub max_batch_samples: usize,
    pub reject_log_interval_s: f64,
}

/// `[queues]`, validated capacities.
#[derive(Debug, Clone, PartialEq)]
pub struct QueueSettings {
    pub ingest: usize,
    pub spectrum: usize,
    pub alarm: usize,
}

/// `[metrics]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricsSettings {
    pub enabled: bool,
    pub bind: SocketAddr,
}

/// `[logging]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggingSettings {
    pub level: String,
    pub json: bool,
}

/// The validated configuration the daemon runs on.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub zenoh: ZenohSettings,
    pub ingest: IngestSettings,
    pub analysis: AnalysisSettings,
    pub thresholds: ThresholdSettings,
    pub alarms: AlarmSettings,
    pub queues: QueueSettings,
    pub metrics: MetricsSettings,
    pub logging: LoggingSettings,
    /// Sorted by id.
    pub machines: Vec<MachineSettings>,
}

impl Settings {
    /// The machine with this id.
    pub fn machine(&self, id: &str) -> Option<&MachineSettings> {
        self.machines.iter().find(|m| m.id == id)
    }

    /// The pipeline of `machine` under these settings.
    pub fn pipeline(&self, machine: &MachineSettings) -> Result<PipelineSettings, SettingsError> {
        PipelineSettings::new(&self.analysis, &self.thresholds, &self.alarms, machine)
    }
}

// ---------------------------------------------------------------------------------------
// Errors

/// One problem in a configuration: the key path (`analysis.overlap`,
/// `machines.drive1.drive`, or `<file>` for a syntax error) and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub key: String,
    pub message: String,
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

impl ConfigError {
    /// The problems (empty for a read error).
    pub fn problems(&self) -> &[Problem] {
        match self {
            Self::Read { .. } => &[],
            Self::Invalid { problems, .. } => problems,
        }
    }
}

impl Classify for ConfigError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::Usage
    }
}

// ---------------------------------------------------------------------------------------
// Loading

/// Loads the defaults, `file` (if any) and the `CYCLOMON__*` variables of this process.
pub fn load(file: Option<&Path>) -> Result<Settings, ConfigError> {
    let env: HashMap<String, String> = std::env::vars()
        .filter(|(k, _)| k.starts_with(&format!("{ENV_PREFIX}__")))
        .collect();
    load_with_env(file, &env)
}

/// Like [`load`], with the environment given explicitly (for tests).
pub fn load_with_env(
    file: Option<&Path>,
    env: &HashMap<String, String>,
) -> Result<Settings, ConfigError> {
    let raw = load_raw(file, env)?;
    let origin = file.map_or_else(|| "defaults".to_string(), |p| p.display().to_string());
    validate(&raw).map_err(|problems| ConfigError::Invalid { origin, problems })
}

/// Merges the layers and deserialises every section, collecting structural problems.
pub fn load_raw(
    file: Option<&Path>,
    env: &HashMap<String, String>,
) -> Result<RawConfig, ConfigError> {
    use config::{Environment, File, FileFormat};

    let origin = file.map_or_else(|| "defaults".to_string(), |p| p.display().to_string());
    let invalid = |problems: Vec<Problem>| ConfigError::Invalid {
        origin: origin.clone(),
        problems,
    };
    let user_text = match file {
        Some(p) => Some(
            std::fs::read_to_string(p).map_err(|source| ConfigError::Read {
                path: p.to_path_buf(),
                source,
            })?,
        ),
        None => None,
    };
    // A user file with its own machines replaces the example machine of the defaults.
    let mut defaults: toml::Table = toml::from_str(DEFAULT_CONFIG_TOML).map_err(|e| {
        invalid(vec![Problem {
            key: "<defaults>".into(),
            message: e.to_string(),
        }])
    })?;
    if let Some(text) = &user_text {
        let user: toml::Table = toml::from_str(text).map_err(|e| {
            invalid(vec![Problem {
                key: "<file>".into(),
                message: e.to_string().trim_end().to_string(),
            }])
        })?;
        if user.contains_key("machines") {
            defaults.remove("machines");
        }
    }
    let defaults_text = toml::to_string(&defaults).map_err(|e| {
        invalid(vec![Problem {
            key: "<defaults>".into(),
            message: e.to_string(),
        }])
    })?;

    let mut environment = Environment::with_prefix(ENV_PREFIX)
        .prefix_separator("__")
        .separator("__")
        .try_parsing(true)
        .list_separator(",");
    let env_lower: config::Map<String, String> = env.clone().into_iter().collect();
    for key in env.keys() {
        let lower = key.to_lowercase();
        let Some(path) = lower.strip_prefix("cyclomon__") else {
            continue;
        };
        let path = path.replace("__", ".");
        if LIST_KEYS
            .iter()
            .any(|k| path == *k || path.ends_with(&format!(".{k}")))
        {
            environment = environment.with_list_parse_key(&path);
        }
    }
    let environment = environment.source(Some(env_lower));

    let mut builder =
        config::Config::builder().add_source(File::from_str(&defaults_text, FileFormat::Toml));
    if let Some(text) = &user_text {
        builder = builder.add_source(File::from_str(text, FileFormat::Toml));
    }
    let merged = builder.add_source(environment).build().map_err(|e| {
        invalid(vec![Problem {
            key: "<file>".into(),
            message: e.to_string(),
        }])
    })?;

    let mut problems = Vec::new();
    // Unknown top-level keys.
    match merged
        .clone()
        .try_deserialize::<HashMap<String, config::Value>>()
    {
        Ok(top) => {
            let mut keys: Vec<&String> = top.keys().collect();
            keys.sort();
            for k in keys {
                if !SECTIONS.contains(&k.as_str()) {
                    problems.push(Problem {
                        key: k.clone(),
                        message: format!("unknown key; allowed sections: {}", SECTIONS.join(", ")),
                    });
                }
            }
        }
        Err(e) => problems.push(Problem {
            key: "<file>".into(),
            message: e.to_string(),
        }),
    }

    // The defaults as a tree: the base for probing which key of a failed table is wrong.
    let defaults_tree = config::Config::builder()
        .add_source(File::from_str(DEFAULT_CONFIG_TOML, FileFormat::Toml))
        .build()
        .map_err(|e| {
            invalid(vec![Problem {
                key: "<defaults>".into(),
                message: e.to_string(),
            }])
        })?;
    let default_table = |path: &str| {
        defaults_tree
            .get::<HashMap<String, config::Value>>(path)
            .unwrap_or_default()
    };

    let zenoh = section::<RawZenoh>(&merged, "zenoh", &default_table("zenoh"), &mut problems);
    let ingest = section::<RawIngest>(&merged, "ingest", &default_table("ingest"), &mut problems);
    let analysis = section::<RawAnalysis>(
        &merged,
        "analysis",
        &default_table("analysis"),
        &mut problems,
    );
    let thresholds = section::<RawThresholds>(
        &merged,
        "thresholds",
        &default_table("thresholds"),
        &mut problems,
    );
    let alarms = section::<RawAlarms>(&merged, "alarms", &default_table("alarms"), &mut problems);
    let queues = section::<RawQueues>(&merged, "queues", &default_table("queues"), &mut problems);
    let metrics =
        section::<RawMetrics>(&merged, "metrics", &default_table("metrics"), &mut problems);
    let logging =
        section::<RawLogging>(&merged, "logging", &default_table("logging"), &mut problems);

    let example_machine = default_table("machines.drive1");
    let mut machines = BTreeMap::new();
    let mut machine_problems = false;
    match merged.get::<HashMap<String, config::Value>>("machines") {
        Ok(table) => {
            for (id, value) in table {
                let path = format!("machines.{id}");
                match value.clone().try_deserialize::<RawMachine>() {
                    Ok(m) => {
                        machines.insert(id, m);
                    }
                    Err(e) => {
                        machine_problems = true;
                        let user = value
                            .try_deserialize::<HashMap<String, config::Value>>()
                            .unwrap_or_default();
                        let bad =
                            probe::<RawMachine>(&path, &user, &example_machine, &e, &mut problems);
                        if let Some(m) = repaired(&user, &example_machine, &bad) {
                            machines.insert(id, m);
                        }
                    }
                }
            }
        }
        Err(config::ConfigError::NotFound(_)) => problems.push(Problem {
            key: "machines".into(),
            message: "at least one [machines.ID] table is required".into(),
        }),
        Err(e) => problems.push(Problem {
            key: "machines".into(),
            message: clean_config_message(&e.to_string()),
        }),
    }

    let base_dir = file
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let structural = !problems.is_empty();
    // A section that did not parse is replaced by its defaults so that the value checks of
    // the other sections still run and every problem is reported at once.
    fn or_default<T: serde::de::DeserializeOwned>(
        v: Option<T>,
        name: &str,
        defaults: &config::Config,
    ) -> Result<T, Problem> {
        match v {
            Some(v) => Ok(v),
            None => defaults.get(name).map_err(|e| Problem {
                key: "<defaults>".into(),
                message: e.to_string(),
            }),
        }
    }
    let d = &defaults_tree;
    let built = (|| -> Result<RawConfig, Problem> {
        Ok(RawConfig {
            zenoh: or_default(zenoh, "zenoh", d)?,
            ingest: or_default(ingest, "ingest", d)?,
            analysis: or_default(analysis, "analysis", d)?,
            thresholds: or_default(thresholds, "thresholds", d)?,
            alarms: or_default(alarms, "alarms", d)?,
            queues: or_default(queues, "queues", d)?,
            metrics: or_default(metrics, "metrics", d)?,
            logging: or_default(logging, "logging", d)?,
            machines,
            base_dir,
        })
    })();
    let raw = match built {
        Ok(r) => r,
        Err(p) => {
            problems.push(p);
            return Err(invalid(problems));
        }
    };
    if !structural {
        return Ok(raw);
    }
    if let Err(more) = validate(&raw) {
        problems.extend(
            more.into_iter()
                .filter(|p| !(machine_problems && p.key == "machines")),
        );
    }
    Err(invalid(problems))
}

/// Deserialises one table; on failure, finds the offending keys (see [`probe`]).
fn section<T: serde::de::DeserializeOwned>(
    merged: &config::Config,
    name: &str,
    defaults: &HashMap<String, config::Value>,
    problems: &mut Vec<Problem>,
) -> Option<T> {
    match merged.get::<T>(name) {
        Ok(v) => Some(v),
        Err(e) => {
            let user = merged
                .get::<HashMap<String, config::Value>>(name)
                .unwrap_or_default();
            let bad = probe::<T>(name, &user, defaults, &e, problems);
            repaired(&user, defaults, &bad)
        }
    }
}

/// Serde stops at the first error of a table and does not say which key it was on. So try
/// each key of the user's table on its own, on top of the documented defaults of that
/// table: an unknown key or a value of the wrong type shows with its full key path. Falls
/// back to the whole-table message when no single key explains the failure.
fn probe<T: serde::de::DeserializeOwned>(
    path: &str,
    user: &HashMap<String, config::Value>,
    defaults: &HashMap<String, config::Value>,
    whole: &config::ConfigError,
    problems: &mut Vec<Problem>,
) -> Vec<String> {
    let before = problems.len();
    let mut bad = Vec::new();
    let mut keys: Vec<&String> = user.keys().collect();
    keys.sort();
    let allowed = {
        let mut k: Vec<&str> = defaults.keys().map(String::as_str).collect();
        k.sort_unstable();
        k.join(", ")
    };
    for k in keys {
        if !defaults.contains_key(k) {
            problems.push(Problem {
                key: format!("{path}.{k}"),
                message: format!("unknown key; allowed keys: {allowed}"),
            });
            bad.push(k.clone());
            continue;
        }
        let mut candidate = defaults.clone();
        candidate.insert(k.clone(), user[k].clone());
        let value = config::Value::new(
            None,
            config::ValueKind::Table(candidate.into_iter().collect()),
        );
        if let Err(e) = value.try_deserialize::<T>() {
            problems.push(Problem {
                key: format!("{path}.{k}"),
                message: clean_config_message(&e.to_string()),
            });
            bad.push(k.clone());
        }
    }
    if problems.len() == before {
        problems.push(Problem {
            key: path.to_string(),
            message: clean_config_message(&whole.to_string()),
        });
    }
    bad
}

/// The user's table with its bad keys replaced by the defaults (unknown keys dropped), so
/// that the value checks can still run on the good keys.
fn repaired<T: serde::de::DeserializeOwned>(
    user: &HashMap<String, config::Value>,
    defaults: &HashMap<String, config::Value>,
    bad: &[String],
) -> Option<T> {
    let mut table = defaults.clone();
    for (k, v) in user {
        if !bad.contains(k) {
            table.insert(k.clone(), v.clone());
        }
    }
    config::Value::new(None, config::ValueKind::Table(table.into_iter().collect()))
        .try_deserialize::<T>()
        .ok()
}

/// The `config` crate appends " for key `x`" and wraps; keep the message readable.
fn clean_config_message(s: &str) -> String {
    let s = s.replace('\n', " ");
    match s.rfind(" for key `") {
        Some(i) => s[..i].to_string(),
        None => s,
    }
}

// ---------------------------------------------------------------------------------------
// Validation

struct Checker {
    problems: Vec<Problem>,
}

impl Checker {
    fn push(&mut self, key: impl Into<String>, message: impl Into<String>) {
        self.problems.push(Problem {
            key: key.into(),
            message: message.into(),
        });
    }

    fn range_f64(&mut self, key: &str, v: f64, lo: f64, hi: f64, lo_incl: bool) -> f64 {
        let ok = v.is_finite() && (if lo_incl { v >= lo } else { v > lo }) && v <= hi;
        if !ok {
            let op = if lo_incl { "≤" } else { "<" };
            self.push(key, format!("{v}: allowed {lo} {op} value ≤ {hi}"));
        }
        v
    }

    fn range_u64(&mut self, key: &str, v: u64, lo: u64, hi: u64) -> u64 {
        if v < lo || v > hi {
            self.push(key, format!("{v}: allowed {lo} to {hi}"));
        }
        v
    }

    fn one_of<T: Copy>(&mut self, key: &str, v: &str, allowed: &[(&str, T)]) -> Option<T> {
        match allowed.iter().find(|(name, _)| *name == v) {
            Some((_, t)) => Some(*t),
            None => {
                let names: Vec<String> = allowed.iter().map(|(n, _)| format!("\"{n}\"")).collect();
                self.push(
                    key,
                    format!("\"{v}\": allowed values are {}", names.join(", ")),
                );
                None
            }
        }
    }
}

fn is_chunk(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

/// Checks a Zenoh endpoint `proto/host:port[?...][#...]` with a known protocol.
fn check_endpoint(c: &mut Checker, key: &str, ep: &str) {
    let Some((proto, rest)) = ep.split_once('/') else {
        c.push(
            key,
            format!("\"{ep}\": expected PROTO/HOST:PORT with PROTO tcp, udp or tls"),
        );
        return;
    };
    if !matches!(proto, "tcp" | "udp" | "tls") {
        c.push(
            key,
            format!("\"{ep}\": protocol \"{proto}\" not built in; allowed: tcp, udp, tls"),
        );
        return;
    }
    let addr = rest.split(['?', '#']).next().unwrap_or("");
    let port_ok = addr
        .rsplit_once(':')
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    if !port_ok {
        c.push(
            key,
            format!("\"{ep}\": expected {proto}/HOST:PORT with a port 0 to 65535"),
        );
    }
}

/// Is this endpoint's host a loopback address (or `localhost`)?
pub fn endpoint_is_loopback(ep: &str) -> bool {
    let rest = ep.split_once('/').map_or(ep, |(_, r)| r);
    let addr = rest.split(['?', '#']).next().unwrap_or("");
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Parses `"6 dB"`, `"6dB"` (amplitude decibels) or a number into a factor.
pub fn parse_factor(raw: &RawFactor) -> Result<f64, String> {
    match raw {
        RawFactor::Number(f) => Ok(*f),
        RawFactor::Text(t) => {
            let s = t.trim();
            let lower = s.to_ascii_lowercase();
            if let Some(num) = lower.strip_suffix("db") {
                num.trim()
                    .parse::<f64>()
                    .map(|db| 10f64.powf(db / 20.0))
                    .map_err(|_| {
                        format!(
                            "\"{t}\": expected a factor such as 2.0 or decibels such as \"6 dB\""
                        )
                    })
            } else {
                s.parse::<f64>().map_err(|_| {
                    format!("\"{t}\": expected a factor such as 2.0 or decibels such as \"6 dB\"")
                })
            }
        }
    }
}

/// Checks every value of a raw configuration; all problems, or the settings.
pub fn validate(raw: &RawConfig) -> Result<Settings, Vec<Problem>> {
    let mut c = Checker {
        problems: Vec::new(),
    };

    // [zenoh]
    let z = &raw.zenoh;
    let prefix_ok = !z.prefix.is_empty()
        && z.prefix
            .split('/')
            .all(|chunk| is_chunk(chunk) && !chunk.starts_with('@'));
    if !prefix_ok {
        c.push(
            "zenoh.prefix",
            format!(
                "\"{}\": allowed: `/`-separated chunks of [A-Za-z0-9_.-], none empty or starting with `@`",
                z.prefix
            ),
        );
    }
    let mode = c
        .one_of(
            "zenoh.mode",
            &z.mode,
            &[("peer", ZenohMode::Peer), ("client", ZenohMode::Client)],
        )
        .unwrap_or(ZenohMode::Peer);
    for (i, ep) in z.listen.iter().enumerate() {
        check_endpoint(&mut c, &format!("zenoh.listen[{i}]"), ep);
    }
    for (i, ep) in z.connect.iter().enumerate() {
        check_endpoint(&mut c, &format!("zenoh.connect[{i}]"), ep);
    }
    let zenoh_config = if z.zenoh_config.trim().is_empty() {
        None
    } else {
        let p = PathBuf::from(&z.zenoh_config);
        let p = if p.is_absolute() {
            p
        } else {
            raw.base_dir.join(p)
        };
        match std::fs::read_to_string(&p) {
            Ok(text) => {
                if let Err(e) = zenoh::Config::from_json5(&text) {
                    c.push(
                        "zenoh.zenoh_config",
                        format!("{}: not a valid Zenoh configuration: {e}", p.display()),
                    );
                }
            }
            Err(e) => c.push(
                "zenoh.zenoh_config",
                format!("{}: cannot read: {e}", p.display()),
            ),
        }
        Some(p)
    };
    if zenoh_config.is_none() && mode == ZenohMode::Client && z.connect.is_empty() {
        c.push(
            "zenoh.connect",
            "empty: mode = \"client\" needs at least one router endpoint",
        );
    }
    let alarm_encoding = c
        .one_of(
            "zenoh.alarm_encoding",
            &z.alarm_encoding,
            &[
                ("protobuf", AlarmEncoding::Protobuf),
                ("json", AlarmEncoding::Json),
            ],
        )
        .unwrap_or(AlarmEncoding::Protobuf);
    if !is_chunk(&z.instance) {
        c.push(
            "zenoh.instance",
            format!("\"{}\": allowed: one chunk of [A-Za-z0-9_.-]", z.instance),
        );
    }

    // [ingest]
    let max_batch_samples = c.range_u64(
        "ingest.max_batch_samples",
        raw.ingest.max_batch_samples,
        1,
        10_000_000,
    ) as usize;
    let reject_log_interval_s = c.range_f64(
        "ingest.reject_log_interval_s",
        raw.ingest.reject_log_interval_s,
        0.1,
        3600.0,
        true,
    );

    // [analysis]
    let a = &raw.analysis;
    let spr = a.samples_per_rev;
    if !(16..=16384).contains(&spr) || !spr.is_power_of_two() {
        c.push(
            "analysis.samples_per_rev",
            format!("{spr}: allowed a power of two from 16 to 16384"),
        );
    }
    let revs = c.range_u64("analysis.revs_per_block", a.revs_per_block, 8, 4096);
    let overlap = c.range_f64("analysis.overlap", a.overlap, 0.0, 0.9, true);
    let window = c
        .one_of(
            "analysis.window",
            &a.window,
            &[
                ("hann", WindowKind::Hann),
                ("flattop", WindowKind::FlatTop),
                ("rectangular", WindowKind::Rectangular),
            ],
        )
        .unwrap_or(WindowKind::Hann);
    let band_bins = c.range_u64("analysis.band_bins", a.band_bins, 0, 16);
    let average_alpha = c.range_f64("analysis.average_alpha", a.average_alpha, 0.01, 1.0, true);

    // [thresholds]
    let t = &raw.thresholds;
    let mut factor = |key: &str, f: &RawFactor| match parse_factor(f) {
        Ok(v) if v.is_finite() && v > 1.0 && v <= 1000.0 => Some(v),
        Ok(v) => {
            c.push(
                key,
                format!("factor {v:.4}: allowed 1 < factor ≤ 1000 (0 dB < level ≤ 60 dB)"),
            );
            None
        }
        Err(e) => {
            c.push(key, e);
            None
        }
    };
    let alert = factor("thresholds.alert", &t.alert);
    let danger = factor("thresholds.danger", &t.danger);
    if let (Some(al), Some(da)) = (alert, danger) {
        if da <= al {
            c.push(
                "thresholds.danger",
                format!("factor {da:.4}: must be above thresholds.alert (factor {al:.4})"),
            );
        }
    }
    let speed_bin_hz = c.range_f64("thresholds.speed_bin_hz", t.speed_bin_hz, 0.01, 100.0, true);
    let torque_bin_nm = c.range_f64(
        "thresholds.torque_bin_nm",
        t.torque_bin_nm,
        0.01,
        100_000.0,
        true,
    );

    // [alarms]
    let al = &raw.alarms;
    let on_delay = c.range_u64("alarms.on_delay_blocks", al.on_delay_blocks, 1, 1000);
    let off_delay = c.range_u64("alarms.off_delay_blocks", al.off_delay_blocks, 1, 1000);
    let hysteresis = al.hysteresis;
    if !(hysteresis.is_finite() && (0.0..1.0).contains(&hysteresis)) {
        c.push(
            "alarms.hysteresis",
            format!("{hysteresis}: allowed 0 ≤ hysteresis < 1"),
        );
    }
    let no_data = c.range_f64(
        "alarms.no_data_timeout_s",
        al.no_data_timeout_s,
        0.1,
        3600.0,
        true,
    );
    let history_len = c.range_u64("alarms.history_len", al.history_len, 1, 100_000);

    // [queues]
    let q = &raw.queues;
    let q_ingest = c.range_u64("queues.ingest", q.ingest, 1, 1_000_000);
    let q_spectrum = c.range_u64("queues.spectrum", q.spectrum, 1, 1_000_000);
    let q_alarm = c.range_u64("queues.alarm", q.alarm, 1, 1_000_000);

    // [metrics]
    let bind = match raw.metrics.bind.parse::<SocketAddr>() {
        Ok(b) => b,
        Err(_) => {
            c.push(
                "metrics.bind",
                format!(
                    "\"{}\": expected an IP address and port, e.g. \"127.0.0.1:9464\"",
                    raw.metrics.bind
                ),
            );
            SocketAddr::from(([127, 0, 0, 1], 9464))
        }
    };

    // [logging]
    let level = raw.logging.level.trim().to_string();
    if tracing_subscriber::EnvFilter::try_new(&level).is_err() || level.is_empty() {
        c.push(
            "logging.level",
            format!(
                "\"{level}\": allowed \"error\", \"warn\", \"info\", \"debug\", \"trace\" or a filter directive such as \"info,zenoh=warn\""
            ),
        );
    }

    // [machines.*]
    let mut machines = Vec::new();
    if raw.machines.is_empty() {
        c.push("machines", "at least one [machines.ID] table is required");
    }
    for (id, m) in &raw.machines {
        let key = |k: &str| format!("machines.{id}.{k}");
        if !super::keys::is_valid_machine_id(id) {
            c.push(
                format!("machines.{id}"),
                "machine id: allowed [a-z0-9_-], 1 to 64 characters",
            );
        }
        let drive = if m.drive == "fca25g29" {
            Some(DriveGeometry::fca25g29())
        } else {
            let p = PathBuf::from(&m.drive);
            let p = if p.is_absolute() {
                p
            } else {
                raw.base_dir.join(p)
            };
            match crate::io::read_drive(&p) {
                Ok(d) => Some(d),
                Err(e) => {
                    c.push(
                        key("drive"),
                        format!("{e} (allowed: \"fca25g29\" or a drive TOML file)"),
                    );
                    None
                }
            }
        };
        if m.accel_channels.is_empty() || m.accel_channels.len() > 256 {
            c.push(
                key("accel_channels"),
                format!("{} channels: allowed 1 to 256", m.accel_channels.len()),
            );
        }
        for (i, ch) in m.accel_channels.iter().enumerate() {
            let ok = !ch.is_empty()
                && ch
                    .chars()
                    .all(|x| x.is_ascii_alphanumeric() || x == '_' || x == '-');
            if !ok {
                c.push(
                    format!("machines.{id}.accel_channels[{i}]"),
                    format!("\"{ch}\": allowed [A-Za-z0-9_-]"),
                );
            }
            if m.accel_channels[..i].contains(ch) {
                c.push(
                    format!("machines.{id}.accel_channels[{i}]"),
                    format!("\"{ch}\": duplicate channel"),
                );
            }
        }
        let angle_source = match m.angle_source.as_str() {
            "encoder" => AngleSource::Encoder,
            "tacho" => {
                let ppr = c.range_u64(&key("tacho_ppr"), m.tacho_ppr, 1, 10_000);
                AngleSource::Tacho {
                    pulses_per_rev: ppr as u32,
                }
            }
            other => {
                c.push(
                    key("angle_source"),
                    format!("\"{other}\": allowed values are \"encoder\", \"tacho\""),
                );
                AngleSource::Encoder
            }
        };
        let torque = match (m.torque_stream, m.torque_nm) {
            (true, t) => {
                let t = t.unwrap_or(0.0);
                c.range_f64(&key("torque_nm"), t, 0.0, 100_000.0, true);
                TorqueSource::Stream { initial_nm: t }
            }
            (false, Some(t)) => {
                c.range_f64(&key("torque_nm"), t, 0.0, 100_000.0, true);
                TorqueSource::Fixed { nm: t }
            }
            (false, None) => {
                c.push(
                    key("torque_nm"),
                    "missing: required when torque_stream = false (allowed 0 to 100000 N·m)",
                );
                TorqueSource::Fixed { nm: 0.0 }
            }
        };
        let smin = m.speed_min_hz;
        let smax = m.speed_max_hz;
        if !(smin.is_finite() && smax.is_finite() && smin > 0.0 && smin < smax && smax <= 1000.0) {
            c.push(
                key("speed_min_hz"),
                format!(
                    "window {smin} to {smax} Hz: allowed 0 < speed_min_hz < speed_max_hz ≤ 1000"
                ),
            );
        }
        if let Some(d) = &drive {
            let highest = d
                .characteristic_orders(&OrderOptions::default())
                .iter()
                .map(|o| o.order)
                .fold(0.0, f64::max);
            let nyquist = spr as f64 / 2.0;
            if spr.is_power_of_two() && nyquist < 1.25 * highest {
                c.push(
                    "analysis.samples_per_rev",
                    format!(
                        "{spr}: its Nyquist order {nyquist} is below 1.25 × {highest}, the highest characteristic order of machine {id}; allowed: a power of two ≥ {}",
                        ((2.5 * highest).ceil() as u64).next_power_of_two()
                    ),
                );
            }
        }
        let discs = drive.as_ref().map_or(1, |d| d.discs as u64);
        let pin_fault_discs = c.range_u64(&key("pin_fault_discs"), m.pin_fault_discs, 1, discs);
        let amplitude_scale = match m.amplitude_scale.as_str() {
            "model_units" => ScaleMode::ModelUnits,
            "learned" => {
                let n = c.range_u64(&key("learn_blocks"), m.learn_blocks, 1, 1000);
                ScaleMode::Learned { blocks: n as u32 }
            }
            other => {
                c.push(
                    key("amplitude_scale"),
                    format!("\"{other}\": allowed values are \"model_units\", \"learned\""),
                );
                ScaleMode::ModelUnits
            }
        };
        if let Some(drive) = drive {
            machines.push(MachineSettings {
                pin_fault_discs: pin_fault_discs as usize,
                amplitude_scale,
                id: id.clone(),
                drive_name: m.drive.clone(),
                drive,
                accel_channels: m.accel_channels.clone(),
                angle_source,
                torque,
                speed_min_hz: smin,
                speed_max_hz: smax,
            });
        }
    }

    if !c.problems.is_empty() {
        return Err(c.problems);
    }
    Ok(Settings {
        zenoh: ZenohSettings {
            prefix: z.prefix.clone(),
            mode,
            listen: z.listen.clone(),
            connect: z.connect.clone(),
            zenoh_config,
            alarm_encoding,
            instance: z.instance.clone(),
        },
        ingest: IngestSettings {
            max_batch_samples,
            reject_log_interval_s,
        },
        analysis: AnalysisSettings {
            samples_per_rev: spr as usize,
            revs_per_block: revs as usize,
            overlap,
            window,
            band_bins: band_bins as usize,
            average_alpha,
        },
        thresholds: ThresholdSettings {
            alert_factor: alert.unwrap_or(2.0),
            danger_factor: danger.unwrap_or(4.0),
            speed_bin_hz,
            torque_bin_nm,
        },
        alarms: AlarmSettings {
            on_delay_blocks: on_delay as u32,
            off_delay_blocks: off_delay as u32,
            hysteresis,
            latching: al.latching,
            no_data_timeout_s: no_data,
            history_len: history_len as usize,
        },
        queues: QueueSettings {
            ingest: q_ingest as usize,
            spectrum: q_spectrum as usize,
            alarm: q_alarm as usize,
        },
        metrics: MetricsSettings {
            enabled: raw.metrics.enabled,
            bind,
        },
        logging: LoggingSettings {
            level,
            json: raw.logging.json,
        },
        machines,
    })
}

impl Settings {
    /// The embedded defaults, validated (what `cyclomon demo` runs on).
    pub fn defaults() -> Result<Self, ConfigError> {
        load_with_env(None, &HashMap::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn serde_defaults_match_the_documented_example_machine() {
        let text = r#"drive = "fca25g29"
accel_channels = ["a1"]
torque_nm = 20.0"#;
        let m: RawMachine = toml::from_str(text).expect("parses");
        let defaults: toml::Table = toml::from_str(DEFAULT_CONFIG_TOML).expect("parses");
        let ex = &defaults["machines"]["drive1"];
        assert_eq!(ex["angle_source"].as_str(), Some(m.angle_source.as_str()));
        assert_eq!(ex["tacho_ppr"].as_integer(), Some(m.tacho_ppr as i64));
        assert_eq!(ex["torque_stream"].as_bool(), Some(m.torque_stream));
        assert_eq!(ex["speed_min_hz"].as_float(), Some(m.speed_min_hz));
        assert_eq!(ex["speed_max_hz"].as_float(), Some(m.speed_max_hz));
    }

    #[test]
    fn factors_parse_as_numbers_or_decibels() {
        assert_eq!(parse_factor(&RawFactor::Number(2.0)), Ok(2.0));
        let f = parse_factor(&RawFactor::Text("20 dB".into())).expect("dB");
        assert!((f - 10.0).abs() < 1e-12);
        let f = parse_factor(&RawFactor::Text("6dB".into())).expect("dB");
        assert!((f - 1.9952623149688795).abs() < 1e-12);
        assert!(parse_factor(&RawFactor::Text("loud".into())).is_err());
    }

    #[test]
    fn loopback_endpoints_are_recognised() {
        assert!(endpoint_is_loopback("tcp/127.0.0.1:7447"));
        assert!(endpoint_is_loopback("tcp/[::1]:7447"));
        assert!(endpoint_is_loopback("tcp/localhost:7447"));
        assert!(!endpoint_is_loopback("tcp/0.0.0.0:7447"));
        assert!(!endpoint_is_loopback("tcp/[::]:7447"));
    }
}
