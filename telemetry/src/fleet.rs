//! The fleet's domain on the vehicle side, without I/O: what telemetry keeps to carry the
//! other vehicles' looks and claims of its search to its planner, exactly as far as it can
//! and within bounded memory.
//!
//! - [`read_own`] checks a record of the vehicle's own planner before it goes out.
//! - [`InboundCheck::read`] reads a message of another vehicle (live on `fleet-obs` /
//!   `fleet-claim`, or a `fleet-history` reply) and says why one is refused.
//! - [`PeerBook`] keeps, per other vehicle, which observations were handed on ([`SeqSet`]:
//!   contiguous high-water mark and what lies above it) and whether a catch-up on its
//!   history is wanted or in flight.
//! - [`InQueue`] holds what waits for the planner: at most [`FORWARD_PER_TURN`] go per loop
//!   turn (the planner's inbox holds 16 and is drained every turn), at most [`QUEUE_CAP`]
//!   wait, a newer claim of a vehicle replaces its queued one, and past the bound the oldest
//!   claim goes first, then the oldest observation (which the caller names in a warning and
//!   forgets, so a later catch-up brings it again).

use groundlink::keys::{Parsed, Topic, parse};
use groundlink::wire::{FleetMsg, FleetMsgError, FleetMsgKind};
use messages::{FleetKind, FleetRecord};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::{Duration, Instant};

/// Records handed to the planner per loop turn at most (half its inbox's 16).
pub const FORWARD_PER_TURN: usize = 8;
/// Records waiting for the planner at most.
pub const QUEUE_CAP: usize = 4096;
/// Other vehicles followed at most; records of vehicles past this are refused.
pub const MAX_PEERS: usize = 64;
/// Separate runs of forwarded sequences kept per vehicle at most (a vehicle whose
/// observations would split them further is refused until gaps fill).
pub const MAX_RUNS: usize = 4096;
/// Observations one `fleet-history` reply carries at most. A caller that gets this many asks
/// again with `after=` the highest sequence it got.
pub const HISTORY_PAGE: usize = 256;
/// A catch-up query in flight longer than this is taken as lost (zenoh's own timeout is
/// shorter, so this only guards against a reply stream that never ends).
pub const CATCH_UP_STALE: Duration = Duration::from_secs(30);

/// Why an own record does not go out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OwnRefusal {
    /// Its form (a resend request, a bad ratio, …).
    #[error(transparent)]
    Wire(#[from] FleetMsgError),
    /// It names another vehicle.
    #[error("it names vehicle {0:?}")]
    Vehicle(String),
    /// It is of another search.
    #[error("it is of search {got:016x}, this vehicle's is {want:016x}")]
    Search {
        /// The record's.
        got: u64,
        /// This vehicle's.
        want: u64,
    },
}

/// The wire form of own record `r` of `vehicle` in search `search`.
pub fn read_own(r: &FleetRecord, vehicle: &str, search: u64) -> Result<FleetMsg, OwnRefusal> {
    let msg = FleetMsg::try_from(r)?;
    if msg.vehicle != vehicle {
        return Err(OwnRefusal::Vehicle(msg.vehicle));
    }
    if r.search != search {
        return Err(OwnRefusal::Search {
            got: r.search,
            want: search,
        });
    }
    Ok(msg)
}

/// Whether `msg` is an observation (it has a sequence and is kept in the history).
pub fn is_observation(msg: &FleetMsg) -> bool {
    msg.kind != FleetMsgKind::Claim
}

/// Why a message of another vehicle is not handed on.
#[derive(Debug, thiserror::Error)]
pub enum InRefusal {
    /// Our own vehicle's (zenoh may echo it): dropped without a word.
    #[error("it is this vehicle's own")]
    Own,
    /// The key is not a fleet key of a vehicle under the prefix.
    #[error("not a fleet key")]
    NotFleetKey,
    /// Not a fleet message's JSON.
    #[error("not a fleet message: {0}")]
    Json(#[from] serde_json::Error),
    /// A fleet message with a bad value.
    #[error(transparent)]
    Wire(#[from] FleetMsgError),
    /// The message names another vehicle than the key it came on.
    #[error("it names vehicle {named:?} but came on {sender:?}'s key")]
    Impostor {
        /// The key's vehicle.
        sender: String,
        /// The message's.
        named: String,
    },
    /// A claim on `fleet-obs` or `fleet-history`, or an observation on `fleet-claim`.
    #[error("a {kind:?} does not travel on {topic}")]
    WrongTopic {
        /// The key's topic.
        topic: &'static str,
        /// The message's kind.
        kind: FleetMsgKind,
    },
    /// Of another search (another id, area or prior).
    #[error("it is of search {search}, not this vehicle's")]
    OtherSearch {
        /// The sender.
        sender: String,
        /// Its search fingerprint.
        search: String,
    },
    /// A cell outside the search's grid (the same search has the same grid).
    #[error("cell {cell} is outside the grid of {cells} cells")]
    Cell {
        /// The cell.
        cell: u32,
        /// Cells in the grid.
        cells: u32,
    },
}

/// Another vehicle's message, checked and made the planner's record.
#[derive(Debug, Clone, PartialEq)]
pub struct Inbound {
    /// Who sent it (the key's vehicle, equal to the message's).
    pub vehicle: String,
    /// The record for the planner's `fleet-in`.
    pub record: FleetRecord,
}

/// What a message of another vehicle is checked against: this vehicle's key prefix, id,
/// search fingerprint and grid.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InboundCheck {
    /// The key prefix.
    pub prefix: String,
    /// This vehicle.
    pub own: String,
    /// The search's fingerprint.
    pub search: u64,
    /// Cells in the search's grid.
    pub cells: u32,
}

impl InboundCheck {
    /// Reads `bytes` received on `key` as another vehicle's fleet message.
    pub fn read(&self, key: &str, bytes: &[u8]) -> Result<Inbound, InRefusal> {
        let Some(Parsed::Topic { vehicle, topic }) = parse(&self.prefix, key) else {
            return Err(InRefusal::NotFleetKey);
        };
        if !matches!(
            topic,
            Topic::FleetObs | Topic::FleetClaim | Topic::FleetHistory
        ) {
            return Err(InRefusal::NotFleetKey);
        }
        if vehicle == self.own {
            return Err(InRefusal::Own);
        }
        let msg: FleetMsg = serde_json::from_slice(bytes)?;
        if msg.vehicle != vehicle {
            return Err(InRefusal::Impostor {
                sender: vehicle,
                named: msg.vehicle,
            });
        }
        if (topic == Topic::FleetClaim) == is_observation(&msg) {
            return Err(InRefusal::WrongTopic {
                topic: topic.name(),
                kind: msg.kind,
            });
        }
        let record = msg.record()?;
        if record.search != self.search {
            return Err(InRefusal::OtherSearch {
                sender: vehicle,
                search: msg.search,
            });
        }
        let cells = if is_observation(&msg) {
            std::slice::from_ref(&record.cell)
        } else {
            record.claim()
        };
        if let Some(&cell) = cells.iter().find(|&&c| c >= self.cells) {
            return Err(InRefusal::Cell {
                cell,
                cells: self.cells,
            });
        }
        Ok(Inbound { vehicle, record })
    }
}

/// A set of sequence numbers (from 1) as runs of consecutive ones.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct SeqSet {
    /// Start → end (inclusive) of each run; runs neither overlap nor touch.
    runs: BTreeMap<u64, u64>,
}

impl SeqSet {
    /// Whether `s` is in the set.
    pub fn contains(&self, s: u64) -> bool {
        self.runs
            .range(..=s)
            .next_back()
            .is_some_and(|(_, &end)| s <= end)
    }

    /// Adds `s`; false when it was there already (or is 0).
    pub fn insert(&mut self, s: u64) -> bool {
        if s == 0 || self.contains(s) {
            return false;
        }
        let mut start = s;
        if let Some((&a, &b)) = self.runs.range(..s).next_back() {
            if b + 1 == s {
                start = a;
            }
        }
        let end = match s.checked_add(1).and_then(|n| self.runs.remove(&n)) {
            Some(e) => e,
            None => s,
        };
        self.runs.insert(start, end);
        true
    }

    /// Takes `s` out.
    pub fn remove(&mut self, s: u64) {
        let Some((&a, &b)) = self.runs.range(..=s).next_back() else {
            return;
        };
        if s > b {
            return;
        }
        self.runs.remove(&a);
        if a < s {
            self.runs.insert(a, s - 1);
        }
        if s < b {
            self.runs.insert(s + 1, b);
        }
    }

    /// The highest `n` with all of 1..=n in the set (0 when 1 is not).
    pub fn contiguous(&self) -> u64 {
        self.runs.get(&1).copied().unwrap_or(0)
    }

    /// The highest sequence in the set (0 when empty).
    pub fn highest(&self) -> u64 {
        self.runs.values().next_back().copied().unwrap_or(0)
    }

    /// Runs of consecutive sequences.
    pub fn runs(&self) -> usize {
        self.runs.len()
    }
}

/// Where a message came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Via {
    /// Published live on the vehicle's `fleet-obs` or `fleet-claim`.
    Live,
    /// A reply of its `fleet-history` queryable.
    History,
}

/// What [`PeerBook::admit`] decided for an observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    /// New: hand it on.
    Forward,
    /// Handed on already.
    Duplicate,
    /// Refused: too many vehicles, or too scattered a set of this vehicle's sequences.
    NoRoom,
}

/// One other vehicle as telemetry follows it.
#[derive(Debug, Default)]
struct Peer {
    forwarded: SeqSet,
    wanted: bool,
    in_flight: Option<Instant>,
    /// The highest sequence the catch-up in flight brought, and how many replies came.
    page_last: u64,
    /// Where the next catch-up starts when a full page came back (paging).
    next_after: Option<u64>,
}

/// The other vehicles of the search: what was handed on of each, and their catch-ups.
#[derive(Debug, Default)]
pub struct PeerBook {
    peers: BTreeMap<String, Peer>,
    warned: BTreeSet<String>,
}

impl PeerBook {
    /// The peer `vehicle`, added when there is room.
    fn peer(&mut self, vehicle: &str) -> Option<&mut Peer> {
        if !self.peers.contains_key(vehicle) && self.peers.len() >= MAX_PEERS {
            return None;
        }
        Some(self.peers.entry(vehicle.to_owned()).or_default())
    }

    /// Whether `vehicle` may be followed (known, or room for it): claims need no more.
    pub fn knows_or_has_room(&mut self, vehicle: &str) -> bool {
        self.peer(vehicle).is_some()
    }

    /// Decides on observation `seq` of `vehicle` and marks it handed on when new. A live
    /// one that jumps past the highest seen by more than one opens a gap: a catch-up is
    /// wanted.
    pub fn admit(&mut self, vehicle: &str, seq: u64, via: Via) -> Admit {
        let Some(p) = self.peer(vehicle) else {
            return Admit::NoRoom;
        };
        if p.forwarded.contains(seq) {
            return Admit::Duplicate;
        }
        let highest = p.forwarded.highest();
        let new_run = !p.forwarded.contains(seq.saturating_sub(1))
            && !p.forwarded.contains(seq.saturating_add(1));
        if new_run && p.forwarded.runs() >= MAX_RUNS {
            return Admit::NoRoom;
        }
        if via == Via::Live && seq > highest.saturating_add(1) {
            p.wanted = true;
        }
        if via == Via::History && p.in_flight.is_some() {
            p.page_last = p.page_last.max(seq);
        }
        p.forwarded.insert(seq);
        Admit::Forward
    }

    /// Forgets that `seq` of `vehicle` was handed on (it was dropped before it reached the
    /// planner) and wants a catch-up to bring it again.
    pub fn forget(&mut self, vehicle: &str, seq: u64) {
        if let Some(p) = self.peers.get_mut(vehicle) {
            p.forwarded.remove(seq);
            p.wanted = true;
        }
    }

    /// `vehicle`'s telemetry appeared (or our session reconnected to it): catch up on it.
    pub fn want_catch_up(&mut self, vehicle: &str) {
        if let Some(p) = self.peer(vehicle) {
            p.wanted = true;
        }
    }

    /// Vehicles whose catch-up is wanted and none is in flight (one stale past
    /// [`CATCH_UP_STALE`] is dropped first).
    pub fn due_catch_ups(&mut self, now: Instant) -> Vec<String> {
        let mut due = Vec::new();
        for (v, p) in &mut self.peers {
            if p.in_flight
                .is_some_and(|t| now.duration_since(t) > CATCH_UP_STALE)
            {
                p.in_flight = None;
            }
            if p.wanted && p.in_flight.is_none() {
                due.push(v.clone());
            }
        }
        due
    }

    /// A catch-up on `vehicle` starts now; returns the `after` to ask for.
    pub fn start_catch_up(&mut self, vehicle: &str, now: Instant) -> u64 {
        let Some(p) = self.peers.get_mut(vehicle) else {
            return 0;
        };
        p.wanted = false;
        p.in_flight = Some(now);
        p.page_last = 0;
        p.next_after.take().unwrap_or(p.forwarded.contiguous())
    }

    /// The catch-up on `vehicle` ended with `replies` replies: a full page asks on from the
    /// highest sequence it brought.
    pub fn end_catch_up(&mut self, vehicle: &str, replies: usize) {
        let Some(p) = self.peers.get_mut(vehicle) else {
            return;
        };
        p.in_flight = None;
        if replies >= HISTORY_PAGE && p.page_last > 0 {
            p.next_after = Some(p.page_last);
            p.wanted = true;
        }
    }

    /// The contiguous high-water mark of `vehicle`'s observations handed on.
    pub fn contiguous(&self, vehicle: &str) -> u64 {
        self.peers
            .get(vehicle)
            .map_or(0, |p| p.forwarded.contiguous())
    }

    /// True the first time `key` is given: for warnings said once (a sender of another
    /// search). Bounded: past [`MAX_PEERS`] keys, nothing more is remembered or said.
    pub fn first_warning(&mut self, key: &str) -> bool {
        self.warned.len() < MAX_PEERS && self.warned.insert(key.to_owned())
    }
}

/// Records waiting for the planner, oldest first, within [`QUEUE_CAP`].
#[derive(Debug)]
pub struct InQueue {
    items: VecDeque<FleetRecord>,
    cap: usize,
}

impl Default for InQueue {
    fn default() -> Self {
        InQueue::with_cap(QUEUE_CAP)
    }
}

impl InQueue {
    /// An empty queue of at most `cap` records.
    pub fn with_cap(cap: usize) -> InQueue {
        InQueue {
            items: VecDeque::new(),
            cap: cap.max(1),
        }
    }

    /// Records waiting.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether none waits.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Queues `r`; returns the record dropped to make room, if any. A claim replaces its
    /// vehicle's queued claim (superseded, not dropped); past the bound the oldest claim
    /// goes first, else the oldest observation.
    pub fn push(&mut self, r: FleetRecord) -> Option<FleetRecord> {
        let is_claim = r.kind == FleetKind::Claim as u32;
        if is_claim {
            if let Some(old) = self
                .items
                .iter_mut()
                .find(|q| q.kind == r.kind && q.vehicle == r.vehicle)
            {
                *old = r;
                return None;
            }
        }
        let dropped = if self.items.len() >= self.cap {
            let claim = self
                .items
                .iter()
                .position(|q| q.kind == FleetKind::Claim as u32);
            match claim {
                Some(i) => self.items.remove(i),
                None => self.items.pop_front(),
            }
        } else {
            None
        };
        self.items.push_back(r);
        dropped
    }

    /// Takes the oldest `n` records.
    pub fn take(&mut self, n: usize) -> Vec<FleetRecord> {
        let n = n.min(self.items.len());
        self.items.drain(..n).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEARCH: u64 = 0x1234_5678_9abc_def0;

    fn look(vehicle: &str, seq: u64) -> FleetRecord {
        let mut r = FleetRecord::new(FleetKind::Look, vehicle, SEARCH);
        (r.sequence, r.cell, r.ratio, r.time_s) = (seq, 3, 0.5, 1.0);
        r
    }

    fn claim(vehicle: &str, cells: &[u32]) -> FleetRecord {
        let mut r = FleetRecord::new(FleetKind::Claim, vehicle, SEARCH);
        r.set_claim(cells);
        r
    }

    fn json(r: &FleetRecord) -> Vec<u8> {
        serde_json::to_vec(&FleetMsg::try_from(r).expect("wire")).expect("json")
    }

    #[test]
    fn a_seq_set_keeps_runs_and_its_high_water_mark() {
        let mut s = SeqSet::default();
        assert_eq!((s.contiguous(), s.highest()), (0, 0));
        assert!(!s.insert(0));
        for n in [3, 1, 5, 2] {
            assert!(s.insert(n));
        }
        assert!(!s.insert(2));
        assert_eq!((s.contiguous(), s.highest(), s.runs()), (3, 5, 2));
        assert!(s.insert(4));
        assert_eq!((s.contiguous(), s.runs()), (5, 1));
        s.remove(2);
        assert_eq!((s.contiguous(), s.runs(), s.contains(2)), (1, 2, false));
        s.remove(9);
        assert!(s.insert(u64::MAX));
        assert_eq!(s.highest(), u64::MAX);
    }

    #[test]
    fn others_messages_are_read_and_bad_ones_refused_with_the_reason() {
        let check = InboundCheck {
            prefix: "sar".into(),
            own: "uav1".into(),
            search: SEARCH,
            cells: 50,
        };
        let read = |key: &str, bytes: &[u8]| check.read(key, bytes);
        let got = read("sar/uav2/fleet-obs", &json(&look("uav2", 4))).expect("a look");
        assert_eq!(
            (got.vehicle.as_str(), got.record),
            ("uav2", look("uav2", 4))
        );
        let got = read("sar/uav2/fleet-history", &json(&look("uav2", 4))).expect("history");
        assert_eq!(got.record.sequence, 4);
        let c = read("sar/uav3/fleet-claim", &json(&claim("uav3", &[1, 2]))).expect("claim");
        assert_eq!(c.record.claim(), &[1, 2]);
        let refusal = |key: &str, bytes: &[u8]| read(key, bytes).expect_err(key).to_string();
        assert!(matches!(
            read("sar/uav1/fleet-obs", &json(&look("uav1", 1))),
            Err(InRefusal::Own)
        ));
        assert!(refusal("sar/uav2/fleet-obs", b"{").contains("not a fleet message"));
        assert!(
            refusal("sar/uav2/fleet-obs", &json(&look("uav3", 1)))
                .contains("\"uav3\" but came on \"uav2\"")
        );
        assert!(refusal("sar/uav2/fleet-obs", &json(&claim("uav2", &[1]))).contains("fleet-obs"));
        assert!(refusal("sar/uav2/fleet-claim", &json(&look("uav2", 1))).contains("fleet-claim"));
        let mut other = look("uav2", 1);
        other.search ^= 1;
        assert!(refusal("sar/uav2/fleet-obs", &json(&other)).contains("is of search"));
        assert!(matches!(
            read("sar/uav2/status", b"{}"),
            Err(InRefusal::NotFleetKey)
        ));
        let mut far = look("uav2", 1);
        far.cell = 50;
        assert!(refusal("sar/uav2/fleet-obs", &json(&far)).contains("cell 50 is outside"));
        let wide = claim("uav2", &[3, 99]);
        assert!(refusal("sar/uav2/fleet-claim", &json(&wide)).contains("cell 99 is outside"));
        let mut bad = FleetMsg::try_from(&look("uav2", 1)).expect("wire");
        bad.ratio = Some(-1.0);
        let bytes = serde_json::to_vec(&bad).expect("json");
        assert!(refusal("sar/uav2/fleet-obs", &bytes).contains("likelihood ratio"));
    }

    #[test]
    fn observations_go_on_once_and_a_jump_or_a_rejoin_wants_one_catch_up() {
        let mut book = PeerBook::default();
        let t = Instant::now();
        assert_eq!(book.admit("uav2", 1, Via::Live), Admit::Forward);
        assert_eq!(book.admit("uav2", 1, Via::History), Admit::Duplicate);
        assert_eq!(book.admit("uav2", 2, Via::Live), Admit::Forward);
        assert!(
            book.due_catch_ups(t).is_empty(),
            "in order: nothing to catch up"
        );
        assert_eq!(book.admit("uav2", 6, Via::Live), Admit::Forward);
        assert_eq!(book.due_catch_ups(t), vec!["uav2".to_string()]);
        assert_eq!(book.start_catch_up("uav2", t), 2);
        assert!(book.due_catch_ups(t).is_empty(), "one at a time");
        assert_eq!(book.admit("uav2", 7, Via::Live), Admit::Forward);
        for s in 3..=5 {
            assert_eq!(book.admit("uav2", s, Via::History), Admit::Forward);
        }
        book.end_catch_up("uav2", 3);
        assert!(book.due_catch_ups(t).is_empty(), "once per gap");
        assert_eq!(book.contiguous("uav2"), 7);
        book.want_catch_up("uav2");
        assert_eq!(book.start_catch_up("uav2", t), 7);
        book.end_catch_up("uav2", 0);
        book.want_catch_up("uav3");
        assert_eq!(
            book.due_catch_ups(t + CATCH_UP_STALE),
            vec!["uav3".to_string()]
        );
        book.start_catch_up("uav3", t);
        assert_eq!(
            book.due_catch_ups(t + CATCH_UP_STALE * 2),
            Vec::<String>::new(),
            "a stale query is dropped, and not asked again unless wanted"
        );
    }

    #[test]
    fn a_full_page_asks_on_from_its_highest_sequence() {
        let mut book = PeerBook::default();
        let t = Instant::now();
        book.want_catch_up("uav2");
        assert_eq!(book.start_catch_up("uav2", t), 0);
        // The vehicle's own history has a hole at 1: the page brings 2..=257.
        for s in 2..(HISTORY_PAGE as u64 + 2) {
            book.admit("uav2", s, Via::History);
        }
        book.end_catch_up("uav2", HISTORY_PAGE);
        assert_eq!(book.due_catch_ups(t), vec!["uav2".to_string()]);
        assert_eq!(book.start_catch_up("uav2", t), HISTORY_PAGE as u64 + 1);
        book.end_catch_up("uav2", 4);
        assert!(book.due_catch_ups(t).is_empty());
        book.forget("uav2", 5);
        assert_eq!(book.due_catch_ups(t), vec!["uav2".to_string()]);
        assert_eq!(book.start_catch_up("uav2", t), 0);
    }

    #[test]
    fn the_queue_replaces_claims_drops_claims_first_and_names_dropped_observations() {
        let mut q = InQueue::with_cap(3);
        assert_eq!(q.push(claim("uav2", &[1])), None);
        assert_eq!(q.push(look("uav2", 1)), None);
        assert_eq!(
            q.push(claim("uav2", &[2])),
            None,
            "replaces the queued claim"
        );
        assert_eq!(q.len(), 2);
        assert_eq!(q.push(look("uav3", 1)), None);
        let dropped = q.push(look("uav3", 2)).expect("the claim dropped first");
        assert_eq!(
            (dropped.kind, dropped.claim()),
            (FleetKind::Claim as u32, &[2][..])
        );
        assert_eq!(
            q.push(look("uav3", 3)),
            Some(look("uav2", 1)),
            "then the oldest look"
        );
        let taken = q.take(FORWARD_PER_TURN);
        assert_eq!(
            taken,
            vec![look("uav3", 1), look("uav3", 2), look("uav3", 3)]
        );
        assert!(q.is_empty());
        let mut q = InQueue::default();
        for s in 1..=20 {
            q.push(look("uav2", s));
        }
        assert_eq!(q.take(FORWARD_PER_TURN).len(), FORWARD_PER_TURN);
        assert_eq!(q.len(), 20 - FORWARD_PER_TURN);
    }

    #[test]
    fn own_records_of_another_vehicle_or_search_or_a_resend_are_refused() {
        let ok = read_own(&look("uav1", 2), "uav1", SEARCH).expect("own");
        assert_eq!(ok.seq, 2);
        assert!(matches!(
            read_own(&look("uav2", 2), "uav1", SEARCH),
            Err(OwnRefusal::Vehicle(_))
        ));
        assert!(matches!(
            read_own(&look("uav1", 2), "uav1", 1),
            Err(OwnRefusal::Search { .. })
        ));
        let resend = FleetRecord::new(FleetKind::Resend, "uav1", SEARCH);
        assert!(matches!(
            read_own(&resend, "uav1", SEARCH),
            Err(OwnRefusal::Wire(_))
        ));
    }

    #[test]
    fn many_vehicles_past_the_bound_are_refused() {
        let mut book = PeerBook::default();
        for i in 0..MAX_PEERS {
            assert_eq!(book.admit(&format!("v{i}"), 1, Via::Live), Admit::Forward);
        }
        assert_eq!(book.admit("one-too-many", 1, Via::Live), Admit::NoRoom);
        assert!(!book.knows_or_has_room("one-too-many"));
        assert!(book.first_warning("x"));
        assert!(!book.first_warning("x"));
    }
}
