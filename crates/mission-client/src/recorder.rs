//! The flight's diff as it grows: every object created or changed during
//! one flight, by id, and the idempotency key that flight will be pushed
//! under.
//!
//! The key is made once, when the flight begins, from the mission id, the
//! wall clock and 64 random bits, so that two flights never share one and a
//! retried push always carries the same. It only uses `[A-Za-z0-9._-]`, as
//! mission ids do, because it also names the pending file.

use std::collections::BTreeMap;

use mxd_core::mission::MissionId;
use rand::{RngCore, SeedableRng};

use crate::model::{DIFF_FORMAT, MapObject, MapObjectError, MapObjectsDiff, VERSION};

pub(crate) fn now_unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// A fresh idempotency key for one flight of `mission`.
pub fn new_idempotency_key(mission: &MissionId, now_unix_ms: u64) -> String {
    let random = rand::rngs::SmallRng::from_os_rng().next_u64();
    format!("{}.{now_unix_ms}.{random:016x}", mission.0)
}

/// The objects one flight created or changed.
#[derive(Clone, Debug)]
pub struct FlightRecorder {
    mission_id: MissionId,
    key: String,
    started_unix_ms: u64,
    objects: BTreeMap<String, MapObject>,
}

impl FlightRecorder {
    /// A new flight of `mission_id`, with its own idempotency key.
    pub fn begin(mission_id: &MissionId) -> FlightRecorder {
        let now = now_unix_ms();
        FlightRecorder {
            mission_id: mission_id.clone(),
            key: new_idempotency_key(mission_id, now),
            started_unix_ms: now,
            objects: BTreeMap::new(),
        }
    }

    /// The key this flight's diff is pushed under.
    pub fn idempotency_key(&self) -> &str {
        &self.key
    }

    pub fn mission_id(&self) -> &MissionId {
        &self.mission_id
    }

    /// Records an object seen or changed. A later record of the same id
    /// replaces the earlier one but keeps the earliest `first_seen`. A bad
    /// object is refused and changes nothing.
    pub fn record(&mut self, object: MapObject) -> Result<(), MapObjectError> {
        object.check()?;
        let mut object = object;
        if let Some(before) = self.objects.get(&object.id) {
            object.first_seen_unix_ms = object.first_seen_unix_ms.min(before.first_seen_unix_ms);
        }
        self.objects.insert(object.id.clone(), object);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.objects.len()
    }

    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// The diff to push (possibly with no objects: the server then records
    /// that the flight happened and changed nothing).
    pub fn diff(&self) -> MapObjectsDiff {
        MapObjectsDiff {
            format: DIFF_FORMAT.to_string(),
            version: VERSION,
            idempotency_key: self.key.clone(),
            mission_id: self.mission_id.0.clone(),
            created_unix_ms: self.started_unix_ms,
            objects: self.objects.values().cloned().collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ObjectStatus, Position};

    fn object(id: &str, first: u64, last: u64) -> MapObject {
        MapObject {
            id: id.into(),
            class: "vehicle".into(),
            position: Position {
                lat: -35.36,
                lon: 149.16,
            },
            confidence: 0.8,
            first_seen_unix_ms: first,
            last_seen_unix_ms: last,
            status: ObjectStatus::Candidate,
            source_mission: "m".into(),
        }
    }

    #[test]
    fn keys_differ_per_flight_and_are_file_names() {
        let id = MissionId("survey-north".into());
        let a = FlightRecorder::begin(&id);
        let b = FlightRecorder::begin(&id);
        assert_ne!(a.idempotency_key(), b.idempotency_key());
        assert!(a.idempotency_key().starts_with("survey-north."));
        assert!(
            a.idempotency_key()
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || ".-_".contains(c))
        );
    }

    #[test]
    fn a_later_record_replaces_but_keeps_the_first_sighting() {
        let mut r = FlightRecorder::begin(&MissionId("m".into()));
        r.record(object("a", 100, 200)).unwrap();
        r.record(object("a", 300, 400)).unwrap();
        r.record(object("b", 1, 1)).unwrap();
        let d = r.diff();
        assert_eq!(d.objects.len(), 2);
        assert_eq!(d.objects[0].first_seen_unix_ms, 100);
        assert_eq!(d.objects[0].last_seen_unix_ms, 400);
        let mut bad = object("c", 1, 1);
        bad.confidence = f64::NAN;
        assert!(r.record(bad).is_err());
        assert_eq!(r.len(), 2);
    }
}
