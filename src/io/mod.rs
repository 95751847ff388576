//! Files in and out: recordings (CSV, WAV, MATLAB MAT in [`mat`], NI TDMS in [`tdms`]) and
//! PNG plots.
//!
//! * [`recording`]: [`Recording`](recording::Recording), the in-memory form of a
//!   recording (uniform samples, several channels).
//! * [`plot`]: line, stem and point charts with labelled axes, written as PNG with
//!   an embedded font (no system fonts needed).

pub mod heatmap;
pub mod layout;
pub mod mat;
mod mat73;
pub mod plot;
pub mod read;
pub mod recording;
pub mod tdms;
pub mod write;

/// Reads and validates a drive file (the parsing is [`crate::drive::DriveGeometry::from_toml_str`]).
pub fn read_drive(
    path: &std::path::Path,
) -> Result<crate::drive::DriveGeometry, crate::drive::DriveError> {
    let text = std::fs::read_to_string(path).map_err(|source| crate::drive::DriveError::Read {
        path: path.to_owned(),
        source,
    })?;
    crate::drive::DriveGeometry::from_toml_str(&text, path)
}
