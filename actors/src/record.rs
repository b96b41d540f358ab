//! The flight record on disk: which mission the vehicle holds, so a
//! restarted executor (actor panic, daemon SIGKILL) adopts the flight
//! against it (`mxd_core::executor::on_board` says why and how it is read).
//!
//! Every write is a whole new file, fsync'd, renamed over the old one and
//! the folder fsync'd: a crash leaves the old record or the new one, never
//! half of one. The upload's record is written before the upload is sent.
//! A record that cannot be read is not an error here: the executor then
//! reads the vehicle's mission instead.

use std::io::Write;
use std::path::{Path, PathBuf};

use mxd_core::executor::on_board::{FlightRecord, OnBoard, RECORD_VERSION};
use mxd_core::mission::MissionId;

/// The record of one mission's flight, as last written.
#[derive(Debug)]
pub struct RecordStore {
    path: PathBuf,
    last: FlightRecord,
}

impl RecordStore {
    /// The store at `path` for `mission`, and the record found there
    /// (`Ok(None)`: none; `Err`: unreadable, with why).
    pub fn open(
        path: PathBuf,
        mission: &MissionId,
    ) -> (RecordStore, Result<Option<FlightRecord>, String>) {
        let read = read(&path);
        let last = match &read {
            Ok(Some(r)) if r.mission_id == *mission && r.version == RECORD_VERSION => r.clone(),
            _ => FlightRecord {
                version: RECORD_VERSION,
                mission_id: mission.clone(),
                on_board: None,
                uploading: None,
            },
        };
        (RecordStore { path, last }, read)
    }

    /// The vehicle verifiably holds `on_board`; no upload is under way.
    pub fn on_board(&mut self, on_board: OnBoard) -> std::io::Result<()> {
        self.last.on_board = Some(on_board);
        self.last.uploading = None;
        self.write()
    }

    /// `uploading` is about to be sent to the vehicle.
    pub fn uploading(&mut self, uploading: OnBoard) -> std::io::Result<()> {
        self.last.uploading = Some(uploading);
        self.write()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write(&self) -> std::io::Result<()> {
        let text = serde_json::to_vec(&self.last).map_err(std::io::Error::other)?;
        let dir = self.path.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir)?;
        let tmp = self.path.with_extension("json.tmp");
        {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&text)?;
            f.sync_all()?;
        }
        std::fs::rename(&tmp, &self.path)?;
        std::fs::File::open(dir)?.sync_all()
    }
}

fn read(path: &Path) -> Result<Option<FlightRecord>, String> {
    match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| format!("{}: {e}", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(format!("{}: {e}", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_corrupt_record_reads_as_unreadable_and_is_replaced_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flight-record.json");
        std::fs::write(&path, b"{\"version\": 1, \"mission_id\": ").unwrap();
        let id = MissionId("m".into());
        let (store, read) = RecordStore::open(path.clone(), &id);
        assert!(read.is_err(), "{read:?}");
        assert_eq!(store.last.on_board, None);
        store.write().unwrap();
        let (_, again) = RecordStore::open(path, &id);
        assert_eq!(again.unwrap().unwrap().mission_id, id);
    }
}
