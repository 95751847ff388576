//! The event skeleton (paper §2.2 step 3, model-spec §3): impacts at exact shaft angles,
//! found on the sampled angle θ(t_i) of any motion profile, weighted and summed.
//!
//! Every event family is a train at angles `offset + k·spacing` (from
//! [`crate::drive::orders`]). The scanner works in revolutions and, for each train,
//! keeps `m_i = floor((θ_i − θ₀)/Δθ + tol)`; an event falls in the interval
//! `(t_{i−1}, t_i]` where `m` changes. The tolerance (`1e-9` of a spacing) makes an event
//! that lies exactly on a sample (the rotation event coincides with every 60th mesh
//! event, and at 4 Hz / 20 kHz every third mesh event lands on a sample) fall on that
//! sample for every family alike, so coincident events add instead of slipping one
//! sample apart (plain floating point loses some of them, model-spec §3).
//!
//! Conventions:
//! * **Weights add** ("recursive filling" of the load vector): the skeleton holds the
//!   summed weight of all events on a sample, not a binary 1 (model-spec §8.16).
//! * **Start**: the shaft is taken to have arrived at θ(0) moving forward, so an event
//!   exactly at θ(0) (Table 2's first rotation and mesh events) falls on sample 0.
//!   This reproduces model-spec §7's reference amplitudes.
//! * **Reversal**: every crossing counts, in either direction (|Δm| events). A shaft that
//!   stops exactly on an event angle and turns back therefore hits it twice.
//! * **Sub-sample timing** ([`EventTiming`]): (a) first sample at or after the crossing
//!   (the paper's way, default), (b) nearest sample, (c) a linear split between the two
//!   neighbouring samples, (d) the exact crossing time, interpolated linearly in θ
//!   between samples (used by the recursion; model-spec §3).
//! * Time t_i = i/f_s for 0-based i (the paper's "t_i = 1/f_s" is a typo, §8.8).

use std::f64::consts::TAU;

/// Where an event between two samples is put (model-spec §3, options a–d).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventTiming {
    /// (a) The first sample at or after the crossing (the paper's way).
    #[default]
    FirstAfter,
    /// (b) The nearest sample.
    Nearest,
    /// (c) Split linearly between the samples before and after (a sinc² low-pass).
    Linear,
    /// (d) The exact crossing time; needs the recursion engine.
    Exact,
}

impl std::str::FromStr for EventTiming {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "first_after" => Ok(Self::FirstAfter),
            "nearest" => Ok(Self::Nearest),
            "linear" => Ok(Self::Linear),
            "exact" => Ok(Self::Exact),
            o => Err(format!(
                "unknown event timing `{o}` (allowed: first_after, nearest, linear, exact)"
            )),
        }
    }
}

/// A train of events in revolutions of the input shaft: `offset + k·spacing`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainTurns {
    /// Spacing [rev], > 0.
    pub spacing: f64,
    /// Offset [rev].
    pub offset: f64,
}

impl TrainTurns {
    /// From a train in radians.
    pub fn from_train(t: &crate::drive::EventTrain) -> Self {
        Self {
            spacing: t.spacing_rad / TAU,
            offset: t.offset_rad / TAU,
        }
    }

    /// Angle of event `k` [rev].
    pub fn event_turns(&self, k: i64) -> f64 {
        self.offset + k as f64 * self.spacing
    }
}

/// Tolerance of the event comparison, in spacings.
pub const EVENT_TOLERANCE: f64 = 1e-9;

/// One event found between two samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    /// Which train (index into the scanner's list).
    pub train: usize,
    /// Event number k along its train.
    pub k: i64,
    /// The event's exact angle [rev].
    pub turns: f64,
    /// Position within the interval (t_{i−1}, t_i] as a fraction in (0, 1]; 1 for an event
    /// on sample i (and for the events on sample 0 at the start).
    pub frac: f64,
}

/// Finds the events of several trains on a stream of sampled angles.
#[derive(Debug, Clone)]
pub struct EventScanner {
    trains: Vec<TrainTurns>,
    last_m: Vec<i64>,
    /// Per train, an angle band `[lo, hi)` [rev] inside which `m` cannot have changed:
    /// the exact bin shrunk by a margin far above rounding, so the common case is two
    /// comparisons and the exact floor runs only near an event.
    band: Vec<(f64, f64)>,
    last_turns: f64,
    started: bool,
}

impl EventScanner {
    pub fn new(trains: Vec<TrainTurns>) -> Self {
        let n = trains.len();
        Self {
            trains,
            last_m: vec![0; n],
            band: vec![(f64::INFINITY, f64::NEG_INFINITY); n],
            last_turns: 0.0,
            started: false,
        }
    }

    pub fn trains(&self) -> &[TrainTurns] {
        &self.trains
    }

    fn index(train: &TrainTurns, turns: f64) -> i64 {
        // Saturating float→int cast: absurd angles cannot panic.
        ((turns - train.offset) / train.spacing + EVENT_TOLERANCE).floor() as i64
    }

    fn band_of(train: &TrainTurns, m: i64) -> (f64, f64) {
        let margin = 1e-6 * train.spacing;
        let lo = train.event_turns(m) - EVENT_TOLERANCE * train.spacing + margin;
        let hi = train.event_turns(m + 1) - EVENT_TOLERANCE * train.spacing - margin;
        (lo, hi)
    }

    /// Feeds the angle of the next sample [rev]; calls `f` for every event in the interval
    /// that ends at this sample (for the first sample: the events exactly at its angle).
    pub fn push(&mut self, turns: f64, mut f: impl FnMut(Event)) {
        if self.started {
            self.scan_batch(&[turns], |_, e| f(e));
        } else {
            self.start(turns, &mut f);
        }
    }

    /// The first sample: events exactly at its angle (within tolerance) fall on it.
    fn start(&mut self, turns: f64, f: &mut dyn FnMut(Event)) {
        self.started = true;
        for (ti, tr) in self.trains.iter().enumerate() {
            let m = Self::index(tr, turns);
            self.last_m[ti] = m;
            self.band[ti] = Self::band_of(tr, m);
            let x = (turns - tr.offset) / tr.spacing;
            if (x - m as f64).abs() <= EVENT_TOLERANCE * 2.0 {
                f(Event {
                    train: ti,
                    k: m,
                    turns: tr.event_turns(m),
                    frac: 1.0,
                });
            }
        }
        self.last_turns = turns;
    }

    /// Feeds the angles of the next samples [rev] at once (after the first sample has been
    /// pushed); calls `f(b, event)` for every event in the interval that ends at
    /// `turns[b]`. Trains are scanned one after the other, each over the whole batch:
    /// inside a band the test is two comparisons, so the cost is about one nanosecond per
    /// sample and train.
    pub fn scan_batch(&mut self, turns: &[f64], mut f: impl FnMut(usize, Event)) {
        let Some(&last) = turns.last() else {
            return;
        };
        let mut off = 0;
        if !self.started {
            // The first sample: the events exactly at θ(0).
            self.start(turns[0], &mut |e| f(0, e));
            off = 1;
        }
        let first_prev = self.last_turns;
        for (ti, tr) in self.trains.iter().enumerate() {
            let (mut lo, mut hi) = self.band[ti];
            let mut m0 = self.last_m[ti];
            for (b, &t) in turns.iter().enumerate().skip(off) {
                if t >= lo && t < hi {
                    continue;
                }
                let m = Self::index(tr, t);
                (lo, hi) = Self::band_of(tr, m);
                if m == m0 {
                    continue;
                }
                let prev = if b == off { first_prev } else { turns[b - 1] };
                let span = t - prev;
                // Forward: events m0+1..=m; backward: events m+1..=m0 (each boundary crossed).
                let (a, z) = if m > m0 { (m0 + 1, m) } else { (m + 1, m0) };
                for k in a..=z {
                    let at = tr.event_turns(k);
                    let frac = if span != 0.0 {
                        ((at - prev) / span).clamp(0.0, 1.0)
                    } else {
                        1.0
                    };
                    f(
                        b,
                        Event {
                            train: ti,
                            k,
                            turns: at,
                            frac,
                        },
                    );
                }
                m0 = m;
            }
            self.band[ti] = (lo, hi);
            self.last_m[ti] = m0;
        }
        self.last_turns = last;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coincident_events_land_on_the_same_sample() {
        // Table 2: 4 Hz, 20 kHz; rotation every 5000 samples, mesh every 83.33 samples.
        let mut sc = EventScanner::new(vec![
            TrainTurns {
                spacing: 1.0,
                offset: 0.0,
            },
            TrainTurns {
                spacing: TAU / 60.0 / TAU,
                offset: 0.0,
            },
        ]);
        let mut rot = Vec::new();
        let mut mesh = Vec::new();
        for i in 0..400_000u32 {
            let turns = 4.0 * (f64::from(i) / 2e4);
            sc.push(turns, |e| {
                if e.train == 0 {
                    rot.push(i)
                } else {
                    mesh.push((i, e.k))
                }
            });
        }
        assert_eq!(rot.len(), 80);
        assert_eq!(mesh.len(), 4800);
        for (j, &i) in rot.iter().enumerate() {
            assert_eq!(i, 5000 * j as u32);
            // The 60·j-th mesh event is on the same sample.
            assert!(mesh.contains(&(i, 60 * j as i64)), "rotation {j} at {i}");
        }
        // Mesh event k is on sample ceil(k·250/3).
        for &(i, k) in &mesh {
            assert_eq!(i as i64, (k * 250 + 2) / 3, "mesh {k}");
        }
    }

    #[test]
    fn reversal_counts_both_crossings() {
        let mut sc = EventScanner::new(vec![TrainTurns {
            spacing: 0.1,
            offset: 0.05,
        }]);
        let mut hits = Vec::new();
        for a in [0.0, 0.04, 0.06, 0.16, 0.14, 0.02] {
            sc.push(a, |e| hits.push((e.k, (e.frac * 100.0).round() / 100.0)));
        }
        // Forward over 0.05 (k=0) and 0.15 (k=1), back over 0.15 and 0.05.
        assert_eq!(hits, vec![(0, 0.5), (1, 0.9), (1, 0.5), (0, 0.75)]);
    }
}
