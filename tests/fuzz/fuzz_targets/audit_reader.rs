//! The audit log's readers: `mxd audit verify` over any file, and the
//! daemon's start-up open, which repairs a torn tail and must leave a log
//! that verifies.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mxd_operator::audit::{AuditLog, verify_audit};
use mxd_operator::disk::Disk;

fuzz_target!(|data: &[u8]| {
    let base = std::path::Path::new("/dev/shm")
        .is_dir()
        .then(|| std::path::PathBuf::from("/dev/shm"))
        .unwrap_or_else(std::env::temp_dir);
    let dir = base.join(format!("mxd-fuzz-audit-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("audit.jsonl");
    std::fs::write(&path, data).unwrap();
    let _ = verify_audit(&path);
    if let Ok((log, _)) = AuditLog::open_with(&path, 1_798_156_800_000, Disk::default()) {
        drop(log);
        if let Err(e) = verify_audit(&path) {
            panic!("the log the daemon opened does not verify: {e}");
        }
    }
});
