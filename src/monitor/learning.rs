//! Commissioning in the daemon (`machines.ID.learn`): the healthy per-block indicator
//! values a machine gives while it learns, grouped by operating-point bin, its progress,
//! and the rule that says when it is done (docs/calibration.md, "Commissioning in the
//! daemon").
//!
//! Pure and synchronous: the daemon's worker feeds it every judged block
//! ([`Learner::push`]), keeps its [`LearningProgress`] in the state directory and, once
//! [`Learner::is_done`], hands [`Learner::runs`] to the one builder of calibration files
//! ([`crate::pipeline::calibrate`], the same as `cyclomon calibrate`).
//!
//! * **Which blocks.** As `calibrate`: blocks of good quality only, at a finite operating
//!   point inside the machine's speed window (a block outside it is never judged), with
//!   every indicator finite.
//! * **Runs.** The statistics take the lag-1 correlation within a recording
//!   ([`super::healthy_stats`]); online, a *segment* plays that part: consecutive blocks
//!   that overlap or touch (the next starts no later than half a block after the previous
//!   ended). A gap, a bad block, a stop or a restart of the daemon starts a new segment.
//! * **Elapsed time** is machine time with data: the sum of the segments' spans (first
//!   block start to last block end). Hours the drive stood still or the daemon was down
//!   do not count: they showed nothing of the machine.
//! * **Done** when `elapsed ≥ hours` and some bin has at least `min_blocks_per_bin`
//!   blocks, and either every bin with data has that many or `elapsed ≥ 2 × hours` (a bin
//!   the machine only passes through must not hold the commissioning up for ever; such a
//!   bin gets its limits as `calibrate` gives a bin of few blocks: from the model).
//! * **Bounded.** At most [`MAX_BLOCKS_PER_BIN`] blocks are kept per bin; later ones of a
//!   full bin are counted in `dropped` and left out.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::calibration_file::{AnalysisInfo, HealthyBlock, SourceInfo, rfc3339_utc, sha256_hex};
use super::operating_point::{BinKey, BinSpec, OperatingPoint};

/// Most blocks kept per bin (memory and the size of the progress file are bounded by it;
/// the limits need a few hundred).
pub const MAX_BLOCKS_PER_BIN: usize = 5_000;

/// Most hours a commissioning may be configured to last (a year).
pub const MAX_HOURS: f64 = 8_760.0;

/// `machines.ID.learn`, validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnSettings {
    /// Machine time with data to learn for [h], in (0, [`MAX_HOURS`]].
    pub hours: f64,
    /// Blocks every bin with data needs, ≥ 1.
    pub min_blocks_per_bin: u64,
    /// Per-block false-alarm probability of the machine's alert (as `calibrate --pfa`).
    pub pfa: f64,
}

/// One healthy block as kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnedBlock {
    pub speed_hz: f64,
    pub torque_nm: f64,
    /// In the order of [`LearningProgress::indicators`].
    pub values: Vec<f64>,
}

/// Consecutive blocks (see the module docs, "Runs").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// First block's start and last block's end [ns, data time].
    pub start_ns: i64,
    pub end_ns: i64,
    pub blocks: Vec<LearnedBlock>,
}

/// What a learning machine has collected: what the daemon keeps across restarts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearningProgress {
    pub machine: String,
    /// The drive fingerprint ([`super::calibration_file::drive_fingerprint`]).
    pub drive_fingerprint: String,
    pub indicators: Vec<String>,
    /// The analysis the values were measured with (another one makes them useless).
    pub analysis: AnalysisInfo,
    pub bins: BinSpec,
    /// When learning began [ns since the Unix epoch, wall clock].
    pub started_ns: i64,
    /// The accelerometer's sample rate [Hz] (`None` until the first block).
    pub sample_rate_hz: Option<f64>,
    pub segments: Vec<Segment>,
    /// Blocks left out because their bin was full.
    pub dropped: u64,
}

/// One bin's progress.
#[derive(Debug, Clone, PartialEq)]
pub struct BinProgress {
    pub key: BinKey,
    pub label: String,
    pub blocks: u64,
    pub need: u64,
}

/// A judged block as the learner sees it.
#[derive(Debug, Clone, Copy)]
pub struct LearnInput<'a> {
    pub block_start_ns: i64,
    pub block_end_ns: i64,
    pub point: OperatingPoint,
    /// Good quality (no data problem).
    pub good: bool,
    pub values: &'a [f64],
}

/// Why a kept progress cannot go on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProgressMismatch {
    #[error("it is the progress of machine \"{0}\"")]
    Machine(String),
    #[error("it was collected on another drive (fingerprint {found}, now {now})")]
    Drive { found: String, now: String },
    #[error("its indicators ({found}) are not the machine's ({now})")]
    Indicators { found: String, now: String },
    #[error("it was measured with other analysis settings ({found:?}, now {now:?})")]
    Analysis {
        found: Box<AnalysisInfo>,
        now: Box<AnalysisInfo>,
    },
    #[error("its bins ({found:?}) are not the configured ones ({now:?})")]
    Bins { found: BinSpec, now: BinSpec },
    #[error("a block holds {found} values for {want} indicators")]
    Values { found: usize, want: usize },
}

impl LearningProgress {
    /// An empty progress begun at `started_ns`.
    pub fn new(
        machine: &str,
        drive_fingerprint: &str,
        indicators: Vec<String>,
        analysis: AnalysisInfo,
        bins: BinSpec,
        started_ns: i64,
    ) -> Self {
        Self {
            machine: machine.to_string(),
            drive_fingerprint: drive_fingerprint.to_string(),
            indicators,
            analysis,
            bins,
            started_ns,
            sample_rate_hz: None,
            segments: Vec::new(),
            dropped: 0,
        }
    }

    /// Whether a kept progress belongs to the machine as `fresh` describes it now.
    pub fn check_matches(&self, fresh: &Self) -> Result<(), ProgressMismatch> {
        if self.machine != fresh.machine {
            return Err(ProgressMismatch::Machine(self.machine.clone()));
        }
        if self.drive_fingerprint != fresh.drive_fingerprint {
            return Err(ProgressMismatch::Drive {
                found: self.drive_fingerprint.clone(),
                now: fresh.drive_fingerprint.clone(),
            });
        }
        if self.indicators != fresh.indicators {
            return Err(ProgressMismatch::Indicators {
                found: self.indicators.join(","),
                now: fresh.indicators.join(","),
            });
        }
        if self.analysis != fresh.analysis {
            return Err(ProgressMismatch::Analysis {
                found: Box::new(self.analysis.clone()),
                now: Box::new(fresh.analysis.clone()),
            });
        }
        if self.bins != fresh.bins {
            return Err(ProgressMismatch::Bins {
                found: self.bins,
                now: fresh.bins,
            });
        }
        let want = self.indicators.len();
        if let Some(b) = self
            .segments
            .iter()
            .flat_map(|s| &s.blocks)
            .find(|b| b.values.len() != want)
        {
            return Err(ProgressMismatch::Values {
                found: b.values.len(),
                want,
            });
        }
        Ok(())
    }
}

/// A machine learning its calibration.
#[derive(Debug, Clone)]
pub struct Learner {
    settings: LearnSettings,
    progress: LearningProgress,
    /// The speed window `[min, max]` of blocks taken [Hz, unsigned].
    window: (f64, f64),
    counts: BTreeMap<BinKey, u64>,
    /// The last block taken continues the last segment (false after a restart).
    open: bool,
}

impl Learner {
    /// Goes on from `progress` (new or restored); blocks outside `window` (Hz) are left
    /// out. A restored progress's last segment is closed: the next block starts another.
    pub fn new(settings: LearnSettings, progress: LearningProgress, window: (f64, f64)) -> Self {
        let mut counts = BTreeMap::new();
        for b in progress.segments.iter().flat_map(|s| &s.blocks) {
            if let Some(k) = progress
                .bins
                .bin_of(&OperatingPoint::new(b.speed_hz, b.torque_nm))
            {
                *counts.entry(k).or_insert(0) += 1;
            }
        }
        Self {
            settings,
            progress,
            window,
            counts,
            open: false,
        }
    }

    pub fn settings(&self) -> &LearnSettings {
        &self.settings
    }

    /// New `hours`, `min_blocks_per_bin`, `pfa` or window (a reload); what was collected stays.
    pub fn set_settings(&mut self, settings: LearnSettings, window: (f64, f64)) {
        self.settings = settings;
        self.window = window;
    }

    pub fn progress(&self) -> &LearningProgress {
        &self.progress
    }

    /// Notes the accelerometer's sample rate (the model of bins with few blocks runs at it).
    pub fn set_sample_rate(&mut self, hz: f64) {
        if hz.is_finite() && hz > 0.0 {
            self.progress.sample_rate_hz = Some(hz);
        }
    }

    /// Takes a judged block if it is a healthy one (see the module docs); whether it did.
    /// A block not taken closes the segment.
    pub fn push(&mut self, b: &LearnInput<'_>) -> bool {
        let speed = b.point.speed_hz.abs();
        let taken = b.good
            && b.point.is_finite()
            && speed >= self.window.0
            && speed <= self.window.1
            && b.values.len() == self.progress.indicators.len()
            && b.values.iter().all(|v| v.is_finite())
            && b.block_end_ns > b.block_start_ns;
        let key = if taken {
            self.progress.bins.bin_of(&b.point)
        } else {
            None
        };
        let Some(key) = key else {
            self.open = false;
            return false;
        };
        let count = self.counts.entry(key).or_insert(0);
        if *count as usize >= MAX_BLOCKS_PER_BIN {
            self.progress.dropped += 1;
            self.open = false;
            return false;
        }
        *count += 1;
        let block = LearnedBlock {
            speed_hz: b.point.speed_hz,
            torque_nm: b.point.torque_nm,
            values: b.values.to_vec(),
        };
        let half = (b.block_end_ns - b.block_start_ns) / 2;
        match self.progress.segments.last_mut() {
            Some(s) if self.open && b.block_start_ns <= s.end_ns.saturating_add(half) => {
                s.end_ns = s.end_ns.max(b.block_end_ns);
                s.blocks.push(block);
            }
            _ => self.progress.segments.push(Segment {
                start_ns: b.block_start_ns,
                end_ns: b.block_end_ns,
                blocks: vec![block],
            }),
        }
        self.open = true;
        true
    }

    /// Machine time with data [s] (see the module docs).
    pub fn elapsed_s(&self) -> f64 {
        self.progress
            .segments
            .iter()
            .map(|s| (s.end_ns - s.start_ns).max(0) as f64 * 1e-9)
            .sum()
    }

    /// Blocks taken so far.
    pub fn blocks(&self) -> u64 {
        self.counts.values().sum()
    }

    /// Every bin with data, in bin order.
    pub fn bins(&self) -> Vec<BinProgress> {
        self.counts
            .iter()
            .map(|(k, &n)| BinProgress {
                key: *k,
                label: self.progress.bins.label(k),
                blocks: n,
                need: self.settings.min_blocks_per_bin,
            })
            .collect()
    }

    /// Done (see the module docs).
    pub fn is_done(&self) -> bool {
        let need = self.settings.min_blocks_per_bin;
        let hours_s = self.settings.hours * 3600.0;
        let elapsed = self.elapsed_s();
        let some = self.counts.values().any(|&n| n >= need);
        let all = self.counts.values().all(|&n| n >= need);
        elapsed >= hours_s && some && (all || elapsed >= 2.0 * hours_s)
    }

    /// How far along, in [0, 1]: the smaller of the time's share and the least full bin's
    /// share (0 before any block); 1 when done.
    pub fn ratio(&self) -> f64 {
        if self.is_done() {
            return 1.0;
        }
        let need = self.settings.min_blocks_per_bin.max(1) as f64;
        let time = self.elapsed_s() / (self.settings.hours * 3600.0);
        let bins = self
            .counts
            .values()
            .map(|&n| n as f64 / need)
            .fold(f64::INFINITY, f64::min);
        if !bins.is_finite() {
            return 0.0;
        }
        time.min(bins).clamp(0.0, 1.0)
    }

    /// The collected blocks as the calibration builder takes them: one run per segment,
    /// its source named `online <start>/<end>` (data time, UTC), with its span, its block
    /// count and the SHA-256 of its values; `samples` is 0 (the daemon keeps none).
    pub fn runs(&self) -> Vec<(SourceInfo, Vec<HealthyBlock>)> {
        self.progress
            .segments
            .iter()
            .map(|s| {
                let mut bytes =
                    Vec::with_capacity(s.blocks.len() * 8 * (2 + s.blocks[0].values.len()));
                for b in &s.blocks {
                    for v in [b.speed_hz, b.torque_nm].iter().chain(&b.values) {
                        bytes.extend_from_slice(&v.to_le_bytes());
                    }
                }
                let t = |ns: i64| rfc3339_utc(ns.div_euclid(1_000_000_000));
                let source = SourceInfo {
                    name: format!("online {}/{}", t(s.start_ns), t(s.end_ns)),
                    samples: 0,
                    duration_s: (s.end_ns - s.start_ns) as f64 * 1e-9,
                    sha256: sha256_hex(&bytes),
                    blocks: s.blocks.len() as u64,
                };
                let blocks = s
                    .blocks
                    .iter()
                    .map(|b| HealthyBlock {
                        point: OperatingPoint::new(b.speed_hz, b.torque_nm),
                        values: b.values.clone(),
                    })
                    .collect();
                (source, blocks)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn analysis() -> AnalysisInfo {
        AnalysisInfo {
            samples_per_rev: 512,
            revs_per_block: 87,
            overlap: 0.5,
            window: "hann".into(),
            band_bins: 1,
            average_alpha: 0.5,
        }
    }

    fn learner(hours: f64, need: u64) -> Learner {
        let p = LearningProgress::new(
            "m1",
            "fp",
            vec!["a".into(), "b".into()],
            analysis(),
            BinSpec::default(),
            0,
        );
        Learner::new(
            LearnSettings {
                hours,
                min_blocks_per_bin: need,
                pfa: 1e-4,
            },
            p,
            (1.0, 40.0),
        )
    }

    /// Block `k` of 10 s starting every 5 s (overlap 0.5) at `speed`.
    fn block(k: i64, speed: f64, good: bool, values: &[f64]) -> LearnInput<'_> {
        LearnInput {
            block_start_ns: k * 5_000_000_000,
            block_end_ns: k * 5_000_000_000 + 10_000_000_000,
            point: OperatingPoint::new(speed, 20.0),
            good,
            values,
        }
    }

    #[test]
    fn only_good_blocks_inside_the_window_with_finite_values_are_taken() {
        let mut l = learner(1.0, 10);
        let v = [1.0, 2.0];
        assert!(l.push(&block(0, 4.0, true, &v)));
        assert!(!l.push(&block(1, 4.0, false, &v)), "bad quality");
        assert!(!l.push(&block(2, 0.5, true, &v)), "below the window");
        assert!(!l.push(&block(3, 50.0, true, &v)), "above the window");
        assert!(
            !l.push(&block(4, 4.0, true, &[1.0, f64::NAN])),
            "a NaN value"
        );
        assert!(!l.push(&block(5, 4.0, true, &[1.0])), "too few values");
        assert!(!l.push(&block(6, f64::NAN, true, &v)), "no speed");
        assert_eq!(l.blocks(), 1);
    }

    #[test]
    fn consecutive_blocks_make_one_segment_and_a_gap_or_a_bad_block_starts_another() {
        let mut l = learner(1.0, 10);
        let v = [1.0, 2.0];
        for k in 0..4 {
            assert!(l.push(&block(k, 4.0, true, &v)));
        }
        // Block 4 is bad; 5.. are taken again: a second segment.
        assert!(!l.push(&block(4, 4.0, false, &v)));
        for k in 5..7 {
            l.push(&block(k, 4.0, true, &v));
        }
        // A jump of a minute: a third.
        l.push(&block(20, 4.0, true, &v));
        let segs = &l.progress().segments;
        assert_eq!(
            segs.iter().map(|s| s.blocks.len()).collect::<Vec<_>>(),
            [4, 2, 1]
        );
        // Spans: 0–25 s, 25–40 s, 100–110 s.
        assert!(
            (l.elapsed_s() - (25.0 + 15.0 + 10.0)).abs() < 1e-9,
            "{}",
            l.elapsed_s()
        );
        let runs = l.runs();
        assert_eq!(runs.len(), 3);
        assert_eq!(runs[0].0.blocks, 4);
        assert_eq!(
            runs[0].0.name,
            "online 1970-01-01T00:00:00Z/1970-01-01T00:00:25Z"
        );
        assert_ne!(runs[0].0.sha256, runs[1].0.sha256);
        // A restart (a new learner on the kept progress) closes the last segment.
        let mut again = Learner::new(*l.settings(), l.progress().clone(), (1.0, 40.0));
        assert_eq!(again.blocks(), 7);
        again.push(&block(21, 4.0, true, &v));
        assert_eq!(again.progress().segments.len(), 4);
    }

    #[test]
    fn done_needs_the_hours_and_the_blocks_of_every_bin_or_twice_the_hours() {
        // 0.01 h = 36 s; 3 blocks a bin.
        let mut l = learner(0.01, 3);
        let v = [1.0, 2.0];
        assert_eq!(l.ratio(), 0.0);
        for k in 0..3 {
            l.push(&block(k, 4.0, true, &v));
        }
        // 20 s of 36, 3 of 3 blocks.
        assert!(!l.is_done());
        assert!((l.ratio() - 20.0 / 36.0).abs() < 1e-9, "{}", l.ratio());
        l.push(&block(3, 4.0, true, &v));
        l.push(&block(4, 4.0, true, &v));
        l.push(&block(5, 4.0, true, &v));
        // 35 s; one block at 6 Hz: a second bin with 1 of 3.
        l.push(&block(6, 6.0, true, &v));
        assert!((l.elapsed_s() - 40.0).abs() < 1e-9);
        assert!(!l.is_done(), "the 6 Hz bin has 1 of 3 blocks");
        assert!((l.ratio() - 1.0 / 3.0).abs() < 1e-9);
        let bins = l.bins();
        assert_eq!(bins.len(), 2);
        assert_eq!((bins[0].label.as_str(), bins[0].blocks), ("s4.0-t20.0", 6));
        assert_eq!(
            (bins[1].label.as_str(), bins[1].blocks, bins[1].need),
            ("s6.0-t20.0", 1, 3)
        );
        // Twice the hours (72 s) at 4 Hz: done, the rare bin gets model limits.
        for k in 7..14 {
            l.push(&block(k, 4.0, true, &v));
        }
        assert!(l.elapsed_s() >= 72.0, "{}", l.elapsed_s());
        assert!(l.is_done());
        assert_eq!(l.ratio(), 1.0);
    }

    #[test]
    fn a_full_bin_counts_what_it_leaves_out() {
        let mut l = learner(1.0, 1);
        let v = [1.0, 2.0];
        for k in 0..(MAX_BLOCKS_PER_BIN as i64 + 3) {
            l.push(&block(k, 4.0, true, &v));
        }
        assert_eq!(l.blocks(), MAX_BLOCKS_PER_BIN as u64);
        assert_eq!(l.progress().dropped, 3);
    }

    #[test]
    fn a_kept_progress_of_another_machine_drive_or_analysis_is_refused() {
        let l = learner(1.0, 1);
        let fresh = l.progress().clone();
        assert!(fresh.check_matches(&fresh).is_ok());
        let mut other = fresh.clone();
        other.machine = "m2".into();
        assert!(matches!(
            other.check_matches(&fresh),
            Err(ProgressMismatch::Machine(_))
        ));
        let mut other = fresh.clone();
        other.analysis.revs_per_block = 16;
        let e = other.check_matches(&fresh).unwrap_err();
        assert!(e.to_string().contains("analysis"), "{e}");
        let mut other = fresh.clone();
        other.drive_fingerprint = "x".into();
        assert!(matches!(
            other.check_matches(&fresh),
            Err(ProgressMismatch::Drive { .. })
        ));
        let mut other = fresh.clone();
        other.segments.push(Segment {
            start_ns: 0,
            end_ns: 1,
            blocks: vec![LearnedBlock {
                speed_hz: 4.0,
                torque_nm: 20.0,
                values: vec![1.0],
            }],
        });
        assert!(matches!(
            other.check_matches(&fresh),
            Err(ProgressMismatch::Values { found: 1, want: 2 })
        ));
    }
}
