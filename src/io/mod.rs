//! Files in and out: recordings (CSV, WAV) and PNG plots.
//!
//! * [`recording`]: [`Recording`](recording::Recording), the in-memory form of a
//!   recording (uniform samples, several channels).
//! * [`plot`]: line, stem and point charts with labelled axes, written as PNG with
//!   an embedded font (no system fonts needed).

pub mod heatmap;
pub mod plot;
pub mod read;
pub mod recording;
pub mod write;
