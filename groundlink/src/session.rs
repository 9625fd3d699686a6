//! Opening a zenoh session for the vehicle or the ground station, from the mission file's (or
//! the command line's) endpoints, TLS files and access-control file; the configuration itself
//! is [`crate::security::session_config`].

use crate::security::{SecurityError, TlsFiles, session_config};
use mission::TlsConfig;
use std::path::Path;
use zenoh::Wait;

/// Why a zenoh session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The configuration was refused (a bad endpoint, TLS file or access-control file).
    #[error(transparent)]
    Config(#[from] SecurityError),
    /// The session could not be opened (e.g. the listen port is taken).
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
}

/// Opens a session in `mode` (`peer`, `client` or `router`) on exactly the endpoints given.
pub fn open_session(
    mode: &str,
    listen: &[String],
    connect: &[String],
    tls: Option<&TlsConfig>,
    access_control: Option<&Path>,
) -> Result<zenoh::Session, SessionError> {
    let tls = tls.map(TlsFiles::from);
    let config = session_config(mode, listen, connect, tls.as_ref(), access_control)?;
    zenoh::open(config)
        .wait()
        .map_err(|e| SessionError::Open(e.to_string()))
}
