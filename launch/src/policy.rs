//! When a stage that exited is started again: the restart policy (never, on-failure, always)
//! with a budget of restarts per time window and an exponential back-off, in the manner of
//! systemd's `StartLimitBurst` / `StartLimitIntervalSec`, dora-rs's `restart_policy` /
//! `max_restarts` and ROS 2 launch's `respawn` / `respawn_delay`. A stage that exits with
//! [`transport::EXIT_CONFIG`] met an error no restart can clear, and is never restarted.

use mission::{RestartPolicy, StageConfig};
use std::collections::VecDeque;
use std::time::{Duration, Instant};
use transport::EXIT_CONFIG;

/// How a stage's process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// Exit status 0.
    Success,
    /// A non-zero exit status.
    Code(i32),
    /// Killed by this signal.
    Signal(i32),
}

impl Exit {
    /// From the standard library's status.
    pub fn from_status(status: std::process::ExitStatus) -> Exit {
        use std::os::unix::process::ExitStatusExt;
        match (status.code(), status.signal()) {
            (Some(0), _) => Exit::Success,
            (Some(c), _) => Exit::Code(c),
            (None, Some(s)) => Exit::Signal(s),
            (None, None) => Exit::Code(-1),
        }
    }
}

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Exit::Code(EXIT_CONFIG) => write!(f, "stopped on a configuration error"),
            Exit::Success => write!(f, "exited with status 0"),
            Exit::Code(c) => write!(f, "exited with status {c}"),
            Exit::Signal(s) => write!(f, "was killed by signal {s}"),
        }
    }
}

/// What to do about a stage that exited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Start it again after this delay.
    Restart(Duration),
    /// Leave it stopped: its policy does not restart this kind of exit.
    LeaveStopped,
    /// It used up the restarts of its window.
    GiveUp,
    /// It exited with [`EXIT_CONFIG`]: a restart would meet the same error.
    Fatal,
}

/// A stage's restarts within the last [`StageConfig::restart_window_s`].
#[derive(Debug, Clone, Default)]
pub struct RestartBudget {
    recent: VecDeque<Instant>,
}

impl RestartBudget {
    /// Decides about a stage that exited with `exit` at `now`, and counts the restart when
    /// it is one. The back-off doubles with each restart still in the window, so a stage
    /// that ran well for a window starts again from `backoff_ms`.
    pub fn decide(&mut self, config: &StageConfig, exit: Exit, now: Instant) -> Decision {
        if exit == Exit::Code(EXIT_CONFIG) {
            return Decision::Fatal;
        }
        let wanted = match config.restart {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => exit != Exit::Success,
            RestartPolicy::Always => true,
        };
        if !wanted {
            return Decision::LeaveStopped;
        }
        let window = Duration::from_secs_f64(config.restart_window_s);
        while self
            .recent
            .front()
            .is_some_and(|&at| now.saturating_duration_since(at) >= window)
        {
            self.recent.pop_front();
        }
        let in_window = self.recent.len() as u32;
        if in_window >= config.max_restarts {
            return Decision::GiveUp;
        }
        self.recent.push_back(now);
        let factor = 1u64 << in_window.min(20);
        let delay = config
            .backoff_ms
            .saturating_mul(factor)
            .min(config.backoff_max_ms);
        Decision::Restart(Duration::from_millis(delay))
    }

    /// Restarts counted in the window at the last decision.
    pub fn in_window(&self) -> usize {
        self.recent.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mission::Scheduling;

    fn stage(restart: RestartPolicy) -> StageConfig {
        StageConfig {
            command: "x".into(),
            args: vec![],
            restart,
            required: None,
            max_restarts: 3,
            restart_window_s: 60.0,
            backoff_ms: 100,
            backoff_max_ms: 250,
            nice: 0,
            scheduling: Scheduling::Normal,
            hang_timeout_ms: 0,
        }
    }

    #[test]
    fn on_failure_restarts_failures_with_growing_capped_delay() {
        let s = stage(RestartPolicy::OnFailure);
        let (mut b, t) = (RestartBudget::default(), Instant::now());
        let ms = Duration::from_millis;
        assert_eq!(b.decide(&s, Exit::Signal(9), t), Decision::Restart(ms(100)));
        assert_eq!(b.decide(&s, Exit::Code(1), t), Decision::Restart(ms(200)));
        assert_eq!(b.decide(&s, Exit::Code(1), t), Decision::Restart(ms(250)));
        assert_eq!(b.decide(&s, Exit::Code(1), t), Decision::GiveUp);
        assert_eq!(b.decide(&s, Exit::Success, t), Decision::LeaveStopped);
    }

    #[test]
    fn restarts_older_than_the_window_are_given_back() {
        let s = stage(RestartPolicy::OnFailure);
        let (mut b, t) = (RestartBudget::default(), Instant::now());
        let at = |s: u64| t + Duration::from_secs(s);
        for k in 0..3 {
            assert!(matches!(
                b.decide(&s, Exit::Signal(9), at(k * 10)),
                Decision::Restart(_)
            ));
        }
        assert_eq!(b.decide(&s, Exit::Signal(9), at(30)), Decision::GiveUp);
        // At 61 s the first restart (at 0 s) has left the 60 s window: one is given back,
        // with the back-off of the two still in it.
        assert_eq!(
            b.decide(&s, Exit::Signal(9), at(61)),
            Decision::Restart(Duration::from_millis(250))
        );
        assert_eq!(b.in_window(), 3);
        // A long good run: every restart has left the window, the back-off starts over.
        assert_eq!(
            b.decide(&s, Exit::Signal(9), at(500)),
            Decision::Restart(Duration::from_millis(100))
        );
        assert_eq!(b.in_window(), 1);
    }

    #[test]
    fn a_configuration_error_is_never_restarted() {
        let mut b = RestartBudget::default();
        let s = stage(RestartPolicy::Always);
        assert_eq!(
            b.decide(&s, Exit::Code(EXIT_CONFIG), Instant::now()),
            Decision::Fatal
        );
        assert_eq!(b.in_window(), 0);
    }

    #[test]
    fn never_and_always() {
        let t = Instant::now();
        assert_eq!(
            RestartBudget::default().decide(&stage(RestartPolicy::Never), Exit::Signal(9), t),
            Decision::LeaveStopped
        );
        assert_eq!(
            RestartBudget::default().decide(&stage(RestartPolicy::Always), Exit::Success, t),
            Decision::Restart(Duration::from_millis(100))
        );
    }
}
