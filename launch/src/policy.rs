//! When a stage that exited is started again: the restart policy (never, on-failure, always)
//! with a budget of restarts and an exponential back-off, in the manner of dora-rs's
//! `restart_policy` / `max_restarts` and ROS 2 launch's `respawn` / `respawn_delay`.

use mission::{RestartPolicy, StageConfig};
use std::time::Duration;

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
    /// It used up its restarts: the mission cannot go on.
    GiveUp,
}

/// Decides about a stage that exited with `exit` after `restarts` restarts so far.
pub fn decide(config: &StageConfig, exit: Exit, restarts: u32) -> Decision {
    let wanted = match config.restart {
        RestartPolicy::Never => false,
        RestartPolicy::OnFailure => exit != Exit::Success,
        RestartPolicy::Always => true,
    };
    if !wanted {
        return Decision::LeaveStopped;
    }
    if restarts >= config.max_restarts {
        return Decision::GiveUp;
    }
    let factor = 1u64 << restarts.min(20);
    let delay = config
        .backoff_ms
        .saturating_mul(factor)
        .min(config.backoff_max_ms);
    Decision::Restart(Duration::from_millis(delay))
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
            max_restarts: 3,
            backoff_ms: 100,
            backoff_max_ms: 250,
            nice: 0,
            scheduling: Scheduling::Normal,
        }
    }

    #[test]
    fn on_failure_restarts_failures_with_growing_capped_delay() {
        let s = stage(RestartPolicy::OnFailure);
        let ms = Duration::from_millis;
        assert_eq!(decide(&s, Exit::Signal(9), 0), Decision::Restart(ms(100)));
        assert_eq!(decide(&s, Exit::Code(1), 1), Decision::Restart(ms(200)));
        assert_eq!(decide(&s, Exit::Code(1), 2), Decision::Restart(ms(250)));
        assert_eq!(decide(&s, Exit::Code(1), 3), Decision::GiveUp);
        assert_eq!(decide(&s, Exit::Success, 0), Decision::LeaveStopped);
    }

    #[test]
    fn never_and_always() {
        assert_eq!(
            decide(&stage(RestartPolicy::Never), Exit::Signal(9), 0),
            Decision::LeaveStopped
        );
        assert_eq!(
            decide(&stage(RestartPolicy::Always), Exit::Success, 0),
            Decision::Restart(Duration::from_millis(100))
        );
    }
}
