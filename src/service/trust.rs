//! Whom the clients believe (issue 13.3): an alarm or a status reply counts as the daemon's
//! only if it comes from a session that holds a daemon's liveliness token.
//!
//! The scheme: the daemon's token is `{prefix}/@daemon/{instance}/{zid}`, its Zenoh session
//! id in the last chunk; every `Alarm` and `Status` it sends names the same `instance` and
//! `daemon_zid`; its alarm puts carry its session id as Zenoh source info, and a query reply
//! carries the replier's session id (set by the replier's Zenoh library, not by its
//! application). A client keeps the set of live tokens ([`LiveDaemons`]) and judges each
//! message by what it claims and who sent it ([`LiveDaemons::judge`]):
//!
//! * [`Verdict::Daemon`]: the sender's id equals the claimed daemon session, and that
//!   (instance, session) holds a live token;
//! * [`Verdict::CannotTell`]: the claim matches a live token but the transport does not say
//!   who sent it, or both the message and the live token come from a daemon older than the
//!   session id: printed, and flagged loudly;
//! * [`Verdict::NotDaemon`]: anything else (a claim no live token backs, a sender that is
//!   not the session it claims, no claim while every live daemon makes one): dropped, and
//!   said on stderr.
//!
//! What this protects against, and what not (docs/deploy.md, "Whom the clients trust"): it
//! stops a message put or answered by any other session than the daemon's (a test tool, a
//! second daemon on the same prefix, a rival queryable). It is not authentication: on an open
//! peer network anyone can declare a token of their own or set source info to the daemon's
//! id, so only the router's access control (deploy/zenoh) makes the daemon's keys its own.

use std::collections::BTreeSet;
use std::fmt;

use super::keys::Topics;

/// A daemon as its liveliness token names it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct DaemonId {
    pub instance: String,
    /// The daemon's Zenoh session id (hex); `None` in the token of an older daemon.
    pub zid: Option<String>,
}

impl fmt::Display for DaemonId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.zid {
            Some(z) => write!(f, "{} (session {z})", self.instance),
            None => write!(f, "{} (no session id in its token)", self.instance),
        }
    }
}

/// What a client makes of one message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// It comes from this live daemon.
    Daemon(DaemonId),
    /// It may come from a live daemon, but who sent it cannot be told: why.
    CannotTell(String),
    /// It does not come from a live daemon: why.
    NotDaemon(String),
}

impl Verdict {
    /// `daemon`, `cannot_tell` or `not_daemon` (the `trust` key of the clients' JSON).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Daemon(_) => "daemon",
            Self::CannotTell(_) => "cannot_tell",
            Self::NotDaemon(_) => "not_daemon",
        }
    }
}

/// The daemons whose liveliness token is present.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LiveDaemons {
    ids: BTreeSet<DaemonId>,
}

impl LiveDaemons {
    /// The daemon a token key names (`None` for a key that is not a daemon's token).
    pub fn id_of(topics: &Topics, key: &str) -> Option<DaemonId> {
        let (instance, zid) = topics.parse_liveliness(key)?;
        Some(DaemonId {
            instance: instance.to_string(),
            zid: zid.map(str::to_string),
        })
    }

    /// Adds the token `key`; the daemon, if it was not there yet.
    pub fn insert(&mut self, topics: &Topics, key: &str) -> Option<DaemonId> {
        let id = Self::id_of(topics, key)?;
        self.ids.insert(id.clone()).then_some(id)
    }

    /// Removes the token `key`; the daemon, if it was there.
    pub fn remove(&mut self, topics: &Topics, key: &str) -> Option<DaemonId> {
        let id = Self::id_of(topics, key)?;
        self.ids.remove(&id).then_some(id)
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn iter(&self) -> impl Iterator<Item = &DaemonId> {
        self.ids.iter()
    }

    /// The live instances, sorted, each once.
    pub fn instances(&self) -> Vec<String> {
        let mut v: Vec<String> = self.ids.iter().map(|d| d.instance.clone()).collect();
        v.dedup();
        v
    }

    /// Whether (instance, zid) holds a live token.
    pub fn holds(&self, instance: &str, zid: &str) -> bool {
        self.ids.contains(&DaemonId {
            instance: instance.to_string(),
            zid: Some(zid.to_string()),
        })
    }

    /// Judges a message that claims to come from daemon `instance` with session
    /// `daemon_zid` (both as the message says; empty if it does not say), sent by the
    /// session `sender` (source info or replier id; `None` if the transport does not say).
    pub fn judge(&self, instance: &str, daemon_zid: &str, sender: Option<&str>) -> Verdict {
        if daemon_zid.is_empty() {
            // An older daemon names no session: believable only if an older daemon's token
            // (with no session either) is alive under that instance.
            let old = self
                .ids
                .iter()
                .find(|d| d.zid.is_none() && (instance.is_empty() || d.instance == instance));
            return match old {
                Some(d) => Verdict::CannotTell(format!(
                    "it names no daemon session and the token of daemon {} has none either (a daemon \
                     older than this client?), so its sender cannot be checked",
                    d.instance
                )),
                None => Verdict::NotDaemon(format!(
                    "it names no daemon session (instance \"{instance}\"), and every live daemon names its own{}",
                    self.alive_list()
                )),
            };
        }
        if let Some(s) = sender
            && s != daemon_zid
        {
            return Verdict::NotDaemon(format!(
                "it claims daemon {instance} (session {daemon_zid}) but was sent by session {s}"
            ));
        }
        if !self.holds(instance, daemon_zid) {
            return Verdict::NotDaemon(format!(
                "no live daemon is instance \"{instance}\" with session {daemon_zid}{}",
                self.alive_list()
            ));
        }
        let id = DaemonId {
            instance: instance.to_string(),
            zid: Some(daemon_zid.to_string()),
        };
        match sender {
            Some(_) => Verdict::Daemon(id),
            None => Verdict::CannotTell(format!(
                "it claims live daemon {id} but carries no sender id, so whether that session sent it \
                 cannot be checked"
            )),
        }
    }

    /// `"; alive: a (session …), b (…)"`, or `"; no daemon is alive"`.
    fn alive_list(&self) -> String {
        if self.ids.is_empty() {
            return "; no daemon is alive".into();
        }
        let list: Vec<String> = self.ids.iter().map(ToString::to_string).collect();
        format!("; alive: {}", list.join(", "))
    }
}

/// Where one status reply came from, and what the client made of it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ReplyOrigin {
    /// What the reply says of its daemon.
    pub instance: String,
    pub daemon_zid: String,
    /// Who answered (the reply's replier id), if the transport says.
    pub replier_zid: Option<String>,
    /// `daemon`, `cannot_tell` or `not_daemon`.
    pub trust: &'static str,
    /// Why, unless `daemon`.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub why: String,
}

impl ReplyOrigin {
    pub fn new(instance: &str, daemon_zid: &str, replier: Option<&str>, v: &Verdict) -> Self {
        Self {
            instance: instance.to_string(),
            daemon_zid: daemon_zid.to_string(),
            replier_zid: replier.map(str::to_string),
            trust: v.name(),
            why: match v {
                Verdict::Daemon(_) => String::new(),
                Verdict::CannotTell(w) | Verdict::NotDaemon(w) => w.clone(),
            },
        }
    }

    /// Who answered, for a message: `instance "a" (session Z, answered by session R): trust`.
    pub fn describe(&self) -> String {
        let zid = if self.daemon_zid.is_empty() {
            "no session named"
        } else {
            &self.daemon_zid
        };
        let replier = self.replier_zid.as_deref().unwrap_or("an unknown session");
        format!(
            "instance \"{}\" ({zid}, answered by {replier}): {}",
            self.instance, self.trust
        )
    }
}

/// Whether two replies for one machine disagree on who answers: different repliers, or
/// different daemons claimed. (The same daemon answering twice, e.g. through two routes, is
/// no conflict.)
pub fn same_origin(a: &ReplyOrigin, b: &ReplyOrigin) -> bool {
    a.instance == b.instance && a.daemon_zid == b.daemon_zid && a.replier_zid == b.replier_zid
}

#[cfg(test)]
mod tests {
    use super::*;

    fn live(keys: &[&str]) -> LiveDaemons {
        let t = Topics::new("cyclomon");
        let mut l = LiveDaemons::default();
        for k in keys {
            l.insert(&t, k);
        }
        l
    }

    #[test]
    fn the_daemons_own_message_is_believed() {
        let l = live(&["cyclomon/@daemon/default/a1"]);
        assert_eq!(
            l.judge("default", "a1", Some("a1")),
            Verdict::Daemon(DaemonId {
                instance: "default".into(),
                zid: Some("a1".into())
            })
        );
    }

    #[test]
    fn a_sender_that_is_not_the_claimed_session_is_not_the_daemon() {
        let l = live(&["cyclomon/@daemon/default/a1"]);
        let v = l.judge("default", "a1", Some("ff"));
        assert_eq!(v.name(), "not_daemon");
        assert!(format!("{v:?}").contains("sent by session ff"), "{v:?}");
    }

    #[test]
    fn a_claim_no_live_token_backs_is_not_the_daemon() {
        let l = live(&["cyclomon/@daemon/default/a1"]);
        // Its own session, but no token of its own.
        assert_eq!(l.judge("default", "ff", Some("ff")).name(), "not_daemon");
        assert_eq!(l.judge("rival", "ff", Some("ff")).name(), "not_daemon");
        // Nobody alive at all.
        let v = LiveDaemons::default().judge("default", "a1", Some("a1"));
        assert!(format!("{v:?}").contains("no daemon is alive"), "{v:?}");
    }

    #[test]
    fn no_claim_is_believed_only_beside_an_older_daemons_token_and_then_flagged() {
        let new = live(&["cyclomon/@daemon/default/a1"]);
        assert_eq!(new.judge("default", "", None).name(), "not_daemon");
        assert_eq!(new.judge("", "", Some("ff")).name(), "not_daemon");
        let old = live(&["cyclomon/@daemon/default"]);
        assert_eq!(old.judge("default", "", None).name(), "cannot_tell");
        assert_eq!(old.judge("", "", None).name(), "cannot_tell");
        assert_eq!(old.judge("other", "", None).name(), "not_daemon");
    }

    #[test]
    fn a_live_claim_without_a_sender_id_cannot_be_told() {
        let l = live(&["cyclomon/@daemon/default/a1"]);
        let v = l.judge("default", "a1", None);
        assert_eq!(v.name(), "cannot_tell");
    }

    #[test]
    fn tokens_come_and_go() {
        let t = Topics::new("cyclomon");
        let mut l = LiveDaemons::default();
        assert!(l.insert(&t, "cyclomon/@daemon/b/z2").is_some());
        assert!(l.insert(&t, "cyclomon/@daemon/a/z1").is_some());
        assert!(l.insert(&t, "cyclomon/@daemon/a/z1").is_none());
        assert!(l.insert(&t, "cyclomon/m1/alarm").is_none());
        assert_eq!(l.instances(), ["a", "b"]);
        assert!(l.holds("a", "z1"));
        assert!(l.remove(&t, "cyclomon/@daemon/a/z1").is_some());
        assert!(!l.holds("a", "z1"));
        assert_eq!(l.len(), 1);
    }

    #[test]
    fn replies_of_one_daemon_are_one_origin_and_a_rival_is_another() {
        let l = live(&["cyclomon/@daemon/default/a1"]);
        let mine = ReplyOrigin::new(
            "default",
            "a1",
            Some("a1"),
            &l.judge("default", "a1", Some("a1")),
        );
        let again = mine.clone();
        let rival = ReplyOrigin::new(
            "default",
            "a1",
            Some("ff"),
            &l.judge("default", "a1", Some("ff")),
        );
        assert!(same_origin(&mine, &again));
        assert!(!same_origin(&mine, &rival));
        assert_eq!(rival.trust, "not_daemon");
        assert!(
            rival.describe().contains("answered by ff"),
            "{}",
            rival.describe()
        );
    }
}
