//! The configuration as written: one serde type per section (`deny_unknown_fields`), with
//! the serde defaults of the optional machine keys. Nothing here is checked beyond its type;
//! [`super::validate`] turns a [`RawConfig`] into [`super::Settings`].

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Deserialize;

use crate::monitor::FactorRepr;

/// Sections of the top level.
pub(super) const SECTIONS: [&str; 11] = [
    "zenoh",
    "ingest",
    "analysis",
    "thresholds",
    "alarms",
    "queues",
    "publish",
    "metrics",
    "logging",
    "state",
    "machines",
];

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
    pub max_future_s: f64,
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

/// `[thresholds]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawThresholds {
    /// A number (`2.0`) or amplitude decibels (`"6 dB"`), parsed by validation.
    pub alert: FactorRepr,
    pub danger: FactorRepr,
    pub speed_bin_hz: f64,
    pub torque_bin_nm: f64,
    pub noise_floor_blocks: u64,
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

/// `[publish]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPublish {
    pub alarm_cache: u64,
    pub alarm_heartbeat_s: f64,
}

/// `[metrics]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMetrics {
    pub enabled: bool,
    pub bind: String,
}

/// `[state]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawState {
    /// A directory, `""` (the service manager's `$STATE_DIRECTORY`, else none) or `"none"`.
    pub dir: String,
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
    /// Encoder angle [deg] at which disc 1's eccentricity points at pin 1 (localisation).
    #[serde(default)]
    pub pin_offset_deg: f64,
    #[serde(default = "default_amplitude_scale")]
    pub amplitude_scale: String,
    #[serde(default = "default_learn_blocks")]
    pub learn_blocks: u64,
    /// A calibration file (`cyclomon calibrate`), relative to the config file.
    #[serde(default)]
    pub calibration: Option<String>,
    /// `[machines.ID.efficiency]`: efficiency monitoring (off when absent).
    #[serde(default)]
    pub efficiency: Option<RawEfficiencyMonitor>,
    /// `machines.ID.learn`: commissioning in the daemon (off when absent).
    #[serde(default)]
    pub learn: Option<RawLearn>,
    /// The resonance the envelope indicators demodulate around [Hz] (default: the model's).
    #[serde(default)]
    pub resonance_hz: Option<f64>,
    /// `[machines.ID.tacholess]`: the estimator of `angle_source = "tacholess"`.
    #[serde(default)]
    pub tacholess: Option<RawTacholess>,
}

/// `[machines.ID.tacholess]` as written; defaults in `dsp::tacholess` (the reference
/// order: the drive's mesh order, its number of housing pins).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTacholess {
    pub speed_hint_hz: Option<f64>,
    pub ref_order: Option<f64>,
    pub speed_tolerance: Option<f64>,
    /// Which of the machine's `accel_channels` carries the tracked line (default the first).
    pub channel: Option<String>,
}

/// `machines.ID.learn = { hours = H, min_blocks_per_bin = N, pfa = P }` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLearn {
    pub hours: Option<f64>,
    pub min_blocks_per_bin: Option<i64>,
    pub pfa: Option<f64>,
}

/// `[machines.ID.efficiency]` as written; defaults in `monitor::efficiency`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawEfficiencyMonitor {
    pub output_torque_nm: Option<f64>,
    pub alert_drop_points: Option<f64>,
    pub danger_drop_points: Option<f64>,
    pub steady_tolerance: Option<f64>,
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
    pub publish: RawPublish,
    pub metrics: RawMetrics,
    pub logging: RawLogging,
    pub state: RawState,
    /// By machine id, sorted.
    pub machines: BTreeMap<String, RawMachine>,
    /// Directory relative paths are taken from (the config file's, or `.`).
    pub base_dir: PathBuf,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::config::DEFAULT_CONFIG_TOML;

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
        assert_eq!(
            ex["pin_fault_discs"].as_integer(),
            Some(m.pin_fault_discs as i64)
        );
        assert_eq!(
            ex["amplitude_scale"].as_str(),
            Some(m.amplitude_scale.as_str())
        );
        assert_eq!(ex["learn_blocks"].as_integer(), Some(m.learn_blocks as i64));
        assert_eq!(ex["pin_offset_deg"].as_float(), Some(m.pin_offset_deg));
    }
}
