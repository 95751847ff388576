//! The daemon's edges: the only async part of cyclomon (tokio multi-thread runtime, Zenoh).
//!
//! Data flow (docs/reference.md §1): Zenoh subscriber → [`ingest`] (decode at the edge, check,
//! count) → one bounded queue per machine → the per-machine pipeline on a worker thread
//! ([`crate::pipeline`], not here) → alarm / spectrum publishers ([`session`]) and [`metrics`].
//!
//! | module      | what it holds |
//! |-------------|---------------|
//! | [`proto`]   | the protobuf messages of `proto/cyclomon/v1/` and the JSON forms of alarms and status |
//! | [`codec`]   | payload ↔ message with the Zenoh encoding check |
//! | [`convert`] | protobuf ↔ the core's domain types (batches in; alarm, status, indicator records out) |
//! | [`clock`]   | the wall clock (`now_ns`) |
//! | [`daemon`] | the running daemon: session, subscribers, workers, publishers, queryables, shutdown |
//! | [`config`]  | `configs/cyclomon.toml` ← `--config FILE` ← `CYCLOMON__*` → validated [`config::Settings`] |
//! | [`keys`]    | the key expressions of docs/reference.md §5 |
//! | [`session`] | Zenoh session from the settings (peer, no multicast, loopback) and put helpers |
//! | [`ingest`]  | sensor subscribers → checked [`crate::pipeline::SensorEvent`]s in bounded queues |
//! | [`metrics`] | the Prometheus families of docs/reference.md §8 and the readiness flags |
//! | [`http`]    | `/metrics`, `/healthz`, `/readyz` |
//! | [`probe`]   | what a client learns of the daemons: liveliness tokens, status replies, a machine's view |
//! | [`trust`]   | whom a client believes: live daemon tokens, and a verdict on each alarm or status reply |
//! | [`alarm_order`] | what an alarm subscriber shows: each alarm once, in order, missed numbers named |
//! | [`source`]  | simulator or recording → paced sensor batches on Zenoh (`simulate --publish`, `replay`) |
//! | [`logging`] | `tracing` subscriber set-up (text or JSON lines) |
//! | [`notify`]  | systemd `sd_notify` (READY, RELOADING, STOPPING, STATUS) and the watchdog fed by worker heartbeats |
//!
//! Conventions: times in ns since the Unix epoch (UTC), sample rates in Hz, amplitudes RMS,
//! orders per input revolution. Backpressure is chosen at every edge and every drop is
//! counted with a reason.

pub mod alarm_order;
pub mod clock;
pub mod codec;
pub mod config;
pub mod convert;
pub mod daemon;
pub mod http;
pub mod ingest;
pub mod keys;
pub mod logging;
pub mod metrics;
pub mod notify;
pub mod probe;
pub mod proto;
pub mod session;
pub mod source;
pub mod state;
pub mod trust;
