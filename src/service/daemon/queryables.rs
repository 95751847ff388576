//! What the daemon answers, per machine (docs/reference.md §5): the status and the alarm
//! history queryables, read from the snapshot the machine's worker keeps, and the
//! acknowledgement key, both as a put (fire and forget) and as a query (answered with
//! the `AcknowledgementResult`), checked (one machine's literal key, a payload naming its
//! operator) and handed to the worker through its control queue; every refusal is logged
//! and counted in `cyclomon_acknowledgements_total{machine,outcome}`.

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
use crate::service::ingest::{Ingest, StreamTallies};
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
    ingest: &Ingest,
) -> Result<Answers, DaemonError> {
    let mut queryables = Vec::new();
    let mut ack_subscribers = Vec::new();
    let rt = tokio::runtime::Handle::current();
    // Every status and history names the answering session (issue 13.3).
    let zid = session.zid().to_string();
    for m in machines {
        let tallies = ingest.tallies(&m.id).unwrap_or_default();
        let z = zid.clone();
        let status = move |s: &Mutex<Shared>| status_answer(s, &tallies, &z, encoding);
        queryables.push(snapshot_queryable(session, topics.status(&m.id), m, status).await?);
        let id = m.id.clone();
        let z = zid.clone();
        let history = move |s: &Mutex<Shared>| history_answer(&id, s, &z, encoding);
        let key = topics.alarm_history(&m.id);
        queryables.push(snapshot_queryable(session, key, m, history).await?);
        ack_subscribers.push(ack_subscriber(session, topics, m, metrics).await?);
        queryables.push(ack_queryable(session, topics, m, metrics, rt.clone()).await?);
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

/// The machine's status with ingest's tally of its streams, stamped with the time of the
/// query and the daemon's session id `zid`.
fn status_answer(
    shared: &Mutex<Shared>,
    tallies: &StreamTallies,
    zid: &str,
    encoding: AlarmEncoding,
) -> (Vec<u8>, Encoding) {
    let mut st = lock(shared).status.clone();
    st.time_ns = now_ns();
    st.daemon_zid = zid.to_string();
    st.streams = tallies.snapshot();
    encode_status(&st, encoding)
}

/// The machine's last `alarms.history_len` alarms, oldest first, each naming the daemon
/// (its instance, as the status has it, and its session id `zid`) as the published ones do.
fn history_answer(
    machine: &str,
    shared: &Mutex<Shared>,
    zid: &str,
    encoding: AlarmEncoding,
) -> (Vec<u8>, Encoding) {
    let (instance, mut alarms) = {
        let g = lock(shared);
        (
            g.status.instance.clone(),
            g.history.iter().cloned().collect::<Vec<_>>(),
        )
    };
    for a in &mut alarms {
        a.instance.clone_from(&instance);
        a.daemon_zid = zid.to_string();
    }
    let h = AlarmHistory {
        machine: machine.to_string(),
        alarms,
    };
    encode_history(&h, encoding)
}

/// An acknowledgement put: checked ([`check_ack`]; a refusal is logged and counted) and
/// handed to the worker if its control queue has room (a full queue counts a `control`
/// drop and a `busy` refusal). The put gets no answer: its audit trail is the daemon's log,
/// the acknowledgement event on the alarm key and the history.
async fn ack_subscriber(
    session: &Session,
    topics: &Topics,
    m: &MachineHandle,
    metrics: &Arc<Metrics>,
) -> Result<Subscriber<()>, DaemonError> {
    let ctl = m.control.clone();
    let id = m.id.clone();
    let own_key = topics.alarm_ack(&m.id);
    let ack_metrics = Arc::clone(metrics);
    session
        .declare_subscriber(topics.alarm_ack(&m.id))
        .callback(move |sample| {
            let enc = sample.encoding().to_string();
            let payload = sample.payload().to_bytes();
            let checked = check_ack(&id, &own_key, sample.key_expr().as_str(), &enc, &payload);
            match checked {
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
                        refused(&ack_metrics, &id, "busy", "the machine's worker is busy");
                    }
                }
                Err(r) => refused(&ack_metrics, &id, r.outcome, &r.message),
            }
        })
        .await
        .map_err(|e| transport("declare_subscriber", &topics.alarm_ack(&m.id), e))
}

/// Logs and counts a refused acknowledgement.
fn refused(metrics: &Metrics, machine: &str, outcome: &str, message: &str) {
    metrics
        .acknowledgements
        .with_label_values(&[machine, outcome])
        .inc();
    tracing::warn!(machine = %machine, outcome, error = %message, "Acknowledgement refused.");
}

/// An acknowledgement query: checked like the put, answered, on the runtime `rt`, on the
/// machine's own key with what the worker cleared or why not (a refusal, a full control
/// queue, no answer within 5 s).
async fn ack_queryable(
    session: &Session,
    topics: &Topics,
    m: &MachineHandle,
    metrics: &Arc<Metrics>,
    rt: tokio::runtime::Handle,
) -> Result<Queryable<()>, DaemonError> {
    let ctl = m.control.clone();
    let id = m.id.clone();
    let own_key = topics.alarm_ack(&m.id);
    let key_of_reply = own_key.clone();
    let metrics = Arc::clone(metrics);
    session
        .declare_queryable(topics.alarm_ack(&m.id))
        .callback(move |query| {
            let enc = query.encoding().map(|e| e.to_string()).unwrap_or_default();
            let payload = query
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let checked = check_ack(&id, &own_key, query.key_expr().as_str(), &enc, &payload);
            let ctl = ctl.clone();
            let (id, metrics, key) = (id.clone(), Arc::clone(&metrics), key_of_reply.clone());
            rt.spawn(async move {
                let refusal = |outcome: &str, error: String| {
                    refused(&metrics, &id, outcome, &error);
                    AcknowledgementResult {
                        cleared: vec![],
                        error,
                    }
                };
                let result = match checked {
                    Err(r) => refusal(r.outcome, r.message),
                    Ok((indicator, who)) => {
                        let (tx, rx) = tokio::sync::oneshot::channel();
                        let c = Control::Ack {
                            indicator,
                            who,
                            reply: Some(tx),
                        };
                        if ctl.try_send(c).is_err() {
                            refusal("busy", "the machine's worker is busy; try again".into())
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
                    .reply(key.as_str(), result.encode_to_vec())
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

/// Why an acknowledgement was refused: the `outcome` label of
/// `cyclomon_acknowledgements_total` and the message for the log and the reply.
#[derive(Debug, PartialEq)]
struct Refusal {
    outcome: &'static str,
    message: String,
}

fn refusal(outcome: &'static str, message: String) -> Refusal {
    Refusal { outcome, message }
}

/// Checks an acknowledgement for `machine`, whose key is `own_key`, that arrived on `key`:
/// the key must be the machine's own, literally (a wildcard put or query reaches every
/// matching machine and is refused by each), the payload must not be empty, must decode
/// ([`parse_ack`]), must name an operator and, if it names a machine, this one. Returns
/// (indicator or `None` for every latched one, operator).
fn check_ack(
    machine: &str,
    own_key: &str,
    key: &str,
    encoding: &str,
    payload: &[u8],
) -> Result<(Option<String>, String), Refusal> {
    if key != own_key {
        return Err(refusal(
            "not_one_machine",
            format!(
                "acknowledgement on \"{key}\" refused: an acknowledgement names exactly one machine; \
                 send it to \"{own_key}\" (no wildcards)"
            ),
        ));
    }
    if payload.is_empty() {
        return Err(refusal(
            "empty",
            format!(
                "empty acknowledgement on \"{key}\" refused: send an Acknowledgement (protobuf, or JSON \
                 {{\"operator\": …, \"indicator\": …}}) that names its operator"
            ),
        ));
    }
    let (named, indicator, who) =
        parse_ack(encoding, payload).map_err(|e| refusal("bad_payload", e))?;
    if !named.is_empty() && named != machine {
        return Err(refusal(
            "not_one_machine",
            format!(
                "acknowledgement for machine \"{named}\" sent to \"{key}\" refused: the machine field \
                 must be \"{machine}\" or empty"
            ),
        ));
    }
    if who.trim().is_empty() {
        return Err(refusal(
            "no_operator",
            format!(
                "acknowledgement on \"{key}\" refused: it names no operator; set `operator` \
                 (`cyclomon ack --operator NAME`)"
            ),
        ));
    }
    Ok((indicator, who))
}

/// An acknowledgement payload: protobuf `Acknowledgement` or JSON `{"machine": …,
/// "indicator": …, "operator": …}`. Returns (machine, indicator or `None` for every latched
/// one, operator), the machine and operator possibly empty.
pub fn parse_ack(
    encoding: &str,
    payload: &[u8],
) -> Result<(String, Option<String>, String), String> {
    if encoding.starts_with("application/json") || encoding.starts_with("text/json") {
        let v: serde_json::Value = serde_json::from_slice(payload)
            .map_err(|e| format!("acknowledgement: not valid JSON: {e}"))?;
        let indicator = v["indicator"]
            .as_str()
            .filter(|s| !s.is_empty())
            .map(String::from);
        let who = v["operator"].as_str().unwrap_or("").to_string();
        let machine = v["machine"].as_str().unwrap_or("").to_string();
        return Ok((machine, indicator, who));
    }
    let a: Acknowledgement = decode_protobuf(encoding, names::ACKNOWLEDGEMENT, payload)
        .map_err(|e| format!("acknowledgement: {e}"))?;
    let indicator = (!a.indicator.is_empty()).then_some(a.indicator);
    Ok((a.machine, indicator, a.operator))
}

#[cfg(test)]
mod tests {
    use super::*;

    const KEY: &str = "cyclomon/m2/alarm/ack";

    fn ack(machine: &str, indicator: &str, operator: &str) -> Vec<u8> {
        Acknowledgement {
            machine: machine.into(),
            indicator: indicator.into(),
            operator: operator.into(),
            ..Default::default()
        }
        .encode_to_vec()
    }

    fn check(key: &str, payload: &[u8]) -> Result<(Option<String>, String), Refusal> {
        let enc = protobuf_encoding(names::ACKNOWLEDGEMENT).to_string();
        check_ack("m2", KEY, key, &enc, payload)
    }

    #[test]
    fn an_acknowledgement_names_its_operator_and_one_machine() {
        assert_eq!(
            check(KEY, &ack("m2", "mesh_1", "alice")),
            Ok((Some("mesh_1".into()), "alice".into()))
        );
        assert_eq!(check(KEY, &ack("", "", "bob")), Ok((None, "bob".into())));
        let no_op = check(KEY, &ack("m2", "", " ")).unwrap_err();
        assert_eq!(no_op.outcome, "no_operator");
        assert!(no_op.message.contains("--operator"), "{}", no_op.message);
        assert_eq!(check(KEY, &[]).unwrap_err().outcome, "empty");
        let wild = check("cyclomon/m*/alarm/ack", &ack("", "", "mallory")).unwrap_err();
        assert_eq!(wild.outcome, "not_one_machine");
        assert!(wild.message.contains(KEY), "{}", wild.message);
        let other = check(KEY, &ack("w1", "", "alice")).unwrap_err();
        assert_eq!(other.outcome, "not_one_machine");
        assert_eq!(check(KEY, b"\xff\xff").unwrap_err().outcome, "bad_payload");
    }

    #[test]
    fn a_json_acknowledgement_is_checked_alike() {
        let r = check_ack(
            "m2",
            KEY,
            KEY,
            "application/json",
            br#"{"indicator": "mesh_1", "operator": "carol"}"#,
        );
        assert_eq!(r, Ok((Some("mesh_1".into()), "carol".into())));
        let r = check_ack("m2", KEY, KEY, "application/json", br#"{"indicator": "x"}"#);
        assert_eq!(r.unwrap_err().outcome, "no_operator");
    }
}
