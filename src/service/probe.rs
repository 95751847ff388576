//! What a client can learn of the daemons on its Zenoh network: which instances are alive
//! (their liveliness tokens, `{prefix}/@daemon/{instance}/{zid}`) and what they say of their
//! machines (the `status` queryables), each reply with the session that gave it (for
//! [`super::trust`]). `status`, `watch` and the publishers use it to tell
//! "no daemon is there" from "the daemon does not know this machine" from "the daemon
//! refused my batches" (issue 12).
//!
//! Queries go out in short rounds until an answer comes or the time is up: right after a
//! session opens, the routes to the daemon's queryables and tokens are still arriving.

use std::time::Duration;

use tokio::time::Instant;
use zenoh::Session;
use zenoh::query::{ConsolidationMode, QueryTarget};

use super::codec::decode_status;
use super::keys::Topics;
use super::proto::Status;
use super::trust::LiveDaemons;

/// Longest single query round.
const ROUND: Duration = Duration::from_millis(500);

/// The instances whose liveliness token is present, waiting at most `wait` for the first.
pub async fn alive_instances(session: &Session, topics: &Topics, wait: Duration) -> Vec<String> {
    live_daemons(session, topics, wait).await.instances()
}

/// The daemons whose liveliness token is present (any key under `{prefix}/@daemon/`),
/// waiting at most `wait` for the first.
pub async fn live_daemons(session: &Session, topics: &Topics, wait: Duration) -> LiveDaemons {
    let key = topics.liveliness_all();
    let deadline = Instant::now() + wait;
    loop {
        let round = deadline
            .saturating_duration_since(Instant::now())
            .min(ROUND);
        let found = tokens_at(session, topics, &key, round).await;
        if !found.is_empty() || Instant::now() >= deadline {
            return found;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// One liveliness query of `key` (a token key or a wildcard), bounded by `round`.
pub async fn tokens_at(
    session: &Session,
    topics: &Topics,
    key: &str,
    round: Duration,
) -> LiveDaemons {
    let mut found = LiveDaemons::default();
    if let Ok(replies) = session.liveliness().get(key).timeout(round).await {
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                found.insert(topics, sample.key_expr().as_str());
            }
        }
    }
    found
}

/// One reply as it came: (encoding, payload), or the text of an error reply.
pub type RawReply = Result<(String, Vec<u8>), String>;

/// One reply with the session id (hex) of who gave it, when the transport says.
#[derive(Debug, Clone)]
pub struct SourcedReply {
    pub replier: Option<String>,
    pub reply: RawReply,
}

/// Queries `key` (with `payload`, if any) in rounds of at most `round` until a reply comes
/// or `wait` has passed: a route to a daemon that just started may take a moment. A query
/// with a payload goes out once (an acknowledgement sent twice could apply twice).
pub async fn query(
    session: &Session,
    key: &str,
    payload: Option<(Vec<u8>, zenoh::bytes::Encoding)>,
    wait: Duration,
    round: Duration,
) -> Result<Vec<RawReply>, String> {
    Ok(query_sourced(session, key, payload, wait, round)
        .await?
        .into_iter()
        .map(|r| r.reply)
        .collect())
}

/// [`query`], each reply with its replier. Every reply is kept (no consolidation): two
/// replies on one key, the daemon's and a rival's, must both reach the client, which
/// otherwise would see whichever Zenoh kept.
pub async fn query_sourced(
    session: &Session,
    key: &str,
    payload: Option<(Vec<u8>, zenoh::bytes::Encoding)>,
    wait: Duration,
    round: Duration,
) -> Result<Vec<SourcedReply>, String> {
    let deadline = Instant::now() + wait;
    loop {
        let this_round = deadline
            .saturating_duration_since(Instant::now())
            .min(round);
        let started = Instant::now();
        let mut get = session
            .get(key)
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(this_round);
        if let Some((bytes, enc)) = &payload {
            get = get.payload(bytes.clone()).encoding(enc.clone());
        }
        let replies = get.await.map_err(|e| format!("cannot query {key}: {e}"))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            let replier = reply.replier_id().map(|id| id.zid().to_string());
            let raw = match reply.result() {
                Ok(s) => Ok((s.encoding().to_string(), s.payload().to_bytes().to_vec())),
                Err(e) => Err(e
                    .payload()
                    .try_to_string()
                    .map(|s| s.to_string())
                    .unwrap_or_else(|e| e.to_string())),
            };
            out.push(SourcedReply {
                replier,
                reply: raw,
            });
        }
        if !out.is_empty() || payload.is_some() || Instant::now() >= deadline {
            return Ok(out);
        }
        // Do not spin when the round ended early (no route yet).
        let spent = started.elapsed();
        if spent < this_round {
            tokio::time::sleep((this_round - spent).min(Duration::from_millis(100))).await;
        }
    }
}

/// Status replies to `key` (a machine's status key or the wildcard), waiting at most
/// `wait` for the first; replies that do not decode are reported through `skipped`.
pub async fn statuses(
    session: &Session,
    key: &str,
    wait: Duration,
    skipped: impl FnMut(String),
) -> Result<Vec<Status>, String> {
    Ok(statuses_sourced(session, key, wait, skipped)
        .await?
        .into_iter()
        .map(|(s, _)| s)
        .collect())
}

/// [`statuses`], each with the session id of its replier (if the transport says).
pub async fn statuses_sourced(
    session: &Session,
    key: &str,
    wait: Duration,
    mut skipped: impl FnMut(String),
) -> Result<Vec<(Status, Option<String>)>, String> {
    let deadline = Instant::now() + wait;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let mut out = Vec::new();
        for r in query_sourced(session, key, None, left, ROUND).await? {
            match r.reply {
                Ok((enc, bytes)) => match decode_status(&enc, &bytes) {
                    Ok(s) => out.push((s, r.replier)),
                    Err(e) => skipped(format!("a reply on {key}: {e}")),
                },
                Err(e) => skipped(format!("an error reply: {e}")),
            }
        }
        if !out.is_empty() || Instant::now() >= deadline {
            return Ok(out);
        }
    }
}

/// What the network says of one machine.
#[derive(Debug, Clone, PartialEq)]
pub enum MachineView {
    /// No daemon's liveliness token is present.
    NoDaemon,
    /// Daemons are alive but none answers for the machine: their instances and machines.
    Unknown {
        instances: Vec<String>,
        machines: Vec<String>,
    },
    /// A daemon answers for the machine.
    Known(Box<Status>),
}

impl MachineView {
    /// Why the machine is unknown, with the fix, for an error message.
    pub fn unknown_message(&self, machine: &str) -> Option<String> {
        match self {
            Self::Unknown {
                instances,
                machines,
            } => Some(format!(
                "no daemon knows machine \"{machine}\": the daemon(s) alive ({}) answer for {}; \
                 pass --machine one of them, or add machines.{machine} to the daemon's configuration",
                instances.join(", "),
                if machines.is_empty() {
                    "no machine".to_string()
                } else {
                    machines.join(", ")
                }
            )),
            _ => None,
        }
    }
}

/// Looks `machine` up: alive daemons (within `wait`), then its status.
pub async fn machine_view(
    session: &Session,
    topics: &Topics,
    machine: &str,
    wait: Duration,
) -> MachineView {
    let instances = alive_instances(session, topics, wait).await;
    if instances.is_empty() {
        return MachineView::NoDaemon;
    }
    // A live daemon declares its queryables before its token: they answer at once.
    let answer = Duration::from_secs(2).min(wait.max(Duration::from_millis(500)));
    let mine = statuses(session, &topics.status(machine), answer, |_| {})
        .await
        .unwrap_or_default();
    if let Some(s) = mine.into_iter().find(|s| s.machine == machine) {
        return MachineView::Known(Box::new(s));
    }
    let mut machines: Vec<String> = statuses(session, &topics.status("*"), answer, |_| {})
        .await
        .unwrap_or_default()
        .into_iter()
        .map(|s| s.machine)
        .collect();
    machines.sort();
    machines.dedup();
    MachineView::Unknown {
        instances,
        machines,
    }
}

/// What the daemon did with a publisher's batches: the change of its stream tally between
/// two status replies.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StreamDelta {
    pub stream: String,
    pub accepted: u64,
    pub rejected: u64,
    pub dropped: u64,
    pub last_reason: String,
    pub last_detail: String,
    /// The last batch seen on the stream was refused (no acceptance after the last refusal).
    pub ends_refused: bool,
}

impl StreamDelta {
    /// Batches the daemon saw.
    pub fn seen(&self) -> u64 {
        self.accepted + self.rejected + self.dropped
    }
}

/// Per stream, what changed from `before` to `after` (streams absent before count from 0).
pub fn stream_deltas(before: &Status, after: &Status) -> Vec<StreamDelta> {
    after
        .streams
        .iter()
        .map(|a| {
            let b = before.streams.iter().find(|b| b.stream == a.stream);
            let (acc, rej, drop) = b.map_or((0, 0, 0), |b| {
                (b.batches_accepted, b.batches_rejected, b.batches_dropped)
            });
            let rejected = a.batches_rejected.saturating_sub(rej);
            StreamDelta {
                stream: a.stream.clone(),
                accepted: a.batches_accepted.saturating_sub(acc),
                rejected,
                dropped: a.batches_dropped.saturating_sub(drop),
                last_reason: a.last_reject_reason.clone(),
                last_detail: a.last_reject_detail.clone(),
                ends_refused: rejected > 0 && a.last_reject_ns >= a.last_accept_ns,
            }
        })
        .filter(|d| d.seen() > 0)
        .collect()
}

/// Asks for `machine`'s status until the daemon has seen `messages` more batches than in
/// `before` (or `wait` is over); what it did with them.
pub async fn settle(
    session: &Session,
    topics: &Topics,
    machine: &str,
    before: &Status,
    messages: u64,
    wait: Duration,
) -> Vec<StreamDelta> {
    let deadline = Instant::now() + wait;
    let key = topics.status(machine);
    let mut last = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let got = statuses(session, &key, left.min(ROUND), |_| {})
            .await
            .unwrap_or_default();
        if let Some(after) = got.iter().find(|s| s.machine == machine) {
            last = stream_deltas(before, after);
            if last.iter().map(StreamDelta::seen).sum::<u64>() >= messages {
                return last;
            }
        }
        if Instant::now() >= deadline {
            return last;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::proto::StreamStatus;

    fn with(streams: Vec<StreamStatus>) -> Status {
        Status {
            streams,
            ..Default::default()
        }
    }

    fn tally(stream: &str, acc: u64, rej: u64, reject_ns: i64, accept_ns: i64) -> StreamStatus {
        StreamStatus {
            stream: stream.into(),
            batches_accepted: acc,
            batches_rejected: rej,
            last_reject_reason: "sequence_back".into(),
            last_reject_ns: reject_ns,
            last_accept_ns: accept_ns,
            ..Default::default()
        }
    }

    #[test]
    fn deltas_count_this_run_and_tell_a_stream_that_ends_refused() {
        let before = with(vec![tally("accel", 100, 0, 0, 5)]);
        let after = with(vec![
            tally("accel", 196, 4, 10, 20),
            tally("encoder", 0, 100, 30, 0),
        ]);
        let d = stream_deltas(&before, &after);
        assert_eq!(d.len(), 2);
        assert_eq!(
            (d[0].accepted, d[0].rejected, d[0].ends_refused),
            (96, 4, false)
        );
        assert_eq!(
            (d[1].accepted, d[1].rejected, d[1].ends_refused),
            (0, 100, true)
        );
        assert_eq!(d[1].seen(), 100);
        // Nothing new on a stream: not reported.
        assert!(stream_deltas(&after, &after).is_empty());
    }
}
