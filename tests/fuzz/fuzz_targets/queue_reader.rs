//! The operator event queue's reader: `events.jsonl` as a crash, a bad disk
//! or an editor may leave it, replayed at start-up (torn tail cut, a bad
//! record quarantined and the rest salvaged).
#![no_main]

use libfuzzer_sys::fuzz_target;
use mxd_operator::disk::Disk;
use mxd_operator::queue::{EventQueue, QueueConfig};

fuzz_target!(|data: &[u8]| {
    let base = std::path::Path::new("/dev/shm")
        .is_dir()
        .then(|| std::path::PathBuf::from("/dev/shm"))
        .unwrap_or_else(std::env::temp_dir);
    let dir = base.join(format!("mxd-fuzz-queue-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("events.jsonl"), data).unwrap();
    let config = QueueConfig {
        capacity: 64,
        compact_after: 16,
    };
    if let Ok((queue, _)) = EventQueue::open_with(&dir, config, Disk::default()) {
        let last = queue.last_seq();
        assert!(
            queue.acked() <= last,
            "acked {} past the last seq {last}",
            queue.acked()
        );
        let _ = queue.events_after(0).count();
        drop(queue);
        // What it wrote back must open again without another repair.
        let (_, again) = EventQueue::open_with(&dir, config, Disk::default()).unwrap();
        assert!(
            again.is_none(),
            "the repaired queue needed a second repair: {again:?}"
        );
    }
});
