//! The fleet's ports and zenoh declarations: how the telemetry stage carries its planner's
//! looks and claims to the other vehicles of the search and theirs back (what it decides is
//! in [`crate::fleet`] and [`crate::own_log`]).
//!
//! - Own records: drained from `fleet-out` each turn; an observation is put on
//!   `<prefix>/<own>/fleet-obs` (reliable, congestion Block), then appended to
//!   `<output>/fleet/own.jsonl` and synced; a claim goes on `<prefix>/<own>/fleet-claim`
//!   (may be dropped when congested: the next one supersedes it). A gap in the own
//!   sequences asks the planner for a `Resend` on `fleet-in`.
//! - `<prefix>/<own>/fleet-history`: a query `?after=<seq>` is answered with the own
//!   observations of sequence > seq, one reply each (the `fleet-obs` JSON), in order, at
//!   most [`HISTORY_PAGE`]; a caller that gets a full page asks again from the last one.
//! - Others' records: subscribed on `<prefix>/*/fleet-obs` and `<prefix>/*/fleet-claim`,
//!   checked, queued, and handed to the planner at most [`FORWARD_PER_TURN`] per turn.
//! - Catch-up: when another vehicle's telemetry token `<prefix>/<v>/alive/telemetry` appears
//!   (it started, or our session reached it again), or its sequence jumps, one query
//!   `<prefix>/<v>/fleet-history?after=<contiguous>` goes out as soon as a querier sees its
//!   queryable. Queries are asynchronous: their replies, and their end (the callback dropped),
//!   come back through the same channel as the samples, so the loop never waits on zenoh.

use super::StageError;
use crate::fleet::{
    Admit, FORWARD_PER_TURN, HISTORY_PAGE, InQueue, InRefusal, InboundCheck, PeerBook, Via,
    is_observation, read_own,
};
use crate::own_log::{Added, OwnLoaded, OwnLog, ResendAsk, SharedHistory};
use groundlink::keys::{Parsed, Topic, key, parse};
use groundlink::{ZenohError, zenoh_error};
use messages::{FleetIn, FleetKind, FleetOut, FleetRecord};
use mission::MissionFile;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use transport::{Inbox, Link, Outbox};
use zenoh::Session;
use zenoh::Wait;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, Querier, Query, Queryable};
use zenoh::sample::{Locality, SampleKind};

/// How long a catch-up query waits for its replies.
const QUERY_TIMEOUT: Duration = Duration::from_secs(5);
/// What zenoh's callbacks hand to the stage's thread.
enum FleetEvent {
    /// A message on a fleet key.
    Sample {
        key: String,
        bytes: Vec<u8>,
        via: Via,
    },
    /// `vehicle`'s telemetry token was put.
    Appeared(String),
    /// The catch-up query on `vehicle` ended after `replies` replies.
    Done { vehicle: String, replies: usize },
}

/// Sends [`FleetEvent::Done`] when dropped: zenoh drops a query's callback once the query
/// is over (all replies in, or its timeout), and with it this guard.
struct QueryEnd {
    tx: mpsc::Sender<FleetEvent>,
    vehicle: String,
    replies: AtomicUsize,
}

impl Drop for QueryEnd {
    fn drop(&mut self) {
        let _ = self.tx.send(FleetEvent::Done {
            vehicle: std::mem::take(&mut self.vehicle),
            replies: self.replies.load(Ordering::Relaxed),
        });
    }
}

/// The fleet side of the telemetry stage, present only when the mission has `[fleet]`.
pub(super) struct FleetNode {
    vehicle: String,
    prefix: String,
    search: u64,
    check: InboundCheck,
    own_in: Inbox<FleetOut>,
    to_planner: Outbox<FleetIn>,
    obs: Publisher<'static>,
    claims: Publisher<'static>,
    log: OwnLog,
    resend: ResendAsk,
    peers: PeerBook,
    queue: InQueue,
    events: mpsc::Receiver<FleetEvent>,
    events_tx: mpsc::Sender<FleetEvent>,
    session: Session,
    queriers: BTreeMap<String, Querier<'static>>,
    catch_up_since: BTreeMap<String, (Instant, u64)>,
    _subscribers: Vec<Subscriber<()>>,
    _history: Queryable<()>,
}

impl FleetNode {
    /// The fleet side for `mission` (on a grid of `cells` cells) under `prefix`, or `None`
    /// when it flies alone.
    pub(super) fn open(
        mission: &MissionFile,
        prefix: &str,
        cells: u32,
        link: &Link,
        session: &Session,
    ) -> Result<Option<FleetNode>, StageError> {
        let Some(search) = mission.search_fingerprint()? else {
            return Ok(None);
        };
        let vehicle = mission.vehicle.clone();
        let dir = mission.output.fleet();
        let (log, loaded) = OwnLog::open(&dir, &vehicle, search)?;
        report_loaded(&log, &loaded, search);
        let (events_tx, events) = mpsc::channel();
        let publisher = |topic: Topic| super::declare_publisher(session, prefix, &vehicle, topic);
        let node = FleetNode {
            own_in: link.inbox_unwoken::<FleetOut>()?,
            to_planner: link.outbox::<FleetIn>()?,
            obs: publisher(Topic::FleetObs)?,
            claims: publisher(Topic::FleetClaim)?,
            _history: declare_history(session, prefix, &vehicle, log.history())?,
            _subscribers: declare_subscribers(session, prefix, &events_tx)?,
            log,
            resend: ResendAsk::default(),
            peers: PeerBook::default(),
            queue: InQueue::default(),
            events,
            events_tx,
            session: session.clone(),
            queriers: BTreeMap::new(),
            catch_up_since: BTreeMap::new(),
            check: InboundCheck {
                prefix: prefix.to_owned(),
                own: vehicle.clone(),
                search,
                cells,
            },
            vehicle,
            prefix: prefix.to_owned(),
            search,
        };
        Ok(Some(node))
    }

    /// One turn: own records out, others' records in, catch-ups started, and at most
    /// [`FORWARD_PER_TURN`] records handed to the planner.
    pub(super) fn turn(&mut self) -> Result<(), StageError> {
        let mut budget = FORWARD_PER_TURN;
        if let Some(from) = self.take_own()? {
            let mut ask = FleetRecord::new(FleetKind::Resend, &self.vehicle, self.search);
            ask.sequence = from;
            tracing::info!("fleet: asking the planner to send its observations from {from} again");
            self.to_planner.send(FleetIn(ask))?;
            budget -= 1;
        }
        self.take_events();
        self.start_catch_ups();
        for r in self.queue.take(budget) {
            self.to_planner.send(FleetIn(r))?;
        }
        Ok(())
    }

    /// Shares the planner's new records; returns the sequence to ask it for again, if due.
    fn take_own(&mut self) -> Result<Option<u64>, StageError> {
        for FleetOut(r) in self.own_in.drain()? {
            self.resend.heard();
            let msg = match read_own(&r, &self.vehicle, self.search) {
                Ok(msg) => msg,
                Err(e) => {
                    tracing::warn!("fleet: refused a record of the planner: {e}");
                    continue;
                }
            };
            if !is_observation(&msg) {
                super::put(&self.claims, &msg);
                continue;
            }
            match self.log.add(&msg)? {
                Added::New { json, new_flight } => {
                    if new_flight {
                        tracing::warn!(
                            "fleet: observation {} differs from the logged one: the planner flies anew",
                            msg.seq
                        );
                    }
                    put_bytes(&self.obs, &json);
                }
                Added::Repeat => {}
            }
        }
        self.log.flush()?;
        Ok(self.resend.due(&self.log, Instant::now()))
    }

    /// Handles what zenoh's callbacks queued since the last turn.
    fn take_events(&mut self) {
        while let Ok(event) = self.events.try_recv() {
            match event {
                FleetEvent::Sample { key, bytes, via } => self.take_sample(&key, &bytes, via),
                FleetEvent::Appeared(v) if v != self.vehicle => {
                    tracing::info!("fleet: {v}'s telemetry is reachable: catching up on it");
                    self.peers.want_catch_up(&v);
                }
                FleetEvent::Appeared(_) => {}
                FleetEvent::Done { vehicle, replies } => self.catch_up_done(&vehicle, replies),
            }
        }
    }

    /// Checks one message of another vehicle and queues it for the planner.
    fn take_sample(&mut self, key: &str, bytes: &[u8], via: Via) {
        let inbound = match self.check.read(key, bytes) {
            Ok(i) => i,
            Err(InRefusal::Own) => return,
            Err(InRefusal::OtherSearch { sender, search }) => {
                if self.peers.first_warning(&sender) {
                    tracing::warn!(
                        "fleet: dropping {sender}'s messages: search {search} is not this vehicle's {:016x} (said once)",
                        self.search
                    );
                }
                return;
            }
            Err(e) => {
                tracing::warn!("fleet: refused a message on {key}: {e}");
                return;
            }
        };
        let (vehicle, r) = (inbound.vehicle, inbound.record);
        let admitted = if r.kind == FleetKind::Claim as u32 {
            self.peers.knows_or_has_room(&vehicle)
        } else {
            match self.peers.admit(&vehicle, r.sequence, via) {
                Admit::Forward => true,
                Admit::Duplicate => false,
                Admit::NoRoom => {
                    if self.peers.first_warning(&format!("room {vehicle}")) {
                        tracing::warn!(
                            "fleet: no room to follow {vehicle}: its observation {} and later ones are dropped (said once)",
                            r.sequence
                        );
                    }
                    false
                }
            }
        };
        if admitted {
            self.queue_record(&vehicle, r);
        }
    }

    /// Queues `r` for the planner; an observation dropped for room is named and forgotten.
    fn queue_record(&mut self, vehicle: &str, r: FleetRecord) {
        let Some(dropped) = self.queue.push(r) else {
            return;
        };
        let who = dropped.vehicle();
        if dropped.kind == FleetKind::Claim as u32 {
            tracing::debug!("fleet: dropped {who}'s queued claim for room");
            return;
        }
        tracing::warn!(
            "fleet: {} records wait for the planner: dropped {who}'s observation {} (asked again by a catch-up); {vehicle}'s came in",
            self.queue.len(),
            dropped.sequence
        );
        self.peers.forget(&who, dropped.sequence);
    }

    /// Sends the wanted catch-up queries whose vehicle's queryable is known.
    fn start_catch_ups(&mut self) {
        let now = Instant::now();
        for v in self.peers.due_catch_ups(now) {
            if !self.declare_querier(&v) {
                continue;
            }
            let Some(querier) = self.queriers.get(&v) else {
                continue;
            };
            let matching = querier.matching_status().wait().is_ok_and(|m| m.matching());
            if !matching {
                continue;
            }
            let after = self.peers.start_catch_up(&v, now);
            self.catch_up_since.insert(v.clone(), (now, after));
            let end = QueryEnd {
                tx: self.events_tx.clone(),
                vehicle: v.clone(),
                replies: AtomicUsize::new(0),
            };
            if let Err(e) = send_catch_up(querier, after, end, self.events_tx.clone()) {
                tracing::warn!("fleet: cannot ask {v} for its history: {e}");
            }
        }
    }

    /// Declares the querier of `vehicle`'s history the first time; false when zenoh refuses.
    fn declare_querier(&mut self, vehicle: &str) -> bool {
        if !self.queriers.contains_key(vehicle) {
            let declared = self
                .session
                .declare_querier(key(&self.prefix, vehicle, Topic::FleetHistory))
                .consolidation(ConsolidationMode::None)
                .congestion_control(CongestionControl::Block)
                .timeout(QUERY_TIMEOUT)
                .wait();
            match declared {
                Ok(q) => {
                    self.queriers.insert(vehicle.to_owned(), q);
                }
                Err(e) => {
                    tracing::warn!("fleet: cannot declare a querier of {vehicle}'s history: {e}");
                    return false;
                }
            }
        }
        true
    }

    /// A catch-up ended: logs what it brought and pages on when it was full.
    fn catch_up_done(&mut self, vehicle: &str, replies: usize) {
        self.peers.end_catch_up(vehicle, replies);
        if let Some((at, after)) = self.catch_up_since.remove(vehicle) {
            tracing::info!(
                "fleet: caught up with {vehicle} after {after}: {replies} observations in {} ms (now {} without a gap)",
                at.elapsed().as_millis(),
                self.peers.contiguous(vehicle)
            );
        }
    }
}

/// Logs what the own log held when the stage started.
fn report_loaded(log: &OwnLog, loaded: &OwnLoaded, search: u64) {
    if loaded.torn_bytes > 0 {
        tracing::info!(
            "fleet log: cut off a torn last line of {} bytes (a write a kill cut short)",
            loaded.torn_bytes
        );
    }
    if !loaded.skipped_lines.is_empty() {
        tracing::warn!(
            "fleet log {}: skipped lines {:?}, which are not observations (the planner sends them again)",
            log.path().display(),
            loaded.skipped_lines
        );
    }
    tracing::info!(
        "fleet: search {search:016x}; {} own observations in {} (up to {} without a gap)",
        log.len(),
        log.path().display(),
        log.contiguous()
    );
}

/// Asks `querier` for the observations after `after`; each reply goes to `tx`, and `end`
/// says when the query is over.
fn send_catch_up(
    querier: &Querier<'static>,
    after: u64,
    end: QueryEnd,
    tx: mpsc::Sender<FleetEvent>,
) -> zenoh::Result<()> {
    querier
        .get()
        .parameters(format!("after={after}"))
        .callback(move |reply| {
            let Ok(sample) = reply.result() else {
                return;
            };
            end.replies.fetch_add(1, Ordering::Relaxed);
            let _ = tx.send(FleetEvent::Sample {
                key: sample.key_expr().as_str().to_owned(),
                bytes: sample.payload().to_bytes().into_owned(),
                via: Via::History,
            });
        })
        .wait()
}

/// The subscribers to the others' observations and claims and to their telemetry tokens.
fn declare_subscribers(
    session: &Session,
    prefix: &str,
    tx: &mpsc::Sender<FleetEvent>,
) -> Result<Vec<Subscriber<()>>, ZenohError> {
    let mut out = Vec::new();
    for topic in Topic::FLEET {
        let tx = tx.clone();
        let sub = session
            .declare_subscriber(format!("{prefix}/*/{}", topic.name()))
            .allowed_origin(Locality::Remote)
            .callback(move |sample| {
                let _ = tx.send(FleetEvent::Sample {
                    key: sample.key_expr().as_str().to_owned(),
                    bytes: sample.payload().to_bytes().into_owned(),
                    via: Via::Live,
                });
            })
            .wait()
            .map_err(zenoh_error(format!("subscribe to {}", topic.name())))?;
        out.push(sub);
    }
    let tx = tx.clone();
    let prefix_owned = prefix.to_owned();
    let alive = session
        .liveliness()
        .declare_subscriber(format!("{prefix}/*/alive/telemetry"))
        .history(true)
        .callback(move |sample| {
            if sample.kind() != SampleKind::Put {
                return;
            }
            if let Some(Parsed::Alive { vehicle, .. }) =
                parse(&prefix_owned, sample.key_expr().as_str())
            {
                let _ = tx.send(FleetEvent::Appeared(vehicle));
            }
        })
        .wait()
        .map_err(zenoh_error("watch the fleet's telemetry tokens"))?;
    out.push(alive);
    Ok(out)
}

/// The `fleet-history` queryable: answers `?after=<seq>` from `history`.
fn declare_history(
    session: &Session,
    prefix: &str,
    vehicle: &str,
    history: SharedHistory,
) -> Result<Queryable<()>, ZenohError> {
    let reply_key = key(prefix, vehicle, Topic::FleetHistory);
    session
        .declare_queryable(&reply_key)
        .callback({
            let reply_key = reply_key.clone();
            move |query| answer_history(&query, &reply_key, &history)
        })
        .wait()
        .map_err(zenoh_error("declare the fleet-history queryable"))
}

/// One history query: each observation after `after` as its own reply, in order, within
/// [`HISTORY_PAGE`]; a bad `after` is answered with an error reply.
fn answer_history(query: &Query, reply_key: &str, history: &SharedHistory) {
    let after = match query.parameters().get("after").map(str::parse::<u64>) {
        None => 0,
        Some(Ok(n)) => n,
        Some(Err(e)) => {
            let why = format!("`after` must be a sequence number: {e}");
            if let Err(e) = query.reply_err(why).wait() {
                tracing::warn!("fleet-history reply failed: {e}");
            }
            return;
        }
    };
    let page = match history.lock() {
        Ok(h) => h.after(after, HISTORY_PAGE),
        Err(_) => Vec::new(),
    };
    for line in page {
        if let Err(e) = query.reply(reply_key, line.to_vec()).wait() {
            tracing::warn!("fleet-history reply failed: {e}");
            return;
        }
    }
}

/// Puts JSON `bytes` on `publisher`; a failed put is logged (a peer catches up on it
/// through the history).
fn put_bytes(publisher: &Publisher<'_>, bytes: &Arc<[u8]>) {
    if let Err(e) = publisher.put(bytes.to_vec()).wait() {
        tracing::warn!("zenoh put on {} failed: {e}", publisher.key_expr());
    }
}
