//! The operator state's writes, and a switch that makes the disk full.
//!
//! Every byte the server writes to its state folder (audit lines, queue
//! records, the replay counters) goes through [`Disk::write`], so a test
//! can make the disk fail exactly where a full SD card would: after a
//! byte budget, the bytes that fit are really written to the file and the
//! rest goes to `/dev/full`, whose `ENOSPC` is the error returned. The
//! code under test then sees a real partial write and a real error, not a
//! mock. Production code never sets the switch.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

const HEALTHY: u64 = u64::MAX;

/// The switch; cheap to clone, every clone is the same disk.
#[derive(Clone, Debug)]
pub struct Disk(Arc<AtomicU64>);

impl Default for Disk {
    fn default() -> Self {
        Disk(Arc::new(AtomicU64::new(HEALTHY)))
    }
}

impl PartialEq for Disk {
    fn eq(&self, other: &Disk) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl Disk {
    /// From now on only `bytes` more bytes fit; every write after that
    /// fails with `ENOSPC`.
    pub fn fill_after(&self, bytes: u64) {
        self.0.store(bytes, Ordering::SeqCst);
    }

    /// Room again.
    pub fn heal(&self) {
        self.0.store(HEALTHY, Ordering::SeqCst);
    }

    pub fn is_full(&self) -> bool {
        self.0.load(Ordering::SeqCst) != HEALTHY
    }

    /// Writes `bytes` to `file` within the budget.
    pub fn write(&self, file: &mut File, bytes: &[u8]) -> std::io::Result<()> {
        let budget = self.0.load(Ordering::SeqCst);
        if budget == HEALTHY {
            return file.write_all(bytes);
        }
        let fits = bytes.len().min(budget as usize);
        self.0.store(budget - fits as u64, Ordering::SeqCst);
        file.write_all(&bytes[..fits])?;
        if fits == bytes.len() {
            return Ok(());
        }
        let full = OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .and_then(|mut f| {
                f.write_all(&bytes[fits..])?;
                f.flush()
            });
        Err(full
            .err()
            .unwrap_or_else(|| std::io::Error::from_raw_os_error(28)))
    }
}

/// Moves an unreadable state file aside, beside itself, as
/// `NAME.WHAT-UNIXMS.EXT`, and makes the rename durable; returns the new
/// path. The file is kept for forensics, never deleted.
pub fn quarantine(path: &std::path::Path, what: &str) -> std::io::Result<std::path::PathBuf> {
    let to = quarantine_path(path, what);
    std::fs::rename(path, &to)?;
    sync_parent(path)?;
    Ok(to)
}

/// A free name beside `path` for its quarantined copy.
pub fn quarantine_path(path: &std::path::Path, what: &str) -> std::path::PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    let ms = crate::clock::unix_ms();
    let mut n = 0;
    loop {
        let suffix = if n == 0 {
            String::new()
        } else {
            format!("-{n}")
        };
        let to = path.with_file_name(format!("{stem}.{what}-{ms}{suffix}{ext}"));
        if !to.exists() {
            return to;
        }
        n += 1;
    }
}

/// Replaces `path` with `bytes` so a crash leaves the old or the new file.
pub(crate) fn write_atomically(
    path: &std::path::Path,
    bytes: &[u8],
    disk: &Disk,
) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    let written = File::create(&tmp).and_then(|mut file| {
        disk.write(&mut file, bytes)?;
        file.sync_all()
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path)?;
    sync_parent(path)
}

/// fsyncs the folder holding `path`, so a rename or creation in it is durable.
pub fn sync_parent(path: &std::path::Path) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    File::open(dir)?.sync_all()
}
