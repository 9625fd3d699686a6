//! The planner's append-only journal of applied observations and verdicts, one JSON line per
//! [`LookRecord`], synced to disk before the record takes effect, so that a restarted planner
//! rebuilds its state by replaying it ([`crate::online::OnlineMission::replay`]).
//!
//! In a fleet the journal also holds the other vehicles' observations and claims, as they were
//! applied: `{"fleet":{"vehicle":"uav2","seq":3,"cell":7,"evidence":{"look":{"ratio":0.25}}}}`
//! (or `"evidence":{"verdict":"rejected"}` / `"confirmed"`) and
//! `{"claim":{"vehicle":"uav2","cells":[7,8,9]}}`. A claim takes effect at the mission clock
//! of its place in the journal, so a replay rebuilds the same decisions. The own observations
//! are not written: they follow from the own looks and verdicts. A journal written before
//! fleets has none of these lines and reads as before.
//!
//! The first line names the journal format and a fingerprint of the mission it belongs to, so
//! a journal of another mission is refused instead of replayed. A last line without its
//! newline is a write cut short by a crash: it was never acknowledged (nothing acted on it), so
//! it is dropped, the file is cut back to the last whole line, and the caller is told. A
//! malformed whole line is an error that names the line.

use crate::online::LookRecord;
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Version of the journal's line format.
pub const JOURNAL_FORMAT: u32 = 1;

/// The journal's first line.
#[derive(Debug, Serialize, Deserialize, PartialEq)]
struct JournalHeader {
    journal: u32,
    mission: String,
}

/// Why the journal cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// Reading, writing or syncing failed.
    #[error("journal {path}: cannot {action}: {source}")]
    Io {
        /// The journal file.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A whole line is not a record.
    #[error("journal {path}, line {line}: {reason}")]
    Malformed {
        /// The journal file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// The journal belongs to another mission.
    #[error(
        "journal {path} belongs to mission {found:?}, not {expected:?}: move it away or give the mission another output folder"
    )]
    OtherMission {
        /// The journal file.
        path: PathBuf,
        /// This mission's fingerprint.
        expected: String,
        /// The journal's.
        found: String,
    },
}

/// An open journal, positioned for appending.
pub struct Journal {
    file: File,
    path: PathBuf,
}

/// What was found in an existing journal.
pub struct Recovered {
    /// The records, in order.
    pub records: Vec<LookRecord>,
    /// Bytes of a cut-short last line that were dropped (0 when the file ended cleanly).
    pub dropped_tail_bytes: usize,
}

/// Checks, without changing it, that the journal at `path` (when there is one) belongs to
/// mission `fingerprint` and parses; returns its records' count. Launch calls it before
/// anything starts, so a foreign or corrupt journal is refused at once.
pub fn check(path: &Path, fingerprint: &str) -> Result<usize, JournalError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(source) => {
            return Err(JournalError::Io {
                path: path.to_owned(),
                action: "read it",
                source,
            });
        }
    };
    let whole = text.rfind('\n').map_or(0, |i| i + 1);
    Ok(parse(&text[..whole], path, fingerprint)?.map_or(0, |r| r.len()))
}

/// The records of the whole lines `text` of the journal at `path`, after checking its header
/// against `fingerprint`; `None` when it has no line yet.
fn parse(
    text: &str,
    path: &Path,
    fingerprint: &str,
) -> Result<Option<Vec<LookRecord>>, JournalError> {
    let mut lines = text.lines().enumerate();
    let Some((_, line)) = lines.next() else {
        return Ok(None);
    };
    let found: JournalHeader = serde_json::from_str(line).map_err(|e| JournalError::Malformed {
        path: path.to_owned(),
        line: 1,
        reason: format!("not a journal header ({e})"),
    })?;
    if found.journal != JOURNAL_FORMAT {
        return Err(JournalError::Malformed {
            path: path.to_owned(),
            line: 1,
            reason: format!(
                "journal format {} (this planner writes {JOURNAL_FORMAT})",
                found.journal
            ),
        });
    }
    if found.mission != fingerprint {
        return Err(JournalError::OtherMission {
            path: path.to_owned(),
            expected: fingerprint.to_owned(),
            found: found.mission,
        });
    }
    lines
        .map(|(i, line)| {
            serde_json::from_str(line).map_err(|e| JournalError::Malformed {
                path: path.to_owned(),
                line: i + 1,
                reason: e.to_string(),
            })
        })
        .collect::<Result<Vec<LookRecord>, _>>()
        .map(Some)
}

impl Journal {
    /// Opens (or creates) the journal at `path` for mission `fingerprint` and returns its
    /// records for replay.
    pub fn open(path: &Path, fingerprint: &str) -> Result<(Journal, Recovered), JournalError> {
        let io = |action: &'static str| {
            move |source| JournalError::Io {
                path: path.to_owned(),
                action,
                source,
            }
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io("create its folder"))?;
        }
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(path)
            .map_err(io("open it"))?;
        let mut text = String::new();
        file.read_to_string(&mut text).map_err(io("read it"))?;
        let whole = text.rfind('\n').map_or(0, |i| i + 1);
        let dropped_tail_bytes = text.len() - whole;
        if dropped_tail_bytes > 0 {
            file.set_len(whole as u64)
                .map_err(io("cut off its torn last line"))?;
        }
        let mut journal = Journal {
            file,
            path: path.to_owned(),
        };
        let records = match parse(&text[..whole], path, fingerprint)? {
            Some(records) => records,
            None => {
                let header = JournalHeader {
                    journal: JOURNAL_FORMAT,
                    mission: fingerprint.to_owned(),
                };
                let line = serde_json::to_string(&header).map_err(|e| JournalError::Malformed {
                    path: path.to_owned(),
                    line: 1,
                    reason: e.to_string(),
                })?;
                journal.append_line(&line)?;
                Vec::new()
            }
        };
        Ok((
            journal,
            Recovered {
                records,
                dropped_tail_bytes,
            },
        ))
    }

    /// Appends `record` and syncs it to disk; only then may the caller act on it.
    pub fn append(&mut self, record: &LookRecord) -> Result<(), JournalError> {
        let line = serde_json::to_string(record).map_err(|e| JournalError::Malformed {
            path: self.path.clone(),
            line: 0,
            reason: e.to_string(),
        })?;
        self.append_line(&line)
    }

    fn append_line(&mut self, line: &str) -> Result<(), JournalError> {
        let io = |action: &'static str| {
            let path = self.path.clone();
            move |source| JournalError::Io {
                path,
                action,
                source,
            }
        };
        let mut bytes = Vec::with_capacity(line.len() + 1);
        bytes.extend_from_slice(line.as_bytes());
        bytes.push(b'\n');
        self.file.write_all(&bytes).map_err(io("append to it"))?;
        self.file.sync_data().map_err(io("sync it"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::online::Verdict;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("journal-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir.join("journal.jsonl")
    }

    fn look(sequence: u64) -> LookRecord {
        LookRecord::Look {
            sequence,
            cell: sequence as usize * 3,
            detected: sequence == 2,
            score: Some(0.25 * sequence as f64),
            person: None,
        }
    }

    #[test]
    fn records_survive_a_reopen() {
        let path = temp("reopen");
        let (mut j, rec) = Journal::open(&path, "m1").expect("new");
        assert!(rec.records.is_empty());
        j.append(&look(1)).expect("append");
        j.append(&look(2)).expect("append");
        let verdict = LookRecord::Verdict {
            sequence: 2,
            verdict: Verdict::Rejected,
            command: Some(7),
        };
        j.append(&verdict).expect("append");
        drop(j);
        let (_, rec) = Journal::open(&path, "m1").expect("reopen");
        assert_eq!(rec.records, vec![look(1), look(2), verdict]);
        assert_eq!(rec.dropped_tail_bytes, 0);
    }

    #[test]
    fn a_torn_last_line_is_dropped_and_cut_off() {
        let path = temp("torn");
        let (mut j, _) = Journal::open(&path, "m1").expect("new");
        j.append(&look(1)).expect("append");
        drop(j);
        let mut f = OpenOptions::new().append(true).open(&path).expect("open");
        f.write_all(b"{\"look\":{\"seq").expect("torn write");
        drop(f);
        let (mut j, rec) = Journal::open(&path, "m1").expect("recovers");
        assert_eq!(rec.records, vec![look(1)]);
        assert_eq!(rec.dropped_tail_bytes, 13);
        j.append(&look(2)).expect("append after recovery");
        drop(j);
        let (_, rec) = Journal::open(&path, "m1").expect("reopen");
        assert_eq!(rec.records, vec![look(1), look(2)]);
    }

    #[test]
    fn a_look_line_written_before_scores_were_kept_still_reads() {
        let old: LookRecord =
            serde_json::from_str(r#"{"look":{"sequence":4,"cell":7,"detected":true}}"#)
                .expect("an old line");
        assert_eq!(
            old,
            LookRecord::Look {
                sequence: 4,
                cell: 7,
                detected: true,
                score: None,
                person: None,
            }
        );
        let line = serde_json::to_string(&look(3)).expect("line");
        assert!(line.contains("\"score\":0.75"), "{line}");
        assert!(!line.contains("person"), "{line}");
    }

    #[test]
    fn fleet_records_keep_their_line_format_and_survive_a_reopen() {
        use crate::fleet::{Evidence, FleetClaim, Observation};
        let obs = |seq, evidence| {
            LookRecord::Fleet(Observation {
                vehicle: "uav2".into(),
                seq,
                cell: 7,
                evidence,
            })
        };
        let seen = obs(3, Evidence::Look { ratio: 0.25 });
        let rejected = obs(4, Evidence::Verdict(Verdict::Rejected));
        let claim = LookRecord::Claim(FleetClaim {
            vehicle: "uav2".into(),
            cells: vec![7, 8, 9],
        });
        for (record, line) in [
            (
                &seen,
                r#"{"fleet":{"vehicle":"uav2","seq":3,"cell":7,"evidence":{"look":{"ratio":0.25}}}}"#,
            ),
            (
                &rejected,
                r#"{"fleet":{"vehicle":"uav2","seq":4,"cell":7,"evidence":{"verdict":"rejected"}}}"#,
            ),
            (&claim, r#"{"claim":{"vehicle":"uav2","cells":[7,8,9]}}"#),
        ] {
            assert_eq!(serde_json::to_string(record).expect("line"), line);
        }
        let path = temp("fleet");
        let (mut j, _) = Journal::open(&path, "m1").expect("new");
        let written = [look(1), seen, claim, rejected];
        for r in &written {
            j.append(r).expect("append");
        }
        drop(j);
        let (_, rec) = Journal::open(&path, "m1").expect("reopen");
        assert_eq!(rec.records, written);
    }

    #[test]
    fn a_malformed_line_is_named_and_another_mission_refused() {
        let path = temp("bad");
        let (mut j, _) = Journal::open(&path, "m1").expect("new");
        j.append(&look(1)).expect("append");
        j.append_line("not json").expect("raw");
        j.append(&look(2)).expect("append");
        drop(j);
        let e = Journal::open(&path, "m1").err().expect("malformed");
        assert!(e.to_string().contains("line 3"), "{e}");
        let path = temp("other");
        drop(Journal::open(&path, "m1").expect("new"));
        let e = Journal::open(&path, "m2").err().expect("other mission");
        assert!(matches!(e, JournalError::OtherMission { .. }), "{e}");
    }
}
