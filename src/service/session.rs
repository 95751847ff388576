//! The Zenoh session: configuration from [`ZenohSettings`] (or a Zenoh JSON5 file), opening,
//! and the few put helpers every sender shares.
//!
//! Defaults (docs/reference.md §5): peer mode, multicast scouting off, loopback endpoints only — the
//! daemon (`run`, `demo`) listens on `tcp/127.0.0.1:7447`; the clients (`watch`, `status`,
//! `simulate --publish`, `replay`) listen nowhere and connect to `tcp/127.0.0.1:7447` unless
//! given `--connect ENDPOINT`. A deployment sets `zenoh.zenoh_config` to a Zenoh JSON5 file
//! (client mode to a router, TLS, access control); that file then configures the session.
//!
//! Zenoh 1.10 facts this relies on (checked against its source): `zenoh::open` needs a
//! multi-thread tokio runtime; a listen endpoint that cannot be bound makes `open` fail
//! (`listen/exit_on_failure` defaults to true), so a port in use is an error at start; a
//! peer with a `connect` endpoint opens at once and keeps retrying in the background
//! (`connect/timeout_ms` peer default -1, `exit_on_failure` false); publishers default to
//! congestion control `Drop`, so alarms are put with `Block` and high priority. A client
//! with `connect/timeout_ms` -1 retries in `open` without end, so the daemon in client mode
//! waits [`CLIENT_CONNECT_TIMEOUT_MS`] for its router and then fails (exit 1).

use std::path::Path;

use prost::Message;
use zenoh::Session;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SourceInfo;

use super::codec::{encode_alarm, protobuf_encoding};
use super::config::{AlarmEncoding, ZenohMode, ZenohSettings, endpoint_is_loopback};
use super::proto::Alarm;
use crate::error::{Classify, ExitCode};

/// How long the daemon in client mode (`zenoh.mode = "client"`) waits at start for its
/// router [ms] before `open` fails.
pub const CLIENT_CONNECT_TIMEOUT_MS: i64 = 5000;

/// Where the clients connect unless told otherwise.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Why a session could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// A setting Zenoh refused (a config error: exit 64).
    #[error("zenoh config {key} = {value}: {detail}")]
    Config {
        key: String,
        value: String,
        detail: String,
    },
    /// The JSON5 file could not be read or parsed (exit 64).
    #[error("{path}: not a usable Zenoh configuration: {detail}")]
    File { path: String, detail: String },
    /// `zenoh::open` failed (e.g. a listen port in use, no router in client mode): exit 1.
    #[error(
        "cannot open the Zenoh session: {detail} (a listen port in use? a router unreachable in client mode?)"
    )]
    Open { detail: String },
    /// A declaration or put failed on an open session (exit 1).
    #[error("zenoh {what} on {key}: {detail}")]
    Transport {
        what: &'static str,
        key: String,
        detail: String,
    },
}

impl Classify for SessionError {
    fn exit_code(&self) -> ExitCode {
        match self {
            Self::Config { .. } | Self::File { .. } => ExitCode::Usage,
            Self::Open { .. } | Self::Transport { .. } => ExitCode::Runtime,
        }
    }
}

fn insert(config: &mut zenoh::Config, key: &str, value: String) -> Result<(), SessionError> {
    config
        .insert_json5(key, &value)
        .map_err(|e| SessionError::Config {
            key: key.to_string(),
            value,
            detail: e.to_string(),
        })
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// Reads a Zenoh JSON5 configuration file.
pub fn config_from_file(path: &Path) -> Result<zenoh::Config, SessionError> {
    zenoh::Config::from_file(path).map_err(|e| SessionError::File {
        path: path.display().to_string(),
        detail: e.to_string(),
    })
}

/// The daemon's session configuration.
pub fn daemon_config(z: &ZenohSettings) -> Result<zenoh::Config, SessionError> {
    if let Some(path) = &z.zenoh_config {
        tracing::info!(path = %path.display(), "Zenoh configured from file; zenoh.mode/listen/connect ignored.");
        return config_from_file(path);
    }
    let mut c = zenoh::Config::default();
    insert(&mut c, "mode", format!("\"{}\"", z.mode.as_str()))?;
    insert(&mut c, "scouting/multicast/enabled", "false".into())?;
    insert(&mut c, "listen/endpoints", json_list(&z.listen))?;
    insert(&mut c, "connect/endpoints", json_list(&z.connect))?;
    for ep in z.listen.iter().chain(&z.connect) {
        if !endpoint_is_loopback(ep) {
            tracing::warn!(endpoint = %ep, "Zenoh endpoint is not on loopback, as configured.");
        }
    }
    if z.mode == ZenohMode::Client {
        // Wait a little for a router that starts at the same time as we do (systemd
        // ordering), but not forever: with -1 `open` retried without end and the daemon hung
        // at start with no message. After the wait `open` fails (exit 1) and systemd's
        // Restart=on-failure tries again.
        insert(
            &mut c,
            "connect/timeout_ms",
            CLIENT_CONNECT_TIMEOUT_MS.to_string(),
        )?;
    }
    Ok(c)
}

/// A client session configuration (`watch`, `status`, the simulator): peer mode, multicast
/// scouting off, listening nowhere, connecting to `connect` (default [`DEFAULT_ENDPOINT`]);
/// or the given Zenoh JSON5 file, with `connect` (when given) replacing its endpoints.
pub fn client_config(
    connect: Option<&str>,
    zenoh_config: Option<&Path>,
) -> Result<zenoh::Config, SessionError> {
    let mut c = match zenoh_config {
        Some(p) => config_from_file(p)?,
        None => {
            let mut c = zenoh::Config::default();
            insert(&mut c, "mode", "\"peer\"".into())?;
            insert(&mut c, "scouting/multicast/enabled", "false".into())?;
            insert(&mut c, "listen/endpoints", "[]".into())?;
            c
        }
    };
    if zenoh_config.is_none() || connect.is_some() {
        let ep = connect.unwrap_or(DEFAULT_ENDPOINT).to_string();
        insert(&mut c, "connect/endpoints", json_list(&[ep]))?;
    }
    Ok(c)
}

/// Opens a session (needs the multi-thread tokio runtime).
pub async fn open(config: zenoh::Config) -> Result<Session, SessionError> {
    zenoh::open(config).await.map_err(|e| SessionError::Open {
        detail: e.to_string(),
    })
}

/// Puts a protobuf message with `application/protobuf;{schema}` (congestion control: Drop,
/// the publisher default — for sensor batches and spectra).
pub async fn put_protobuf<M: Message>(
    session: &Session,
    key: &str,
    schema: &str,
    msg: &M,
) -> Result<(), SessionError> {
    session
        .put(key, msg.encode_to_vec())
        .encoding(protobuf_encoding(schema))
        .await
        .map_err(|e| SessionError::Transport {
            what: "put",
            key: key.to_string(),
            detail: e.to_string(),
        })
}

/// Puts an alarm reliably: congestion control `Block`, priority `InteractiveHigh`, in the
/// configured encoding, with the session's id as the sample's source info (what a client
/// matches against the daemon's liveliness token, [`super::trust`]). Call it from a task of
/// its own: a stalled subscriber can block it for seconds.
pub async fn put_alarm(
    session: &Session,
    key: &str,
    alarm: &Alarm,
    form: AlarmEncoding,
) -> Result<(), SessionError> {
    let (bytes, encoding) = encode_alarm(alarm, form);
    session
        .put(key, bytes)
        .encoding(encoding)
        // The source sequence number is the alarm counter's low 32 bits (it is informative).
        .source_info(SourceInfo::new(session.id(), alarm.alarm_sequence as u32))
        .congestion_control(CongestionControl::Block)
        .priority(Priority::InteractiveHigh)
        .await
        .map_err(|e| SessionError::Transport {
            what: "put",
            key: key.to_string(),
            detail: e.to_string(),
        })
}

/// The multi-thread tokio runtime every async command runs on (`zenoh::open` panics on a
/// current-thread runtime).
pub fn runtime() -> Result<tokio::runtime::Runtime, SessionError> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| SessionError::Open {
            detail: format!("cannot start the tokio runtime: {e}"),
        })
}
