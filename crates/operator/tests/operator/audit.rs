//! The audit chain against tampering and crashes, and the record of a
//! real session.

use std::fs;
use std::path::Path;

use mxd_operator::Action;
use mxd_operator::audit::{AuditError, AuditKind, AuditLog, AuditRecord, verify_audit};
use mxd_operator::events::Stage;
use serde_json::Value;

use crate::util::*;

fn record(i: u64) -> AuditRecord {
    AuditRecord {
        time_ms: 1_000 + i,
        kind: AuditKind::Command,
        stage: Some(Stage::Bridge),
        accepted: Some(i.is_multiple_of(2)),
        command_id: None,
        operator_id: Some("alice".into()),
        counter: Some(i),
        timestamp_ms: Some(1_000 + i),
        command: Some(launch()),
        rationale: Some(format!("reason {i}")),
        reason: format!("decision {i}"),
        code: None,
        detail: None,
        late: None,
    }
}

/// A five-line log; returns its lines.
fn five_lines(path: &Path) -> Vec<String> {
    let (mut log, recovered) = AuditLog::open(path, 0).unwrap();
    assert!(recovered.is_none());
    for i in 1..=5 {
        log.append(&record(i)).unwrap();
    }
    drop(log);
    let text = fs::read_to_string(path).unwrap();
    text.lines().map(str::to_string).collect()
}

fn write_lines(path: &Path, lines: &[String]) {
    fs::write(path, lines.join("\n") + "\n").unwrap();
}

#[test]
fn an_intact_log_verifies_and_reopens_where_it_left_off() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    five_lines(&path);
    let s = verify_audit(&path).unwrap();
    assert_eq!((s.lines, s.accepted, s.rejected, s.notes), (5, 2, 3, 0));
    let (mut log, _) = AuditLog::open(&path, 0).unwrap();
    assert_eq!(log.head(), s.head);
    let head = log.append(&record(6)).unwrap();
    let s = verify_audit(&path).unwrap();
    assert_eq!((s.lines, s.head), (6, head));
    let first: Value =
        serde_json::from_str(fs::read_to_string(&path).unwrap().lines().next().unwrap()).unwrap();
    assert_eq!(first["n"], 1);
    assert_eq!(first["prev"], mxd_operator::audit::GENESIS);
}

#[test]
fn an_edited_byte_is_found_at_the_next_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    let mut lines = five_lines(&path);
    lines[1] = lines[1].replace("decision 2", "decision 3");
    write_lines(&path, &lines);
    match verify_audit(&path) {
        Err(AuditError::BrokenChain { line, .. }) => assert_eq!(line, 3),
        other => panic!("{other:?}"),
    }
    // A byte that breaks the JSON is found at its own line.
    let mut lines = five_lines(&dir.path().join("b.jsonl"));
    lines[3].replace_range(0..1, "[");
    write_lines(&path, &lines);
    match verify_audit(&path) {
        Err(AuditError::BadLine { line, .. }) => assert_eq!(line, 4),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_deleted_or_inserted_line_is_found() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    let mut lines = five_lines(&path);
    lines.remove(2);
    write_lines(&path, &lines);
    let err = verify_audit(&path).unwrap_err();
    assert!(
        matches!(err, AuditError::Misnumbered { line: 3, found: 4 }),
        "{err}"
    );
    assert!(err.to_string().contains("line 3"), "{err}");

    let mut lines = five_lines(&dir.path().join("c.jsonl"));
    lines.remove(0);
    write_lines(&path, &lines);
    assert!(matches!(
        verify_audit(&path),
        Err(AuditError::Misnumbered { line: 1, found: 2 })
    ));

    let mut lines = five_lines(&dir.path().join("d.jsonl"));
    let copy = lines[1].clone();
    lines.insert(2, copy);
    write_lines(&path, &lines);
    assert!(matches!(
        verify_audit(&path),
        Err(AuditError::Misnumbered { line: 3, found: 2 })
    ));
}

#[test]
fn swapped_lines_are_found() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    let mut lines = five_lines(&path);
    lines.swap(1, 2);
    write_lines(&path, &lines);
    assert!(matches!(
        verify_audit(&path),
        Err(AuditError::Misnumbered { line: 2, found: 3 })
    ));
    // Renumbered to hide the swap: the chain still breaks.
    let mut lines = five_lines(&dir.path().join("e.jsonl"));
    lines.swap(1, 2);
    lines[1] = lines[1].replacen("\"n\":3", "\"n\":2", 1);
    lines[2] = lines[2].replacen("\"n\":2", "\"n\":3", 1);
    write_lines(&path, &lines);
    assert!(matches!(
        verify_audit(&path),
        Err(AuditError::BrokenChain { line: 2, .. })
    ));
}

#[test]
fn a_cut_in_a_line_is_a_torn_tail_which_reopening_repairs_and_keeps() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    five_lines(&path);
    let bytes = fs::read(&path).unwrap();
    let cut = bytes.len() - 20;
    fs::write(&path, &bytes[..cut]).unwrap();
    match verify_audit(&path) {
        Err(AuditError::TornLastLine { line, bytes }) => {
            assert_eq!(line, 5);
            assert!(bytes > 0);
        }
        other => panic!("{other:?}"),
    }
    let (mut log, recovered) = AuditLog::open(&path, 7).unwrap();
    assert!(matches!(
        recovered,
        Some(mxd_operator::audit::AuditRecovery::TornTail { .. })
    ));
    log.append(&record(6)).unwrap();
    let s = verify_audit(&path).unwrap();
    assert_eq!((s.lines, s.notes), (6, 1));
    let text = fs::read_to_string(&path).unwrap();
    let note: Value = serde_json::from_str(text.lines().nth(4).unwrap()).unwrap();
    assert_eq!(note["kind"], "torn_tail_recovered");
    assert!(note["detail"].as_str().is_some_and(|d| !d.is_empty()));
}

#[test]
fn a_log_that_does_not_verify_is_moved_aside_and_a_new_chain_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    let mut lines = five_lines(&path);
    lines.remove(1);
    write_lines(&path, &lines);
    let (_log, recovered) = AuditLog::open(&path, 42).unwrap();
    let Some(mxd_operator::audit::AuditRecovery::ChainRestarted { moved_to, reason }) = recovered
    else {
        panic!("{recovered:?}")
    };
    assert!(reason.contains("line 2"), "{reason}");
    assert_eq!(
        fs::read_to_string(&moved_to).unwrap(),
        lines.join("\n") + "\n"
    );
    let s = verify_audit(&path).unwrap();
    assert_eq!((s.lines, s.notes), (1, 1));
}

#[test]
fn a_flipped_byte_or_garbage_restarts_the_chain_and_an_empty_log_is_a_new_one() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    five_lines(&path);
    let mut bytes = fs::read(&path).unwrap();
    let line_3: usize = bytes
        .split(|&b| b == b'\n')
        .take(2)
        .map(|l| l.len() + 1)
        .sum();
    bytes[line_3 + 3] ^= 0x01;
    let garbage = b"\x00\xff not an audit log\n".to_vec();
    for (what, content) in [("flipped byte", bytes), ("garbage", garbage)] {
        fs::write(&path, &content).unwrap();
        let (_log, recovered) = AuditLog::open(&path, 42).unwrap();
        let Some(mxd_operator::audit::AuditRecovery::ChainRestarted { moved_to, .. }) = recovered
        else {
            panic!("{what}: {recovered:?}")
        };
        assert_eq!(fs::read(&moved_to).unwrap(), content, "{what}: kept whole");
        let s = verify_audit(&path).unwrap();
        assert_eq!((s.lines, s.notes), (1, 1), "{what}");
    }
    fs::write(&path, b"").unwrap();
    let (mut log, recovered) = AuditLog::open(&path, 42).unwrap();
    assert!(recovered.is_none());
    log.append(&record(1)).unwrap();
    assert_eq!(verify_audit(&path).unwrap().lines, 1);
}

#[test]
fn a_failed_append_is_cut_back_and_the_chain_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    let disk = mxd_operator::disk::Disk::default();
    let (mut log, _) = AuditLog::open_with(&path, 0, disk.clone()).unwrap();
    log.append(&record(1)).unwrap();
    let good = fs::read(&path).unwrap();
    disk.fill_after(17);
    let err = log.append(&record(2)).unwrap_err();
    assert!(err.to_string().contains("No space left"), "{err}");
    assert_eq!(fs::read(&path).unwrap(), good, "no torn line left");
    disk.heal();
    log.append(&record(3)).unwrap();
    assert_eq!(verify_audit(&path).unwrap().lines, 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_is_audited_and_results_carry_anchors_that_catch_a_cut_tail() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), |c| match c.action() {
        Action::Abort => Err("nothing to abort on the ground".into()),
        _ => Ok("ok".into()),
    })
    .await;
    let alice = signer(dir.path(), "alice", ALICE);
    let mut c = d.client("alice").await;
    let launch = signed(&alice, 1, launch());
    let accepted = c.command(&launch, RESULT_TIMEOUT).await.unwrap();
    let replay = c.command(&launch, RESULT_TIMEOUT).await.unwrap();
    let abort = c
        .command(&signed(&alice, 2, Action::Abort), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(accepted.accepted() && !replay.accepted() && !abort.accepted());
    assert_eq!(abort.stage, Stage::Executor);
    let path = d.state_dir.join("audit.jsonl");
    d.stop().await;

    let text = fs::read_to_string(&path).unwrap();
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let summary: Vec<(String, bool, Option<u64>)> = lines
        .iter()
        .map(|l| {
            (
                l["stage"].as_str().unwrap().to_string(),
                l["accepted"].as_bool().unwrap(),
                l["counter"].as_u64(),
            )
        })
        .collect();
    assert_eq!(
        summary,
        [
            ("bridge".into(), true, Some(1)),
            ("executor".into(), true, Some(1)),
            ("bridge".into(), false, Some(1)),
            ("bridge".into(), true, Some(2)),
            ("executor".into(), false, Some(2)),
        ]
    );
    let abort_line = &lines[4];
    assert_eq!(abort_line["command"], serde_json::json!({"kind": "abort"}));
    assert_eq!(abort_line["rationale"], "test rationale");
    assert_eq!(abort_line["reason"], "nothing to abort on the ground");
    assert_eq!(
        abort_line["command_id"],
        serde_json::json!({"operator_id": "alice", "counter": 2})
    );
    assert!(abort_line["time_ms"].as_u64().is_some());

    let s = verify_audit(&path).unwrap();
    assert_eq!(Some(&s.head), abort.audit_hash.as_ref());
    // Cutting whole lines off the end leaves a valid chain, but the head no
    // longer matches the anchor the ground station kept.
    let mut kept: Vec<&str> = text.lines().collect();
    kept.pop();
    fs::write(&path, kept.join("\n") + "\n").unwrap();
    let s = verify_audit(&path).unwrap();
    assert_ne!(Some(&s.head), abort.audit_hash.as_ref());
}

/// Past `segment_bytes` the log continues in a new file; the chain runs
/// across segments, opening reads only the newest (a damaged old segment
/// does not stop the daemon), and the verifier reads them all.
#[test]
fn the_log_rotates_and_the_chain_continues_across_segments() {
    use mxd_operator::audit::{AuditAnchor, segments, verify_audit_to};
    use mxd_operator::disk::Disk;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    let (mut log, _) = AuditLog::open_segmented(&path, 0, Disk::default(), 4096).unwrap();
    let mut anchors = Vec::new();
    for i in 1..=60 {
        log.append(&record(i)).unwrap();
        anchors.push(log.anchor());
    }
    drop(log);
    let segs = segments(&path).unwrap();
    assert!(segs.len() >= 3, "{segs:?}");
    assert_eq!(segs[0].0, 1);
    assert!(
        segs.iter()
            .all(|(_, p)| fs::metadata(p).unwrap().len() < 4096 + 1024),
        "{segs:?}"
    );
    let s = verify_audit(&path).unwrap();
    assert_eq!((s.lines, s.segments), (60, segs.len() + 1));
    for a in &anchors {
        verify_audit_to(&path, Some(a)).unwrap();
    }

    // Reopening goes on from the newest segment.
    let (mut log, recovered) = AuditLog::open_segmented(&path, 0, Disk::default(), 4096).unwrap();
    assert!(recovered.is_none());
    assert_eq!(log.anchor(), anchors[59]);
    log.append(&record(61)).unwrap();
    drop(log);

    // Damage in the oldest segment: start-up does not read it (no chain
    // restart), the verifier names the line.
    let oldest = &segs[0].1;
    let text = fs::read_to_string(oldest).unwrap();
    fs::write(oldest, text.replacen("decision 2", "decision X", 1)).unwrap();
    let (log, recovered) = AuditLog::open_segmented(&path, 0, Disk::default(), 4096).unwrap();
    assert!(recovered.is_none(), "{recovered:?}");
    assert_eq!(log.anchor().n, 61);
    drop(log);
    match verify_audit(&path) {
        Err(AuditError::BrokenChain { line: 3, .. }) => {}
        other => panic!("{other:?}"),
    }
    // An anchor written N:HASH parses back.
    let a: AuditAnchor = anchors[9].to_string().parse().unwrap();
    assert_eq!(a, anchors[9]);
}

/// Start-up reads the active file, not the whole chain; a lone file whose
/// head does not begin the chain (cut at its top, or its `prev` not a
/// hash) is a broken log, not one to append to (found by the fuzzer).
#[test]
fn a_lone_log_whose_first_line_does_not_follow_genesis_restarts_the_chain() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("audit.jsonl");
    five_lines(&path);
    let text = fs::read_to_string(&path).unwrap();
    let cut: String = text.lines().skip(2).map(|l| format!("{l}\n")).collect();
    let not_a_hash = text
        .lines()
        .next()
        .unwrap()
        .replacen("\"prev\":\"0", "\"prev\":\"'", 1)
        + "\n";
    for (what, content) in [("cut at its top", cut), ("prev not a hash", not_a_hash)] {
        fs::write(&path, &content).unwrap();
        let (_log, recovered) = AuditLog::open(&path, 42).unwrap();
        assert!(
            matches!(
                recovered,
                Some(mxd_operator::audit::AuditRecovery::ChainRestarted { .. })
            ),
            "{what}: {recovered:?}"
        );
        assert_eq!(verify_audit(&path).unwrap().lines, 1, "{what}");
    }
}
