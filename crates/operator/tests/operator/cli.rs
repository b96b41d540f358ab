//! The `mxd-operator` binary end to end: keygen into the daemon's
//! configuration, signed commands with their exit codes, a live watch,
//! audit verification.

use std::io::{BufRead, BufReader};
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use mxd_operator::Action;
use mxd_operator::keys::AuthorizedOperator;

use crate::session::state;
use crate::util::*;

const BIN: &str = env!("CARGO_BIN_EXE_mxd-operator");

async fn run(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || Command::new(BIN).args(&args).output().unwrap())
        .await
        .unwrap()
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn keygen(dir: &Path) -> (String, String) {
    let key = dir.join("alice.key");
    let out = Command::new(BIN)
        .args([
            "keygen",
            "--out",
            key.to_str().unwrap(),
            "--operator",
            "alice",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let mode = std::fs::metadata(&key).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let text = stdout(&out);
    let public_key = text
        .lines()
        .find_map(|l| l.strip_prefix("public_key = "))
        .expect("a public_key line")
        .trim_matches('"')
        .to_string();
    assert!(
        text.contains("[[operator.operators]]") && text.contains("id = \"alice\""),
        "{text}"
    );
    (key.to_str().unwrap().to_string(), public_key)
}

/// Alice's fixed test key as a key file.
fn alice_key_file(dir: &std::path::Path) -> String {
    let path = dir.join("alice.key");
    mxd_operator::keys::write_key_file(&path, &key(ALICE)).unwrap();
    path.to_str().unwrap().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keygen_commands_and_exit_codes() {
    let dir = tempfile::tempdir().unwrap();
    let (key, public_key) = keygen(dir.path());
    let mut cfg = config(&dir.path().join("state"));
    cfg.operators = vec![AuthorizedOperator::new(
        "alice",
        public_key,
        mxd_operator::keys::Role::Command,
    )];
    let d = Daemon::start(cfg, |c| match c.action() {
        Action::Abort => Err("nothing to abort on the ground".into()),
        _ => Ok("launching".into()),
    })
    .await;
    let url = d.url();
    let common = |cmd: &str| {
        let mut a = args(&[
            cmd,
            &url,
            "--key",
            &key,
            "--operator",
            "alice",
            "--rationale",
            "checked",
        ]);
        match cmd {
            "launch" => a.extend(args(&["--mission-sha256", MISSION])),
            "ack-bit" => a.extend(args(&["--report", "report-1"])),
            _ => {}
        }
        a
    };

    let out = run(common("launch")).await;
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    assert!(
        stdout(&out).contains("accepted by the executor: launching"),
        "{out:?}"
    );
    assert!(stdout(&out).contains("audit line sha256"), "{out:?}");
    let counter_file = format!("{key}.counter");
    let first: u64 = std::fs::read_to_string(&counter_file)
        .unwrap()
        .trim()
        .parse()
        .unwrap();

    // A second run counts up from the state file and is accepted too.
    let out = run(common("rtl")).await;
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let second: u64 = std::fs::read_to_string(&counter_file)
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(second > first);

    let mut floor = common("override-battery");
    floor.extend(args(&["--floor", "12.5"]));
    let out = run(floor).await;
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let commands = d.commands();
    assert_eq!(
        commands.last().unwrap().action(),
        &Action::OverrideBattery { floor_pct: 12.5 }
    );

    let out = run(common("abort")).await;
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(
        stdout(&out).contains("rejected by the executor: nothing to abort"),
        "{out:?}"
    );

    let out = run(common("ack-bit")).await;
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    assert_eq!(d.commands().len(), 5);

    // Usage: no rationale.
    let out = run(args(&[
        "launch",
        &url,
        "--key",
        &key,
        "--operator",
        "alice",
    ]))
    .await;
    assert_eq!(out.status.code(), Some(2), "{out:?}");

    // Nobody listening.
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let dead_url = format!("ws://{}/", closed.local_addr().unwrap());
    drop(closed);
    let mut dead = common("launch");
    dead[1] = dead_url;
    let out = run(dead).await;
    assert_eq!(out.status.code(), Some(3), "{out:?}");

    // An operator the daemon does not know: refused at hello.
    let mut stranger = common("launch");
    stranger[5] = "mallory".into();
    let out = run(stranger).await;
    assert_eq!(out.status.code(), Some(3), "{out:?}");

    // A key others can read is refused before anything is sent.
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    let out = run(common("launch")).await;
    assert_eq!(out.status.code(), Some(5), "{out:?}");
    assert_eq!(d.commands().len(), 5);

    let audit = d.state_dir.join("audit.jsonl");
    d.stop().await;

    let out = run(args(&["audit-verify", audit.to_str().unwrap()])).await;
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    // The last line is the summary of refused input (Mallory's hello).
    assert!(
        stdout(&out).contains("intact, 11 lines in 1 segment(s) (9 accepted, 2 rejected"),
        "{out:?}"
    );

    let text = std::fs::read_to_string(&audit).unwrap();
    std::fs::write(&audit, text.replacen("launching", "launchinG", 1)).unwrap();
    let out = run(args(&["audit-verify", audit.to_str().unwrap()])).await;
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(
        stdout(&out).contains("TAMPERED: line 3 does not follow line 2"),
        "{out:?}"
    );

    std::fs::write(&audit, &text[..text.len() - 10]).unwrap();
    let out = run(args(&["audit-verify", audit.to_str().unwrap()])).await;
    assert_eq!(out.status.code(), Some(6), "{out:?}");
    assert!(stdout(&out).contains("line 11 is torn"), "{out:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_prints_events_live_and_resumes_after_a_daemon_restart() {
    let dir = tempfile::tempdir().unwrap();
    let state_dir = dir.path().join("state");
    let d = Daemon::start(config(&state_dir), accept_all).await;
    let addr = d.handle.local_addr();
    d.handle.publish(state(1)).await.unwrap();

    let alice_key = alice_key_file(dir.path());
    let mut child = Command::new(BIN)
        .args(["watch", &addr.to_string(), "--operator", "alice", "--json"])
        .args(["--key", &alice_key])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (tx, lines) = mpsc::channel::<String>();
    let out = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let wait_for = |needle: &str| {
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match lines.recv_timeout(left) {
                Ok(l) if l.contains(needle) => return l,
                Ok(_) => continue,
                Err(_) => panic!("watch never printed {needle}"),
            }
        }
    };
    let first = wait_for("\"seq\":1");
    assert!(first.contains("S1"), "{first}");
    d.handle.publish(state(2)).await.unwrap();
    wait_for("\"seq\":2");

    // The daemon restarts on the same address; the watch reconnects and resumes.
    d.stop().await;
    let mut cfg = config(&state_dir);
    cfg.listen = addr;
    let d = Daemon::start(cfg, accept_all).await;
    d.handle.publish(state(3)).await.unwrap();
    wait_for("disconnected");
    let resumed = wait_for("resume_from");
    assert!(resumed.contains("\"resume_from\":3"), "{resumed}");
    let third = wait_for("\"seq\":");
    assert!(
        third.contains("\"seq\":3") && third.contains("S3"),
        "{third}"
    );
    child.kill().unwrap();
    let _ = child.wait();
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn target_commands_are_signed_and_reach_the_executor_side() {
    let dir = tempfile::tempdir().unwrap();
    let (key, public_key) = keygen(dir.path());
    let mut cfg = config(&dir.path().join("state"));
    cfg.operators = vec![AuthorizedOperator::new(
        "alice",
        public_key,
        mxd_operator::keys::Role::Command,
    )];
    let d = Daemon::start(cfg, |c| match c.action() {
        Action::Follow { candidate_id } if candidate_id == "9" => {
            Err("candidate 9 is not proposed".into())
        }
        a => Ok(format!("{a} taken")),
    })
    .await;
    let url = d.url();
    let cmd = |name: &str, candidate: Option<&str>| {
        let mut a = args(&[
            name,
            &url,
            "--key",
            &key,
            "--operator",
            "alice",
            "--rationale",
            "seen on camera",
        ]);
        if let Some(c) = candidate {
            a.extend(args(&["--candidate", c]));
        }
        a
    };
    for (name, candidate, reply) in [
        ("confirm-target", Some("7"), "confirm_target(7) taken"),
        ("reject-target", Some("8"), "reject_target(8) taken"),
        ("follow", Some("7"), "follow(7) taken"),
        ("release", None, "release taken"),
    ] {
        let out = run(cmd(name, candidate)).await;
        assert_eq!(out.status.code(), Some(0), "{name}: {out:?}");
        assert!(
            stdout(&out).contains(&format!("accepted by the executor: {reply}")),
            "{name}: {out:?}"
        );
    }
    let actions: Vec<Action> = d.commands().iter().map(|c| c.action().clone()).collect();
    assert_eq!(
        actions,
        [
            Action::ConfirmTarget {
                candidate_id: "7".into()
            },
            Action::RejectTarget {
                candidate_id: "8".into()
            },
            Action::Follow {
                candidate_id: "7".into()
            },
            Action::Release,
        ]
    );
    // Refused by the executor side: exit 1, the reason shown.
    let out = run(cmd("follow", Some("9"))).await;
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(
        stdout(&out).contains("candidate 9 is not proposed"),
        "{out:?}"
    );
    // No candidate named: usage, nothing sent.
    let out = run(cmd("confirm-target", None)).await;
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    // An empty id is refused by the bridge (invalid_argument) before the executor.
    let out = run(cmd("reject-target", Some(""))).await;
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    assert!(stdout(&out).contains("[invalid_argument]"), "{out:?}");
    assert_eq!(d.commands().len(), 5);
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_shows_candidates_and_telemetry_in_local_time_and_units() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let url = d.url();
    let alice_key = alice_key_file(dir.path());
    let mut child = Command::new(BIN)
        .args(["watch", &url, "--operator", "alice"])
        .args(["--key", &alice_key])
        .env("TZ", "Asia/Kolkata")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (tx, lines) = mpsc::channel::<String>();
    let out = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut seen = Vec::new();
    let mut wait_for = |needle: &str| {
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match lines.recv_timeout(left) {
                Ok(l) => {
                    seen.push(l.clone());
                    if l.contains(needle) {
                        return l;
                    }
                }
                Err(_) => panic!("watch never printed {needle}; printed {seen:#?}"),
            }
        }
    };
    wait_for("connected");
    // 2026-12-24 21:31:05.360 UTC is 03:01:05.360 in India (UTC+05:30).
    let t = 1_798_147_865_360;
    d.handle
        .publish(mxd_operator::OutboundEvent::TargetCandidate(
            mxd_operator::events::TargetCandidate {
                candidate_id: "7".into(),
                class: "vehicle".into(),
                lat_deg: -35.362261,
                lon_deg: 149.16523,
                alt_amsl_m: None,
                confidence: 0.874,
                first_seen_ms: t - 3000,
                last_seen_ms: t,
                status: "candidate".into(),
            },
        ))
        .await
        .unwrap();
    let line = wait_for("target candidate 7");
    assert!(
        line.contains("vehicle at -35.362261, 149.165230; confidence 87 %, seen 03:01:02.360 to 03:01:05.360; proposed"),
        "{line}"
    );
    assert!(!line.contains(&t.to_string()), "{line}");
    let hint = wait_for("confirm-target");
    assert!(
        hint.contains(&format!("mxd-operator confirm-target {url} --candidate 7")),
        "{hint}"
    );
    d.handle.telemetry(mxd_operator::TelemetryOverlay {
        lat_deg: Some(-35.363261),
        lon_deg: Some(149.16523),
        alt_amsl_m: Some(596.3),
        alt_rel_m: Some(12.34),
        mode: Some("auto".into()),
        armed: true,
        battery_pct: Some(87.4),
        state: Some("FLY_MISSION".into()),
    });
    let status = wait_for("FLY_MISSION |");
    assert!(
        status.ends_with("FLY_MISSION | auto | ARMED | alt 12.3 m above home | battery 87 % | -35.363261, 149.165230"),
        "{status}"
    );
    assert!(
        !status.contains('\x1b'),
        "piped output has no terminal codes: {status:?}"
    );
    child.kill().unwrap();
    let _ = child.wait();
    d.stop().await;
}
