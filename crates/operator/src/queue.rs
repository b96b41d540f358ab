//! The outgoing event queue: durable events wait here, on disk, until a
//! ground station acknowledges them.
//!
//! One append-only JSON-lines file, fsync'd after every record: `event`
//! records (each with the next `seq`), `ack` records (the highest
//! acknowledged `seq`), `refused` records, and a `meta` line first (twice)
//! after a compaction (which rewrites the file with only the unacknowledged events,
//! through a temporary file and a rename). Reopening replays the file, so a
//! daemon restart keeps every unacknowledged event and never reuses a
//! `seq`. A crash can leave the last record unfinished; its append never
//! returned, so it is cut off, and an append that fails (a full disk) is
//! cut back to the previous length at once.
//!
//! A record that does not read back (a flipped bit on an SD card) must not
//! keep the daemon from starting: the file is moved aside
//! (`events.corrupt-TIME.jsonl`, kept for forensics), a new one begins, and
//! [`QueueRecovery`] says what happened so the server can raise a critical
//! alert. Numbering stays monotonic: the new file starts above the highest
//! `seq` any readable record names, plus one for every unreadable line
//! (each held at most one event), so a ground station that already saw the
//! lost records is told they were skipped instead of getting their numbers
//! again. The readable unacknowledged events are queued again under new
//! numbers, so nothing readable is lost; the ground may see some twice.
//!
//! The queue is bounded by a count of events. It never evicts: at the bound
//! a new event is refused (the caller gets [`PublishError::Full`]) and the
//! refusal is recorded, and as soon as an acknowledgement makes room an
//! `overflow` event saying how many events of which kinds were refused, and
//! when, is queued in their place. Telemetry overlays never enter the queue
//! (they are coalesced to the newest by the server), so only events the
//! operator must see count towards the bound.

use std::collections::{BTreeMap, VecDeque};
use std::fs::{self, File, OpenOptions};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::disk::{Disk, quarantine};
use crate::events::OutboundEvent;

/// The queue's limits.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct QueueConfig {
    /// Unacknowledged events held at most.
    pub capacity: usize,
    /// Rewrite the file once this many records are dead (acknowledged
    /// events and ack records) and they outnumber the live ones.
    pub compact_after: usize,
}

impl Default for QueueConfig {
    fn default() -> Self {
        QueueConfig {
            capacity: 10_000,
            compact_after: 1_000,
        }
    }
}

/// One event with its place in the sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredEvent {
    pub seq: u64,
    pub time_ms: u64,
    pub event: OutboundEvent,
}

/// Events refused at the bound and not yet reported.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Refused {
    pub count: u64,
    pub first_ms: u64,
    pub last_ms: u64,
    pub kinds: BTreeMap<String, u64>,
}

#[derive(Clone, Serialize, Deserialize)]
#[serde(tag = "t", rename_all = "snake_case")]
enum Record {
    Meta {
        next_seq: u64,
        acked: u64,
        refused: Option<Refused>,
    },
    Event(StoredEvent),
    Ack {
        seq: u64,
    },
    Refused {
        time_ms: u64,
        kind: String,
    },
}

/// The queue file could not be used.
#[derive(Debug, Error)]
pub enum QueueError {
    #[error("event queue {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("event queue {path}, line {line}: {reason}")]
    Corrupt {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("ack of seq {seq}, but the last event published is {last}")]
    AckBeyond { seq: u64, last: u64 },
}

/// Why an event was not queued.
#[derive(Debug, Error)]
pub enum PublishError {
    #[error(
        "the event queue holds {capacity} unacknowledged events; this {kind} event was refused ({refused} refused so far, reported to the operator when there is room)"
    )]
    Full {
        capacity: usize,
        kind: &'static str,
        refused: u64,
    },
    #[error(transparent)]
    Queue(#[from] QueueError),
    #[error("the operator server has stopped")]
    Stopped,
}

/// A queue file that did not read back, and what was made of it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct QueueRecovery {
    /// Where the unreadable file was kept.
    pub moved_to: PathBuf,
    /// The first bad line (1-based) and why.
    pub line: usize,
    pub reason: String,
    /// Lines that could not be used.
    pub bad_lines: usize,
    /// The first `seq` of the new file.
    pub resumed_at: u64,
    /// Readable unacknowledged events queued again under new numbers.
    pub requeued: usize,
}

/// The queue; see the module documentation.
#[derive(Debug)]
pub struct EventQueue {
    path: PathBuf,
    file: File,
    disk: Disk,
    /// Bytes of complete records in the file.
    len: u64,
    /// A failed append could not be cut back; do it before the next one.
    torn: bool,
    config: QueueConfig,
    events: VecDeque<StoredEvent>,
    next_seq: u64,
    acked: u64,
    refused: Option<Refused>,
    dead: usize,
}

/// One complete line of the file, read.
enum Line {
    Good(Record),
    Bad(String),
}

/// Splits `bytes` into complete lines and the length they cover; what
/// follows the last newline is a torn tail.
fn read_lines(bytes: &[u8]) -> (Vec<Line>, usize) {
    let mut lines = Vec::new();
    let mut start = 0;
    while let Some(len) = bytes[start..].iter().position(|&b| b == b'\n') {
        lines.push(
            match serde_json::from_slice::<Record>(&bytes[start..start + len]) {
                Ok(r) => Line::Good(r),
                Err(e) => Line::Bad(e.to_string()),
            },
        );
        start += len + 1;
    }
    (lines, start)
}

const FILE_NAME: &str = "events.jsonl";

/// The highest sequence number a file may claim: the largest integer every
/// JSON reader (a JavaScript ground station's included) keeps exactly. A
/// record above it is corrupt, and numbering resumed above it would overflow.
const MAX_SEQ: u64 = (1 << 53) - 1;

impl EventQueue {
    /// Opens the queue in `dir` (created if missing), replaying its file;
    /// an unreadable file is moved aside and only logged. See
    /// [`EventQueue::open_with`].
    pub fn open(dir: &Path, config: QueueConfig) -> Result<EventQueue, QueueError> {
        let (q, recovery) = Self::open_with(dir, config, Disk::default())?;
        if let Some(r) = recovery {
            tracing::error!("event queue {} quarantined: {r:?}", q.path.display());
        }
        Ok(q)
    }

    /// Opens the queue writing through `disk`. A torn last record is cut
    /// off; a file with a record that does not read back is quarantined
    /// (see the module documentation) and the recovery returned.
    pub fn open_with(
        dir: &Path,
        config: QueueConfig,
        disk: Disk,
    ) -> Result<(EventQueue, Option<QueueRecovery>), QueueError> {
        let path = dir.join(FILE_NAME);
        let io = |source| QueueError::Io {
            path: path.clone(),
            source,
        };
        fs::create_dir_all(dir).map_err(io)?;
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(io(e)),
        };
        let (lines, good_len) = read_lines(&bytes);
        let mut q = EventQueue {
            file: OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(io)?,
            path: path.clone(),
            disk,
            len: good_len as u64,
            torn: false,
            config,
            events: VecDeque::new(),
            next_seq: 1,
            acked: 0,
            refused: None,
            dead: 0,
        };
        let mut failed = None;
        for (i, line) in lines.iter().enumerate() {
            let result = match line {
                Line::Good(record) => q.replay(record.clone()),
                Line::Bad(reason) => Err(reason.clone()),
            };
            if let Err(reason) = result {
                failed = Some((i + 1, reason));
                break;
            }
        }
        if let Some((line, reason)) = failed {
            let recovery = q.salvage(&lines, line, reason)?;
            return Ok((q, Some(recovery)));
        }
        if good_len < bytes.len() {
            // An append that never returned: cut it off.
            q.file.set_len(good_len as u64).map_err(io)?;
            q.file.sync_all().map_err(io)?;
        }
        if bytes.is_empty() {
            File::open(dir).and_then(|d| d.sync_all()).map_err(io)?;
        }
        Ok((q, None))
    }

    /// Moves the file aside and starts a new one above every number the
    /// old one could have used, with its readable unacknowledged events.
    fn salvage(
        &mut self,
        lines: &[Line],
        line: usize,
        reason: String,
    ) -> Result<QueueRecovery, QueueError> {
        let io = |source| QueueError::Io {
            path: self.path.clone(),
            source,
        };
        let mut highest = 0;
        let mut acked = 0;
        let mut bad_lines = 0;
        let mut refused = None;
        let mut held: Vec<StoredEvent> = Vec::new();
        let mut previous_seq = None;
        let mut after_bad = false;
        for l in lines {
            let bad = matches!(l, Line::Bad(_));
            match l {
                Line::Bad(_) => bad_lines += 1,
                Line::Good(Record::Meta {
                    next_seq, acked, ..
                }) if *next_seq > MAX_SEQ + 1 || *acked > MAX_SEQ => bad_lines += 1,
                Line::Good(Record::Event(StoredEvent { seq, .. }) | Record::Ack { seq })
                    if *seq > MAX_SEQ =>
                {
                    bad_lines += 1
                }
                Line::Good(Record::Meta {
                    next_seq,
                    acked: a,
                    refused: r,
                }) => {
                    highest = highest.max(next_seq.saturating_sub(1)).max(*a);
                    acked = acked.max(*a);
                    refused = r.clone();
                    previous_seq = next_seq.checked_sub(1);
                }
                Line::Good(Record::Event(e)) => {
                    // A seq out of turn may be a flipped digit: count the
                    // line as one that may have held the next number.
                    if !after_bad && previous_seq.is_some_and(|p| e.seq != p + 1) {
                        bad_lines += 1;
                    }
                    previous_seq = Some(e.seq);
                    highest = highest.max(e.seq);
                    if matches!(e.event, OutboundEvent::Overflow { .. }) {
                        refused = None;
                    }
                    held.push(e.clone());
                }
                Line::Good(Record::Ack { seq }) => {
                    highest = highest.max(*seq);
                    acked = acked.max(*seq);
                }
                Line::Good(Record::Refused { time_ms, kind }) => {
                    let r = refused.get_or_insert_with(|| Refused {
                        first_ms: *time_ms,
                        ..Refused::default()
                    });
                    r.count += 1;
                    r.last_ms = *time_ms;
                    *r.kinds.entry(kind.clone()).or_default() += 1;
                }
            }
            after_bad = bad;
        }
        let moved_to = quarantine(&self.path, "corrupt").map_err(io)?;
        let resumed_at = highest + bad_lines as u64 + 1;
        self.events.clear();
        self.next_seq = resumed_at;
        self.acked = resumed_at - 1;
        self.refused = refused;
        self.dead = 0;
        // The new file: a meta line fixing the numbering, written whole.
        let meta = Record::Meta {
            next_seq: resumed_at,
            acked: resumed_at - 1,
            refused: self.refused.clone(),
        };
        let mut line_bytes = serde_json::to_vec(&meta).expect("queue records serialise");
        line_bytes.push(b'\n');
        crate::disk::write_atomically(&self.path, &line_bytes, &self.disk).map_err(io)?;
        self.file = OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(io)?;
        self.len = line_bytes.len() as u64;
        self.torn = false;
        let mut requeued = 0;
        for e in held.into_iter().filter(|e| e.seq > acked) {
            if self.events.len() >= self.config.capacity {
                break;
            }
            self.push_event(e.time_ms, e.event)?;
            requeued += 1;
        }
        Ok(QueueRecovery {
            moved_to,
            line,
            reason,
            bad_lines,
            resumed_at,
            requeued,
        })
    }

    fn replay(&mut self, record: Record) -> Result<(), String> {
        match record {
            Record::Meta {
                next_seq,
                acked,
                refused,
            } => {
                if next_seq == 0 || next_seq > MAX_SEQ + 1 || acked >= next_seq {
                    return Err(format!(
                        "meta record: next seq {next_seq}, acknowledged {acked}"
                    ));
                }
                self.next_seq = next_seq;
                self.acked = acked;
                self.refused = refused;
            }
            Record::Event(e) => {
                if e.seq != self.next_seq {
                    return Err(format!(
                        "event seq {} where {} was due",
                        e.seq, self.next_seq
                    ));
                }
                if matches!(e.event, OutboundEvent::Overflow { .. }) {
                    self.refused = None;
                }
                self.next_seq = e.seq + 1;
                if e.seq > self.acked {
                    self.events.push_back(e);
                } else {
                    self.dead += 1;
                }
            }
            Record::Ack { seq } => {
                if seq >= self.next_seq {
                    return Err(format!(
                        "ack of seq {seq}, beyond the last event {}",
                        self.next_seq - 1
                    ));
                }
                self.acked = self.acked.max(seq);
                self.drop_acked();
                self.dead += 1;
            }
            Record::Refused { time_ms, kind } => {
                self.tally(time_ms, kind);
                self.dead += 1;
            }
        }
        Ok(())
    }

    fn tally(&mut self, time_ms: u64, kind: String) {
        let r = self.refused.get_or_insert_with(|| Refused {
            first_ms: time_ms,
            ..Refused::default()
        });
        r.count += 1;
        r.last_ms = time_ms;
        *r.kinds.entry(kind).or_default() += 1;
    }

    fn drop_acked(&mut self) {
        while self.events.front().is_some_and(|e| e.seq <= self.acked) {
            self.events.pop_front();
            self.dead += 1;
        }
    }

    /// Appends one record and fsyncs it; a failed append is cut back to
    /// the previous length so no torn record stays in the middle.
    fn append(&mut self, record: &Record) -> Result<(), QueueError> {
        let io = |source| QueueError::Io {
            path: self.path.clone(),
            source,
        };
        if self.torn {
            self.file
                .set_len(self.len)
                .and_then(|()| self.file.sync_data())
                .map_err(io)?;
            self.torn = false;
        }
        let mut line = serde_json::to_vec(record).expect("queue records serialise");
        line.push(b'\n');
        let written = self
            .disk
            .write(&mut self.file, &line)
            .and_then(|()| self.file.sync_data());
        if let Err(source) = written {
            if self
                .file
                .set_len(self.len)
                .and_then(|()| self.file.sync_data())
                .is_err()
            {
                self.torn = true;
            }
            return Err(io(source));
        }
        self.len += line.len() as u64;
        Ok(())
    }

    fn push_event(&mut self, time_ms: u64, event: OutboundEvent) -> Result<u64, QueueError> {
        let stored = StoredEvent {
            seq: self.next_seq,
            time_ms,
            event,
        };
        let record = Record::Event(stored);
        self.append(&record)?;
        let Record::Event(stored) = record else {
            unreachable!()
        };
        self.next_seq += 1;
        self.events.push_back(stored);
        Ok(self.next_seq - 1)
    }

    /// Queues the overflow report if refusals are pending and there is room.
    fn report_overflow(&mut self, time_ms: u64) -> Result<(), QueueError> {
        if self.events.len() >= self.config.capacity {
            return Ok(());
        }
        if let Some(r) = self.refused.clone() {
            self.push_event(
                time_ms,
                OutboundEvent::Overflow {
                    refused: r.count,
                    first_refused_ms: r.first_ms,
                    last_refused_ms: r.last_ms,
                    kinds: r.kinds,
                },
            )?;
            self.refused = None;
        }
        Ok(())
    }

    /// Queues an event durably (fsync'd when this returns) and returns its
    /// `seq`, or refuses it at the bound.
    pub fn publish(&mut self, time_ms: u64, event: OutboundEvent) -> Result<u64, PublishError> {
        self.report_overflow(time_ms)?;
        if self.events.len() >= self.config.capacity {
            let kind = event.kind();
            self.append(&Record::Refused {
                time_ms,
                kind: kind.to_string(),
            })?;
            self.tally(time_ms, kind.to_string());
            self.dead += 1;
            return Err(PublishError::Full {
                capacity: self.config.capacity,
                kind,
                refused: self.refused.as_ref().map_or(0, |r| r.count),
            });
        }
        Ok(self.push_event(time_ms, event)?)
    }

    /// Forgets every event up to `seq`; an old ack changes nothing.
    pub fn ack(&mut self, seq: u64, time_ms: u64) -> Result<(), QueueError> {
        if seq <= self.acked {
            return Ok(());
        }
        if seq >= self.next_seq {
            return Err(QueueError::AckBeyond {
                seq,
                last: self.last_seq(),
            });
        }
        self.append(&Record::Ack { seq })?;
        self.acked = seq;
        self.dead += 1;
        self.drop_acked();
        self.report_overflow(time_ms)?;
        if self.dead >= self.config.compact_after && self.dead > self.events.len() {
            self.compact()?;
        }
        Ok(())
    }

    /// Rewrites the file with only what is still needed.
    pub fn compact(&mut self) -> Result<(), QueueError> {
        let io = |source| QueueError::Io {
            path: self.path.clone(),
            source,
        };
        let tmp = self.path.with_extension("jsonl.tmp");
        let new_len = {
            let mut out = Vec::new();
            let mut put = |r: &Record| {
                out.extend(serde_json::to_vec(r).expect("queue records serialise"));
                out.push(b'\n');
            };
            let meta = Record::Meta {
                // The seq the next event record (held or new) carries.
                next_seq: self.events.front().map_or(self.next_seq, |e| e.seq),
                acked: self.acked,
                refused: self.refused.clone(),
            };
            // Twice: with nothing held it is the only record of the
            // numbering, and one flipped bit must not lose it.
            put(&meta);
            put(&meta);
            for e in &self.events {
                put(&Record::Event(e.clone()));
            }
            let written = File::create(&tmp).and_then(|mut f| {
                self.disk.write(&mut f, &out)?;
                f.sync_all()
            });
            if let Err(e) = written {
                let _ = fs::remove_file(&tmp);
                return Err(io(e));
            }
            out.len() as u64
        };
        fs::rename(&tmp, &self.path).map_err(io)?;
        self.len = new_len;
        if let Some(dir) = self.path.parent() {
            File::open(dir).and_then(|d| d.sync_all()).map_err(io)?;
        }
        self.file = OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(io)?;
        self.torn = false;
        self.dead = 0;
        Ok(())
    }

    /// Held events with `seq > after`, in order.
    pub fn events_after(&self, after: u64) -> impl Iterator<Item = &StoredEvent> {
        let skip = match self.events.front() {
            Some(first) if after >= first.seq => (after + 1 - first.seq) as usize,
            _ => 0,
        };
        self.events.iter().skip(skip)
    }

    /// The `seq` of the oldest held event.
    pub fn first_held(&self) -> Option<u64> {
        self.events.front().map(|e| e.seq)
    }

    /// The highest `seq` published (0: none).
    pub fn last_seq(&self) -> u64 {
        self.next_seq - 1
    }

    /// The highest `seq` acknowledged.
    pub fn acked(&self) -> u64 {
        self.acked
    }

    pub fn len(&self) -> usize {
        self.events.len()
    }

    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }

    /// Refusals not yet reported by an `overflow` event.
    pub fn refused_pending(&self) -> Option<&Refused> {
        self.refused.as_ref()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(n: u64) -> OutboundEvent {
        OutboundEvent::StateChanged {
            from: "A".into(),
            to: format!("S{n}"),
        }
    }

    /// A queue file of `events` events, the first `acked` acknowledged.
    fn written(dir: &Path, events: u64, acked: u64) -> PathBuf {
        let mut q = EventQueue::open(dir, QueueConfig::default()).unwrap();
        for n in 1..=events {
            q.publish(n, state(n)).unwrap();
        }
        if acked > 0 {
            q.ack(acked, 0).unwrap();
        }
        q.path().to_path_buf()
    }

    /// Flips one bit of the first `byte` on line `line` (1-based).
    fn flip(path: &Path, line: usize, byte: u8) {
        let mut bytes = fs::read(path).unwrap();
        let start: usize = bytes
            .split(|&b| b == b'\n')
            .take(line - 1)
            .map(|l| l.len() + 1)
            .sum();
        let at = start + bytes[start..].iter().position(|&b| b == byte).unwrap();
        bytes[at] ^= 0x01;
        fs::write(path, bytes).unwrap();
    }

    fn quarantined(dir: &Path) -> Vec<PathBuf> {
        fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.to_string_lossy().contains(".corrupt-"))
            .collect()
    }

    fn to_names(q: &EventQueue) -> Vec<String> {
        q.events_after(0)
            .map(|e| match &e.event {
                OutboundEvent::StateChanged { to, .. } => to.clone(),
                other => format!("{other:?}"),
            })
            .collect()
    }

    #[test]
    fn a_flipped_byte_in_a_middle_record_is_quarantined_and_numbering_goes_on_above_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = written(dir.path(), 40, 20);
        let before = fs::read(&path).unwrap();
        flip(&path, 28, b':'); // `"t";` as on an SD card: not JSON
        let (mut q, recovery) =
            EventQueue::open_with(dir.path(), QueueConfig::default(), Disk::default()).unwrap();
        let r = recovery.expect("quarantined");
        assert_eq!(r.line, 28);
        assert!(r.reason.contains("expected"), "{}", r.reason);
        assert_eq!(r.bad_lines, 1);
        // 40 was the highest: the lost line may have been any of them.
        assert!(r.resumed_at > 40, "{r:?}");
        assert_eq!(quarantined(dir.path()), vec![r.moved_to.clone()]);
        let kept = fs::read(&r.moved_to).unwrap();
        assert_eq!(kept.len(), before.len(), "the bad file is kept whole");
        // Events 21..=40, less the lost one (line 28 held event 28), again.
        assert_eq!(r.requeued, 19);
        let names = to_names(&q);
        assert_eq!(names.len(), 19);
        assert_eq!(names[0], "S21");
        assert!(!names.contains(&"S28".to_string()));
        assert_eq!(q.first_held(), Some(r.resumed_at));
        assert_eq!(q.acked(), r.resumed_at - 1);
        let next = q.publish(99, state(99)).unwrap();
        assert_eq!(next, r.resumed_at + 19);
        drop(q);
        // The new file reads back whole, with nothing more to recover.
        let (q, again) =
            EventQueue::open_with(dir.path(), QueueConfig::default(), Disk::default()).unwrap();
        assert!(again.is_none());
        assert_eq!(q.last_seq(), next);
        assert_eq!(q.len(), 20);
    }

    #[test]
    fn a_flipped_seq_digit_is_quarantined_too_and_counts_as_a_lost_number() {
        let dir = tempfile::tempdir().unwrap();
        let path = written(dir.path(), 30, 0);
        // Line 30 holds seq 30: "30" -> "20" (0x33 ^ 0x01 = '2').
        let mut bytes = fs::read(&path).unwrap();
        let start = bytes.len()
            - 1
            - bytes[..bytes.len() - 1]
                .iter()
                .rev()
                .position(|&b| b == b'\n')
                .unwrap();
        let at = start
            + bytes[start..]
                .windows(8)
                .position(|w| w == b"\"seq\":30")
                .unwrap()
            + 6;
        bytes[at] ^= 0x01;
        fs::write(&path, bytes).unwrap();
        let (q, recovery) =
            EventQueue::open_with(dir.path(), QueueConfig::default(), Disk::default()).unwrap();
        let r = recovery.expect("quarantined");
        assert_eq!(r.line, 30);
        assert!(r.resumed_at > 30, "{r:?}");
        assert_eq!(q.len(), 30, "every readable event is queued again");
    }

    #[test]
    fn a_compacted_file_keeps_its_numbering_through_a_flipped_meta_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = written(dir.path(), 50, 50);
        let mut q = EventQueue::open(dir.path(), QueueConfig::default()).unwrap();
        q.compact().unwrap();
        drop(q);
        assert_eq!(fs::read_to_string(&path).unwrap().lines().count(), 2);
        flip(&path, 1, b':');
        let (mut q, recovery) =
            EventQueue::open_with(dir.path(), QueueConfig::default(), Disk::default()).unwrap();
        let r = recovery.expect("quarantined");
        assert!(r.resumed_at > 50, "{r:?}");
        assert!(q.publish(1, state(51)).unwrap() > 50);
    }

    #[test]
    fn a_torn_last_record_is_cut_off_not_quarantined() {
        let dir = tempfile::tempdir().unwrap();
        let path = written(dir.path(), 5, 2);
        let good = fs::read(&path).unwrap();
        let mut torn = good.clone();
        torn.extend_from_slice(b"{\"t\":\"event\",\"seq\":6,\"ti");
        fs::write(&path, torn).unwrap();
        let (q, recovery) =
            EventQueue::open_with(dir.path(), QueueConfig::default(), Disk::default()).unwrap();
        assert!(recovery.is_none());
        assert!(quarantined(dir.path()).is_empty());
        assert_eq!(fs::read(&path).unwrap(), good);
        assert_eq!((q.last_seq(), q.acked(), q.len()), (5, 2, 3));
    }

    /// Found by the queue_reader fuzz target: a record claiming seq
    /// u64::MAX overflowed the resumed numbering (a panic at start-up), and
    /// an ack beyond every event was taken, so the next events counted as
    /// acknowledged and were never delivered.
    #[test]
    fn a_huge_seq_or_an_ack_beyond_the_last_event_is_quarantined() {
        let line = |seq: u64| {
            format!(
                "{{\"t\":\"event\",\"seq\":{seq},\"time_ms\":1,\"event\":{{\"kind\":\"state_changed\",\"from\":\"A\",\"to\":\"B\"}}}}\n"
            )
        };
        for text in [
            line(1) + &line(u64::MAX),
            line(u64::MAX) + "not json\n",
            line(1) + "{\"t\":\"ack\",\"seq\":18446744073709551615}\n",
        ] {
            let dir = tempfile::tempdir().unwrap();
            fs::write(dir.path().join(FILE_NAME), &text).unwrap();
            let (mut q, recovery) =
                EventQueue::open_with(dir.path(), QueueConfig::default(), Disk::default()).unwrap();
            let r = recovery.expect("quarantined");
            assert!(
                r.resumed_at <= MAX_SEQ,
                "{text}: resumed at {}",
                r.resumed_at
            );
            assert!(q.acked() < r.resumed_at);
            let seq = q.publish(1, state(1)).unwrap();
            assert!(
                seq >= r.resumed_at && seq <= MAX_SEQ,
                "{text}: published as {seq}"
            );
            assert_eq!(
                q.events_after(q.acked()).count(),
                r.requeued + 1,
                "the new event is held"
            );
        }
    }

    #[test]
    fn a_file_of_garbage_is_quarantined_and_an_empty_one_is_an_empty_queue() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        fs::write(&path, b"\x00\x00\x00\n\xff\xfe garbage\nmore\n").unwrap();
        let (mut q, recovery) =
            EventQueue::open_with(dir.path(), QueueConfig::default(), Disk::default()).unwrap();
        let r = recovery.expect("quarantined");
        assert_eq!((r.line, r.bad_lines, r.requeued), (1, 3, 0));
        assert_eq!(r.resumed_at, 4);
        assert_eq!(q.publish(1, state(1)).unwrap(), 4);

        let empty = tempfile::tempdir().unwrap();
        fs::write(empty.path().join(FILE_NAME), b"").unwrap();
        let (mut q, recovery) =
            EventQueue::open_with(empty.path(), QueueConfig::default(), Disk::default()).unwrap();
        assert!(recovery.is_none());
        assert!(quarantined(empty.path()).is_empty());
        assert_eq!(q.publish(1, state(1)).unwrap(), 1);
    }

    #[test]
    fn a_failed_append_is_cut_back_and_the_queue_goes_on_when_the_disk_has_room() {
        let dir = tempfile::tempdir().unwrap();
        let disk = Disk::default();
        let (mut q, _) =
            EventQueue::open_with(dir.path(), QueueConfig::default(), disk.clone()).unwrap();
        q.publish(1, state(1)).unwrap();
        let good = fs::read(q.path()).unwrap();
        disk.fill_after(10); // the disk takes 10 bytes of the next record
        let err = q.publish(2, state(2)).unwrap_err();
        assert!(err.to_string().contains("No space left"), "{err}");
        assert_eq!(fs::read(q.path()).unwrap(), good, "no torn record left");
        assert_eq!(q.last_seq(), 1);
        disk.heal();
        assert_eq!(q.publish(3, state(3)).unwrap(), 2);
        drop(q);
        let (q, recovery) =
            EventQueue::open_with(dir.path(), QueueConfig::default(), Disk::default()).unwrap();
        assert!(recovery.is_none());
        assert_eq!(to_names(&q), ["S1", "S3"]);
    }
}
