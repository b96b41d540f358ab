//! The outgoing event queue: durable events wait here, on disk, until a
//! ground station acknowledges them.
//!
//! One append-only JSON-lines file, fsync'd after every record: `event`
//! records (each with the next `seq`), `ack` records (the highest
//! acknowledged `seq`), `refused` records, and a `meta` line first after a
//! compaction (which rewrites the file with only the unacknowledged events,
//! through a temporary file and a rename). Reopening replays the file, so a
//! daemon restart keeps every unacknowledged event and never reuses a
//! `seq`. A crash can leave the last record unfinished; its append never
//! returned, so it is cut off.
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
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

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

#[derive(Serialize, Deserialize)]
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

/// The queue; see the module documentation.
#[derive(Debug)]
pub struct EventQueue {
    path: PathBuf,
    file: File,
    config: QueueConfig,
    events: VecDeque<StoredEvent>,
    next_seq: u64,
    acked: u64,
    refused: Option<Refused>,
    dead: usize,
}

const FILE_NAME: &str = "events.jsonl";

impl EventQueue {
    /// Opens the queue in `dir` (created if missing), replaying its file.
    pub fn open(dir: &Path, config: QueueConfig) -> Result<EventQueue, QueueError> {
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
        let mut q = EventQueue {
            file: OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(io)?,
            path: path.clone(),
            config,
            events: VecDeque::new(),
            next_seq: 1,
            acked: 0,
            refused: None,
            dead: 0,
        };
        let mut start = 0;
        let mut line_no = 0;
        while start < bytes.len() {
            line_no += 1;
            let Some(len) = bytes[start..].iter().position(|&b| b == b'\n') else {
                // An append that never returned: cut it off.
                q.file.set_len(start as u64).map_err(io)?;
                q.file.sync_all().map_err(io)?;
                break;
            };
            let corrupt = |reason: String| QueueError::Corrupt {
                path: path.clone(),
                line: line_no,
                reason,
            };
            let record: Record = serde_json::from_slice(&bytes[start..start + len])
                .map_err(|e| corrupt(e.to_string()))?;
            q.replay(record).map_err(corrupt)?;
            start += len + 1;
        }
        if bytes.is_empty() {
            File::open(dir).and_then(|d| d.sync_all()).map_err(io)?;
        }
        Ok(q)
    }

    fn replay(&mut self, record: Record) -> Result<(), String> {
        match record {
            Record::Meta {
                next_seq,
                acked,
                refused,
            } => {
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

    fn append(&mut self, record: &Record) -> Result<(), QueueError> {
        let mut line = serde_json::to_vec(record).expect("queue records serialise");
        line.push(b'\n');
        self.file
            .write_all(&line)
            .and_then(|()| self.file.sync_data())
            .map_err(|source| QueueError::Io {
                path: self.path.clone(),
                source,
            })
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
        {
            let mut out = Vec::new();
            let mut put = |r: &Record| {
                out.extend(serde_json::to_vec(r).expect("queue records serialise"));
                out.push(b'\n');
            };
            put(&Record::Meta {
                // The seq the next event record (held or new) carries.
                next_seq: self.events.front().map_or(self.next_seq, |e| e.seq),
                acked: self.acked,
                refused: self.refused.clone(),
            });
            for e in &self.events {
                put(&Record::Event(e.clone()));
            }
            let mut f = File::create(&tmp).map_err(io)?;
            f.write_all(&out).map_err(io)?;
            f.sync_all().map_err(io)?;
        }
        fs::rename(&tmp, &self.path).map_err(io)?;
        if let Some(dir) = self.path.parent() {
            File::open(dir).and_then(|d| d.sync_all()).map_err(io)?;
        }
        self.file = OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(io)?;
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
