//! The one event loop every stage runs: a turn of handlers, then a sleep on the stage's
//! wake-up event, until the work is done or the process is asked to stop.
//!
//! A stage says what it does in [`StageLoop::turn`] and what wakes it in
//! [`StageLoop::wait`]; [`run_loop`] owns the rest, the same way for every stage: the stop
//! flag is looked at before each turn, a wait that fails (a signal interrupts iceoryx2's wait
//! before the stop handler's thread has set the flag) counts as a wake-up, and only
//! [`MAX_FAILED_WAITS`] failures in a row end the loop with the wait's error. A stage that has
//! a [`HeartbeatSender`] sends its heartbeat from the loop, so launch sees it turn.

use crate::{Link, Outbox, TransportError};
use messages::{HEARTBEAT_PERIOD_MS, Heartbeat, WIRE_VERSION};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The longest sleep on a wake-up event before the stop flag is looked at again.
pub const WAIT: Duration = Duration::from_millis(200);

/// Failed waits in a row after which the loop gives up with the last wait's error.
pub const MAX_FAILED_WAITS: u32 = 5;

/// Whether the loop goes on after a turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Sleep on the wake-up event, then turn again.
    Continue,
    /// The stage's work is over (e.g. the mission ended): the loop returns [`Ended::Done`].
    Done,
}

/// How [`run_loop`] ended without error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// A turn returned [`Flow::Done`].
    Done,
    /// The stop flag was set (SIGINT or SIGTERM); [`StageLoop::on_stop`] has run.
    Stopped,
}

/// A stage as the loop drives it: its handlers, its wake-up and its timeout.
pub trait StageLoop {
    /// The stage's error; a failed wait converts into it.
    type Error: From<TransportError>;

    /// Handles everything that arrived since the last turn and does what is due.
    fn turn(&mut self) -> Result<Flow, Self::Error>;

    /// Sleeps on the stage's wake-up event for at most `timeout`.
    fn wait(&mut self, timeout: Duration) -> Result<(), TransportError>;

    /// How long the next sleep may last; [`WAIT`] unless something falls due sooner.
    fn timeout(&self) -> Duration {
        WAIT
    }

    /// Runs once when the stop flag is seen, before the loop returns [`Ended::Stopped`]
    /// (e.g. one last pass that sends what is still queued). Nothing by default.
    fn on_stop(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }

    /// The stage's heartbeat, sent from the loop; none by default (a loop under test).
    fn heartbeat(&mut self) -> Option<&mut HeartbeatSender> {
        None
    }
}

/// Sends this process's [`Heartbeat`] at most every [`HEARTBEAT_PERIOD_MS`] (the loop calls
/// [`HeartbeatSender::beat`] after every turn and every wake-up, which come at least every
/// [`WAIT`]).
pub struct HeartbeatSender {
    outbox: Outbox<Heartbeat>,
    pid: u32,
    turns: u64,
    last: Option<Instant>,
    failed: bool,
}

impl HeartbeatSender {
    /// A heartbeat sender on `link`'s vehicle.
    pub fn open(link: &Link) -> Result<HeartbeatSender, TransportError> {
        Ok(HeartbeatSender {
            outbox: link.outbox::<Heartbeat>()?,
            pid: std::process::id(),
            turns: 0,
            last: None,
            failed: false,
        })
    }

    /// Counts a turn and sends the heartbeat when one is due. A failed send is logged once
    /// and otherwise ignored: the stage's work matters more than its heartbeat, and launch
    /// restarts a stage whose heartbeat stays away.
    pub fn beat(&mut self) {
        self.turns += 1;
        let period = Duration::from_millis(HEARTBEAT_PERIOD_MS);
        if self.last.is_some_and(|at| at.elapsed() < period) {
            return;
        }
        let sent = self.outbox.send(Heartbeat {
            turns: self.turns,
            pid: self.pid,
            version: WIRE_VERSION,
        });
        match sent {
            Ok(()) => self.failed = false,
            Err(e) if !self.failed => {
                tracing::warn!("cannot send the heartbeat: {e}");
                self.failed = true;
            }
            Err(_) => {}
        }
        self.last = Some(Instant::now());
    }
}

/// Runs `stage` until a turn says [`Flow::Done`] or `stop` is set: turn, sleep, turn, ….
/// The first turn comes before the first sleep, so work already waiting is done at once.
pub fn run_loop<S: StageLoop>(stage: &mut S, stop: &AtomicBool) -> Result<Ended, S::Error> {
    let mut failed_waits = 0;
    loop {
        if stop.load(Ordering::SeqCst) {
            stage.on_stop()?;
            return Ok(Ended::Stopped);
        }
        if stage.turn()? == Flow::Done {
            return Ok(Ended::Done);
        }
        if let Some(heartbeat) = stage.heartbeat() {
            heartbeat.beat();
        }
        match stage.wait(stage.timeout()) {
            Ok(()) => failed_waits = 0,
            Err(e) => {
                failed_waits += 1;
                if failed_waits >= MAX_FAILED_WAITS && !stop.load(Ordering::SeqCst) {
                    return Err(e.into());
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stage that counts its turns, ends after `done_after` of them, sets the stop flag
    /// after `stop_after`, and fails the waits listed.
    struct Counter<'a> {
        turns: u32,
        waits: u32,
        done_after: u32,
        stop_after: u32,
        failing_waits: std::ops::Range<u32>,
        stopped: bool,
        stop: &'a AtomicBool,
    }

    impl<'a> Counter<'a> {
        fn new(stop: &'a AtomicBool) -> Self {
            Counter {
                turns: 0,
                waits: 0,
                done_after: u32::MAX,
                stop_after: u32::MAX,
                failing_waits: 0..0,
                stopped: false,
                stop,
            }
        }
    }

    impl StageLoop for Counter<'_> {
        type Error = TransportError;

        fn turn(&mut self) -> Result<Flow, TransportError> {
            self.turns += 1;
            if self.turns >= self.stop_after {
                self.stop.store(true, Ordering::SeqCst);
            }
            Ok(if self.turns >= self.done_after {
                Flow::Done
            } else {
                Flow::Continue
            })
        }

        fn wait(&mut self, timeout: Duration) -> Result<(), TransportError> {
            assert_eq!(timeout, WAIT);
            self.waits += 1;
            if self.failing_waits.contains(&self.waits) {
                return Err(TransportError::Iceoryx {
                    action: "wait",
                    service: "test".into(),
                    message: "interrupted".into(),
                });
            }
            Ok(())
        }

        fn on_stop(&mut self) -> Result<(), TransportError> {
            self.stopped = true;
            Ok(())
        }
    }

    #[test]
    fn a_done_turn_ends_the_loop_before_another_wait() {
        let stop = AtomicBool::new(false);
        let mut s = Counter::new(&stop);
        s.done_after = 3;
        assert_eq!(run_loop(&mut s, &stop).unwrap(), Ended::Done);
        assert_eq!((s.turns, s.waits, s.stopped), (3, 2, false));
    }

    #[test]
    fn the_stop_flag_is_seen_before_the_next_turn_and_runs_on_stop_once() {
        let stop = AtomicBool::new(false);
        let mut s = Counter::new(&stop);
        s.stop_after = 2;
        assert_eq!(run_loop(&mut s, &stop).unwrap(), Ended::Stopped);
        assert_eq!((s.turns, s.waits, s.stopped), (2, 2, true));
    }

    #[test]
    fn failed_waits_are_wake_ups_until_too_many_come_in_a_row() {
        let stop = AtomicBool::new(false);
        let mut s = Counter::new(&stop);
        s.done_after = 20;
        s.failing_waits = 2..(2 + MAX_FAILED_WAITS - 1);
        assert_eq!(run_loop(&mut s, &stop).unwrap(), Ended::Done);
        assert_eq!(s.turns, 20);

        let mut s = Counter::new(&stop);
        s.failing_waits = 2..(2 + MAX_FAILED_WAITS);
        assert!(run_loop(&mut s, &stop).is_err());
        assert_eq!(s.waits, 1 + MAX_FAILED_WAITS);
    }

    #[test]
    fn a_failed_wait_while_stopping_is_a_clean_stop() {
        let stop = AtomicBool::new(false);
        let mut s = Counter::new(&stop);
        s.stop_after = 1;
        s.failing_waits = 1..100;
        assert_eq!(run_loop(&mut s, &stop).unwrap(), Ended::Stopped);
        assert!(s.stopped);
    }
}
