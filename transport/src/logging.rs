//! The stages' log: `tracing` events written as lines on stderr, which `launch` prefixes with
//! the stage's name. The level comes from `RUST_LOG` (`info` when unset); `launch` sets it
//! from the mission file's `log` for the stages it starts.

use tracing_subscriber::EnvFilter;

/// Sets up this process's log at the level `RUST_LOG` names (`info` by default): one line an
/// event, with its level and the spans it is in, no time stamp (launch's lines carry the
/// order) and no colour. Per-frame lines are at `debug`. Call once, first thing in `main`.
pub fn init_logging() {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let _already_set = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .without_time()
        .with_target(false)
        .try_init();
}
