//! A recording in memory: uniformly sampled channels of one machine.
//!
//! This is what `cyclomon simulate` writes and `cyclomon analyze` reads, as the
//! CSV of docs/reference.md §3 (`time_s, accel_m_s2 | accel_<ch>_m_s2…, angle_rad, tacho_v,
//! torque_nm`) or as WAV with a channel map.

/// One acceleration channel.
#[derive(Debug, Clone, PartialEq)]
pub struct AccelChannel {
    /// Channel name: empty for the single column `accel_m_s2`, else the `<ch>` of
    /// `accel_<ch>_m_s2`.
    pub name: String,
    /// Acceleration [m/s², or model units for simulated data].
    pub values: Vec<f64>,
}

impl AccelChannel {
    /// The CSV column name of this channel.
    pub fn column_name(&self) -> String {
        if self.name.is_empty() {
            "accel_m_s2".to_owned()
        } else {
            format!("accel_{}_m_s2", self.name)
        }
    }
}

/// Uniformly sampled channels sharing one time base: sample k is at
/// `start_s + k / sample_rate_hz`.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Sample rate [Hz], > 0.
    pub sample_rate_hz: f64,
    /// Time of the first sample [s].
    pub start_s: f64,
    /// One or more acceleration channels.
    pub accel: Vec<AccelChannel>,
    /// Input-shaft angle from an encoder [rad], wrapped or unwrapped.
    pub angle_rad: Option<Vec<f64>>,
    /// Analog tacho signal [V].
    pub tacho_v: Option<Vec<f64>>,
    /// Input torque [N·m].
    pub torque_nm: Option<Vec<f64>>,
}

impl Recording {
    /// Number of samples (of the first acceleration channel; all channels are equally long).
    pub fn len(&self) -> usize {
        self.accel.first().map_or(0, |c| c.values.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Time of sample `k` [s].
    pub fn time_s(&self, k: usize) -> f64 {
        self.start_s + k as f64 / self.sample_rate_hz
    }

    /// Duration covered by the samples, `len / fs` [s].
    pub fn duration_s(&self) -> f64 {
        self.len() as f64 / self.sample_rate_hz
    }
}

impl From<crate::model::simulator::Simulation> for Recording {
    /// A simulated record with one accel channel, the angle and the (constant) torque.
    fn from(sim: crate::model::simulator::Simulation) -> Self {
        let n = sim.accel.len();
        Self {
            sample_rate_hz: sim.fs_hz,
            start_s: 0.0,
            accel: vec![AccelChannel {
                name: String::new(),
                values: sim.accel,
            }],
            angle_rad: Some(sim.angle_rad),
            tacho_v: None,
            torque_nm: Some(vec![sim.torque_nm; n]),
        }
    }
}
