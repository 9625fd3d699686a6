//! Building the zenoh session's configuration, with TLS and access control, in one place.
//!
//! The vehicle's telemetry stage and the ground station both open their zenoh session from
//! [`session_config`], so the two sides agree on discovery (none: explicit endpoints only, so
//! a session never talks to a stranger it found by multicast or gossip), on mutual TLS
//! ([`apply_tls`]: each side proves who it is with a certificate signed by the mission's CA)
//! and on access control ([`apply_access_control`]: zenoh's own ACL, whose subjects are the
//! common names of those certificates).
//!
//! Zenoh reads the certificate files itself when a link opens; this module checks them first so
//! that a wrong path is refused at start-up with the file's name, not later as a link that
//! silently never comes up.

use std::collections::HashSet;
use std::fs::File;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// The three PEM files of mutual TLS: the CA both sides trust, this side's certificate and its
/// private key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The certificate authority that signed every legitimate peer's certificate.
    pub root_ca: PathBuf,
    /// This side's certificate (its common name is its identity for access control).
    pub cert: PathBuf,
    /// This side's private key (PKCS#8, PKCS#1 or SEC1, in PEM).
    pub key: PathBuf,
}

impl From<&mission::TlsConfig> for TlsFiles {
    fn from(c: &mission::TlsConfig) -> Self {
        TlsFiles {
            root_ca: c.root_ca.clone(),
            cert: c.cert.clone(),
            key: c.key.clone(),
        }
    }
}

/// Why a session's configuration could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    /// A TLS file is missing or unreadable.
    #[error("TLS {what} {}: {source}", path.display())]
    TlsFile {
        /// Which file of the three (`root CA`, `certificate`, `private key`).
        what: &'static str,
        /// The path as given.
        path: PathBuf,
        /// What the file system said.
        source: std::io::Error,
    },
    /// A path zenoh cannot take (zenoh's configuration holds paths as UTF-8 strings).
    #[error("TLS {what} {}: the path is not valid UTF-8", path.display())]
    NonUtf8Path {
        /// Which file of the three.
        what: &'static str,
        /// The path as given.
        path: PathBuf,
    },
    /// The access-control file could not be read.
    #[error("access-control file {}: {source}", path.display())]
    AclRead {
        /// The file.
        path: PathBuf,
        /// What the file system said.
        source: std::io::Error,
    },
    /// The access-control file is not a section zenoh accepts (bad JSON5, an unknown field,
    /// a rule naming a missing subject, …).
    #[error("access-control file {}: {reason}", path.display())]
    AclInvalid {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Zenoh refused a value of the configuration (a bad mode or endpoint, for instance).
    #[error("zenoh configuration {key}: {reason}")]
    Config {
        /// The configuration key.
        key: &'static str,
        /// Zenoh's message.
        reason: String,
    },
}

/// Sets zenoh's `transport/link/tls/*` keys so that the session both listens and connects with
/// mutual TLS: the same root CA verifies peers in both directions, the same certificate and key
/// are shown whether this side accepted or opened the link, a listener demands the peer's
/// certificate (`enable_mtls`), a connector checks that the listener's certificate names the
/// host it dialled (`verify_name_on_connect`; certificates should carry the host's DNS name
/// and/or IP address as subject alternative names), and a link closes when the peer's
/// certificate expires.
///
/// The files are checked to exist and be readable first, so that a wrong path fails here with
/// its name rather than as a link that never comes up.
pub fn apply_tls(config: &mut zenoh::Config, tls: &TlsFiles) -> Result<(), SecurityError> {
    let root_ca = readable_path("root CA", &tls.root_ca)?;
    let cert = readable_path("certificate", &tls.cert)?;
    let key = readable_path("private key", &tls.key)?;
    let path_keys: [(&'static str, &str); 5] = [
        ("transport/link/tls/root_ca_certificate", root_ca),
        ("transport/link/tls/listen_certificate", cert),
        ("transport/link/tls/listen_private_key", key),
        ("transport/link/tls/connect_certificate", cert),
        ("transport/link/tls/connect_private_key", key),
    ];
    for (k, path) in path_keys {
        insert(config, k, &json_string(path))?;
    }
    for k in [
        "transport/link/tls/enable_mtls",
        "transport/link/tls/verify_name_on_connect",
        "transport/link/tls/close_link_on_expiration",
    ] {
        insert(config, k, "true")?;
    }
    Ok(())
}

/// Reads a JSON5 file holding zenoh's `access_control` section and puts it in `config`.
///
/// Beyond zenoh's own parsing (which refuses unknown fields and bad values), this refuses a
/// file that leaves access control disabled (naming a file means wanting it enforced), and
/// checks what zenoh would otherwise only refuse when the session opens: unique ids, and
/// policies that name existing rules and subjects. Every error names the file.
pub fn apply_access_control(config: &mut zenoh::Config, file: &Path) -> Result<(), SecurityError> {
    let text = std::fs::read_to_string(file).map_err(|source| SecurityError::AclRead {
        path: file.to_path_buf(),
        source,
    })?;
    let invalid = |reason: String| SecurityError::AclInvalid {
        path: file.to_path_buf(),
        reason,
    };
    config
        .insert_json5("access_control", &text)
        .map_err(|e| invalid(e.to_string()))?;
    let json = config
        .get_json("access_control")
        .map_err(|e| invalid(e.to_string()))?;
    let acl: AclView = serde_json::from_str(&json).map_err(|e| invalid(e.to_string()))?;
    acl.check().map_err(invalid)
}

/// A loopback-safe zenoh configuration: `mode` (`peer`, `client` or `router`), multicast
/// scouting and gossip off (peers are only those named), the given `listen` and `connect`
/// endpoints, a lost connection tried again every second (zenoh backs off to 4 s by default,
/// which after a long partition made a rejoin wait up to 4 s: `telemetry/tests/fleet.rs`'s 60 s
/// partition benchmark), then mutual TLS when `tls` is given and access control when `acl` is
/// given.
///
/// Both the telemetry stage and the ground station build their sessions through this function.
pub fn session_config(
    mode: &str,
    listen: &[String],
    connect: &[String],
    tls: Option<&TlsFiles>,
    acl: Option<&Path>,
) -> Result<zenoh::Config, SecurityError> {
    let mut config = zenoh::Config::default();
    insert(&mut config, "mode", &json_string(mode))?;
    insert(&mut config, "scouting/multicast/enabled", "false")?;
    insert(&mut config, "scouting/gossip/enabled", "false")?;
    insert(&mut config, "listen/endpoints", &json_strings(listen))?;
    insert(&mut config, "connect/endpoints", &json_strings(connect))?;
    insert(&mut config, "connect/retry", r#"{"period_max_ms": 1000}"#)?;
    if let Some(tls) = tls {
        apply_tls(&mut config, tls)?;
    }
    if let Some(acl) = acl {
        apply_access_control(&mut config, acl)?;
    }
    Ok(config)
}

fn insert(config: &mut zenoh::Config, key: &'static str, value: &str) -> Result<(), SecurityError> {
    config
        .insert_json5(key, value)
        .map_err(|e| SecurityError::Config {
            key,
            reason: e.to_string(),
        })
}

/// `s` as a JSON string literal (quotes and backslashes escaped).
fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_owned()).to_string()
}

fn json_strings(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

/// `path` as UTF-8, once it is known to open for reading.
fn readable_path<'a>(what: &'static str, path: &'a Path) -> Result<&'a str, SecurityError> {
    File::open(path).map_err(|source| SecurityError::TlsFile {
        what,
        path: path.to_path_buf(),
        source,
    })?;
    if path.is_dir() {
        return Err(SecurityError::TlsFile {
            what,
            path: path.to_path_buf(),
            source: std::io::Error::other("is a directory"),
        });
    }
    path.to_str().ok_or_else(|| SecurityError::NonUtf8Path {
        what,
        path: path.to_path_buf(),
    })
}

/// The parts of zenoh's `access_control` section that [`AclView::check`] cross-checks, read
/// back from the configuration zenoh already parsed.
#[derive(Deserialize)]
struct AclView {
    enabled: bool,
    #[serde(default)]
    rules: Option<Vec<Ided>>,
    #[serde(default)]
    subjects: Option<Vec<Ided>>,
    #[serde(default)]
    policies: Option<Vec<PolicyView>>,
}

#[derive(Deserialize)]
struct Ided {
    id: String,
}

#[derive(Deserialize)]
struct PolicyView {
    #[serde(default)]
    id: Option<String>,
    rules: Vec<String>,
    subjects: Vec<String>,
}

impl AclView {
    fn check(&self) -> Result<(), String> {
        if !self.enabled {
            return Err("`enabled` is not true, so zenoh would not enforce it".into());
        }
        let rules = unique_ids("rule", self.rules.as_deref().unwrap_or_default())?;
        let subjects = unique_ids("subject", self.subjects.as_deref().unwrap_or_default())?;
        let mut policy_ids = HashSet::new();
        for (n, policy) in self.policies.iter().flatten().enumerate() {
            let name = match &policy.id {
                Some(id) => {
                    if !policy_ids.insert(id.as_str()) {
                        return Err(format!("policy id '{id}' is repeated"));
                    }
                    format!("policy '{id}'")
                }
                None => format!("policy #{n}"),
            };
            if policy.rules.is_empty() || policy.subjects.is_empty() {
                return Err(format!("{name} has an empty rules or subjects list"));
            }
            if let Some(r) = policy.rules.iter().find(|r| !rules.contains(r.as_str())) {
                return Err(format!("{name} names rule '{r}', which is not in `rules`"));
            }
            if let Some(s) = policy
                .subjects
                .iter()
                .find(|s| !subjects.contains(s.as_str()))
            {
                return Err(format!(
                    "{name} names subject '{s}', which is not in `subjects`"
                ));
            }
        }
        Ok(())
    }
}

fn unique_ids<'a>(kind: &str, items: &'a [Ided]) -> Result<HashSet<&'a str>, String> {
    let mut ids = HashSet::new();
    for item in items {
        if item.id.trim().is_empty() {
            return Err(format!("a {kind} has an empty id"));
        }
        if !ids.insert(item.id.as_str()) {
            return Err(format!("{kind} id '{}' is repeated", item.id));
        }
    }
    Ok(ids)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A directory of its own per test, removed at the end.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> TempDir {
            let dir = std::env::temp_dir().join(format!(
                "telemetry-security-unit-{tag}-{}",
                std::process::id()
            ));
            std::fs::create_dir_all(&dir).expect("temp dir");
            TempDir(dir)
        }

        fn file(&self, name: &str, text: &str) -> PathBuf {
            let path = self.0.join(name);
            std::fs::write(&path, text).expect("write temp file");
            path
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn session_config_sets_loopback_discovery_and_endpoints() {
        let c = session_config(
            "peer",
            &["tcp/127.0.0.1:7447".into()],
            &["tcp/127.0.0.1:7448".into()],
            None,
            None,
        )
        .expect("config");
        assert_eq!(c.get_json("mode").expect("mode"), "\"peer\"");
        assert_eq!(
            c.get_json("scouting/multicast/enabled").expect("multicast"),
            "false"
        );
        assert_eq!(
            c.get_json("scouting/gossip/enabled").expect("gossip"),
            "false"
        );
        assert!(
            c.get_json("listen/endpoints")
                .expect("listen")
                .contains("tcp/127.0.0.1:7447")
        );
        assert!(
            c.get_json("connect/endpoints")
                .expect("connect")
                .contains("tcp/127.0.0.1:7448")
        );
        let retry = c.get_json("connect/retry").expect("retry");
        assert!(retry.contains(r#""period_max_ms":1000"#), "{retry}");
    }

    #[test]
    fn a_bad_mode_or_endpoint_is_refused() {
        assert!(matches!(
            session_config("sideways", &[], &[], None, None),
            Err(SecurityError::Config { key: "mode", .. })
        ));
        assert!(matches!(
            session_config("peer", &["nonsense".into()], &[], None, None),
            Err(SecurityError::Config {
                key: "listen/endpoints",
                ..
            })
        ));
    }

    #[test]
    fn a_missing_tls_file_is_named() {
        let dir = TempDir::new("missing");
        let ca = dir.file("ca.pem", "x");
        let files = TlsFiles {
            root_ca: ca.clone(),
            cert: ca.clone(),
            key: ca.with_file_name("no-such-key.pem"),
        };
        let err = apply_tls(&mut zenoh::Config::default(), &files).expect_err("missing key");
        let text = err.to_string();
        assert!(text.contains("private key"), "{text}");
        assert!(text.contains("no-such-key.pem"), "{text}");
    }

    #[test]
    fn tls_keys_are_set() {
        let dir = TempDir::new("keys");
        let ca = dir.file("ca.pem", "x");
        let cert = dir.file("cert.pem", "x");
        let key = dir.file("key.pem", "x");
        let mut c = zenoh::Config::default();
        apply_tls(
            &mut c,
            &TlsFiles {
                root_ca: ca.clone(),
                cert: cert.clone(),
                key: key.clone(),
            },
        )
        .expect("tls");
        let get = |k: &str| c.get_json(&format!("transport/link/tls/{k}")).expect(k);
        assert_eq!(
            get("root_ca_certificate"),
            json_string(ca.to_str().expect("utf8"))
        );
        assert_eq!(
            get("listen_certificate"),
            json_string(cert.to_str().expect("utf8"))
        );
        assert_eq!(
            get("connect_certificate"),
            json_string(cert.to_str().expect("utf8"))
        );
        assert_eq!(
            get("listen_private_key"),
            json_string(key.to_str().expect("utf8"))
        );
        assert_eq!(
            get("connect_private_key"),
            json_string(key.to_str().expect("utf8"))
        );
        assert_eq!(get("enable_mtls"), "true");
        assert_eq!(get("verify_name_on_connect"), "true");
    }

    const GOOD_ACL: &str = r#"{
        enabled: true, default_permission: "deny",
        rules: [{ id: "r", messages: ["put"], flows: ["ingress"], permission: "allow", key_exprs: ["a/**"] }],
        subjects: [{ id: "s", cert_common_names: ["x"] }],
        policies: [{ rules: ["r"], subjects: ["s"] }],
    }"#;

    #[test]
    fn a_good_acl_is_inserted() {
        let dir = TempDir::new("good");
        let f = dir.file("good.json5", GOOD_ACL);
        let mut c = zenoh::Config::default();
        apply_access_control(&mut c, &f).expect("acl");
        assert_eq!(
            c.get_json("access_control/enabled").expect("enabled"),
            "true"
        );
    }

    #[test]
    fn the_shipped_example_acl_is_accepted() {
        let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/access_control.json5");
        let mut c = zenoh::Config::default();
        apply_access_control(&mut c, &f).expect("shipped ACL");
        assert_eq!(
            c.get_json("access_control/default_permission")
                .expect("default"),
            "\"deny\""
        );
    }

    #[test]
    fn the_shipped_fleet_example_acl_is_accepted() {
        let f = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/access_control_fleet.json5");
        let mut c = zenoh::Config::default();
        apply_access_control(&mut c, &f).expect("shipped fleet ACL");
        let subjects = c.get_json("access_control/subjects").expect("subjects");
        for cn in ["uav1", "uav2", "uav3", "ground-station"] {
            assert!(subjects.contains(&format!("\"{cn}\"")), "{subjects}");
        }
    }

    #[test]
    fn bad_acl_files_are_refused_with_their_name() {
        let cases: [(&str, String); 6] = [
            ("syntax.json5", "{ enabled: true, rules: [ ".into()),
            ("field.json5", GOOD_ACL.replace("key_exprs", "keys")),
            ("message.json5", GOOD_ACL.replace("\"put\"", "\"shout\"")),
            (
                "disabled.json5",
                GOOD_ACL.replace("enabled: true", "enabled: false"),
            ),
            (
                "rule.json5",
                GOOD_ACL.replace("rules: [\"r\"]", "rules: [\"nope\"]"),
            ),
            (
                "subject.json5",
                GOOD_ACL.replace("subjects: [\"s\"]", "subjects: [\"nope\"]"),
            ),
        ];
        let dir = TempDir::new("bad");
        for (name, text) in cases {
            let f = dir.file(name, &text);
            let err = apply_access_control(&mut zenoh::Config::default(), &f).expect_err(name);
            assert!(
                matches!(err, SecurityError::AclInvalid { .. }),
                "{name}: {err}"
            );
            assert!(err.to_string().contains(name), "{name}: {err}");
        }
        let missing = std::env::temp_dir().join("no-such-acl-file.json5");
        assert!(matches!(
            apply_access_control(&mut zenoh::Config::default(), &missing),
            Err(SecurityError::AclRead { .. })
        ));
    }
}
