//! Payload codecs at the Zenoh edge: protobuf (and JSON for alarms/status) ↔ messages,
//! with the Zenoh `Encoding` that every put carries (docs/reference.md §5).
//!
//! Protobuf payloads are tagged `application/protobuf;<full message name>`; a receiver
//! accepts `application/protobuf` with that schema or with none, and refuses anything
//! else (reason `encoding`) rather than guessing. Alarms and status can be JSON
//! (`application/json`, the forms of [`super::proto::AlarmJson`] / `StatusJson`); readers
//! accept both.

use prost::Message;
use zenoh::bytes::Encoding;

use super::config::AlarmEncoding;
use super::proto::{Alarm, AlarmHistory, AlarmJson, Status, StatusJson, names};

/// Why a payload was not turned into a message.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum CodecError {
    /// The Zenoh encoding is not the one expected.
    #[error("encoding \"{got}\": expected {expected}")]
    Encoding { got: String, expected: String },
    /// The bytes do not decode as the message.
    #[error("payload does not decode as {what}: {detail}")]
    Decode { what: &'static str, detail: String },
}

/// `application/protobuf;<schema>`.
pub fn protobuf_encoding(schema: &str) -> Encoding {
    Encoding::APPLICATION_PROTOBUF.with_schema(schema)
}

/// Checks an encoding (as Zenoh displays it) against `application/protobuf[;schema]`.
pub fn check_protobuf_encoding(encoding: &str, schema: &str) -> Result<(), CodecError> {
    let (id, got_schema) = encoding.split_once(';').unwrap_or((encoding, ""));
    if id == "application/protobuf" && (got_schema.is_empty() || got_schema == schema) {
        Ok(())
    } else {
        Err(CodecError::Encoding {
            got: encoding.to_string(),
            expected: format!("application/protobuf;{schema}"),
        })
    }
}

/// Decodes a protobuf message after checking the encoding.
pub fn decode_protobuf<M: Message + Default>(
    encoding: &str,
    schema: &'static str,
    bytes: &[u8],
) -> Result<M, CodecError> {
    check_protobuf_encoding(encoding, schema)?;
    M::decode(bytes).map_err(|e| CodecError::Decode {
        what: schema,
        detail: e.to_string(),
    })
}

/// The keys of docs/reference.md §6 that every alarm JSON object has: what [`encode_alarm`] writes
/// in the JSON form and `cyclomon watch --json` prints (both [`AlarmJson`], which adds
/// `suspects`, `operating_point`, `scale`, `reason`, `alarm_sequence` and `latched`). The
/// one list the tests check the JSON forms against.
pub const ALARM_JSON_KEYS: &[&str] = &[
    "machine",
    "indicator",
    "order",
    "suspect",
    "level",
    "previous_level",
    "value",
    "alert",
    "danger",
    "speed_hz",
    "torque_nm",
    "block_start_ns",
    "block_end_ns",
    "calibration_id",
    "time_ns",
];

/// Encodes an alarm in the configured form, with its encoding.
pub fn encode_alarm(alarm: &Alarm, form: AlarmEncoding) -> (Vec<u8>, Encoding) {
    match form {
        AlarmEncoding::Protobuf => (alarm.encode_to_vec(), protobuf_encoding(names::ALARM)),
        AlarmEncoding::Json => (
            serde_json::to_vec(&AlarmJson::from(alarm)).unwrap_or_default(),
            Encoding::APPLICATION_JSON,
        ),
    }
}

/// Decodes an alarm put as protobuf or JSON.
pub fn decode_alarm(encoding: &str, bytes: &[u8]) -> Result<Alarm, CodecError> {
    if is_json(encoding) {
        let j: AlarmJson = serde_json::from_slice(bytes).map_err(|e| CodecError::Decode {
            what: "Alarm (JSON)",
            detail: e.to_string(),
        })?;
        Alarm::try_from(&j).map_err(|e| CodecError::Decode {
            what: "Alarm (JSON)",
            detail: e.to_string(),
        })
    } else {
        decode_protobuf(encoding, names::ALARM, bytes)
    }
}

/// Encodes a status reply in the configured form.
pub fn encode_status(status: &Status, form: AlarmEncoding) -> (Vec<u8>, Encoding) {
    match form {
        AlarmEncoding::Protobuf => (status.encode_to_vec(), protobuf_encoding(names::STATUS)),
        AlarmEncoding::Json => (
            serde_json::to_vec(&StatusJson::from(status)).unwrap_or_default(),
            Encoding::APPLICATION_JSON,
        ),
    }
}

/// Decodes a status reply given as protobuf or JSON.
pub fn decode_status(encoding: &str, bytes: &[u8]) -> Result<Status, CodecError> {
    if is_json(encoding) {
        let j: StatusJson = serde_json::from_slice(bytes).map_err(|e| CodecError::Decode {
            what: "Status (JSON)",
            detail: e.to_string(),
        })?;
        Status::try_from(&j).map_err(|e| CodecError::Decode {
            what: "Status (JSON)",
            detail: e.to_string(),
        })
    } else {
        decode_protobuf(encoding, names::STATUS, bytes)
    }
}

/// Encodes an alarm history reply (always protobuf; JSON as an array of alarm objects).
pub fn encode_history(history: &AlarmHistory, form: AlarmEncoding) -> (Vec<u8>, Encoding) {
    match form {
        AlarmEncoding::Protobuf => (
            history.encode_to_vec(),
            protobuf_encoding(names::ALARM_HISTORY),
        ),
        AlarmEncoding::Json => {
            let alarms: Vec<AlarmJson> = history.alarms.iter().map(AlarmJson::from).collect();
            (
                serde_json::to_vec(&alarms).unwrap_or_default(),
                Encoding::APPLICATION_JSON,
            )
        }
    }
}

/// Decodes an alarm history reply: protobuf `AlarmHistory`, or JSON (an array of alarm
/// objects, `machine` taken from the first).
pub fn decode_history(encoding: &str, bytes: &[u8]) -> Result<AlarmHistory, CodecError> {
    if is_json(encoding) {
        let js: Vec<AlarmJson> = serde_json::from_slice(bytes).map_err(|e| CodecError::Decode {
            what: "AlarmHistory (JSON)",
            detail: e.to_string(),
        })?;
        let alarms = js
            .iter()
            .map(Alarm::try_from)
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| CodecError::Decode {
                what: "AlarmHistory (JSON)",
                detail: e.to_string(),
            })?;
        Ok(AlarmHistory {
            machine: alarms
                .first()
                .map(|a| a.machine.clone())
                .unwrap_or_default(),
            alarms,
        })
    } else {
        decode_protobuf(encoding, names::ALARM_HISTORY, bytes)
    }
}

fn is_json(encoding: &str) -> bool {
    encoding.split(';').next() == Some("application/json")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::proto::{Level, SampleBatch};

    #[test]
    fn protobuf_encoding_displays_with_schema_and_is_accepted() {
        let e = protobuf_encoding(names::SAMPLE_BATCH).to_string();
        assert_eq!(e, "application/protobuf;cyclomon.v1.SampleBatch");
        assert!(check_protobuf_encoding(&e, names::SAMPLE_BATCH).is_ok());
        assert!(check_protobuf_encoding("application/protobuf", names::SAMPLE_BATCH).is_ok());
        assert!(check_protobuf_encoding(&e, names::ANGLE_BATCH).is_err());
        assert!(check_protobuf_encoding("application/json", names::SAMPLE_BATCH).is_err());
        assert!(check_protobuf_encoding("zenoh/bytes", names::SAMPLE_BATCH).is_err());
    }

    #[test]
    fn garbage_does_not_decode() {
        let r = decode_protobuf::<SampleBatch>(
            "application/protobuf",
            names::SAMPLE_BATCH,
            &[0xff, 0xff, 0xff, 0xff],
        );
        assert!(matches!(r, Err(CodecError::Decode { .. })));
    }

    #[test]
    fn alarms_round_trip_in_both_forms() {
        let a = Alarm {
            machine: "m".into(),
            indicator: "mesh_1".into(),
            level: Level::Danger as i32,
            previous_level: Level::Alert as i32,
            scale: 1,
            ..Default::default()
        };
        for form in [AlarmEncoding::Protobuf, AlarmEncoding::Json] {
            let (bytes, enc) = encode_alarm(&a, form);
            let b = decode_alarm(&enc.to_string(), &bytes).expect("decodes");
            assert_eq!(b.level(), Level::Danger);
            assert_eq!(b.indicator, "mesh_1");
        }
    }
}
