//! The audit log: every command decision, one JSON line each, appended and
//! fsync'd before the decision has any effect, and hash-chained.
//!
//! Line `n` (1-based) carries `"n": n` and `"prev"`: the lower-case hex
//! SHA-256 of the exact bytes of line `n - 1` without its newline (64 zeros
//! for line 1). So an edited byte, a deleted, inserted or reordered line, or
//! a cut in the middle breaks the chain or the numbering at the first line
//! after the damage, and [`verify_audit`] names that line. A crash can leave
//! the last line unfinished; that is reported as a torn tail, and
//! [`AuditLog::open`] cuts it off, keeping its bytes in a note record.
//! Removing whole lines from the end, or rewriting every line after an edit,
//! leaves a valid chain: that needs an anchor from elsewhere. Every event the
//! ground receives carries one ([`AuditAnchor`]: the line count and the head
//! hash when it was sent), and each `command_result` the hash of the line
//! that recorded it; [`verify_audit_to`] proves the log up to an anchor, so a
//! consistent rewrite of anything the ground has seen is caught.
//!
//! The log is a chain of segments: `audit.jsonl` is written, and once it
//! passes `segment_bytes` it is renamed `audit.<first line, 12 digits>.jsonl`
//! and a new `audit.jsonl` continues the numbering and the chain. Opening
//! reads only the newest segment (its first line carries `n` and `prev`, or,
//! with an empty active file, the last rotated segment's end), so start-up
//! costs one segment however long the log is; the verifier reads them all.
//!
//! A failed append (a full disk) is cut back to the previous length, so the
//! chain stays appendable. The server keeps a record the disk refused in
//! memory and appends it when the disk allows, marked [`AuditRecord::late`]
//! (the abort lane, `server.rs`).

use std::collections::BTreeMap;
use std::fs::{self, File, OpenOptions};
use std::path::{Path, PathBuf};

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::command::{Action, CommandId};
use crate::disk::Disk;
use crate::events::Stage;
use crate::keys::hex_encode;
use crate::verify::{Rejection, VerifiedCommand};

/// `prev` of the first line.
pub const GENESIS: &str = "0000000000000000000000000000000000000000000000000000000000000000";

/// What a line records.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AuditKind {
    /// A command decision.
    Command,
    /// A crash left an unfinished last line; its bytes are in `detail`
    /// (base64) and it was cut off.
    TornTailRecovered,
    /// The file did not verify; it was moved aside (`detail` names where)
    /// and a new chain started.
    ChainRestarted,
    /// The operator list was replaced (a reload); `detail` lists who may
    /// do what from here on.
    OperatorsChanged,
}

/// One record, without its position in the chain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AuditRecord {
    /// Unix time of the decision.
    pub time_ms: u64,
    pub kind: AuditKind,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<Stage>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accepted: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_id: Option<CommandId>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub operator_id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counter: Option<u64>,
    /// The command's own time stamp.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timestamp_ms: Option<u64>,
    /// The command and its arguments.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<Action>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rationale: Option<String>,
    /// Why it was refused, or what accepting it did.
    pub reason: String,
    /// Machine-readable reason of a bridge rejection.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub code: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// Written after its decision took effect, because the disk refused it
    /// then.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub late: Option<LateWrite>,
}

/// When a late record reached the disk, and why it could not at first.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LateWrite {
    pub written_ms: u64,
    pub first_error: String,
}

impl AuditRecord {
    /// The operator list now in force, after a reload.
    pub fn operators_changed(time_ms: u64, reason: String, detail: String) -> AuditRecord {
        Self::note(time_ms, AuditKind::OperatorsChanged, reason, detail)
    }

    fn note(time_ms: u64, kind: AuditKind, reason: String, detail: String) -> AuditRecord {
        AuditRecord {
            time_ms,
            kind,
            stage: None,
            accepted: None,
            command_id: None,
            operator_id: None,
            counter: None,
            timestamp_ms: None,
            command: None,
            rationale: None,
            reason,
            code: None,
            detail: Some(detail),
            late: None,
        }
    }

    /// The bridge refused a command.
    pub fn bridge_rejected(time_ms: u64, rejection: &Rejection) -> AuditRecord {
        let claimed = rejection.claimed.as_deref();
        AuditRecord {
            time_ms,
            kind: AuditKind::Command,
            stage: Some(Stage::Bridge),
            accepted: Some(false),
            command_id: claimed.map(|c| c.id()),
            operator_id: claimed.map(|c| c.operator_id.clone()),
            counter: claimed.map(|c| c.counter),
            timestamp_ms: claimed.map(|c| c.timestamp_ms),
            command: claimed.map(|c| c.action.clone()),
            rationale: claimed.map(|c| c.rationale.clone()),
            reason: rejection.reason.to_string(),
            code: Some(rejection.reason.code().to_string()),
            detail: None,
            late: None,
        }
    }

    /// The bridge verified a command and passed it to the executor.
    pub fn bridge_verified(time_ms: u64, command: &VerifiedCommand) -> AuditRecord {
        Self::decided(
            time_ms,
            Stage::Bridge,
            command,
            true,
            "signature, counter and time verified; passed to the executor".into(),
        )
    }

    /// A stage decided about a verified command.
    pub fn decided(
        time_ms: u64,
        stage: Stage,
        command: &VerifiedCommand,
        accepted: bool,
        reason: String,
    ) -> AuditRecord {
        AuditRecord {
            time_ms,
            kind: AuditKind::Command,
            stage: Some(stage),
            accepted: Some(accepted),
            command_id: Some(command.id().clone()),
            operator_id: Some(command.operator_id().to_string()),
            counter: Some(command.counter()),
            timestamp_ms: Some(command.timestamp_ms()),
            command: Some(command.action().clone()),
            rationale: Some(command.rationale().to_string()),
            reason,
            code: None,
            detail: None,
            late: None,
        }
    }
}

#[derive(Serialize)]
struct LineOut<'a> {
    n: u64,
    prev: &'a str,
    #[serde(flatten)]
    record: &'a AuditRecord,
}

#[derive(Deserialize)]
struct LineIn {
    n: u64,
    prev: String,
    #[serde(flatten)]
    record: AuditRecord,
}

/// What a verified log holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AuditSummary {
    /// The number of the last line (every line from 1 is there).
    pub lines: u64,
    pub accepted: u64,
    pub rejected: u64,
    /// Torn-tail, chain-restart and operator-list notes.
    pub notes: u64,
    /// Hash of the last line (the value the next line's `prev` will carry).
    pub head: String,
    /// Files read, rotated segments and the active one.
    pub segments: usize,
}

/// Defined with the messages that carry it, so `wire` needs nothing from
/// this module.
pub use crate::wire::AuditAnchor;

/// Why a log does not verify. Line numbers are 1-based.
#[derive(Debug, Error)]
pub enum AuditError {
    #[error("audit log {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("line {line}: not an audit record ({reason})")]
    BadLine { line: u64, reason: String },
    #[error("line {line} carries number {found}: a line before it was deleted, inserted or moved")]
    Misnumbered { line: u64, found: u64 },
    #[error(
        "line {line} does not follow line {}: its prev is {found}, line {} hashes to {expected} (one of them was edited, or lines between were removed or reordered)",
        line - 1, line - 1
    )]
    BrokenChain {
        line: u64,
        expected: String,
        found: String,
    },
    #[error(
        "line {line} is torn: {bytes} bytes without a newline at the end of the file (a crash during the last append, or a cut)"
    )]
    TornLastLine { line: u64, bytes: usize },
    #[error(
        "the log ends at line {lines}, before the anchor's line {anchor}: lines the ground was told of were removed"
    )]
    ShorterThanAnchor { lines: u64, anchor: u64 },
    #[error(
        "line {line} hashes to {found}, the anchor says {expected}: the log was rewritten after the ground saw it"
    )]
    AnchorMismatch {
        line: u64,
        expected: String,
        found: String,
    },
    #[error("audit log still holds part of a failed write and cannot cut it off")]
    Poisoned,
    #[error("{0} earlier audit records still wait for the disk")]
    Backlog(usize),
}

/// Where a scan starts: the lines before it and the head after them.
#[derive(Clone, Debug)]
struct Start {
    lines: u64,
    head: String,
}

impl Start {
    fn genesis() -> Start {
        Start {
            lines: 0,
            head: GENESIS.to_string(),
        }
    }
}

struct Scan {
    summary: AuditSummary,
    /// Bytes of complete, verified lines.
    good_len: usize,
    head: String,
    /// The hash of each line wanted by `hash_of`, when it was scanned.
    wanted: Option<String>,
}

/// A failed scan: the error, the verified length, head and line count.
type ScanFailure = (AuditError, usize, String, u64);

fn line_hash(line: &[u8]) -> String {
    hex_encode(&Sha256::digest(line))
}

fn scan(bytes: &[u8], from: Start, hash_of: Option<u64>) -> Result<Scan, ScanFailure> {
    let mut summary = AuditSummary {
        lines: from.lines,
        accepted: 0,
        rejected: 0,
        notes: 0,
        head: from.head.clone(),
        segments: 1,
    };
    let mut head = from.head;
    let mut wanted = None;
    let mut start = 0usize;
    while start < bytes.len() {
        let line_no = summary.lines + 1;
        let Some(len) = bytes[start..].iter().position(|&b| b == b'\n') else {
            return Err((
                AuditError::TornLastLine {
                    line: line_no,
                    bytes: bytes.len() - start,
                },
                start,
                head,
                summary.lines,
            ));
        };
        let line = &bytes[start..start + len];
        let fail = |e| (e, start, head.clone(), summary.lines);
        let parsed: LineIn = serde_json::from_slice(line).map_err(|e| {
            fail(AuditError::BadLine {
                line: line_no,
                reason: e.to_string(),
            })
        })?;
        if parsed.n != line_no {
            return Err(fail(AuditError::Misnumbered {
                line: line_no,
                found: parsed.n,
            }));
        }
        if parsed.prev != head {
            return Err(fail(AuditError::BrokenChain {
                line: line_no,
                expected: head.clone(),
                found: parsed.prev,
            }));
        }
        match (parsed.record.kind, parsed.record.accepted) {
            (AuditKind::Command, Some(true)) => summary.accepted += 1,
            (AuditKind::Command, _) => summary.rejected += 1,
            _ => summary.notes += 1,
        }
        head = line_hash(line);
        if hash_of == Some(line_no) {
            wanted = Some(head.clone());
        }
        summary.lines += 1;
        start += len + 1;
    }
    summary.head = head.clone();
    Ok(Scan {
        summary,
        good_len: start,
        head,
        wanted,
    })
}

/// The highest counter per operator among the commands the bridge
/// verified in `bytes` (complete lines; one that does not parse is skipped,
/// the chain's check is `scan`'s).
fn verified_counters(bytes: &[u8]) -> BTreeMap<String, u64> {
    let mut counters = BTreeMap::new();
    for line in bytes.split(|&b| b == b'\n') {
        let Ok(l) = serde_json::from_slice::<LineIn>(line) else {
            continue;
        };
        let r = l.record;
        if let (AuditKind::Command, Some(Stage::Bridge), Some(true), Some(op), Some(c)) =
            (r.kind, r.stage, r.accepted, r.operator_id, r.counter)
        {
            let highest: &mut u64 = counters.entry(op).or_default();
            *highest = (*highest).max(c);
        }
    }
    counters
}

/// The first line's place in the chain (`n - 1` lines before it, `prev`).
fn start_of(bytes: &[u8]) -> Option<Start> {
    let end = bytes.iter().position(|&b| b == b'\n')?;
    let first: LineIn = serde_json::from_slice(&bytes[..end]).ok()?;
    let hash_like = first.prev.len() == 64
        && first
            .prev
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b));
    if !hash_like {
        return None;
    }
    Some(Start {
        lines: first.n.checked_sub(1)?,
        head: first.prev,
    })
}

/// The rotated segments next to the active file `path`, oldest first, with
/// the number of their first line.
pub fn segments(path: &Path) -> Result<Vec<(u64, PathBuf)>, AuditError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let entries = match fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(AuditError::Io { path: dir, source }),
    };
    let mut found = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(number) = name
            .strip_prefix(&format!("{stem}."))
            .and_then(|rest| rest.strip_suffix(".jsonl"))
        else {
            continue;
        };
        if number.len() == 12
            && number.bytes().all(|b| b.is_ascii_digit())
            && let Ok(first) = number.parse()
        {
            found.push((first, entry.path()));
        }
    }
    found.sort();
    Ok(found)
}

fn segment_path(path: &Path, first: u64) -> PathBuf {
    path.with_extension(format!("{first:012}.jsonl"))
}

fn read_or_empty(path: &Path) -> Result<Vec<u8>, AuditError> {
    match fs::read(path) {
        Ok(b) => Ok(b),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(source) => Err(AuditError::Io {
            path: path.to_path_buf(),
            source,
        }),
    }
}

/// Checks a whole log, every segment; the error names the first bad line.
pub fn verify_audit(path: &Path) -> Result<AuditSummary, AuditError> {
    verify_audit_to(path, None)
}

/// [`verify_audit`], and that line `anchor.n` hashes to `anchor.head`: the
/// log the ground was told of is this one, and nothing of it was removed.
pub fn verify_audit_to(
    path: &Path,
    anchor: Option<&AuditAnchor>,
) -> Result<AuditSummary, AuditError> {
    let mut files: Vec<PathBuf> = segments(path)?.into_iter().map(|(_, p)| p).collect();
    let active = read_or_empty(path)?;
    if files.is_empty() && active.is_empty() && !path.exists() {
        return Err(AuditError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        });
    }
    files.push(path.to_path_buf());
    let want = anchor.map(|a| a.n).filter(|&n| n > 0);
    let mut at = Start::genesis();
    let mut total = AuditSummary {
        lines: 0,
        accepted: 0,
        rejected: 0,
        notes: 0,
        head: GENESIS.to_string(),
        segments: 0,
    };
    let mut found = None;
    let last = files.len() - 1;
    for (i, file) in files.iter().enumerate() {
        let bytes = if i == last {
            active.clone()
        } else {
            read_or_empty(file)?
        };
        let s = scan(&bytes, at, want).map_err(|(e, ..)| e)?;
        total.lines = s.summary.lines;
        total.accepted += s.summary.accepted;
        total.rejected += s.summary.rejected;
        total.notes += s.summary.notes;
        total.head = s.head.clone();
        total.segments += 1;
        found = found.or(s.wanted);
        at = Start {
            lines: s.summary.lines,
            head: s.head,
        };
    }
    if let Some(anchor) = anchor {
        if anchor.n > total.lines {
            return Err(AuditError::ShorterThanAnchor {
                lines: total.lines,
                anchor: anchor.n,
            });
        }
        let found = found.unwrap_or_else(|| GENESIS.to_string());
        if found != anchor.head {
            return Err(AuditError::AnchorMismatch {
                line: anchor.n,
                expected: anchor.head.clone(),
                found,
            });
        }
    }
    Ok(total)
}

/// What [`AuditLog::open`] had to repair.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum AuditRecovery {
    /// An unfinished last line of this many bytes was cut off (kept in a note).
    TornTail { bytes: usize },
    /// The log did not verify; it was moved to `moved_to` and a new chain began.
    ChainRestarted { moved_to: PathBuf, reason: String },
}

/// The append side of the log.
#[derive(Debug)]
pub struct AuditLog {
    path: PathBuf,
    file: File,
    disk: Disk,
    len: u64,
    next_n: u64,
    head: String,
    poisoned: bool,
    /// The number of the active segment's first line.
    first_n: u64,
    segment_bytes: u64,
    /// The head and the next number before the lines written and not yet
    /// synced.
    unsynced: Option<(String, u64)>,
    /// The length up to the last synced line.
    synced_len: u64,
    rotated: bool,
    counters: BTreeMap<String, u64>,
}

impl AuditLog {
    /// Opens (or creates) the log and verifies its newest segment. A torn
    /// tail is cut off into a note; a segment that does not verify is moved
    /// aside with the rest of the log and a new chain begins with a note
    /// naming the reason and the old file, so the daemon can still record
    /// decisions (an abort must never fail for want of an audit log) and the
    /// evidence is kept.
    pub fn open(path: &Path, now_ms: u64) -> Result<(AuditLog, Option<AuditRecovery>), AuditError> {
        Self::open_with(path, now_ms, Disk::default())
    }

    /// [`AuditLog::open`], writing through `disk`.
    pub fn open_with(
        path: &Path,
        now_ms: u64,
        disk: Disk,
    ) -> Result<(AuditLog, Option<AuditRecovery>), AuditError> {
        Self::open_segmented(
            path,
            now_ms,
            disk,
            crate::config::DEFAULT_AUDIT_SEGMENT_BYTES,
        )
    }

    /// [`AuditLog::open_with`], starting a new segment past `segment_bytes`.
    pub fn open_segmented(
        path: &Path,
        now_ms: u64,
        disk: Disk,
        segment_bytes: u64,
    ) -> Result<(AuditLog, Option<AuditRecovery>), AuditError> {
        let io = |source| AuditError::Io {
            path: path.to_path_buf(),
            source,
        };
        let bytes = read_or_empty(path)?;
        let rotated = segments(path)?;
        let from = if bytes.is_empty() {
            match rotated.last() {
                // An empty active file (a crash right after a rotation):
                // the chain goes on from the newest segment's end.
                Some((_, newest)) => {
                    let b = read_or_empty(newest)?;
                    start_of(&b)
                        .and_then(|from| scan(&b, from, None).ok())
                        .map(|s| Start {
                            lines: s.summary.lines,
                            head: s.head,
                        })
                }
                None => Some(Start::genesis()),
            }
        } else {
            // The only segment begins the chain: its first line follows the
            // genesis hash, or the file was cut or edited at its head.
            start_of(&bytes).filter(|s| !rotated.is_empty() || (s.lines == 0 && s.head == GENESIS))
        };
        let scanned = match from {
            Some(from) => scan(&bytes, from, None),
            None => Err((
                AuditError::BadLine {
                    line: 1,
                    reason: "the segment's first line does not say where it is in the chain".into(),
                },
                0,
                GENESIS.to_string(),
                0,
            )),
        };
        let (good_len, head, lines, recovery, torn) = match scanned {
            Ok(s) => (s.good_len, s.head, s.summary.lines, None, None),
            Err((AuditError::TornLastLine { bytes: n, .. }, good_len, head, lines)) => (
                good_len,
                head,
                lines,
                Some(AuditRecovery::TornTail { bytes: n }),
                Some(bytes[good_len..].to_vec()),
            ),
            Err((error, ..)) => {
                let moved_to = path.with_extension(format!("broken-{now_ms}.jsonl"));
                if path.exists() {
                    fs::rename(path, &moved_to).map_err(io)?;
                }
                // The older segments belong to the chain that broke.
                for (first, segment) in &rotated {
                    let aside = path.with_extension(format!("broken-{now_ms}.{first:012}"));
                    fs::rename(segment, &aside).map_err(io)?;
                }
                let reason = error.to_string();
                let (mut log, _) = AuditLog::open_segmented(path, now_ms, disk, segment_bytes)?;
                log.append(&AuditRecord::note(
                    now_ms,
                    AuditKind::ChainRestarted,
                    format!("the previous log did not verify: {reason}"),
                    moved_to.display().to_string(),
                ))?;
                return Ok((
                    log,
                    Some(AuditRecovery::ChainRestarted { moved_to, reason }),
                ));
            }
        };
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if torn.is_some() {
            file.set_len(good_len as u64).map_err(io)?;
            file.sync_all().map_err(io)?;
        }
        if bytes.is_empty() {
            sync_dir(path).map_err(io)?;
        }
        let first_n = start_of(&bytes).map_or(lines + 1, |s| s.lines + 1);
        let mut counters = verified_counters(&bytes[..good_len]);
        if let Some((_, newest)) = rotated.last() {
            for (operator, counter) in verified_counters(&read_or_empty(newest)?) {
                let c = counters.entry(operator).or_default();
                *c = (*c).max(counter);
            }
        }
        let mut log = AuditLog {
            path: path.to_path_buf(),
            file,
            disk,
            len: good_len as u64,
            next_n: lines + 1,
            head,
            poisoned: false,
            first_n,
            segment_bytes,
            unsynced: None,
            synced_len: good_len as u64,
            rotated: false,
            counters,
        };
        if let Some(torn) = torn {
            log.append(&AuditRecord::note(
                now_ms,
                AuditKind::TornTailRecovered,
                format!(
                    "a crash left {} bytes of an unfinished line; cut off, kept here in base64",
                    torn.len()
                ),
                BASE64.encode(&torn),
            ))?;
        }
        Ok((log, recovery))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The hash of the last line.
    pub fn head(&self) -> &str {
        &self.head
    }

    /// Where the chain stands on disk: the last synced line's number and
    /// hash (a line not yet synced may still be taken back).
    pub fn anchor(&self) -> AuditAnchor {
        match &self.unsynced {
            Some((head, next_n)) => AuditAnchor {
                n: next_n - 1,
                head: head.clone(),
            },
            None => AuditAnchor {
                n: self.next_n - 1,
                head: self.head.clone(),
            },
        }
    }

    /// Appends one record and fsyncs it; returns the new line's hash.
    pub fn append(&mut self, record: &AuditRecord) -> Result<String, AuditError> {
        let hash = self.write(record)?;
        self.sync()?;
        Ok(hash)
    }

    /// Writes one record without fsyncing it; [`AuditLog::sync`] makes it
    /// durable with any written before it (or takes them all back), so one
    /// fsync can cover several lines, or find the journal work another
    /// file's fsync has done.
    pub fn write(&mut self, record: &AuditRecord) -> Result<String, AuditError> {
        if self.poisoned {
            // A failed append could not be cut back then; try again now.
            self.file
                .set_len(self.len)
                .and_then(|()| self.file.sync_data())
                .map_err(|_| AuditError::Poisoned)?;
            self.poisoned = false;
        }
        let mut line = serde_json::to_vec(&LineOut {
            n: self.next_n,
            prev: &self.head,
            record,
        })
        .expect("audit records serialise");
        let hash = line_hash(&line);
        line.push(b'\n');
        if let Err(source) = self.disk.write(&mut self.file, &line) {
            self.cut_back();
            return Err(AuditError::Io {
                path: self.path.clone(),
                source,
            });
        }
        let before = std::mem::replace(&mut self.head, hash.clone());
        self.unsynced.get_or_insert((before, self.next_n));
        self.len += line.len() as u64;
        self.next_n += 1;
        Ok(hash)
    }

    /// Makes the lines [`AuditLog::write`] wrote durable; if the fsync
    /// fails they are taken back and the chain ends where it did before.
    pub fn sync(&mut self) -> Result<(), AuditError> {
        let Some((head, next_n)) = self.unsynced.take() else {
            return Ok(());
        };
        if let Err(source) = self.file.sync_data() {
            self.head = head;
            self.next_n = next_n;
            self.len = self.synced_len;
            self.cut_back();
            return Err(AuditError::Io {
                path: self.path.clone(),
                source,
            });
        }
        self.synced_len = self.len;
        if self.len >= self.segment_bytes {
            match self.rotate() {
                Ok(()) => self.rotated = true,
                // The line is on disk; the segment just grows until a
                // rotation succeeds.
                Err(e) => tracing::warn!("audit log: starting a new segment failed: {e}"),
            }
        }
        Ok(())
    }

    /// Takes back a partial or unsynced line so the chain stays appendable.
    fn cut_back(&mut self) {
        if self
            .file
            .set_len(self.len)
            .and_then(|()| self.file.sync_data())
            .is_err()
        {
            self.poisoned = true;
        }
    }

    /// Whether a new segment began since the last call.
    pub fn take_rotated(&mut self) -> bool {
        std::mem::take(&mut self.rotated)
    }

    /// The highest counter of each operator's commands verified at the
    /// bridge in the segments [`AuditLog::open`] read (the active one and
    /// the newest rotated one): what the replay file's checkpoint may not
    /// have caught yet.
    pub fn verified_counters(&self) -> &BTreeMap<String, u64> {
        &self.counters
    }

    /// Renames the active file to its segment name and starts a new one.
    fn rotate(&mut self) -> std::io::Result<()> {
        let segment = segment_path(&self.path, self.first_n);
        fs::rename(&self.path, &segment)?;
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.path);
        let file = match file {
            Ok(f) => f,
            Err(e) => {
                let _ = fs::rename(&segment, &self.path);
                return Err(e);
            }
        };
        sync_dir(&self.path)?;
        self.file = file;
        self.len = 0;
        self.first_n = self.next_n;
        Ok(())
    }
}

fn sync_dir(path: &Path) -> std::io::Result<()> {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => File::open(dir).and_then(|d| d.sync_all()),
        _ => Ok(()),
    }
}
