//! Whether the station has a link, to whom, and what it saw refused: the picture that the
//! page, the status line and `--json` show, so that a failure is never silent.
//!
//! zenoh retries a configured endpoint in the background and reports why a link did not come
//! up (unreachable, a TLS handshake refused, a message refused by the station's own access
//! control) only in its logs. [`RefusalLayer`] is a `tracing` layer that reads exactly those
//! few log events (see [`RefusalLayer::targets`]) and hands each one, as a [`Refusal`], to a
//! [`RefusalLog`]; the follow loop drains the log into [`LinkHealth`] with the session's
//! current peers. A refusal that only the other side sees (its access control dropping the
//! station's command, say) cannot be seen here; the page shows such a command as unanswered.

use serde::Serialize;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use tracing::field::{Field, Visit};
use tracing_subscriber::filter::Targets;
use tracing_subscriber::layer::{Context, Layer};

/// Refusals kept (the latest of each endpoint and kind, newest last).
pub const REFUSALS_KEPT: usize = 16;

/// Refusals a [`RefusalLog`] holds between two drains; beyond that the oldest go.
const LOG_CAPACITY: usize = 256;

/// What was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RefusalKind {
    /// The endpoint did not answer or refused the connection (nothing listens, no route).
    Unreachable,
    /// A TLS handshake failed: a certificate missing, from another CA, for another name,
    /// expired, or TLS against plain TCP.
    Tls,
    /// The station's access control refused a message.
    AccessControl,
    /// A link failed for another reason.
    Link,
}

impl RefusalKind {
    /// A few words for the terminal and the page.
    pub fn label(self) -> &'static str {
        match self {
            RefusalKind::Unreachable => "unreachable",
            RefusalKind::Tls => "TLS refused",
            RefusalKind::AccessControl => "access control refused",
            RefusalKind::Link => "link failed",
        }
    }
}

/// One refusal the station saw.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Refusal {
    /// What was refused.
    pub kind: RefusalKind,
    /// The endpoint dialled (`tcp/…`, `tls/…`), `incoming` for a link a peer opened to this
    /// station, or the key expression an access-control refusal was about.
    pub endpoint: String,
    /// zenoh's words for the reason (a rustls error names the certificate's fault).
    pub reason: String,
    /// When it was seen last, Unix milliseconds.
    pub last_unix_ms: u64,
    /// How often it was seen in a row (zenoh retries).
    pub count: u64,
}

impl Refusal {
    /// `tls/127.0.0.1:7447: TLS refused: invalid peer certificate: UnknownIssuer`.
    pub fn line(&self) -> String {
        format!("{}: {}: {}", self.endpoint, self.kind.label(), self.reason)
    }
}

/// Reads a refusal from one zenoh log event: its target and its message. `None` for every
/// other event.
pub fn classify(target: &str, message: &str, now_unix_ms: u64) -> Option<Refusal> {
    let (endpoint, reason) = if let Some(rest) = message.strip_prefix("Can not accept TLS") {
        let reason = rest.split_once(": ").map_or(rest, |(_, r)| r);
        ("incoming".to_owned(), reason.trim().to_owned())
    } else if let Some(rest) = message
        .strip_prefix("Unable to connect to configured peer ")
        .or_else(|| message.strip_prefix("Unable to connect to "))
    {
        let (endpoint, reason) = rest.split_once("! ")?;
        let reason = reason
            .rfind(". Retry in")
            .map_or(reason, |at| &reason[..at]);
        (endpoint.to_owned(), reason.trim().to_owned())
    } else if message.contains(" is unauthorized to ") {
        let key = message.rsplit_once(" on ").map_or("", |(_, k)| k);
        let reason = message.trim_start_matches("Using cached result: ");
        (key.trim().to_owned(), reason.trim().to_owned())
    } else {
        return None;
    };
    let reason = without_locations(&reason);
    let kind = kind_of(target, &reason);
    Some(Refusal {
        kind,
        endpoint,
        reason,
        last_unix_ms: now_unix_ms,
        count: 1,
    })
}

/// zenoh's error text without the source locations it appends (` at /…/tcp.rs:105.`).
fn without_locations(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(at) = rest.find(" at ") {
        let after = &rest[at + 4..];
        let end = after.find(".rs:").map(|e| {
            e + 4
                + after[e + 4..]
                    .chars()
                    .take_while(char::is_ascii_digit)
                    .count()
        });
        match end {
            Some(end) if !after[..end].contains(' ') => {
                out.push_str(&rest[..at]);
                rest = &after[end..];
            }
            _ => {
                out.push_str(&rest[..at + 4]);
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out.replace(".]", "]")
        .trim_end_matches(['.', ' '])
        .to_owned()
}

fn kind_of(target: &str, reason: &str) -> RefusalKind {
    let lower = reason.to_ascii_lowercase();
    if target.contains("access_control") || lower.contains(" is unauthorized to ") {
        RefusalKind::AccessControl
    } else if target.starts_with("zenoh_link_tls")
        || ["certificate", "tls", "handshake", "alert", "rustls"]
            .iter()
            .any(|w| lower.contains(w))
    {
        RefusalKind::Tls
    } else if [
        "refused",
        "timed out",
        "timeout",
        "unreachable",
        "no route",
        "reset",
    ]
    .iter()
    .any(|w| lower.contains(w))
    {
        RefusalKind::Unreachable
    } else {
        RefusalKind::Link
    }
}

/// Refusals seen and not yet taken; shared by the [`RefusalLayer`] and the follow loop.
#[derive(Clone, Debug, Default)]
pub struct RefusalLog {
    inner: Arc<Mutex<VecDeque<Refusal>>>,
}

impl RefusalLog {
    /// An empty log.
    pub fn new() -> RefusalLog {
        RefusalLog::default()
    }

    /// Adds one (the oldest goes when the log is full).
    pub fn push(&self, r: Refusal) {
        let mut q = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        if q.len() == LOG_CAPACITY {
            q.pop_front();
        }
        q.push_back(r);
    }

    /// Takes every refusal logged since the last call, oldest first.
    pub fn drain(&self) -> Vec<Refusal> {
        let mut q = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        q.drain(..).collect()
    }
}

/// A `tracing` layer that turns zenoh's log events about refused links and messages into
/// [`Refusal`]s; install it with its own filter, [`RefusalLayer::targets`].
#[derive(Clone, Debug)]
pub struct RefusalLayer {
    log: RefusalLog,
}

impl RefusalLayer {
    /// A layer writing to `log`.
    pub fn new(log: RefusalLog) -> RefusalLayer {
        RefusalLayer { log }
    }

    /// The only events the layer needs: zenoh's connector (debug: why a configured endpoint
    /// did not connect, retried), its TLS link (debug: why an incoming link was refused) and
    /// its access control (trace: a message refused). Nothing else reaches the layer.
    pub fn targets() -> Targets {
        use tracing::Level;
        Targets::new()
            .with_target("zenoh::net::runtime::orchestrator", Level::DEBUG)
            .with_target("zenoh_link_tls", Level::DEBUG)
            .with_target(
                "zenoh::net::routing::interceptor::access_control",
                Level::TRACE,
            )
    }
}

/// Collects an event's `message` field as text.
struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0 = value.to_owned();
        }
    }
}

impl<S: tracing::Subscriber> Layer<S> for RefusalLayer {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: Context<'_, S>) {
        let mut m = Message(String::new());
        event.record(&mut m);
        let target = event.metadata().target();
        if let Some(r) = classify(target, &m.0, groundlink::unix_ms()) {
            self.log.push(r);
        }
    }
}

/// The station's link as the page, the status line and `--json` show it.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LinkHealth {
    /// zenoh mode (`peer`, `client`).
    pub mode: String,
    /// Endpoints dialled.
    pub connect: Vec<String>,
    /// Endpoints listened on.
    pub listen: Vec<String>,
    /// zenoh ids of the routers and peers the session is connected to now.
    pub peers: Vec<String>,
    /// Since when the session has had at least one peer, Unix milliseconds.
    pub linked_since_unix_ms: Option<u64>,
    /// The latest refusal of each endpoint and kind, newest last.
    pub refusals: Vec<Refusal>,
}

impl LinkHealth {
    /// A link not up yet, for these settings.
    pub fn new(mode: &str, connect: &[String], listen: &[String]) -> LinkHealth {
        LinkHealth {
            mode: mode.to_owned(),
            connect: connect.to_vec(),
            listen: listen.to_vec(),
            ..LinkHealth::default()
        }
    }

    /// Whether the session has a peer.
    pub fn linked(&self) -> bool {
        !self.peers.is_empty()
    }

    /// Sets the current peers; true when they changed.
    pub fn set_peers(&mut self, mut peers: Vec<String>, now_unix_ms: u64) -> bool {
        peers.sort();
        peers.dedup();
        if peers == self.peers {
            return false;
        }
        self.linked_since_unix_ms = match (peers.is_empty(), self.linked_since_unix_ms) {
            (true, _) => None,
            (false, Some(t)) => Some(t),
            (false, None) => Some(now_unix_ms),
        };
        self.peers = peers;
        true
    }

    /// Takes a refusal; true when it is news (not the same as the last of its endpoint and
    /// kind), which is worth a log line.
    pub fn refused(&mut self, r: Refusal) -> bool {
        let same = |o: &Refusal| o.endpoint == r.endpoint && o.kind == r.kind;
        if let Some(at) = self.refusals.iter().position(same) {
            let mut old = self.refusals.remove(at);
            let news = old.reason != r.reason;
            old.count = if news { 1 } else { old.count + 1 };
            old.reason = r.reason;
            old.last_unix_ms = r.last_unix_ms;
            self.refusals.push(old);
            return news;
        }
        if self.refusals.len() == REFUSALS_KEPT {
            self.refusals.remove(0);
        }
        self.refusals.push(r);
        true
    }

    /// One line: `link: 1 peer (a1b2…) over tcp/…` or `link: none (… unreachable: …)`.
    pub fn line(&self) -> String {
        let over = if self.connect.is_empty() && self.listen.is_empty() {
            String::new()
        } else {
            let mut all = self.connect.clone();
            all.extend(self.listen.iter().map(|l| format!("listening {l}")));
            format!(" over {}", all.join(", "))
        };
        if self.linked() {
            let short: Vec<&str> = self.peers.iter().map(|p| &p[..p.len().min(8)]).collect();
            format!(
                "link: {} {} ({}){over}",
                self.peers.len(),
                if self.peers.len() == 1 {
                    "peer"
                } else {
                    "peers"
                },
                short.join(", ")
            )
        } else {
            let why = match self.refusals.last() {
                Some(r) => format!("; last refusal {}", r.line()),
                None => String::new(),
            };
            format!("link: none{over}{why}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ORCH: &str = "zenoh::net::runtime::orchestrator";

    #[test]
    fn zenohs_connector_messages_are_read_as_refusals() {
        let r = classify(
            ORCH,
            "Unable to connect to configured peer tcp/127.0.0.1:9! Can not create a new TCP \
             link bound to 127.0.0.1:9: Connection refused (os error 111). Retry in 1s.",
            5,
        )
        .expect("a refusal");
        assert_eq!(r.kind, RefusalKind::Unreachable);
        assert_eq!(r.endpoint, "tcp/127.0.0.1:9");
        assert!(r.reason.ends_with("(os error 111)"), "{}", r.reason);
        let t = classify(
            ORCH,
            "Unable to connect to configured peer tls/localhost:7! Can not create a new TLS \
             link bound to localhost:7: invalid peer certificate: UnknownIssuer. Retry in 2s.",
            5,
        )
        .expect("a refusal");
        assert_eq!(t.kind, RefusalKind::Tls);
        assert!(t.reason.ends_with("UnknownIssuer"), "{}", t.reason);
        let a = classify(
            "zenoh::net::routing::interceptor::access_control",
            "a1b2 on uav1 is unauthorized to put on sar/uav1/status",
            5,
        )
        .expect("a refusal");
        assert_eq!(
            (a.kind, a.endpoint.as_str()),
            (RefusalKind::AccessControl, "sar/uav1/status")
        );
        let i = classify(
            "zenoh_link_tls::unicast",
            "Can not accept TLS connection: bad cert",
            5,
        )
        .expect("a refusal");
        assert_eq!(
            (i.kind, i.endpoint.as_str(), i.reason.as_str()),
            (RefusalKind::Tls, "incoming", "bad cert")
        );
        assert_eq!(classify(ORCH, "Try to connect: tcp/1.2.3.4:5", 5), None);
        let long = classify(
            ORCH,
            "Unable to connect to configured peer tcp/127.0.0.1:1! Can not create a new TCP link \
             bound to tcp/127.0.0.1:1: [127.0.0.1:1: Connection refused (os error 111) at \
             /root/.cargo/registry/src/x/zenoh-link-commons-1.10.2/src/tcp.rs:105.] at \
             /root/x/tcp.rs:133. at /root/x/unicast.rs:287.. Retry in 1s.",
            5,
        )
        .expect("a refusal");
        assert_eq!(
            long.reason,
            "Can not create a new TCP link bound to tcp/127.0.0.1:1: [127.0.0.1:1: Connection \
             refused (os error 111)]"
        );
    }

    #[test]
    fn a_repeated_refusal_counts_and_only_news_is_news() {
        let mut h = LinkHealth::new("peer", &["tcp/127.0.0.1:9".into()], &[]);
        let r = |reason: &str, t| Refusal {
            kind: RefusalKind::Unreachable,
            endpoint: "tcp/127.0.0.1:9".into(),
            reason: reason.into(),
            last_unix_ms: t,
            count: 1,
        };
        assert!(h.refused(r("refused", 1)));
        assert!(!h.refused(r("refused", 2)));
        assert_eq!(
            (
                h.refusals.len(),
                h.refusals[0].count,
                h.refusals[0].last_unix_ms
            ),
            (1, 2, 2)
        );
        assert!(h.refused(r("timed out", 3)));
        assert_eq!(h.refusals[0].count, 1);
        assert!(
            h.line()
                .starts_with("link: none over tcp/127.0.0.1:9; last refusal"),
            "{}",
            h.line()
        );
        assert!(h.set_peers(vec!["b".into(), "a".into()], 10));
        assert!(!h.set_peers(vec!["a".into(), "b".into()], 11));
        assert_eq!(h.linked_since_unix_ms, Some(10));
        assert_eq!(h.line(), "link: 2 peers (a, b) over tcp/127.0.0.1:9");
        assert!(h.set_peers(vec![], 12));
        assert_eq!(h.linked_since_unix_ms, None);
    }
}
