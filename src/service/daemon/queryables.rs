//! What the daemon answers, per machine (docs/reference.md §5): the status and the alarm
//! history queryables, read from the snapshot the machine's worker keeps, and the
//! acknowledgement key, both as a put (fire and forget) and as a query (answered with
//! the `AcknowledgementResult`), handed to the worker through its control queue.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use prost::Message;
use zenoh::Session;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};

use super::worker::{Control, MachineHandle, Shared, lock};
use super::{DaemonError, transport};
use crate::service::clock::now_ns;
use crate::service::codec::{decode_protobuf, encode_history, encode_status, protobuf_encoding};
use crate::service::config::AlarmEncoding;
use crate::service::keys::Topics;
use crate::service::metrics::Metrics;
use crate::service::proto::{Acknowledgement, AcknowledgementResult, AlarmHistory, names};

/// The declared queryables and acknowledgement subscribers of every machine.
pub(super) struct Answers {
    /// Per machine: status, alarm history, acknowledgement.
    pub queryables: Vec<Queryable<()>>,
    /// Per machine: the acknowledgement put subscriber.
    pub ack_subscribers: Vec<Subscriber<()>>,
}

/// Declares, machine after machine, the status and history queryables and the
/// acknowledgement subscriber and queryable; status and history answer in `encoding`.
pub(super) async fn declare_queryables(
    session: &Session,
    topics: &Topics,
    machines: &[MachineHandle],
    metrics: &Arc<Metrics>,
    encoding: AlarmEncoding,
) -> Result<Answers, DaemonError> {
    let mut queryables = Vec::new();
    let mut ack_subscribers = Vec::new();
    let rt = tokio::runtime::Handle::current();
    for m in machines {
        let status = move |s: &Mutex<Shared>| status_answer(s, encoding);
        queryables.push(snapshot_queryable(session, topics.status(&m.id), m, status).await?);
        let id = m.id.clone();
        let history = move |s: &Mutex<Shared>| history_answer(&id, s, encoding);
        let key = topics.alarm_history(&m.id);
        queryables.push(snapshot_queryable(session, key, m, history).await?);
        ack_subscribers.push(ack_subscriber(session, topics, m, metrics).await?);
        queryables.push(ack_queryable(session, topics, m, rt.clone()).await?);
    }
    Ok(Answers {
        queryables,
        ack_subscribers,
    })
}

/// A queryable on `key` that answers from the machine's snapshot with what `answer`
/// makes of it (`answer` takes the lock as briefly as it can).
async fn snapshot_queryable(
    session: &Session,
    key: String,
    m: &MachineHandle,
    answer: impl Fn(&Mutex<Shared>) -> (Vec<u8>, Encoding) + Send + Sync + 'static,
) -> Result<Queryable<()>, DaemonError> {
    let shared = Arc::clone(&m.shared);
    let key_of_reply = key.clone();
    session
        .declare_queryable(key.as_str())
        .callback(move |query| {
            let (bytes, enc) = answer(&shared);
            reply(&query, &key_of_reply, bytes, enc);
        })
        .await
        .map_err(|e| transport("declare_queryable", &key, e))
}

/// The machine's status, stamped with the time of the query.
fn status_answer(shared: &Mutex<Shared>, encoding: AlarmEncoding) -> (Vec<u8>, Encoding) {
    let mut st = lock(shared).status.clone();
    st.time_ns = now_ns();
    encode_status(&st, encoding)
}

/// The machine's last `alarms.history_len` alarms, oldest first.
fn history_answer(
    machine: &str,
    shared: &Mutex<Shared>,
    encoding: AlarmEncoding,
) -> (Vec<u8>, Encoding) {
    let h = AlarmHistory {
        machine: machine.to_string(),
        alarms: lock(shared).history.iter().cloned().collect(),
    };
    encode_history(&h, encoding)
}

/// An acknowledgement put: handed to the worker if its control queue has room (a full
/// queue counts a `control` drop), a bad payload logged.
async fn ack_subscriber(
    session: &Session,
    topics: &Topics,
    m: &MachineHandle,
    metrics: &Arc<Metrics>,
) -> Result<Subscriber<()>, DaemonError> {
    let ctl = m.control.clone();
    let id = m.id.clone();
    let ack_metrics = Arc::clone(metrics);
    session
        .declare_subscriber(topics.alarm_ack(&m.id))
        .callback(move |sample| {
            let enc = sample.encoding().to_string();
            let payload = sample.payload().to_bytes();
            match parse_ack(&enc, &payload) {
                Ok((indicator, who)) => {
                    let c = Control::Ack {
                        indicator,
                        who,
                        reply: None,
                    };
                    if ctl.try_send(c).is_err() {
                        ack_metrics
                            .queue_dropped
                            .with_label_values(&[&id, "control"])
                            .inc();
                    }
                }
                Err(e) => {
                    tracing::warn!(machine = %id, error = %e, "Acknowledgement refused.")
                }
            }
        })
        .await
        .map_err(|e| transport("declare_subscriber", &topics.alarm_ack(&m.id), e))
}

/// An acknowledgement query: answered, on the runtime `rt`, with what the worker cleared
/// or why not (a bad payload, a full control queue, no answer within 5 s).
async fn ack_queryable(
    session: &Session,
    topics: &Topics,
    m: &MachineHandle,
    rt: tokio::runtime::Handle,
) -> Result<Queryable<()>, DaemonError> {
    let ctl = m.control.clone();
    session
        .declare_queryable(topics.alarm_ack(&m.id))
        .callback(move |query| {
            let enc = query.encoding().map(|e| e.to_string()).unwrap_or_default();
            let payload = query
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let parsed = parse_ack(&enc, &payload);
            let ctl = ctl.clone();
            rt.spawn(async move {
                let result = match parsed {
                    Err(e) => AcknowledgementResult {
                        cleared: vec![],
                        error: e,
                    },
                    Ok((indicator, who)) => {
                        let (tx, rx) = tokio::sync::oneshot::channel();
                        let c = Control::Ack {
                            indicator,
                            who,
                            reply: Some(tx),
                        };
                        if ctl.try_send(c).is_err() {
                            AcknowledgementResult {
                                cleared: vec![],
                                error: "the machine's worker is busy; try again".into(),
                            }
                        } else {
                            match tokio::time::timeout(Duration::from_secs(5), rx).await {
                                Ok(Ok(r)) => r,
                                _ => AcknowledgementResult {
                                    cleared: vec![],
                                    error: "the machine's worker did not answer".into(),
                                },
                            }
                        }
                    }
                };
                let _ = query
                    .reply(query.key_expr().clone(), result.encode_to_vec())
                    .encoding(protobuf_encoding(names::ACKNOWLEDGEMENT_RESULT))
                    .await;
            });
        })
        .await
        .map_err(|e| transport("declare_queryable", &topics.alarm_ack(&m.id), e))
}

/// Replies on the queryable's own `key`, not the query's: replies to a wildcard query
/// (`cyclomon/*/status`) from several machines must have distinct keys, or the getter's
/// consolidation keeps only one of them (issue 12).
fn reply(query: &Query, key: &str, bytes: Vec<u8>, enc: Encoding) {
    if let Err(e) = query.reply(key, bytes).encoding(enc).wait() {
        tracing::debug!(error = %e, key = %query.key_expr(), "Reply failed.");
    }
}

/// An acknowledgement payload: protobuf `Acknowledgement`, JSON `{"indicator": …,
/// "operator": …}`, or empty (every latched indicator). Returns (indicator, who).
pub fn parse_ack(encoding: &str, payload: &[u8]) -> Result<(Option<String>, String), String> {
    if payload.is_empty() {
        return Ok((None, String::new()));
    }
    if encoding.starts_with("application/json") || encoding.starts_with("text/json") {
        let v: serde_json::Value = serde_json::from_slice(payload)
            .map_err(|e| format!("acknowledgement: not valid JSON: {e}"))?;
        let indicator = v["indicator"]
            .as_str()
            .filter(|s| !s.is_empty())
            .map(String::from);
        let who = v["operator"].as_str().unwrap_or("").to_string();
        return Ok((indicator, who));
    }
    let a: Acknowledgement = decode_protobuf(encoding, names::ACKNOWLEDGEMENT, payload)
        .map_err(|e| format!("acknowledgement: {e}"))?;
    let indicator = (!a.indicator.is_empty()).then_some(a.indicator);
    Ok((indicator, a.operator))
}
