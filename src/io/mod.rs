//! Files in and out: recordings (CSV, WAV) and PNG plots.
//!
//! * [`plot`]: line, stem and point charts with labelled axes, written as PNG with
//!   an embedded font (no system fonts needed).

pub mod plot;
