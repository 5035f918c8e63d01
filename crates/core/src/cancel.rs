//! Cooperative cancellation of a request's computation: the server raises the flag when the
//! deadline passes or the client goes away, and the sampler looks at it once per roll-out step
//! and per redraw round, so the workers stop within a step's time (about a millisecond) instead
//! of finishing work nobody will read (docs/reliability.md).

use crate::error::{Error, Result};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// A cancellation flag plus an optional deadline, shared by the handler and the workers.
#[derive(Debug, Clone, Default)]
pub struct Cancel {
    flag: Arc<AtomicBool>,
    deadline: Option<Instant>,
}

impl Cancel {
    /// A token that never cancels (the CLI, the evaluation, benchmarks).
    pub fn never() -> Cancel {
        Cancel::default()
    }

    /// A token that cancels itself at `deadline` (and when [`Cancel::cancel`] is called).
    pub fn until(deadline: Instant) -> Cancel {
        Cancel {
            flag: Arc::default(),
            deadline: Some(deadline),
        }
    }

    /// Raises the flag; every worker checking this token stops at its next check.
    pub fn cancel(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }

    /// Whether the work should stop.
    pub fn is_cancelled(&self) -> bool {
        self.flag.load(Ordering::Relaxed) || self.deadline.is_some_and(|d| Instant::now() >= d)
    }

    /// `Err(Error::Cancelled)` once the work should stop.
    pub fn check(&self) -> Result<()> {
        if self.is_cancelled() {
            Err(Error::Cancelled)
        } else {
            Ok(())
        }
    }
}

/// Raises the flag of its token when dropped: the handler holds one, so a request whose client
/// disconnects (hyper drops the handler's future) stops its workers too.
#[derive(Debug)]
pub struct CancelOnDrop(pub Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn cancels_by_flag_by_deadline_and_on_drop() {
        let never = Cancel::never();
        assert!(never.check().is_ok());
        let c = Cancel::until(Instant::now() + Duration::from_secs(3600));
        assert!(!c.is_cancelled());
        drop(CancelOnDrop(c.clone()));
        assert!(matches!(c.check(), Err(Error::Cancelled)));
        let past = Cancel::until(Instant::now());
        assert!(past.is_cancelled());
    }
}
