//! Healthy blocks → a calibration file, for a machine's pipeline settings: the one
//! builder that `cyclomon calibrate` (blocks of recordings) and the daemon's
//! commissioning (blocks collected online, `machines.ID.learn`) both call, so that the
//! two make the same statistics and the same file
//! ([`crate::monitor::calibration_file::build`], docs/calibration.md).
//!
//! The model that fills in bins with too few blocks is the settings' own
//! ([`PipelineSettings::model`], with whatever SDOF the caller put there), run at the
//! bin centre through the same analysis chain as the data ([`PipelineSettings::baseline`]),
//! at `nominal_torque_nm` for a calibration without torque.

use super::settings::PipelineSettings;
use crate::monitor::calibration_file::{
    self, AnalysisInfo, BuildInput, CalibrationFile, HealthyBlock, ModelInfo, SourceInfo,
    TorqueCoverage,
};
use crate::monitor::{BaselineSource, CalibrationError, OperatingPoint};

/// What a calibration is made of besides the pipeline settings.
#[derive(Debug, Clone)]
pub struct CalibrationRequest {
    /// The machine's id (in the file, and its id's first part).
    pub machine: String,
    /// The creation time, RFC 3339 UTC.
    pub created: String,
    pub torque: TorqueCoverage,
    /// Per-block false-alarm probability of the machine's alert.
    pub pfa: f64,
    /// How the settings' SDOF was found: `identified` or `configured`.
    pub sdof_source: String,
    /// The torque the model runs at when the data had none [N·m].
    pub nominal_torque_nm: Option<f64>,
    /// The accelerometer's sample rate [Hz] (the model runs at it).
    pub sample_rate_hz: f64,
    /// Per run (a recording, or a segment collected online): what it is and its healthy
    /// blocks in order, values in the order of the settings' indicators.
    pub runs: Vec<(SourceInfo, Vec<HealthyBlock>)>,
}

/// The analysis settings a calibration holds for, as the file states them.
pub fn analysis_info(ps: &PipelineSettings) -> AnalysisInfo {
    let alpha = match ps.averaging {
        crate::dsp::spectrum::Averaging::Exponential { alpha } => alpha,
        _ => 1.0,
    };
    AnalysisInfo {
        samples_per_rev: ps.samples_per_rev,
        revs_per_block: ps.revs_per_block,
        overlap: ps.overlap,
        window: ps.window.as_str().to_string(),
        band_bins: ps.band_bins,
        average_alpha: alpha,
    }
}

/// Builds the calibration of `req`'s blocks under `ps` (its bins, factors, baseline floor,
/// analysis and model).
pub fn build_calibration(
    ps: &PipelineSettings,
    req: CalibrationRequest,
) -> Result<CalibrationFile, CalibrationError> {
    let names: Vec<String> = ps.orders.iter().map(|o| o.name.clone()).collect();
    let baseline = ps.baseline(req.sample_rate_hz);
    let nominal = req.nominal_torque_nm;
    let model = |c: &OperatingPoint| -> Result<Vec<f64>, CalibrationError> {
        let at = OperatingPoint::new(c.speed_hz, nominal.unwrap_or(c.torque_nm));
        let named = baseline.baseline(&at)?;
        Ok(names
            .iter()
            .map(|n| named.iter().find(|(m, _)| m == n).map_or(0.0, |(_, v)| *v))
            .collect())
    };
    let input = BuildInput {
        machine: req.machine,
        drive: ps.machine.drive.clone(),
        created: req.created,
        torque: req.torque,
        bins: ps.cache.bins,
        analysis: analysis_info(ps),
        indicators: names.clone(),
        pfa: req.pfa,
        factors: ps.cache.factors,
        baseline_floor_ratio: ps.cache.baseline_floor_ratio,
        model: ModelInfo {
            fn_hz: ps.model.sdof.natural_hz,
            zeta: ps.model.sdof.damping_ratio,
            stiffness_n_per_m: ps.model.sdof.stiffness_n_per_m,
            scale: 1.0,
            sdof_source: req.sdof_source,
            nominal_torque_nm: nominal,
        },
        runs: req.runs,
    };
    calibration_file::build(input, &model)
}
