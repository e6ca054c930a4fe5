//! Progress of a long command on stderr: on a terminal one line rewritten in place (at most ten
//! times a second), in a piped log a line at each tenth of the work, so neither floods.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Reports `done` of `total` steps of one task under a label (`scan: frame`, `eval booth: phase`).
pub struct Progress {
    label: String,
    total: usize,
    terminal: bool,
    quiet: bool,
    started: Instant,
    last_drawn: Option<Instant>,
    last_tenth: usize,
}

impl Progress {
    /// A reporter; `quiet` (a `--json` run, say) prints nothing.
    pub fn new(label: impl Into<String>, total: usize, quiet: bool) -> Self {
        Self {
            label: label.into(),
            total,
            terminal: std::io::stderr().is_terminal(),
            quiet,
            started: Instant::now(),
            last_drawn: None,
            last_tenth: 0,
        }
    }

    /// `done` steps are finished; `detail` says how they went (may be empty).
    pub fn update(&mut self, done: usize, detail: &str) {
        if self.quiet || self.total == 0 {
            return;
        }
        let line = format!(
            "{} {done}/{} ({:.0} %, {:.1} s){}{detail}",
            self.label,
            self.total,
            100.0 * done as f64 / self.total as f64,
            self.started.elapsed().as_secs_f64(),
            if detail.is_empty() { "" } else { ", " },
        );
        if self.terminal {
            let due = self
                .last_drawn
                .is_none_or(|t| t.elapsed() >= Duration::from_millis(100));
            if due || done == self.total {
                eprint!("\r\x1b[2K{line}");
                self.last_drawn = Some(Instant::now());
            }
        } else {
            let tenth = done * 10 / self.total;
            if tenth > self.last_tenth || done == self.total {
                eprintln!("{line}");
                self.last_tenth = tenth;
            }
        }
    }

    /// Ends the in-place line (on a terminal).
    pub fn finish(&mut self) {
        if !self.quiet && self.terminal && self.last_drawn.is_some() {
            eprintln!();
            self.last_drawn = None;
        }
    }
}
