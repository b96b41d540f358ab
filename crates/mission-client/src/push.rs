//! The post-flight push: a write-ahead outbox of diffs, delivered with
//! bounded exponential backoff, each acknowledged exactly once.
//!
//! A diff is written to `pending/<key>.json` (atomically, fsync'd) *before*
//! the first attempt, so from the moment [`Pusher::enqueue`] returns it
//! survives SIGKILL and power loss; the file is removed (durably) only after
//! the server's receipt. A crash between the server's commit and that
//! removal just means the diff is sent again on the next start under the
//! same key, and the server answers with the receipt it already gave: it
//! is applied once. Retries follow `mxd_core::retry` (the same pure policy
//! as every executor transition); after the last one the diff is reported
//! as given up and stays pending for a later start. A diff the server
//! refuses for good (a 4xx other than 408/425/429) is moved to `rejected/`
//! with the reason beside it, never dropped.
//!
//! The delivery itself is behind [`Deliver`] so the retry rules can be
//! exercised in virtual time; the mission client delivers over HTTP.

use std::collections::BTreeMap;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::{Arc, Mutex};

use mxd_core::executor::SyncOutcome;
use mxd_core::retry::{RetryDecision, RetryPolicy, RetryState};
use mxd_core::time::MonoTime;

use crate::durable;
use crate::model::{DiffReceipt, MapObjectsDiff, human};

pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// A diff as stored and sent: its key and the exact bytes of its file.
#[derive(Clone, Debug, PartialEq)]
pub struct PendingDiff {
    pub key: String,
    pub mission_id: String,
    pub objects: usize,
    pub body: Arc<Vec<u8>>,
}

/// The server acknowledged a diff.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Acknowledged {
    pub receipt: DiffReceipt,
    /// The server had applied this key before (an earlier attempt whose
    /// answer was lost).
    pub replayed: bool,
}

/// Why one delivery attempt failed.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PushError {
    #[error("no MapObjects server configured")]
    NoServer,
    #[error("cannot reach {url}: {reason}")]
    Unreachable { url: String, reason: String },
    #[error("no answer from {url} within {timeout}")]
    Timeout { url: String, timeout: String },
    #[error("{url} closed the connection without answering: {reason}")]
    NoAnswer { url: String, reason: String },
    #[error("{url} answered {status}: {body}")]
    ServerError {
        url: String,
        status: u16,
        body: String,
    },
    #[error("{url} refused the diff ({status}): {body}")]
    Refused {
        url: String,
        status: u16,
        body: String,
    },
    #[error("{url} answered with an unusable receipt: {reason}")]
    BadReceipt { url: String, reason: String },
}

impl PushError {
    /// Retrying cannot help: the server understood and said no.
    pub fn is_permanent(&self) -> bool {
        matches!(self, PushError::Refused { .. })
    }
}

/// Sends one diff and returns the server's receipt.
pub trait Deliver: Send + Sync + 'static {
    fn deliver<'a>(
        &'a self,
        diff: &'a PendingDiff,
    ) -> BoxFuture<'a, Result<Acknowledged, PushError>>;
}

/// What happened to a diff; the daemon warns the operator on `GaveUp` and
/// `Rejected`.
#[derive(Clone, Debug, PartialEq)]
pub enum PushEvent {
    Delivered {
        key: String,
        receipt: DiffReceipt,
        replayed: bool,
        attempts: u32,
    },
    RetryScheduled {
        key: String,
        /// Attempts made so far.
        attempts: u32,
        at: MonoTime,
        reason: String,
    },
    /// The retry budget is spent; the diff stays pending and is tried again
    /// on a later start (or after [`Pusher::rearm`]).
    GaveUp {
        key: String,
        attempts: u32,
        reason: String,
        path: PathBuf,
    },
    /// The server refused the diff for good; it is kept at `path`.
    Rejected {
        key: String,
        reason: String,
        path: PathBuf,
    },
}

impl PushEvent {
    pub fn key(&self) -> &str {
        match self {
            PushEvent::Delivered { key, .. }
            | PushEvent::RetryScheduled { key, .. }
            | PushEvent::GaveUp { key, .. }
            | PushEvent::Rejected { key, .. } => key,
        }
    }

    /// The executor's view: delivered, or persisted with a reason an
    /// operator can act on.
    pub fn sync_outcome(&self, now: MonoTime, pending_path: &Path) -> SyncOutcome {
        match self {
            PushEvent::Delivered { .. } => SyncOutcome::Delivered,
            PushEvent::RetryScheduled {
                attempts,
                at,
                reason,
                ..
            } => SyncOutcome::Persisted {
                reason: format!(
                    "{reason}; diff pending at {}, attempt {} in {}",
                    pending_path.display(),
                    attempts + 1,
                    human(at.saturating_since(now))
                ),
            },
            PushEvent::GaveUp {
                attempts,
                reason,
                path,
                ..
            } => SyncOutcome::Persisted {
                reason: format!(
                    "{reason}; gave up after {attempts} attempts, diff kept at {} for a later start",
                    path.display()
                ),
            },
            PushEvent::Rejected { reason, path, .. } => SyncOutcome::Persisted {
                reason: format!("{reason}; diff kept at {}", path.display()),
            },
        }
    }
}

/// Where one diff stands.
#[derive(Clone, Debug, PartialEq)]
pub struct PendingStatus {
    pub key: String,
    pub mission_id: String,
    pub objects: usize,
    pub attempts: u32,
    pub next_attempt_at: Option<MonoTime>,
    pub gave_up: bool,
    pub last_failure: Option<String>,
    /// `false` only if writing the pending file failed: then the diff lives
    /// in memory alone and a crash loses it.
    pub durable: bool,
    pub path: PathBuf,
}

/// Problems with a diff handed to [`Pusher::enqueue`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EnqueueError {
    #[error("a diff with idempotency key {0:?} is already pending")]
    DuplicateKey(String),
    #[error("idempotency key {0:?} may only use letters, digits, '.', '_' and '-' (1 to 128)")]
    BadKey(String),
}

/// How the diff was kept.
#[derive(Clone, Debug, PartialEq)]
pub enum Kept {
    Durable(PathBuf),
    /// Writing failed; the diff is held in memory only.
    InMemoryOnly {
        path: PathBuf,
        error: String,
    },
}

#[derive(Debug)]
struct Entry {
    diff: PendingDiff,
    retry: RetryState<String>,
    in_flight: bool,
    durable: bool,
}

/// The outbox: what is pending, in memory and in `pending/`.
#[derive(Debug)]
struct Outbox {
    pending_dir: PathBuf,
    rejected_dir: PathBuf,
    entries: BTreeMap<String, Entry>,
}

fn key_ok(key: &str) -> bool {
    !key.is_empty()
        && key.len() <= crate::model::MAX_NAME_LEN
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
}

/// A jitter seed per key (FNV-1a), so that diffs retried together spread.
fn seed_of(key: &str) -> u64 {
    key.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn pending_diff(diff: &MapObjectsDiff, body: Vec<u8>) -> PendingDiff {
    PendingDiff {
        key: diff.idempotency_key.clone(),
        mission_id: diff.mission_id.clone(),
        objects: diff.objects.len(),
        body: Arc::new(body),
    }
}

/// What opening the pending folder found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recovered {
    /// Diffs found pending, to deliver now.
    pub pending: Vec<String>,
    /// State files that did not read back, where each was moved and why:
    /// pending diffs to `rejected/`, the cache and the last good mission
    /// beside themselves (`NAME.corrupt-TIME.json`).
    pub quarantined: Vec<(PathBuf, String)>,
    /// Temporary files of interrupted writes, removed.
    pub temporaries_swept: usize,
}

impl Outbox {
    fn open(pending_dir: &Path, rejected_dir: &Path) -> std::io::Result<(Outbox, Recovered)> {
        durable::create_dir_durably(pending_dir)?;
        durable::create_dir_durably(rejected_dir)?;
        let mut recovered = Recovered {
            temporaries_swept: durable::sweep_temporaries(pending_dir)?
                + durable::sweep_temporaries(rejected_dir)?,
            ..Recovered::default()
        };
        let mut outbox = Outbox {
            pending_dir: pending_dir.to_path_buf(),
            rejected_dir: rejected_dir.to_path_buf(),
            entries: BTreeMap::new(),
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(pending_dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "json"))
            .collect();
        files.sort();
        for path in files {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let bytes = std::fs::read(&path)?;
            let parsed = serde_json::from_slice::<MapObjectsDiff>(&bytes)
                .map_err(|e| format!("not a MapObjects diff: {e}"))
                .and_then(|d| {
                    if d.idempotency_key == stem {
                        Ok(d)
                    } else {
                        Err(format!(
                            "holds idempotency key {:?}, not the file's name",
                            d.idempotency_key
                        ))
                    }
                });
            match parsed {
                Ok(diff) => {
                    recovered.pending.push(diff.idempotency_key.clone());
                    outbox.entries.insert(
                        diff.idempotency_key.clone(),
                        Entry {
                            retry: RetryState::with_seed(seed_of(&diff.idempotency_key)),
                            diff: pending_diff(&diff, bytes),
                            in_flight: false,
                            durable: true,
                        },
                    );
                }
                Err(reason) => {
                    let kept = outbox.reject_file(&stem, &path, &reason)?;
                    recovered.quarantined.push((kept, reason));
                }
            }
        }
        Ok((outbox, recovered))
    }

    fn path_of(&self, key: &str) -> PathBuf {
        self.pending_dir.join(format!("{key}.json"))
    }

    /// Moves a pending file to `rejected/`, the reason written first.
    fn reject_file(&self, name: &str, from: &Path, reason: &str) -> std::io::Result<PathBuf> {
        let to = self.rejected_dir.join(format!("{name}.json"));
        durable::write_atomically(
            &self.rejected_dir.join(format!("{name}.reason.txt")),
            format!("{reason}\n").as_bytes(),
        )?;
        durable::move_durably(from, &to)?;
        Ok(to)
    }

    fn enqueue(&mut self, diff: &MapObjectsDiff) -> Result<Kept, EnqueueError> {
        let key = diff.idempotency_key.clone();
        if !key_ok(&key) {
            return Err(EnqueueError::BadKey(key));
        }
        if self.entries.contains_key(&key) || self.path_of(&key).exists() {
            return Err(EnqueueError::DuplicateKey(key));
        }
        let body = serde_json::to_vec(diff).unwrap_or_default();
        let path = self.path_of(&key);
        let kept = match durable::write_atomically(&path, &body) {
            Ok(()) => Kept::Durable(path),
            Err(e) => Kept::InMemoryOnly {
                path,
                error: e.to_string(),
            },
        };
        self.entries.insert(
            key.clone(),
            Entry {
                retry: RetryState::with_seed(seed_of(&key)),
                diff: pending_diff(diff, body),
                in_flight: false,
                durable: matches!(kept, Kept::Durable(_)),
            },
        );
        Ok(kept)
    }

    fn due(&self, now: MonoTime) -> Vec<String> {
        self.entries
            .iter()
            .filter(|(_, e)| {
                !e.in_flight
                    && !e.retry.exhausted()
                    && (e.retry.attempts() == 0 || e.retry.due(now))
            })
            .map(|(k, _)| k.clone())
            .collect()
    }

    fn next_attempt_at(&self) -> Option<MonoTime> {
        self.entries
            .values()
            .filter(|e| !e.in_flight && !e.retry.exhausted())
            .map(|e| e.retry.next_attempt_at().unwrap_or(MonoTime::ZERO))
            .min()
    }
}

/// Delivers pending diffs; shared by the flight's push and the retry timer.
#[derive(Clone, Debug)]
pub struct Pusher<D> {
    outbox: Arc<Mutex<Outbox>>,
    deliver: Arc<D>,
    policy: RetryPolicy,
    clock: MonoClock,
}

/// The client's monotonic clock: tokio's (virtual under a paused runtime),
/// counted from when the client was opened.
#[derive(Copy, Clone, Debug)]
pub struct MonoClock {
    origin: tokio::time::Instant,
}

impl MonoClock {
    pub fn start() -> MonoClock {
        MonoClock {
            origin: tokio::time::Instant::now(),
        }
    }

    pub fn now(&self) -> MonoTime {
        MonoTime::from_ms(self.origin.elapsed().as_millis() as u64)
    }

    pub fn instant(&self, t: MonoTime) -> tokio::time::Instant {
        self.origin + std::time::Duration::from_millis(t.as_ms())
    }
}

async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    match tokio::task::spawn_blocking(f).await {
        Ok(v) => v,
        Err(e) => std::panic::resume_unwind(e.into_panic()),
    }
}

impl<D: Deliver> Pusher<D> {
    /// Opens `pending_dir` (creating it), sweeps interrupted writes and
    /// takes every diff found there as due now, with a fresh retry budget.
    pub async fn open(
        pending_dir: PathBuf,
        rejected_dir: PathBuf,
        policy: RetryPolicy,
        deliver: D,
    ) -> std::io::Result<(Pusher<D>, Recovered)> {
        let (outbox, recovered) =
            blocking(move || Outbox::open(&pending_dir, &rejected_dir)).await?;
        Ok((
            Pusher {
                outbox: Arc::new(Mutex::new(outbox)),
                deliver: Arc::new(deliver),
                policy,
                clock: MonoClock::start(),
            },
            recovered,
        ))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Outbox> {
        self.outbox.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn clock(&self) -> MonoClock {
        self.clock
    }

    pub fn policy(&self) -> &RetryPolicy {
        &self.policy
    }

    /// Where a key's pending file is (or would be).
    pub fn pending_path(&self, key: &str) -> PathBuf {
        self.lock().path_of(key)
    }

    /// Makes the diff durable (write-ahead) and due now. Once this returns
    /// `Kept::Durable`, the diff survives any crash.
    pub async fn enqueue(&self, diff: MapObjectsDiff) -> Result<Kept, EnqueueError> {
        let outbox = self.outbox.clone();
        blocking(move || {
            outbox
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .enqueue(&diff)
        })
        .await
    }

    /// One delivery attempt of `key`, now. `None` if the key is not pending,
    /// already being delivered, or given up.
    pub async fn attempt(&self, key: &str) -> Option<PushEvent> {
        let now = self.clock.now();
        let diff = {
            let mut outbox = self.lock();
            let entry = outbox.entries.get_mut(key)?;
            if entry.in_flight || entry.retry.exhausted() {
                return None;
            }
            entry.in_flight = true;
            entry.retry.attempt_started(now);
            entry.diff.clone()
        };
        let result = self.deliver.deliver(&diff).await;
        let now = self.clock.now();
        Some(match result {
            Ok(ack) => {
                let (path, attempts, durable) = {
                    let mut outbox = self.lock();
                    let entry = outbox.entries.remove(key);
                    (
                        outbox.path_of(key),
                        entry.as_ref().map_or(1, |e| e.retry.attempts()),
                        entry.is_some_and(|e| e.durable),
                    )
                };
                if durable {
                    let p = path.clone();
                    if let Err(e) = blocking(move || durable::remove_durably(&p)).await {
                        // Harmless: sent again on the next start, answered
                        // with the same receipt.
                        tracing::warn!("removing delivered diff {}: {e}", path.display());
                    }
                }
                PushEvent::Delivered {
                    key: key.to_string(),
                    receipt: ack.receipt,
                    replayed: ack.replayed,
                    attempts,
                }
            }
            Err(e) if e.is_permanent() => {
                let (from, durable, outbox) = {
                    let mut o = self.lock();
                    let durable = o.entries.remove(key).is_some_and(|e| e.durable);
                    (o.path_of(key), durable, self.outbox.clone())
                };
                let reason = e.to_string();
                let (k, r) = (key.to_string(), reason.clone());
                let kept = blocking(move || {
                    let o = outbox.lock().unwrap_or_else(|p| p.into_inner());
                    if durable {
                        o.reject_file(&k, &from, &r)
                    } else {
                        let to = o.rejected_dir.join(format!("{k}.json"));
                        durable::write_atomically(&to, &diff.body).map(|()| to)
                    }
                })
                .await;
                match kept {
                    Ok(path) => PushEvent::Rejected {
                        key: key.to_string(),
                        reason,
                        path,
                    },
                    Err(io) => PushEvent::Rejected {
                        key: key.to_string(),
                        reason: format!("{reason} (moving it to rejected/ failed: {io})"),
                        path: self.pending_path(key),
                    },
                }
            }
            Err(e) => {
                let reason = e.to_string();
                let mut outbox = self.lock();
                let path = outbox.path_of(key);
                let entry = outbox.entries.get_mut(key)?;
                entry.in_flight = false;
                let policy = if e == PushError::NoServer {
                    RetryPolicy {
                        max_attempts: 1,
                        ..self.policy.clone()
                    }
                } else {
                    self.policy.clone()
                };
                match entry.retry.failed(&policy, reason.clone(), now) {
                    RetryDecision::RetryAt(at) => PushEvent::RetryScheduled {
                        key: key.to_string(),
                        attempts: entry.retry.attempts(),
                        at,
                        reason,
                    },
                    RetryDecision::GiveUp { attempts } => PushEvent::GaveUp {
                        key: key.to_string(),
                        attempts,
                        reason,
                        path,
                    },
                }
            }
        })
    }

    /// Write-ahead, then the first attempt: the executor's post-flight
    /// step. Retries, if needed, are left to [`Pusher::retry_due`].
    pub async fn push(&self, diff: MapObjectsDiff) -> (SyncOutcome, Option<PushEvent>) {
        let key = diff.idempotency_key.clone();
        let kept = match self.enqueue(diff).await {
            Ok(kept) => kept,
            Err(e) => {
                return (
                    SyncOutcome::Persisted {
                        reason: format!("not pushed: {e}"),
                    },
                    None,
                );
            }
        };
        let Some(event) = self.attempt(&key).await else {
            return (
                SyncOutcome::Persisted {
                    reason: format!("diff {key} is already being delivered"),
                },
                None,
            );
        };
        let mut outcome = event.sync_outcome(self.clock.now(), &self.pending_path(&key));
        if let (SyncOutcome::Persisted { reason }, Kept::InMemoryOnly { path, error }) =
            (&mut outcome, &kept)
        {
            *reason = format!(
                "{reason} — NOT on disk (writing {} failed: {error}): held in memory only, lost if the daemon stops",
                path.display()
            );
        }
        (outcome, Some(event))
    }

    /// Attempts every diff that is due now, one after another.
    pub async fn retry_due(&self) -> Vec<PushEvent> {
        let due = self.lock().due(self.clock.now());
        let mut events = Vec::new();
        for key in due {
            if let Some(e) = self.attempt(&key).await {
                events.push(e);
            }
        }
        events
    }

    /// When the next attempt is due; `None` when nothing is scheduled
    /// (all delivered, given up or rejected).
    pub fn next_attempt_at(&self) -> Option<MonoTime> {
        self.lock().next_attempt_at()
    }

    /// Retries until nothing is scheduled: every diff delivered, rejected
    /// or given up. Bounded by the retry budget.
    pub async fn run_until_settled(&self) -> Vec<PushEvent> {
        let mut events = Vec::new();
        loop {
            events.extend(self.retry_due().await);
            match self.next_attempt_at() {
                None => return events,
                Some(at) => tokio::time::sleep_until(self.clock.instant(at)).await,
            }
        }
    }

    /// Gives every given-up diff a fresh budget, due now (say, when the
    /// ground link is back or the operator asks).
    pub fn rearm(&self) -> usize {
        let mut outbox = self.lock();
        let mut n = 0;
        for e in outbox.entries.values_mut() {
            if e.retry.exhausted() {
                e.retry.reset();
                n += 1;
            }
        }
        n
    }

    /// Every diff not yet acknowledged.
    pub fn status(&self) -> Vec<PendingStatus> {
        let outbox = self.lock();
        outbox
            .entries
            .iter()
            .map(|(k, e)| PendingStatus {
                key: k.clone(),
                mission_id: e.diff.mission_id.clone(),
                objects: e.diff.objects,
                attempts: e.retry.attempts(),
                next_attempt_at: e.retry.next_attempt_at(),
                gave_up: e.retry.exhausted(),
                last_failure: e.retry.last_failure().cloned(),
                durable: e.durable,
                path: outbox.path_of(k),
            })
            .collect()
    }
}
