//! The validated service-side settings: the `[zenoh]`, `[ingest]`, `[queues]`, `[metrics]`
//! and `[logging]` sections, and [`Settings`], the whole configuration the daemon runs on.
//! The sections the per-machine pipeline runs on (`[analysis]`, `[thresholds]`, `[alarms]`,
//! `[machines.ID]`) are the core's types of [`crate::pipeline::settings`].

use std::net::SocketAddr;
use std::path::PathBuf;

use crate::monitor::SettingsError;
use crate::pipeline::PipelineSettings;
use crate::pipeline::settings::{
    AlarmSettings, AnalysisSettings, MachineSettings, ThresholdSettings,
};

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
    /// How far a batch's last sample may lie ahead of the daemon's clock [s].
    pub max_future_s: f64,
}

/// `[queues]`, validated capacities.
#[derive(Debug, Clone, PartialEq)]
pub struct QueueSettings {
    pub ingest: usize,
    pub spectrum: usize,
    pub alarm: usize,
}

/// `[publish]`, validated: the alarm publisher's cache and heartbeat (docs/reference.md §5,
/// "Router outages and late joiners").
#[derive(Debug, Clone, PartialEq)]
pub struct PublishSettings {
    /// Alarms (acknowledgement events included) each machine's alarm publisher keeps for
    /// subscribers that join late or missed some.
    pub alarm_cache: usize,
    /// Period of the publisher's heartbeat, which announces its last alarm [s].
    pub alarm_heartbeat_s: f64,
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

/// `[state]`, validated: where each machine's state file is kept.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StateDir {
    /// `""`: the service manager's `$STATE_DIRECTORY` (systemd's `StateDirectory=`) if
    /// set when the daemon starts, else not persisted.
    FromServiceManager,
    /// `"none"`: not persisted.
    Off,
    /// A directory (absolute, or relative to the config file's directory).
    Dir(PathBuf),
}

/// `[state]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StateSettings {
    pub dir: StateDir,
}

impl StateSettings {
    /// The directory to keep the state in, given the process's `$STATE_DIRECTORY`
    /// (systemd may list several, separated by `:`; the first is taken).
    pub fn resolve(&self, state_directory: Option<&std::ffi::OsStr>) -> Option<PathBuf> {
        match &self.dir {
            StateDir::Dir(p) => Some(p.clone()),
            StateDir::Off => None,
            StateDir::FromServiceManager => state_directory
                .and_then(|v| v.to_str())
                .and_then(|v| v.split(':').find(|p| !p.is_empty()))
                .map(PathBuf::from),
        }
    }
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
    pub publish: PublishSettings,
    pub metrics: MetricsSettings,
    pub logging: LoggingSettings,
    pub state: StateSettings,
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
