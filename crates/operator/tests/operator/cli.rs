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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keygen_commands_and_exit_codes() {
    let dir = tempfile::tempdir().unwrap();
    let (key, public_key) = keygen(dir.path());
    let mut cfg = config(&dir.path().join("state"));
    cfg.operators = vec![AuthorizedOperator {
        id: "alice".into(),
        public_key,
    }];
    let d = Daemon::start(cfg, |c| match c.action() {
        Action::Abort => Err("nothing to abort on the ground".into()),
        _ => Ok("launching".into()),
    })
    .await;
    let url = d.url();
    let common = |cmd: &str| {
        args(&[
            cmd,
            &url,
            "--key",
            &key,
            "--operator",
            "alice",
            "--rationale",
            "checked",
        ])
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
    assert!(
        stdout(&out).contains("intact, 10 lines (9 accepted, 1 rejected"),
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
    assert!(stdout(&out).contains("line 10 is torn"), "{out:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_prints_events_live_and_resumes_after_a_daemon_restart() {
    let dir = tempfile::tempdir().unwrap();
    let state_dir = dir.path().join("state");
    let d = Daemon::start(config(&state_dir), accept_all).await;
    let addr = d.handle.local_addr();
    d.handle.publish(state(1)).await.unwrap();

    let mut child = Command::new(BIN)
        .args(["watch", &addr.to_string(), "--operator", "alice", "--json"])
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
