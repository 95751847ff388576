//! The one place where the core's domain types meet the protobuf messages of
//! `proto/cyclomon/v1/`: sensor batches in (decoded at the edge, then made domain
//! batches for the pipeline), records out (alarm, status, indicator set, spectra).
//!
//! Conversions are field for field; what a message has beyond the record (the daemon's
//! instance and version, the reply time) is given by the caller.

use super::proto;
use crate::monitor::Level;
use crate::pipeline::{
    AlarmRecord, AngleBatch, BatchHeader, BlockRecord, PulseBatch, SampleBatch, ScaleState,
    StatusRecord,
};

fn header(sensor_id: String, sequence: u64, first_sample_ns: i64, rate: f64) -> BatchHeader {
    BatchHeader {
        sensor_id,
        sequence,
        first_sample_ns,
        sample_rate_hz: rate,
    }
}

impl From<proto::SampleBatch> for SampleBatch {
    fn from(b: proto::SampleBatch) -> Self {
        Self {
            header: header(b.sensor_id, b.sequence, b.first_sample_ns, b.sample_rate_hz),
            values: b.values,
        }
    }
}

impl From<proto::AngleBatch> for AngleBatch {
    fn from(b: proto::AngleBatch) -> Self {
        Self {
            header: header(b.sensor_id, b.sequence, b.first_sample_ns, b.sample_rate_hz),
            angle_rad: b.angle_rad,
        }
    }
}

impl From<proto::PulseBatch> for PulseBatch {
    fn from(b: proto::PulseBatch) -> Self {
        Self {
            header: header(b.sensor_id, b.sequence, b.first_sample_ns, b.sample_rate_hz),
            sample_count: b.sample_count,
            pulses_per_rev: b.pulses_per_rev,
            pulse_sample_index: b.pulse_sample_index,
        }
    }
}

impl proto::SampleBatch {
    /// The message of a domain batch, tagged with the quantity its key carries.
    pub fn from_domain(b: SampleBatch, quantity: proto::Quantity) -> Self {
        let h = b.header;
        Self {
            sensor_id: h.sensor_id,
            sequence: h.sequence,
            first_sample_ns: h.first_sample_ns,
            sample_rate_hz: h.sample_rate_hz,
            quantity: quantity as i32,
            values: b.values,
        }
    }
}

impl From<AngleBatch> for proto::AngleBatch {
    fn from(b: AngleBatch) -> Self {
        let h = b.header;
        Self {
            sensor_id: h.sensor_id,
            sequence: h.sequence,
            first_sample_ns: h.first_sample_ns,
            sample_rate_hz: h.sample_rate_hz,
            angle_rad: b.angle_rad,
        }
    }
}

impl From<PulseBatch> for proto::PulseBatch {
    fn from(b: PulseBatch) -> Self {
        let h = b.header;
        Self {
            sensor_id: h.sensor_id,
            sequence: h.sequence,
            first_sample_ns: h.first_sample_ns,
            sample_rate_hz: h.sample_rate_hz,
            sample_count: b.sample_count,
            pulses_per_rev: b.pulses_per_rev,
            pulse_sample_index: b.pulse_sample_index,
        }
    }
}

impl From<Level> for proto::Level {
    fn from(l: Level) -> Self {
        match l {
            Level::Ok => Self::Ok,
            Level::Alert => Self::Alert,
            Level::Danger => Self::Danger,
            Level::NotOk => Self::NotOk,
            Level::Inactive => Self::Inactive,
        }
    }
}

impl From<ScaleState> for proto::AmplitudeScale {
    fn from(s: ScaleState) -> Self {
        match s {
            ScaleState::ModelUnits => Self::ModelUnits,
            ScaleState::CalibrationFile => Self::CalibrationFile,
            ScaleState::Learning => Self::Learning,
            ScaleState::Learned => Self::Learned,
        }
    }
}

fn level(l: Level) -> i32 {
    proto::Level::from(l) as i32
}

impl From<&AlarmRecord> for proto::Alarm {
    fn from(a: &AlarmRecord) -> Self {
        Self {
            machine: a.machine.clone(),
            indicator: a.indicator.clone(),
            order: a.order,
            suspects: a.suspects.clone(),
            level: level(a.level),
            previous_level: level(a.previous_level),
            value: a.value,
            alert: a.alert,
            danger: a.danger,
            speed_hz: a.speed_hz,
            torque_nm: a.torque_nm,
            operating_point: a.operating_point.clone(),
            block_start_ns: a.block_start_ns,
            block_end_ns: a.block_end_ns,
            calibration_id: a.calibration_id.clone(),
            scale: proto::AmplitudeScale::from(a.scale) as i32,
            time_ns: a.time_ns,
            reason: match (&a.acknowledgement, a.reason) {
                (Some(_), _) => ACKNOWLEDGED.to_string(),
                (None, r) => r.map(|r| r.as_str().to_string()).unwrap_or_default(),
            },
            alarm_sequence: a.alarm_sequence,
            latched: a.latched,
            operator: a
                .acknowledgement
                .as_ref()
                .map(|k| k.operator.clone())
                .unwrap_or_default(),
            cleared: a
                .acknowledgement
                .as_ref()
                .map(|k| k.cleared.clone())
                .unwrap_or_default(),
            // Named by the publisher and the history queryable, which know the session.
            instance: String::new(),
            daemon_zid: String::new(),
            evidence: a
                .evidence
                .iter()
                .map(|e| proto::Evidence {
                    indicator: e.indicator.clone(),
                    level: level(e.level),
                    value: e.value,
                    alert: e.alert,
                    danger: e.danger,
                    over_alert_db: e.over_alert_db,
                })
                .collect(),
            score: a.score,
            explanation: a.explanation.clone(),
            locations: a.locations.iter().map(location).collect(),
        }
    }
}

/// The `reason` of the records an acknowledgement made (docs/reference.md §6).
pub const ACKNOWLEDGED: &str = "acknowledged";

/// The `Status` message of a machine's state, as `instance` answers it at `time_ns`.
pub fn status_message(s: &StatusRecord, instance: &str, time_ns: i64) -> proto::Status {
    proto::Status {
        machine: s.machine.clone(),
        instance: instance.to_string(),
        version: crate::VERSION.to_string(),
        time_ns,
        level: level(s.level),
        reason: s.reason.map(|r| r.as_str().to_string()).unwrap_or_default(),
        speed_hz: s.speed_hz,
        torque_nm: s.torque_nm,
        operating_point: s.operating_point.clone(),
        last_block_end_ns: s.last_block_end_ns,
        blocks_processed: s.blocks_processed,
        calibration_id: s.calibration_id.clone(),
        scale: proto::AmplitudeScale::from(s.scale) as i32,
        indicators: s
            .indicators
            .iter()
            .map(|i| proto::IndicatorStatus {
                indicator: i.indicator.clone(),
                order: i.order,
                suspects: i.suspects.clone(),
                level: level(i.level),
                value: i.value,
                alert: i.alert,
                danger: i.danger,
                since_ns: i.since_ns.unwrap_or(0),
                latched: i.latched,
                held_level: level(i.held),
            })
            .collect(),
        streams: Vec::new(),
        // Named by the status queryable, which knows the session.
        daemon_zid: String::new(),
        state: None,
        raised_components: s.findings.iter().map(|f| f.component.to_string()).collect(),
        warnings: s.warnings.clone(),
        // Set by the worker, which keeps the commissioning and hears of refused reloads.
        commissioning: None,
        reload_refused: String::new(),
        tacholess: s.tacholess.as_ref().map(|t| proto::TacholessStatus {
            speed_hint_hz: t.settings.speed_hint_hz,
            ref_order: t.settings.ref_order,
            speed_tolerance: t.settings.tolerance,
            channel: t.channel.clone(),
            estimates: t.status.estimates,
            failures: t.status.failures,
            locked: t.status.locked,
            speed_hz: t.status.speed_hz,
            speed_sd_hz: t.status.speed_sd_hz,
            angle_sd_rad: t.status.angle_sd_rad,
            line_snr_db: t.status.line_snr_db,
            overlap_misfit_rad: t.status.overlap_misfit_rad,
            last_error: t.status.last_error.clone(),
        }),
        localisation: s.localisation.as_ref().map(|l| proto::LocalisationStatus {
            reference_revolutions: l.reference_revolutions,
            reference_needed: l.reference_needed,
            recent_revolutions: l.recent_revolutions,
            families: l
                .families
                .iter()
                .map(|(family, o)| family_location(family, o))
                .collect(),
        }),
    }
}

/// The protobuf form of a located part.
fn location(l: &crate::pipeline::LocationRecord) -> proto::Location {
    proto::Location {
        family: l.family.clone(),
        index: l.index,
        candidates: l.candidates.clone(),
        angle_deg: l.angle_deg,
        confidence: l.confidence,
        statistic: l.statistic,
        limit: l.limit,
        false_alarm: l.false_alarm,
        averages: l.averages,
        period_revs: u32::try_from(l.period_revs).unwrap_or(u32::MAX),
        healthy: l.healthy.clone(),
    }
}

/// The protobuf form of a family's last localisation outcome.
fn family_location(
    family: &str,
    o: &crate::pipeline::localisation::LocateOutcome,
) -> proto::FamilyLocation {
    use crate::pipeline::localisation::LocateOutcome;
    let base = proto::FamilyLocation {
        family: family.to_owned(),
        statistic: f64::NAN,
        limit: f64::NAN,
        ..Default::default()
    };
    match o {
        LocateOutcome::Located(l) => proto::FamilyLocation {
            outcome: "located".into(),
            location: Some(location(l)),
            statistic: l.statistic,
            limit: l.limit,
            ..base
        },
        LocateOutcome::NotSignificant { statistic, limit } => proto::FamilyLocation {
            outcome: "not_significant".into(),
            statistic: *statistic,
            limit: *limit,
            ..base
        },
        LocateOutcome::NotTested(why) => proto::FamilyLocation {
            outcome: "not_tested".into(),
            reason: why.clone(),
            ..base
        },
    }
}

/// The `IndicatorSet` of one block of `machine`.
pub fn indicator_set(machine: &str, b: &BlockRecord) -> proto::IndicatorSet {
    proto::IndicatorSet {
        machine: machine.to_string(),
        block_sequence: b.sequence,
        block_start_ns: b.block_start_ns,
        block_end_ns: b.block_end_ns,
        speed_hz: b.speed_hz,
        torque_nm: b.torque_nm,
        operating_point: b.operating_point.clone(),
        calibration_id: b.calibration_id.clone(),
        indicators: b
            .indicators
            .iter()
            .map(|i| proto::Indicator {
                name: i.name.clone(),
                family: i.family.clone(),
                order: i.order,
                channel: i.channel.clone(),
                value: i.value,
                alert: i.alert,
                danger: i.danger,
                level: level(i.level),
            })
            .collect(),
        stream_origin_ns: b.origin_ns,
    }
}

/// The `OrderSpectrum` of every channel of one block of `machine`.
pub fn order_spectra(machine: &str, b: &BlockRecord) -> Vec<proto::OrderSpectrum> {
    b.spectra
        .iter()
        .map(|(channel, amp)| proto::OrderSpectrum {
            machine: machine.to_string(),
            channel: channel.clone(),
            block_sequence: b.sequence,
            block_start_ns: b.block_start_ns,
            block_end_ns: b.block_end_ns,
            revolutions: b.revolutions,
            speed_hz: b.speed_hz,
            torque_nm: b.torque_nm,
            order_resolution: b.order_resolution,
            amplitude_rms: amp.iter().map(|&v| v as f32).collect(),
        })
        .collect()
}
