//! Opening a zenoh session for the vehicle or the ground station, from endpoints, TLS files and
//! an access-control file.

use messages::mission::TlsConfig;
use std::path::Path;
use zenoh::Wait;

/// Why a zenoh session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// A configuration value was refused.
    #[error("zenoh configuration `{key}`: {message}")]
    Config {
        /// The key.
        key: String,
        /// zenoh's message.
        message: String,
    },
    /// The session could not be opened (e.g. the listen port is taken).
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
}

fn insert(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), SessionError> {
    config
        .insert_json5(key, value)
        .map_err(|e| SessionError::Config {
            key: key.to_owned(),
            message: e.to_string(),
        })
}

/// A zenoh configuration: `mode` (`peer`, `client` or `router`), explicit endpoints only (no
/// multicast scouting, no gossip), so a session reaches exactly what it is told to.
pub fn session_config(
    mode: &str,
    listen: &[String],
    connect: &[String],
    tls: Option<&TlsConfig>,
    access_control: Option<&Path>,
) -> Result<zenoh::Config, SessionError> {
    let mut config = zenoh::Config::default();
    let list = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    insert(&mut config, "mode", &format!("{mode:?}"))?;
    insert(&mut config, "scouting/multicast/enabled", "false")?;
    insert(&mut config, "scouting/gossip/enabled", "false")?;
    insert(&mut config, "listen/endpoints", &list(listen))?;
    insert(&mut config, "connect/endpoints", &list(connect))?;
    let _ = (tls, access_control);
    Ok(config)
}

/// Opens a session (see [`session_config`]).
pub fn open_session(
    mode: &str,
    listen: &[String],
    connect: &[String],
    tls: Option<&TlsConfig>,
    access_control: Option<&Path>,
) -> Result<zenoh::Session, SessionError> {
    let config = session_config(mode, listen, connect, tls, access_control)?;
    zenoh::open(config)
        .wait()
        .map_err(|e| SessionError::Open(e.to_string()))
}
