//! A progress bar on stderr for analyses that take more than a moment: shown only when
//! stderr is a terminal, only after the first second, redrawn at most ten times a
//! second, and erased at the end (a log or a pipe never sees it).

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Shown after this long.
const DELAY: Duration = Duration::from_secs(1);
/// Redrawn at most this often.
const EVERY: Duration = Duration::from_millis(100);
/// Characters of the bar.
const WIDTH: usize = 30;

pub(crate) struct Progress {
    who: String,
    enabled: bool,
    start: Instant,
    last: Option<Instant>,
}

impl Progress {
    /// A bar for `who` (`analyze`, …), on when stderr is a terminal.
    pub(crate) fn new(who: &str) -> Self {
        Self::with(who, std::io::stderr().is_terminal())
    }

    fn with(who: &str, enabled: bool) -> Self {
        Self {
            who: who.to_string(),
            enabled,
            start: Instant::now(),
            last: None,
        }
    }

    /// `fraction` (0 to 1) of the work is done.
    pub(crate) fn update(&mut self, fraction: f64) {
        if !self.enabled {
            return;
        }
        let now = Instant::now();
        let elapsed = now - self.start;
        if elapsed < DELAY || self.last.is_some_and(|l| now - l < EVERY) {
            return;
        }
        self.last = Some(now);
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\r{}", line(&self.who, fraction, elapsed));
        let _ = err.flush();
    }

    /// Erases the bar if it was drawn.
    pub(crate) fn finish(&mut self) {
        if self.last.take().is_some() {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[K");
            let _ = err.flush();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// One line of the bar: `cyclomon analyze [#######.......]  45 %  3.2 s, about 3.9 s left`.
fn line(who: &str, fraction: f64, elapsed: Duration) -> String {
    let f = if fraction.is_finite() {
        fraction.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let filled = (f * WIDTH as f64).round() as usize;
    let secs = elapsed.as_secs_f64();
    let left = if f > 0.0 {
        format!(", about {:.1} s left", secs * (1.0 - f) / f)
    } else {
        String::new()
    };
    format!(
        "cyclomon {who} [{}{}] {:>3.0} %  {secs:.1} s{left}",
        "#".repeat(filled),
        ".".repeat(WIDTH - filled),
        100.0 * f
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_shows_fraction_and_time_left() {
        let l = line("analyze", 0.5, Duration::from_secs(2));
        assert_eq!(
            l,
            format!(
                "cyclomon analyze [{}{}]  50 %  2.0 s, about 2.0 s left",
                "#".repeat(15),
                ".".repeat(15)
            )
        );
        assert!(line("analyze", 0.0, Duration::ZERO).ends_with("0 %  0.0 s"));
        assert!(line("analyze", f64::NAN, Duration::ZERO).contains("  0 %"));
        assert!(line("analyze", 7.0, Duration::ZERO).contains("100 %"));
    }

    #[test]
    fn off_when_not_a_terminal_and_quiet_in_the_first_second() {
        let mut p = Progress::with("analyze", false);
        p.update(0.5);
        assert!(p.last.is_none());
        let mut p = Progress::with("analyze", true);
        p.update(0.5);
        assert!(p.last.is_none(), "drawn within the first second");
    }
}
