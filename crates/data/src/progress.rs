//! Progress of the long offline commands (prepare, stats, highd, eval, calibrate).
//!
//! On a terminal: an indicatif bar with its rate and ETA on stderr. Otherwise (CI logs, a
//! pipe): one plain line at every quarter and one at the end, so logs stay short and readable.
//! Thread-safe: rayon workers may advance the same bar.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How many plain lines a phase prints when stderr is not a terminal (besides its end).
const LINES: u64 = 4;

/// The bar's line for phases counted in items, and in bytes.
const ITEMS: &str = "{prefix:>9} [{bar:30}] {pos}/{len} ({per_sec}, ETA {eta}) {wide_msg}";
const BYTES: &str =
    "{prefix:>9} [{bar:30}] {bytes}/{total_bytes} ({bytes_per_sec}, ETA {eta}) {wide_msg}";

/// One phase of work with a known total (items, events, bytes). Its label, total, start and
/// whether it draws are the bar's own (prefix, length, elapsed, hidden off a terminal).
pub struct Progress {
    bar: ProgressBar,
    /// The quarter (0..LINES) the last plain line reported; unused on a terminal.
    reported: AtomicU64,
}

impl Progress {
    /// A phase called `label` of `total` items; a bar on a terminal, plain lines otherwise.
    pub fn new(label: &str, total: u64) -> Self {
        Self::with_target(label, total, std::io::stderr().is_terminal(), ITEMS)
    }

    /// A phase measured in bytes (input files), shown as KiB/MiB on a terminal.
    pub fn bytes(label: &str, total: u64) -> Self {
        Self::with_target(label, total, std::io::stderr().is_terminal(), BYTES)
    }

    fn with_target(label: &str, total: u64, terminal: bool, template: &str) -> Self {
        let target = if terminal {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        let bar = ProgressBar::with_draw_target(Some(total), target);
        // The template is a constant, so this cannot fail; the default style is the fallback.
        if let Ok(style) = ProgressStyle::with_template(template) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(label.to_string());
        Progress {
            bar,
            reported: AtomicU64::new(0),
        }
    }

    /// Off a terminal the bar is hidden and the phase prints plain lines.
    fn plain(&self) -> bool {
        self.bar.is_hidden()
    }

    /// Advances by `n` units.
    pub fn inc(&self, n: u64) {
        self.bar.inc(n);
        self.report(self.bar.position());
    }

    /// Moves to `pos` units done (for phases measured in bytes or fractions of a file).
    pub fn set_position(&self, pos: u64) {
        self.bar.set_position(pos);
        self.report(pos);
    }

    /// The file the phase is on now, shown beside the bar by its name.
    pub fn set_file(&self, path: &std::path::Path) {
        if !self.plain() {
            let name = path.file_name().unwrap_or(path.as_os_str());
            self.bar.set_message(name.to_string_lossy().into_owned());
        }
    }

    /// A line of output above the bar (or plain, off a terminal).
    pub fn println(&self, line: impl AsRef<str>) {
        if self.plain() {
            eprintln!("{}", line.as_ref());
        } else {
            self.bar.println(line);
        }
    }

    /// Ends the phase: the bar stays with its final count, or a last plain line.
    pub fn finish(self) {
        if self.plain() {
            eprintln!(
                "{}: done, {} in {:.1} s",
                self.bar.prefix(),
                self.total(),
                self.bar.elapsed().as_secs_f64()
            );
        } else {
            self.bar.finish();
        }
    }

    fn total(&self) -> u64 {
        self.bar.length().unwrap_or(0)
    }

    /// A plain line each time the work crosses another quarter (once per quarter, whichever
    /// thread gets there first).
    fn report(&self, pos: u64) {
        let total = self.total();
        if !self.plain() || total == 0 {
            return;
        }
        let quarter = (pos.min(total) * LINES / total).min(LINES - 1);
        let seen = self.reported.fetch_max(quarter, Ordering::Relaxed);
        if quarter > seen {
            let elapsed = self.bar.elapsed().as_secs_f64();
            let done = pos as f64 / total as f64;
            let eta = elapsed * (1.0 - done) / done.max(1e-9);
            eprintln!(
                "{}: {:.0} % ({pos}/{total}), {elapsed:.1} s elapsed, ETA {eta:.0} s",
                self.bar.prefix(),
                done * 100.0,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_mode_reports_each_quarter_once() {
        let p = Progress::with_target("test", 100, false, ITEMS);
        for _ in 0..100 {
            p.inc(1);
        }
        // Quarters 1, 2 and 3 were reported; the end is `finish`'s line.
        assert_eq!(p.reported.load(Ordering::Relaxed), 3);
        assert_eq!(p.bar.position(), 100);
        p.finish();
    }

    #[test]
    fn an_empty_phase_reports_nothing() {
        let p = Progress::with_target("empty", 0, false, BYTES);
        p.inc(0);
        assert_eq!(p.reported.load(Ordering::Relaxed), 0);
    }
}
