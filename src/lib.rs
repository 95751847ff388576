//! # cyclomon
//!
//! Condition monitoring for cycloidal gear drives. An accelerometer on the case and
//! an encoder (or tacho) on the input shaft go in; order spectra, condition
//! indicators and alarms come out.
//!
//! The library is laid out as the data flows. Everything except `service` is plain,
//! synchronous Rust without I/O or async, so it can be unit-tested against
//! analytic results and benchmarked on its own:
//!
//! | module    | what it holds                                                             | paper |
//! |-----------|---------------------------------------------------------------------------|-------|
//! | [`drive`] | geometry, reduction ratio, characteristic orders, internal loads, efficiency | §1–3 |
//! | [`model`] | motion profiles, event skeleton, SDOF kernel, simulator, scenarios, identification | §2, §4 |
//! | [`dsp`]   | order tracking: angle, angular resampling, order spectra and maps, indicators | §4.2 |
//! | [`io`]    | CSV / WAV recordings, PNG plots                                             |       |
//! | [`monitor`] | thresholds, calibration cache, alarm state machine, data quality, diagnosis |       |
//! | [`pipeline`] | one machine: sensor batches → order analysis → judged blocks and alarm records |  |
//! | [`service`] | the async edges: protobuf messages, config, Zenoh session, ingest, metrics HTTP |  |
//! | [`huge_pages`] | the binary's allocator: large blocks on transparent huge pages (fewer page faults) |  |
//!
//! ## Conventions
//!
//! * **Order** = events (or cycles) per revolution of the *input* shaft.
//! * Angles are radians unless a name ends in `_deg`; speeds in Hz (rev/s) unless a
//!   name says otherwise; forces in N; torques in N·m.
//! * Amplitudes of the signal model are in *model units* (paper Eq. 14 has no Δt
//!   factor, and k only scales), see [`model`].
//! * The paper has errors; the corrected model is the default everywhere and the
//!   printed form is an option. `docs/paper-corrections.md` lists where and why.

pub mod drive;
pub mod dsp;
pub mod error;
pub mod huge_pages;
pub mod io;
pub mod model;
pub mod monitor;
pub mod pipeline;
pub mod service;

/// Version string reported by `--version`, logs and `cyclomon_build_info`.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
