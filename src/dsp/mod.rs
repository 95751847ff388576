//! Computed order tracking: vibration sampled in time → vibration sampled in shaft
//! angle → order spectra, order maps and indicators (paper §4.2, Figures 8, 10, 11).
//!
//! The data flow, one concept per file:
//!
//! | step | file | what it does |
//! |------|------|--------------|
//! | shaft angle | [`angle`] | encoder radians or counts (wrapped or not) → unwrapped angle |
//! | shaft angle | [`tacho`] | analog tacho → pulse times (threshold, hysteresis, sub-sample crossing) → angle by monotone cubic |
//! | shaft angle | [`tacholess`] | no encoder: a reference order's ridge in the STFT, then its phase → angle |
//! | resampling | [`resample`] | time samples → K samples per revolution, anti-aliased in the angle domain |
//! | streaming | [`tracker`] | [`OrderTracker`](tracker::OrderTracker): batches of any size → blocks of R whole revolutions |
//! | window | [`window`] | Hann (default), flat-top, rectangular; ENBW and main-lobe width |
//! | spectrum | [`spectrum`] | one block → RMS order spectrum; linear or exponential averaging |
//! | envelope | [`envelope`] | one block → envelope order spectrum of the band around the resonance |
//! | order map | [`ordermap`] | order spectra of successive blocks with time and speed (Figure 10) |
//! | order tracks | [`ordertrack`] | chosen orders' amplitude against time and speed, frames over the distance travelled (MATLAB `ordertrack`) |
//! | rpm map | [`rpmmap`] | frequency spectra sorted by shaft speed (MATLAB `rpmfreqmap`) |
//! | frequency | [`frequency`] | Welch frequency spectrum for constant-speed records (Figure 8) |
//! | peaks | [`peaks`] | largest local maxima of a spectrum |
//! | indicators | [`indicators`] | band RMS at the drive's characteristic orders, band RMS between orders, overall RMS |
//! | synchronous average | [`tsa`] | angle-domain average over a family's period of P revolutions, residual against a healthy average, energy-ratio test |
//! | chain | [`analysis`] | tracker → spectrum → averager → indicators in one place (`analyze` and the model baseline) |
//!
//! ## Conventions
//!
//! * **Order** = cycles per revolution of the *input* shaft. A block of R revolutions
//!   has order resolution 1/R; bin k is order k/R.
//! * **Amplitudes are RMS**: a sinusoid of peak amplitude A at order o reads A/√2 at
//!   bin o (and a band RMS around o reads A/√2 whatever the window's scalloping).
//! * Angles in radians, times in seconds, speeds in Hz (revolutions per second) of
//!   the input shaft.
//! * K (samples per revolution) is even; the order spectrum is reported up to
//!   0.4·K (the remaining band up to K/2 is the anti-aliasing filter's transition,
//!   the classic 2.56 factor of analysers).
//!
//! ## Hot path
//!
//! Stages are plain structs: `new(settings)` validates, plans FFTs and allocates;
//! `push`/`process` neither allocate (once warm) nor fail. Streaming equals batch:
//! every stage works sample by sample with state carried across calls, so the split
//! of the input into batches does not change a single output bit.
//!
//! ## Departures from the paper
//!
//! The paper (§4.2) resamples linearly at 4096 points per revolution without
//! anti-aliasing. We filter in the angle domain (dense cubic resampling, then a
//! cascade of half-band decimators), which is what makes orders above the angular
//! Nyquist vanish at every speed; with the paper's linear resampling they fold back.

pub mod analysis;
pub mod angle;
pub mod envelope;
pub mod frequency;
pub mod indicators;
pub mod ordermap;
pub mod ordertrack;
pub mod peaks;
pub mod plan;
pub mod resample;
pub mod rpmmap;
pub mod spectrum;
pub mod tacho;
pub mod tacholess;
pub mod tracker;
pub mod tsa;
pub mod window;

use crate::error::{Classify, ExitCode};

/// Invalid settings or data for the order-tracking core.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DspError {
    /// A setting is outside its allowed range.
    #[error("{name} = {value}: {allowed}")]
    OutOfRange {
        name: &'static str,
        value: String,
        allowed: String,
    },
    /// The data cannot be analysed (no pulses, no motion, too short, …).
    #[error("{0}")]
    Data(String),
}

impl Classify for DspError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::DataErr
    }
}

pub(crate) fn out_of_range(
    name: &'static str,
    value: impl std::fmt::Display,
    allowed: impl Into<String>,
) -> DspError {
    DspError::OutOfRange {
        name,
        value: value.to_string(),
        allowed: allowed.into(),
    }
}
