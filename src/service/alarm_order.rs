//! What an alarm subscriber makes of each alarm it receives (issue 13.5): shown once, in
//! order, and every alarm it can no longer get named. `cyclomon watch` keeps one
//! [`AlarmOrder`]; `deploy/clients/cyclomon_alarms.py` follows the same rules.
//!
//! The daemon numbers the alarms of each machine (`alarm_sequence`, 1, 2, 3, … without a gap,
//! kept across restarts by the state file). The advanced subscriber already drops what it
//! has delivered from one publisher and asks that publisher's cache for what it missed, but
//! a restarted daemon is a new publisher that puts again the alarms it had not confirmed
//! (docs/operations.md "State across restarts"), and an alarm may never have reached the
//! cache (the alarm queue was full; the cache had dropped it before a late subscriber
//! asked). So per (instance, machine):
//!
//! * an alarm numbered above the last one shown is new; numbers skipped in between are
//!   **missed** (not the first alarm seen: a subscriber that joins late starts wherever the
//!   daemon's cache starts);
//! * an alarm already shown (same number, same `time_ns`) is a duplicate, dropped;
//! * a number reported missed that arrives after all is shown, **late** (out of order);
//! * a lower number with a later `time_ns` than the last one shown means the daemon began
//!   its numbering again (it keeps no state, `state.dir = "none"`): the count starts over;
//! * a lower number with an earlier time is from before what this subscriber followed
//!   (a restarted daemon's republished alarms, older than the ones seen): dropped;
//! * number 0 (a daemon that does not number its alarms) is shown as it comes.

use std::collections::{BTreeMap, BTreeSet, HashMap};

/// How many shown alarms per machine are remembered to tell a duplicate.
const REMEMBERED: usize = 4096;

/// How many missed numbers per machine are remembered, to tell a late one.
const MISSED_REMEMBERED: usize = 4096;

/// What to do with one alarm.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Seen {
    /// Show it; `missed` are the numbers skipped since the last one shown (first, last).
    New { missed: Option<(u64, u64)> },
    /// Show it: it was reported missed and has arrived after all.
    Late,
    /// Shown already: drop it.
    Duplicate,
    /// Older than what this subscriber followed: drop it.
    Before,
    /// The daemon numbers again from here (it was at `last`): show it.
    Restarted { last: u64 },
    /// No number (0): show it, nothing to check.
    Unnumbered,
}

impl Seen {
    /// Whether the alarm is to be shown.
    pub fn show(&self) -> bool {
        !matches!(self, Self::Duplicate | Self::Before)
    }
}

/// One machine of one daemon instance.
#[derive(Debug, Default)]
struct Track {
    last: u64,
    last_time_ns: i64,
    /// Shown: number → time_ns.
    shown: BTreeMap<u64, i64>,
    missed: BTreeSet<u64>,
}

/// The alarms shown so far, per (instance, machine), and the count of missed numbers.
#[derive(Debug, Default)]
pub struct AlarmOrder {
    tracks: HashMap<(String, String), Track>,
    missed_total: u64,
}

impl AlarmOrder {
    /// Judges the alarm numbered `sequence` of `machine` from daemon `instance`, decided at
    /// `time_ns`, and records it if it is to be shown.
    pub fn observe(&mut self, instance: &str, machine: &str, sequence: u64, time_ns: i64) -> Seen {
        if sequence == 0 {
            return Seen::Unnumbered;
        }
        let t = self
            .tracks
            .entry((instance.to_string(), machine.to_string()))
            .or_default();
        if t.shown.get(&sequence) == Some(&time_ns) {
            return Seen::Duplicate;
        }
        let seen = if t.last == 0 || sequence > t.last {
            let missed = (t.last > 0 && sequence > t.last + 1).then(|| (t.last + 1, sequence - 1));
            if let Some((a, b)) = missed {
                self.missed_total += b - a + 1;
                // Remember the newest missed numbers only (a huge gap is still counted).
                for n in a.max(b.saturating_sub(MISSED_REMEMBERED as u64 - 1))..=b {
                    t.missed.insert(n);
                }
                while t.missed.len() > MISSED_REMEMBERED {
                    t.missed.pop_first();
                }
            }
            Seen::New { missed }
        } else if t.missed.remove(&sequence) {
            self.missed_total -= 1;
            t.shown.insert(sequence, time_ns);
            trim(&mut t.shown);
            return Seen::Late;
        } else if time_ns > t.last_time_ns {
            let last = t.last;
            t.shown.clear();
            t.missed.clear();
            Seen::Restarted { last }
        } else {
            return Seen::Before;
        };
        t.last = sequence;
        t.last_time_ns = time_ns;
        t.shown.insert(sequence, time_ns);
        trim(&mut t.shown);
        seen
    }

    /// Alarm numbers missed so far and not arrived since, over every machine.
    pub fn missed(&self) -> u64 {
        self.missed_total
    }
}

fn trim(shown: &mut BTreeMap<u64, i64>) {
    while shown.len() > REMEMBERED {
        shown.pop_first();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn consecutive_alarms_are_new_and_a_repeat_is_a_duplicate() {
        let mut o = AlarmOrder::default();
        assert_eq!(o.observe("a", "m1", 7, 70), Seen::New { missed: None });
        assert_eq!(o.observe("a", "m1", 8, 80), Seen::New { missed: None });
        assert_eq!(o.observe("a", "m1", 8, 80), Seen::Duplicate);
        assert_eq!(o.observe("a", "m1", 7, 70), Seen::Duplicate);
        assert!(!Seen::Duplicate.show());
        assert_eq!(o.missed(), 0);
    }

    #[test]
    fn a_gap_is_missed_and_a_late_arrival_is_shown_once() {
        let mut o = AlarmOrder::default();
        o.observe("a", "m1", 1, 10);
        assert_eq!(
            o.observe("a", "m1", 5, 50),
            Seen::New {
                missed: Some((2, 4))
            }
        );
        assert_eq!(o.missed(), 3);
        assert_eq!(o.observe("a", "m1", 3, 30), Seen::Late);
        assert_eq!(o.missed(), 2);
        assert_eq!(o.observe("a", "m1", 3, 30), Seen::Duplicate);
        assert_eq!(o.observe("a", "m1", 6, 60), Seen::New { missed: None });
    }

    #[test]
    fn machines_and_instances_are_numbered_apart() {
        let mut o = AlarmOrder::default();
        o.observe("a", "m1", 4, 40);
        assert_eq!(o.observe("a", "m2", 1, 41), Seen::New { missed: None });
        assert_eq!(o.observe("b", "m1", 1, 42), Seen::New { missed: None });
        assert_eq!(o.observe("a", "m1", 5, 43), Seen::New { missed: None });
        assert_eq!(o.missed(), 0);
    }

    #[test]
    fn a_republished_older_alarm_is_dropped_and_a_new_numbering_starts_over() {
        let mut o = AlarmOrder::default();
        o.observe("a", "m1", 50, 500);
        o.observe("a", "m1", 51, 510);
        // A restarted daemon puts 45..51 again (unconfirmed before its crash): 45..49 were
        // before this subscriber joined, 50 and 51 were shown.
        assert_eq!(o.observe("a", "m1", 45, 450), Seen::Before);
        assert_eq!(o.observe("a", "m1", 51, 510), Seen::Duplicate);
        assert_eq!(o.observe("a", "m1", 52, 520), Seen::New { missed: None });
        // A daemon without state numbers from 1 again, later in time.
        assert_eq!(o.observe("a", "m1", 1, 900), Seen::Restarted { last: 52 });
        assert_eq!(o.observe("a", "m1", 2, 910), Seen::New { missed: None });
        assert_eq!(o.missed(), 0);
    }

    #[test]
    fn unnumbered_alarms_are_shown_unchecked() {
        let mut o = AlarmOrder::default();
        assert_eq!(o.observe("a", "m1", 0, 1), Seen::Unnumbered);
        assert_eq!(o.observe("a", "m1", 0, 1), Seen::Unnumbered);
        assert!(Seen::Unnumbered.show());
    }

    #[test]
    fn a_huge_gap_is_counted_whole_and_remembered_in_part() {
        let mut o = AlarmOrder::default();
        o.observe("a", "m1", 1, 1);
        o.observe("a", "m1", 1_000_002, 2);
        assert_eq!(o.missed(), 1_000_000);
        assert_eq!(o.observe("a", "m1", 1_000_001, 3), Seen::Late);
        assert_eq!(o.missed(), 999_999);
        // Too old to be remembered as missed: earlier in time than the last one shown.
        assert_eq!(o.observe("a", "m1", 2, 0), Seen::Before);
    }
}
