//! The server's SQLite store: missions, map objects, and applied diffs.
//!
//! WAL with `synchronous=FULL`, so a committed diff survives power loss and
//! an acknowledged key is never forgotten. A diff's objects, its receipt
//! and its row in the application log are written in one transaction: the
//! key's row is the proof the diff was applied, and a repeated key finds it
//! and gets the stored receipt back. `applications` is an append-only log
//! with no uniqueness of its own, so a second application would show there
//! (the tests count it); `requests` counts every arrival of a key, answered
//! or not.
//!
//! One connection behind a mutex: writes are serialised anyway, and the
//! server is a reference, not a load target.

use std::path::Path;
use std::sync::{Arc, Mutex};

use mxd_core::mission::{Mission, MissionLimits, parse_json, to_json};
use rusqlite::{Connection, OptionalExtension, params};

use crate::model::{Bbox, DiffReceipt, MapObject, MapObjectsDiff, ObjectStatus, Position};

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS missions (
    id TEXT PRIMARY KEY,
    body TEXT NOT NULL,
    format TEXT NOT NULL,
    checked INTEGER NOT NULL,
    updated_unix_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS objects (
    id TEXT PRIMARY KEY,
    class TEXT NOT NULL,
    lat REAL NOT NULL,
    lon REAL NOT NULL,
    confidence REAL NOT NULL,
    first_seen_unix_ms INTEGER NOT NULL,
    last_seen_unix_ms INTEGER NOT NULL,
    status TEXT NOT NULL,
    source_mission TEXT NOT NULL,
    updated_by_key TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS objects_lat_lon ON objects (lat, lon);
CREATE TABLE IF NOT EXISTS diffs (
    key TEXT PRIMARY KEY,
    request TEXT NOT NULL,
    receipt TEXT NOT NULL,
    applied_unix_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS applications (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    key TEXT NOT NULL,
    applied_unix_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS requests (
    key TEXT PRIMARY KEY,
    count INTEGER NOT NULL
);
";

/// How a stored mission may be served.
#[derive(Clone, Debug, PartialEq)]
pub enum StoredMission {
    /// Validated when stored.
    Checked(Box<Mission>),
    /// Stored as given (`?unchecked=true`), for testing clients' own checks.
    Unchecked { body: String, format: MissionFormat },
}

#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum MissionFormat {
    Json,
    Plan,
}

impl MissionFormat {
    fn as_str(self) -> &'static str {
        match self {
            MissionFormat::Json => "json",
            MissionFormat::Plan => "plan",
        }
    }
}

/// The outcome of posting a diff.
#[derive(Clone, Debug, PartialEq)]
pub enum ApplyOutcome {
    Applied(DiffReceipt),
    /// The key was applied before; here is the same receipt.
    Replayed(DiffReceipt),
    /// The key was applied before with a different diff.
    Conflict {
        key: String,
    },
}

/// What the server knows about one idempotency key.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct KeyRecord {
    pub idempotency_key: String,
    /// Times a diff with this key arrived (answered or not).
    pub requests: u32,
    /// Times its objects were written: 1 once applied, never more.
    pub applications: u32,
    pub receipt: Option<DiffReceipt>,
}

#[derive(Clone, Debug)]
pub struct Db {
    conn: Arc<Mutex<Connection>>,
}

pub fn now_unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

impl Db {
    pub fn open(path: &Path) -> rusqlite::Result<Db> {
        let conn = Connection::open(path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        conn.execute_batch(SCHEMA)?;
        Ok(Db {
            conn: Arc::new(Mutex::new(conn)),
        })
    }

    fn with<T>(
        &self,
        f: impl FnOnce(&mut Connection) -> rusqlite::Result<T>,
    ) -> rusqlite::Result<T> {
        let mut conn = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        f(&mut conn)
    }

    pub fn put_mission(&self, id: &str, mission: &StoredMission) -> rusqlite::Result<()> {
        let (body, format, checked) = match mission {
            StoredMission::Checked(m) => (to_json(m), MissionFormat::Json, true),
            StoredMission::Unchecked { body, format } => (body.clone(), *format, false),
        };
        self.with(|c| {
            c.execute(
                "INSERT INTO missions (id, body, format, checked, updated_unix_ms)
                 VALUES (?1, ?2, ?3, ?4, ?5)
                 ON CONFLICT(id) DO UPDATE SET body = ?2, format = ?3, checked = ?4, updated_unix_ms = ?5",
                params![id, body, format.as_str(), checked, now_unix_ms() as i64],
            )
            .map(|_| ())
        })
    }

    /// `None` if there is no such mission. A checked mission is read back
    /// with no limits of the server's own: it passed them when stored.
    pub fn get_mission(&self, id: &str) -> rusqlite::Result<Option<StoredMission>> {
        let row = self.with(|c| {
            c.query_row(
                "SELECT body, format, checked FROM missions WHERE id = ?1",
                params![id],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, bool>(2)?,
                    ))
                },
            )
            .optional()
        })?;
        Ok(row.map(|(body, format, checked)| {
            let format = if format == "plan" {
                MissionFormat::Plan
            } else {
                MissionFormat::Json
            };
            if checked {
                let generous = MissionLimits {
                    max_waypoints: usize::MAX,
                    max_fence_vertices: usize::MAX,
                    max_alt_m: f64::MAX,
                    ..MissionLimits::default()
                };
                match parse_json(&body, &generous) {
                    Ok(m) => return StoredMission::Checked(Box::new(m)),
                    Err(_) => return StoredMission::Unchecked { body, format },
                }
            }
            StoredMission::Unchecked { body, format }
        }))
    }

    pub fn mission_ids(&self) -> rusqlite::Result<Vec<String>> {
        self.with(|c| {
            let mut st = c.prepare("SELECT id FROM missions ORDER BY id")?;
            st.query_map([], |r| r.get(0))?.collect()
        })
    }

    pub fn objects_in(&self, b: &Bbox) -> rusqlite::Result<Vec<MapObject>> {
        self.with(|c| {
            let mut st = c.prepare(
                "SELECT id, class, lat, lon, confidence, first_seen_unix_ms, last_seen_unix_ms,
                        status, source_mission
                 FROM objects WHERE lat BETWEEN ?1 AND ?2 AND lon BETWEEN ?3 AND ?4 ORDER BY id",
            )?;
            st.query_map(params![b.min_lat, b.max_lat, b.min_lon, b.max_lon], |r| {
                let status: String = r.get(7)?;
                Ok(MapObject {
                    id: r.get(0)?,
                    class: r.get(1)?,
                    position: Position {
                        lat: r.get(2)?,
                        lon: r.get(3)?,
                    },
                    confidence: r.get(4)?,
                    first_seen_unix_ms: r.get::<_, i64>(5)? as u64,
                    last_seen_unix_ms: r.get::<_, i64>(6)? as u64,
                    status: ObjectStatus::parse(&status).unwrap_or(ObjectStatus::Candidate),
                    source_mission: r.get(8)?,
                })
            })?
            .collect()
        })
    }

    /// Counts one arrival of `key`, in its own transaction so that it is
    /// counted even when the diff is then refused or the connection dropped.
    pub fn count_request(&self, key: &str) -> rusqlite::Result<()> {
        self.with(|c| {
            c.execute(
                "INSERT INTO requests (key, count) VALUES (?1, 1)
                 ON CONFLICT(key) DO UPDATE SET count = count + 1",
                params![key],
            )
            .map(|_| ())
        })
    }

    /// Applies `diff` under `key` in one transaction, or answers with the
    /// receipt stored for `key`.
    pub fn apply_diff(&self, key: &str, diff: &MapObjectsDiff) -> rusqlite::Result<ApplyOutcome> {
        let mut canonical = diff.clone();
        canonical.idempotency_key = Some(key.to_string());
        let request = serde_json::to_string(&canonical).unwrap_or_default();
        self.with(|c| {
            let tx = c.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
            let before: Option<(String, String)> = tx
                .query_row(
                    "SELECT request, receipt FROM diffs WHERE key = ?1",
                    params![key],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .optional()?;
            if let Some((stored_request, receipt)) = before {
                let same = serde_json::from_str::<MapObjectsDiff>(&stored_request)
                    .is_ok_and(|stored| stored == canonical);
                let receipt: DiffReceipt = serde_json::from_str(&receipt)
                    .map_err(|e| rusqlite::Error::ToSqlConversionFailure(Box::new(e)))?;
                return Ok(if same {
                    ApplyOutcome::Replayed(receipt)
                } else {
                    ApplyOutcome::Conflict {
                        key: key.to_string(),
                    }
                });
            }
            let applied_unix_ms = now_unix_ms();
            let mut receipt = DiffReceipt {
                idempotency_key: key.to_string(),
                mission_id: diff.mission_id.clone(),
                created: 0,
                updated: 0,
                stale: 0,
                applied_unix_ms,
            };
            for o in &diff.objects {
                let stored: Option<(i64, i64)> = tx
                    .query_row(
                        "SELECT first_seen_unix_ms, last_seen_unix_ms FROM objects WHERE id = ?1",
                        params![o.id],
                        |r| Ok((r.get(0)?, r.get(1)?)),
                    )
                    .optional()?;
                let first = o.first_seen_unix_ms as i64;
                let last = o.last_seen_unix_ms as i64;
                match stored {
                    None => {
                        tx.execute(
                            "INSERT INTO objects VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                            params![
                                o.id,
                                o.class,
                                o.position.lat,
                                o.position.lon,
                                o.confidence,
                                first,
                                last,
                                o.status.as_str(),
                                o.source_mission,
                                key
                            ],
                        )?;
                        receipt.created += 1;
                    }
                    Some((stored_first, stored_last)) if last >= stored_last => {
                        tx.execute(
                            "UPDATE objects SET class = ?2, lat = ?3, lon = ?4, confidence = ?5,
                                first_seen_unix_ms = ?6, last_seen_unix_ms = ?7, status = ?8,
                                source_mission = ?9, updated_by_key = ?10 WHERE id = ?1",
                            params![
                                o.id,
                                o.class,
                                o.position.lat,
                                o.position.lon,
                                o.confidence,
                                first.min(stored_first),
                                last,
                                o.status.as_str(),
                                o.source_mission,
                                key
                            ],
                        )?;
                        receipt.updated += 1;
                    }
                    Some((stored_first, _)) => {
                        tx.execute(
                            "UPDATE objects SET first_seen_unix_ms = ?2 WHERE id = ?1",
                            params![o.id, first.min(stored_first)],
                        )?;
                        receipt.stale += 1;
                    }
                }
            }
            let receipt_text = serde_json::to_string(&receipt).unwrap_or_default();
            tx.execute(
                "INSERT INTO diffs (key, request, receipt, applied_unix_ms) VALUES (?1, ?2, ?3, ?4)",
                params![key, request, receipt_text, applied_unix_ms as i64],
            )?;
            tx.execute(
                "INSERT INTO applications (key, applied_unix_ms) VALUES (?1, ?2)",
                params![key, applied_unix_ms as i64],
            )?;
            tx.commit()?;
            Ok(ApplyOutcome::Applied(receipt))
        })
    }

    pub fn key_record(&self, key: &str) -> rusqlite::Result<Option<KeyRecord>> {
        self.with(|c| {
            let requests: Option<u32> = c
                .query_row(
                    "SELECT count FROM requests WHERE key = ?1",
                    params![key],
                    |r| r.get(0),
                )
                .optional()?;
            let applications: u32 = c.query_row(
                "SELECT COUNT(*) FROM applications WHERE key = ?1",
                params![key],
                |r| r.get(0),
            )?;
            let receipt: Option<String> = c
                .query_row(
                    "SELECT receipt FROM diffs WHERE key = ?1",
                    params![key],
                    |r| r.get(0),
                )
                .optional()?;
            if requests.is_none() && applications == 0 && receipt.is_none() {
                return Ok(None);
            }
            Ok(Some(KeyRecord {
                idempotency_key: key.to_string(),
                requests: requests.unwrap_or(0),
                applications,
                receipt: receipt.and_then(|r| serde_json::from_str(&r).ok()),
            }))
        })
    }

    /// Every key ever received or applied, with its counts, by key.
    pub fn key_records(&self) -> rusqlite::Result<Vec<KeyRecord>> {
        let keys: Vec<String> = self.with(|c| {
            let mut st = c.prepare(
                "SELECT key FROM requests UNION SELECT key FROM applications ORDER BY 1",
            )?;
            st.query_map([], |r| r.get(0))?.collect()
        })?;
        let mut out = Vec::with_capacity(keys.len());
        for k in keys {
            if let Some(r) = self.key_record(&k)? {
                out.push(r);
            }
        }
        Ok(out)
    }
}
