//! Order map: the RMS order spectrum of each block against the block's time and
//! speed (paper Figure 10), for a heat map.

use super::tracker::{RevBlock, SpeedStats};

/// One row of an order map: one block.
#[derive(Debug, Clone, PartialEq)]
pub struct OrderMapRow {
    pub start_time_s: f64,
    pub end_time_s: f64,
    pub speed: SpeedStats,
    pub direction: i8,
    /// RMS amplitude per bin (order = bin × resolution).
    pub amplitude_rms: Vec<f64>,
}

/// Orders × blocks.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OrderMap {
    /// Order resolution 1/R.
    pub resolution: f64,
    pub rows: Vec<OrderMapRow>,
}

impl OrderMap {
    pub fn new(resolution: f64) -> Self {
        Self {
            resolution,
            rows: Vec::new(),
        }
    }

    /// Appends the spectrum of `block`.
    pub fn push(&mut self, block: &RevBlock, amplitude_rms: &[f64]) {
        self.rows.push(OrderMapRow {
            start_time_s: block.start_time_s,
            end_time_s: block.end_time_s,
            speed: block.speed,
            direction: block.direction,
            amplitude_rms: amplitude_rms.to_vec(),
        });
    }

    /// Number of bins per row (0 when empty).
    pub fn bins(&self) -> usize {
        self.rows.first().map_or(0, |r| r.amplitude_rms.len())
    }
}
