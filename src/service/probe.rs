//! What a client can learn of the daemons on its Zenoh network: which instances are alive
//! (their liveliness tokens, `{prefix}/@daemon/{instance}`) and what they say of their
//! machines (the `status` queryables). `status`, `watch` and the publishers use it to tell
//! "no daemon is there" from "the daemon does not know this machine" from "the daemon
//! refused my batches" (issue 12).
//!
//! Queries go out in short rounds until an answer comes or the time is up: right after a
//! session opens, the routes to the daemon's queryables and tokens are still arriving.

use std::time::Duration;

use tokio::time::Instant;
use zenoh::Session;
use zenoh::query::QueryTarget;

use super::codec::decode_status;
use super::keys::Topics;
use super::proto::Status;

/// Longest single query round.
const ROUND: Duration = Duration::from_millis(500);

/// The instances whose liveliness token is present, waiting at most `wait` for the first.
pub async fn alive_instances(session: &Session, topics: &Topics, wait: Duration) -> Vec<String> {
    let key = topics.liveliness("*");
    let deadline = Instant::now() + wait;
    loop {
        let round = deadline.saturating_duration_since(Instant::now()).min(ROUND);
        let mut found = Vec::new();
        if let Ok(replies) = session.liveliness().get(key.as_str()).timeout(round).await {
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result()
                    && let Some(instance) = sample.key_expr().as_str().rsplit('/').next()
                {
                    found.push(instance.to_string());
                }
            }
        }
        if !found.is_empty() || Instant::now() >= deadline {
            found.sort();
            found.dedup();
            return found;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Status replies to `key` (a machine's status key or the wildcard), waiting at most
/// `wait` for the first; replies that do not decode are reported through `skipped`.
pub async fn statuses(
    session: &Session,
    key: &str,
    wait: Duration,
    mut skipped: impl FnMut(String),
) -> Result<Vec<Status>, String> {
    let deadline = Instant::now() + wait;
    let mut out: Vec<Status> = Vec::new();
    while out.is_empty() && Instant::now() < deadline {
        let round = deadline.saturating_duration_since(Instant::now()).min(ROUND);
        let started = Instant::now();
        let replies = session
            .get(key)
            .target(QueryTarget::All)
            .timeout(round)
            .await
            .map_err(|e| format!("cannot query {key}: {e}"))?;
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => {
                    let enc = sample.encoding().to_string();
                    match decode_status(&enc, &sample.payload().to_bytes()) {
                        Ok(s) => out.push(s),
                        Err(e) => skipped(format!("a reply from {}: {e}", sample.key_expr())),
                    }
                }
                Err(err) => skipped(format!(
                    "an error reply: {}",
                    err.payload()
                        .try_to_string()
                        .unwrap_or_else(|e| e.to_string().into())
                )),
            }
        }
        if out.is_empty() {
            // Do not spin when the round ended early (no route yet).
            let spent = started.elapsed();
            if spent < round {
                tokio::time::sleep((round - spent).min(Duration::from_millis(100))).await;
            }
        }
    }
    Ok(out)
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
