//! The vehicle's own fleet observations, as telemetry keeps them: on disk in
//! `<output>/fleet/own.jsonl` (one [`FleetMsg`] JSON line each, appended and synced), and in
//! memory for the `fleet-history` queryable ([`History`]), so a vehicle that rejoins can
//! catch up on them whether or not this telemetry was running when they were made.
//!
//! The planner is the truth (its journal); this log is what telemetry has *shared*. A gap in
//! its sequences (a restarted telemetry, or its inbox overflowed) is asked of the planner
//! again with a `Resend` ([`ResendAsk`]). A torn last line (a kill mid-write) is cut off, a
//! malformed whole line skipped (the planner sends it again), and a log of another vehicle
//! or search, or of an earlier flight of this mission (the same sequence with other content),
//! is set aside as `own.prev.jsonl` and the log started anew.

use groundlink::wire::{FleetMsg, FleetMsgKind};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::ops::Bound;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The log's file name inside `<output>/fleet/`.
pub const OWN_LOG: &str = "own.jsonl";
/// What a log of another search or flight is renamed to.
pub const OWN_LOG_PREV: &str = "own.prev.jsonl";

/// Why the own log cannot be kept.
#[derive(Debug, thiserror::Error)]
#[error("fleet log {}: cannot {action}: {source}", path.display())]
pub struct OwnLogError {
    /// The file or folder.
    pub path: PathBuf,
    /// What was being done.
    pub action: &'static str,
    /// The file system's error.
    #[source]
    pub source: std::io::Error,
}

/// The own observations by sequence, each as the JSON bytes that went out on `fleet-obs`:
/// what the `fleet-history` queryable answers from (shared with zenoh's callback thread).
#[derive(Debug, Default)]
pub struct History {
    lines: BTreeMap<u64, Arc<[u8]>>,
}

impl History {
    /// The observations of sequence greater than `after`, in order, at most `limit`.
    pub fn after(&self, after: u64, limit: usize) -> Vec<Arc<[u8]>> {
        self.lines
            .range((Bound::Excluded(after), Bound::Unbounded))
            .take(limit)
            .map(|(_, line)| line.clone())
            .collect()
    }

    /// Observations held.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }
}

/// The [`History`] as the stage and the queryable share it.
pub type SharedHistory = Arc<Mutex<History>>;

/// What [`OwnLog::open`] found.
#[derive(Debug, Default, PartialEq)]
pub struct OwnLoaded {
    /// Observations loaded.
    pub observations: usize,
    /// Bytes of a torn last line cut off.
    pub torn_bytes: usize,
    /// 1-based numbers of whole lines that were not observations (skipped).
    pub skipped_lines: Vec<usize>,
    /// Where a log of another vehicle or search was set aside.
    pub set_aside: Option<PathBuf>,
}

/// What [`OwnLog::add`] did with an observation.
#[derive(Debug, PartialEq)]
pub enum Added {
    /// A new observation: its JSON, to publish. `new_flight` when it differed from the
    /// logged one of its sequence, so the log (of an earlier flight) was set aside first.
    New {
        /// The bytes to put on `fleet-obs`.
        json: Arc<[u8]>,
        /// Whether the earlier log was set aside for it.
        new_flight: bool,
    },
    /// Already logged (the planner sent it again).
    Repeat,
}

/// The own observations on disk and in memory.
#[derive(Debug)]
pub struct OwnLog {
    dir: PathBuf,
    file: File,
    vehicle: String,
    search: String,
    msgs: BTreeMap<u64, FleetMsg>,
    history: SharedHistory,
    pending: Vec<u8>,
}

impl OwnLog {
    /// Opens (or creates) `dir/own.jsonl` for `vehicle`'s observations in search `search`
    /// (the fingerprint as 16 hex digits) and loads what it holds.
    pub fn open(
        dir: &Path,
        vehicle: &str,
        search: u64,
    ) -> Result<(OwnLog, OwnLoaded), OwnLogError> {
        let io = |action, path: &Path| {
            let path = path.to_owned();
            move |source| OwnLogError {
                path,
                action,
                source,
            }
        };
        std::fs::create_dir_all(dir).map_err(io("create its folder", dir))?;
        let path = dir.join(OWN_LOG);
        let search = format!("{search:016x}");
        let mut loaded = OwnLoaded::default();
        let mut file = open_append(&path)?;
        let mut text = Vec::new();
        file.read_to_end(&mut text).map_err(io("read it", &path))?;
        let whole = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        loaded.torn_bytes = text.len() - whole;
        if loaded.torn_bytes > 0 {
            file.set_len(whole as u64)
                .map_err(io("cut off its torn last line", &path))?;
        }
        let (msgs, foreign) = parse_lines(&text[..whole], vehicle, &search, &mut loaded);
        let mut log = OwnLog {
            dir: dir.to_owned(),
            file,
            vehicle: vehicle.to_owned(),
            search,
            msgs: BTreeMap::new(),
            history: SharedHistory::default(),
            pending: Vec::new(),
        };
        if foreign {
            loaded.set_aside = Some(log.set_aside()?);
        } else {
            for msg in msgs {
                log.remember(msg);
            }
        }
        loaded.observations = log.msgs.len();
        Ok((log, loaded))
    }

    /// The history the queryable answers from.
    pub fn history(&self) -> SharedHistory {
        self.history.clone()
    }

    /// The file.
    pub fn path(&self) -> PathBuf {
        self.dir.join(OWN_LOG)
    }

    /// Observations held.
    pub fn len(&self) -> usize {
        self.msgs.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.msgs.is_empty()
    }

    /// The highest sequence `n` such that every one of 1..=n is held.
    pub fn contiguous(&self) -> u64 {
        let mut n = 0;
        for &s in self.msgs.keys() {
            if s != n + 1 {
                break;
            }
            n = s;
        }
        n
    }

    /// The highest sequence held (0 for none).
    pub fn highest(&self) -> u64 {
        self.msgs.keys().next_back().copied().unwrap_or(0)
    }

    /// The first sequence missing below the highest held, if any (what to ask the planner
    /// for again).
    pub fn first_missing(&self) -> Option<u64> {
        let c = self.contiguous();
        (self.highest() > c).then_some(c + 1)
    }

    /// Takes own observation `msg` (already checked to be this vehicle's, of this search):
    /// a new one is held and its line queued for [`OwnLog::flush`]; one that differs from
    /// the logged observation of its sequence starts a new log (the old one set aside).
    pub fn add(&mut self, msg: &FleetMsg) -> Result<Added, OwnLogError> {
        let mut new_flight = false;
        if let Some(old) = self.msgs.get(&msg.seq) {
            if same_observation(old, msg) {
                return Ok(Added::Repeat);
            }
            self.set_aside()?;
            new_flight = true;
        }
        let json = self.remember(msg.clone());
        self.pending.extend_from_slice(&json);
        self.pending.push(b'\n');
        Ok(Added::New { json, new_flight })
    }

    /// Writes the lines added since the last flush and syncs them to disk.
    pub fn flush(&mut self) -> Result<(), OwnLogError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let path = self.path();
        let io = |action| {
            let path = path.clone();
            move |source| OwnLogError {
                path,
                action,
                source,
            }
        };
        self.file.write_all(&self.pending).map_err(io("append"))?;
        self.file.sync_data().map_err(io("sync it"))?;
        self.pending.clear();
        Ok(())
    }

    /// Holds `msg` in memory and in the history; returns its JSON.
    fn remember(&mut self, msg: FleetMsg) -> Arc<[u8]> {
        let json: Arc<[u8]> = serde_json::to_vec(&msg).unwrap_or_default().into();
        if let Ok(mut h) = self.history.lock() {
            h.lines.insert(msg.seq, json.clone());
        }
        self.msgs.insert(msg.seq, msg);
        json
    }

    /// Renames the file to `own.prev.jsonl` (replacing an older one), forgets what it held
    /// and starts an empty log; returns where the old one went.
    fn set_aside(&mut self) -> Result<PathBuf, OwnLogError> {
        let (path, prev) = (self.path(), self.dir.join(OWN_LOG_PREV));
        std::fs::rename(&path, &prev).map_err(|source| OwnLogError {
            path: path.clone(),
            action: "set it aside",
            source,
        })?;
        tracing::warn!(
            "fleet log {} is of another search or an earlier flight ({} or search {} expected): set aside as {}",
            path.display(),
            self.vehicle,
            self.search,
            prev.display()
        );
        self.file = open_append(&path)?;
        self.msgs.clear();
        self.pending.clear();
        if let Ok(mut h) = self.history.lock() {
            h.lines.clear();
        }
        Ok(prev)
    }
}

fn open_append(path: &Path) -> Result<File, OwnLogError> {
    OpenOptions::new()
        .read(true)
        .append(true)
        .create(true)
        .open(path)
        .map_err(|source| OwnLogError {
            path: path.to_owned(),
            action: "open it",
            source,
        })
}

/// The observations of whole lines `text`, and whether any line is another vehicle's or
/// search's (the whole log is then foreign). Lines that are not observations are noted.
fn parse_lines(
    text: &[u8],
    vehicle: &str,
    search: &str,
    loaded: &mut OwnLoaded,
) -> (Vec<FleetMsg>, bool) {
    let mut msgs = Vec::new();
    for (i, line) in text.split(|&b| b == b'\n').enumerate() {
        if line.is_empty() {
            continue;
        }
        let msg = match serde_json::from_slice::<FleetMsg>(line) {
            Ok(m) if m.kind != FleetMsgKind::Claim && m.record().is_ok() => m,
            _ => {
                loaded.skipped_lines.push(i + 1);
                continue;
            }
        };
        if msg.vehicle != vehicle || msg.search != search {
            return (Vec::new(), true);
        }
        msgs.push(msg);
    }
    (msgs, false)
}

/// Whether `a` and `b` are the same observation: kind, sequence and cell equal, the ratio
/// equal to within a rounding of its decimal form (the planner re-sends from its journal's
/// JSON). The time is not compared: a resent record carries the planner's clock when it was
/// sent again, not when the look was made.
pub fn same_observation(a: &FleetMsg, b: &FleetMsg) -> bool {
    let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0);
    let ratios = match (a.ratio, b.ratio) {
        (Some(x), Some(y)) => close(x, y),
        (x, y) => x.is_none() && y.is_none(),
    };
    a.kind == b.kind && a.seq == b.seq && a.cell == b.cell && ratios
}

/// How long a `Resend` of the same first missing sequence waits before it is asked again
/// (the planner answers at most 8 observations a request).
pub const RESEND_AGAIN: Duration = Duration::from_secs(1);
/// How many times a started telemetry asks the planner for what follows its log, until the
/// planner's first record comes (the planner may not be listening yet).
pub const STARTUP_ASKS: u32 = 5;

/// When to ask the planner to send own observations again, and from which sequence.
#[derive(Debug)]
pub struct ResendAsk {
    last: Option<(u64, Instant)>,
    startup_left: u32,
}

impl Default for ResendAsk {
    fn default() -> Self {
        ResendAsk {
            last: None,
            startup_left: STARTUP_ASKS,
        }
    }
}

impl ResendAsk {
    /// A record of the planner came: the start-up asks are no longer needed.
    pub fn heard(&mut self) {
        self.startup_left = 0;
    }

    /// The sequence to ask from now, if one is due: the log's first missing one (again
    /// after [`RESEND_AGAIN`] if it stays missing), or at start what follows the log.
    pub fn due(&mut self, log: &OwnLog, now: Instant) -> Option<u64> {
        let recent = |from| {
            self.last
                .is_some_and(|(f, at)| f == from && now.duration_since(at) < RESEND_AGAIN)
        };
        let from = match log.first_missing() {
            Some(from) if !recent(from) => from,
            Some(_) => return None,
            None if self.startup_left > 0 => {
                let from = log.contiguous() + 1;
                if self
                    .last
                    .is_some_and(|(_, at)| now.duration_since(at) < RESEND_AGAIN)
                {
                    return None;
                }
                self.startup_left -= 1;
                from
            }
            None => return None,
        };
        self.last = Some((from, now));
        Some(from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::{FleetKind, FleetRecord};

    const SEARCH: u64 = 0x00ab_cdef_0123_4567;

    fn look(vehicle: &str, seq: u64, cell: u32) -> FleetMsg {
        let mut r = FleetRecord::new(FleetKind::Look, vehicle, SEARCH);
        (r.sequence, r.cell, r.ratio, r.time_s) = (seq, cell, 0.3, seq as f64 * 4.0 + 0.1);
        FleetMsg::try_from(&r).expect("a look")
    }

    fn dir(tag: &str) -> testkit::TempDir {
        testkit::TempDir::new(&format!("own-log-{tag}"))
    }

    #[test]
    fn observations_survive_a_reopen_and_a_torn_last_line_is_cut_off() {
        let d = dir("reopen");
        let (mut log, loaded) = OwnLog::open(d.path(), "uav1", SEARCH).expect("open");
        assert_eq!(loaded, OwnLoaded::default());
        for seq in [1, 2, 3, 5] {
            assert!(matches!(
                log.add(&look("uav1", seq, seq as u32)),
                Ok(Added::New {
                    new_flight: false,
                    ..
                })
            ));
        }
        assert_eq!(log.add(&look("uav1", 2, 2)).expect("repeat"), Added::Repeat);
        log.flush().expect("flush");
        assert_eq!(
            (log.contiguous(), log.highest(), log.first_missing()),
            (3, 5, Some(4))
        );
        drop(log);
        let path = d.path().join(OWN_LOG);
        let mut f = OpenOptions::new().append(true).open(&path).expect("append");
        f.write_all(b"{\"vehicle\":\"uav1\",\"sea")
            .expect("torn line");
        std::fs::write(d.path().join("x"), b"").expect("other file");
        drop(f);
        let (log, loaded) = OwnLog::open(d.path(), "uav1", SEARCH).expect("reopen");
        assert_eq!((loaded.observations, loaded.torn_bytes), (4, 22));
        assert_eq!((log.contiguous(), log.highest()), (3, 5));
        let page = log.history().lock().expect("lock").after(1, 2);
        let seqs: Vec<u64> = page
            .iter()
            .map(|b| serde_json::from_slice::<FleetMsg>(b).expect("json").seq)
            .collect();
        assert_eq!(seqs, vec![2, 3]);
        let text = std::fs::read_to_string(&path).expect("read");
        assert!(text.ends_with('\n') && text.lines().count() == 4, "{text}");
    }

    #[test]
    fn a_log_of_another_search_or_an_earlier_flight_is_set_aside() {
        let d = dir("aside");
        let (mut log, _) = OwnLog::open(d.path(), "uav1", SEARCH).expect("open");
        log.add(&look("uav1", 1, 7)).expect("add");
        log.flush().expect("flush");
        drop(log);
        let (log, loaded) = OwnLog::open(d.path(), "uav1", SEARCH + 1).expect("other search");
        assert_eq!(loaded.set_aside, Some(d.path().join(OWN_LOG_PREV)));
        assert!(log.is_empty());
        drop(log);
        let (mut log, _) = OwnLog::open(d.path(), "uav1", SEARCH).expect("open");
        log.add(&look("uav1", 1, 7)).expect("add");
        log.add(&look("uav1", 2, 8)).expect("add");
        // The same sequence with another cell: the planner flies a new mission.
        let added = log.add(&look("uav1", 1, 9)).expect("add");
        assert!(
            matches!(
                added,
                Added::New {
                    new_flight: true,
                    ..
                }
            ),
            "{added:?}"
        );
        assert_eq!((log.len(), log.contiguous()), (1, 1));
        let mut garbled = look("uav1", 3, 1);
        garbled.seq = 0;
        std::fs::write(
            d.path().join(OWN_LOG),
            format!(
                "not json\n{}\n",
                serde_json::to_string(&garbled).expect("json")
            ),
        )
        .expect("write");
        let (_, loaded) = OwnLog::open(d.path(), "uav1", SEARCH).expect("open");
        assert_eq!(loaded.skipped_lines, vec![1, 2]);
    }

    #[test]
    fn the_planner_is_asked_from_the_first_missing_sequence_and_at_start() {
        let d = dir("resend");
        let (mut log, _) = OwnLog::open(d.path(), "uav1", SEARCH).expect("open");
        let mut ask = ResendAsk::default();
        let t0 = Instant::now();
        assert_eq!(ask.due(&log, t0), Some(1), "at start: what follows the log");
        assert_eq!(ask.due(&log, t0), None, "not again at once");
        ask.heard();
        assert_eq!(ask.due(&log, t0 + RESEND_AGAIN * 2), None);
        for seq in [1, 2, 5] {
            log.add(&look("uav1", seq, 0)).expect("add");
        }
        let t1 = t0 + RESEND_AGAIN * 3;
        assert_eq!(ask.due(&log, t1), Some(3));
        assert_eq!(ask.due(&log, t1), None);
        assert_eq!(
            ask.due(&log, t1 + RESEND_AGAIN),
            Some(3),
            "again while missing"
        );
        log.add(&look("uav1", 3, 0)).expect("add");
        assert_eq!(
            ask.due(&log, t1 + RESEND_AGAIN),
            Some(4),
            "progress: ask on at once"
        );
        log.add(&look("uav1", 4, 0)).expect("add");
        assert_eq!(ask.due(&log, t1 + RESEND_AGAIN * 5), None, "no gap");
    }
}
