//! Zenoh key expressions of docs/reference.md §5, built from the configured prefix.
//!
//! Machine ids and channel names are validated by the config ([a-z0-9_-] and
//! [A-Za-z0-9_-]), so a formatted key is always a valid key expression. Chunks starting
//! with `@` are matched only verbatim by Zenoh, which is why the liveliness token lives
//! under `{prefix}/@daemon/` and is not caught by `{prefix}/**` subscribers. The token's
//! last chunk is the daemon's Zenoh session id, which is what lets a client match an
//! alarm's sender or a status replier to a live daemon (`service::trust`).

/// Whether `id` is a valid machine id: 1 to 64 characters of `[a-z0-9_-]`, so it is one
/// plain key chunk (no `/`, wildcard or `@`) and survives the config crate's
/// lower-casing of environment keys.
pub fn is_valid_machine_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && id
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-')
}

/// The topics of one prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    prefix: String,
}

impl Topics {
    pub fn new(prefix: impl Into<String>) -> Self {
        Self {
            prefix: prefix.into(),
        }
    }
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
    /// `{prefix}/{machine}/accel/{channel}` (`SampleBatch`, m/s²).
    pub fn accel(&self, machine: &str, channel: &str) -> String {
        format!("{}/{machine}/accel/{channel}", self.prefix)
    }
    /// `{prefix}/{machine}/encoder` (`AngleBatch`).
    pub fn encoder(&self, machine: &str) -> String {
        format!("{}/{machine}/encoder", self.prefix)
    }
    /// `{prefix}/{machine}/tacho` (`PulseBatch`).
    pub fn tacho(&self, machine: &str) -> String {
        format!("{}/{machine}/tacho", self.prefix)
    }
    /// `{prefix}/{machine}/torque` (`SampleBatch`, N·m).
    pub fn torque(&self, machine: &str) -> String {
        format!("{}/{machine}/torque", self.prefix)
    }
    /// `{prefix}/{machine}/spectrum` (`OrderSpectrum`).
    pub fn spectrum(&self, machine: &str) -> String {
        format!("{}/{machine}/spectrum", self.prefix)
    }
    /// `{prefix}/{machine}/indicators` (`IndicatorSet`).
    pub fn indicators(&self, machine: &str) -> String {
        format!("{}/{machine}/indicators", self.prefix)
    }
    /// `{prefix}/{machine}/alarm` (`Alarm`); `machine` may be `*`.
    pub fn alarm(&self, machine: &str) -> String {
        format!("{}/{machine}/alarm", self.prefix)
    }
    /// `{prefix}/{machine}/alarm/history` (queryable → `AlarmHistory`).
    pub fn alarm_history(&self, machine: &str) -> String {
        format!("{}/{machine}/alarm/history", self.prefix)
    }
    /// `{prefix}/{machine}/alarm/ack` (`Acknowledgement`).
    pub fn alarm_ack(&self, machine: &str) -> String {
        format!("{}/{machine}/alarm/ack", self.prefix)
    }
    /// `{prefix}/{machine}/status` (queryable → `Status`); `machine` may be `*`.
    pub fn status(&self, machine: &str) -> String {
        format!("{}/{machine}/status", self.prefix)
    }
    /// `{prefix}/@daemon/{instance}/{zid}`: the liveliness token of the daemon `instance`
    /// whose Zenoh session id is `zid`, so that a client can tell which session holds it
    /// (a token says nothing of its holder otherwise).
    pub fn liveliness(&self, instance: &str, zid: &str) -> String {
        format!("{}/@daemon/{instance}/{zid}", self.prefix)
    }

    /// `{prefix}/@daemon/**`: every daemon's token, also the `{prefix}/@daemon/{instance}`
    /// of daemons older than the zid chunk.
    pub fn liveliness_all(&self) -> String {
        format!("{}/@daemon/**", self.prefix)
    }

    /// The (instance, zid) of a liveliness token key; the zid is `None` in the token of an
    /// older daemon (`{prefix}/@daemon/{instance}`).
    pub fn parse_liveliness<'k>(&self, key: &'k str) -> Option<(&'k str, Option<&'k str>)> {
        let rest = key
            .strip_prefix(self.prefix.as_str())?
            .strip_prefix("/@daemon/")?;
        let mut parts = rest.split('/');
        let instance = parts.next().filter(|i| !i.is_empty())?;
        let zid = parts.next();
        if parts.next().is_some() || zid.is_some_and(str::is_empty) {
            return None;
        }
        Some((instance, zid))
    }

    /// Wildcard subscriptions covering every sensor stream of every machine, so that a batch
    /// for an unknown machine is seen (and counted) rather than silently not routed.
    pub fn sensor_wildcards(&self) -> [String; 4] {
        [
            format!("{}/*/accel/*", self.prefix),
            format!("{}/*/encoder", self.prefix),
            format!("{}/*/tacho", self.prefix),
            format!("{}/*/torque", self.prefix),
        ]
    }

    /// Splits a sensor key into (machine, stream, channel): `("m1", "accel", Some("a1"))`.
    pub fn parse_sensor_key<'k>(
        &self,
        key: &'k str,
    ) -> Option<(&'k str, &'k str, Option<&'k str>)> {
        let rest = key.strip_prefix(self.prefix.as_str())?.strip_prefix('/')?;
        let mut parts = rest.split('/');
        let machine = parts.next()?;
        let stream = parts.next()?;
        let channel = parts.next();
        if parts.next().is_some() {
            return None;
        }
        match (stream, channel) {
            ("accel", Some(_)) => Some((machine, stream, channel)),
            ("encoder" | "tacho" | "torque", None) => Some((machine, stream, None)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_design_section_5() {
        let t = Topics::new("cyclomon");
        assert_eq!(t.accel("m1", "a1"), "cyclomon/m1/accel/a1");
        assert_eq!(t.alarm("*"), "cyclomon/*/alarm");
        assert_eq!(
            t.liveliness("default", "a1b2"),
            "cyclomon/@daemon/default/a1b2"
        );
        assert_eq!(t.liveliness_all(), "cyclomon/@daemon/**");
        assert_eq!(
            t.parse_liveliness("cyclomon/@daemon/default/a1b2"),
            Some(("default", Some("a1b2")))
        );
        assert_eq!(
            t.parse_liveliness("cyclomon/@daemon/default"),
            Some(("default", None))
        );
        assert_eq!(t.parse_liveliness("cyclomon/@daemon/a/b/c"), None);
        assert_eq!(t.parse_liveliness("other/@daemon/default/a1b2"), None);
        assert_eq!(
            t.parse_sensor_key("cyclomon/m1/accel/a1"),
            Some(("m1", "accel", Some("a1")))
        );
        assert_eq!(
            t.parse_sensor_key("cyclomon/m1/encoder"),
            Some(("m1", "encoder", None))
        );
        assert_eq!(t.parse_sensor_key("cyclomon/m1/encoder/x"), None);
        assert_eq!(t.parse_sensor_key("other/m1/encoder"), None);
        let t = Topics::new("plant/line2");
        assert_eq!(
            t.parse_sensor_key("plant/line2/m1/torque"),
            Some(("m1", "torque", None))
        );
    }
}
