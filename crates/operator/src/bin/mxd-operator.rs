//! `mxd-operator`: the operator's command line, a thin shell over
//! `mxd_operator::client`, `mxd_operator::console` (what `watch` prints)
//! and `mxd_operator::audit`.
//!
//! Exit codes: 0 accepted (or the audit log is intact), 1 rejected (or the
//! log was tampered with), 2 usage, 3 connection failed or refused, 4 no
//! result in time, 5 a local file (key, counter) unusable, 6 the audit log's
//! last line is torn (a crash) and everything before it intact.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use mxd_operator::audit::{AuditError, verify_audit};
use mxd_operator::client::{Client, ClientError, Signer, WatchItem, Watcher};
use mxd_operator::command::Action;
use mxd_operator::console::Console;
use mxd_operator::keys::{generate_key, public_key_text, write_key_file};
use mxd_operator::wire::{CommandResult, Hello, PROTOCOL_VERSION};

const ACCEPTED: u8 = 0;
const REJECTED: u8 = 1;
const CONNECTION: u8 = 3;
const TIMEOUT: u8 = 4;
const LOCAL: u8 = 5;
const TORN: u8 = 6;

#[derive(Parser, Debug)]
#[command(
    name = "mxd-operator",
    about = "Operator console for the mxd daemon: keys, signed commands, live events, audit checks",
    after_help = "Exit codes: 0 accepted / intact, 1 rejected / tampered, 2 usage, 3 connection failed, \
                  4 no result in time, 5 key or counter file unusable, 6 audit log's last line torn"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Write a new private key (mode 0600) and print the line for the daemon's config.
    Keygen {
        #[arg(long)]
        out: PathBuf,
        /// The operator id to print in the config line.
        #[arg(long, default_value = "operator")]
        operator: String,
    },
    /// Print events live (local time, units, the commands that answer each
    /// target candidate) under a telemetry line redrawn in place on a
    /// terminal; reconnects and resumes after drops.
    Watch {
        /// ws://HOST:PORT/ or HOST:PORT.
        url: String,
        #[arg(long)]
        operator: String,
        /// The operator's private key file: the session is signed with it.
        #[arg(long)]
        key: PathBuf,
        /// Resume after this seq instead of everything the daemon holds.
        #[arg(long)]
        after: Option<u64>,
        /// Print each message as its JSON.
        #[arg(long)]
        json: bool,
    },
    /// Arm and take off.
    Launch(CommandArgs),
    /// Acknowledge a DEGRADED BIT report.
    AckBit(CommandArgs),
    /// Lower the battery land-now floor for this flight.
    OverrideBattery {
        #[arg(long, value_name = "PCT")]
        floor: f64,
        #[command(flatten)]
        common: CommandArgs,
    },
    /// Return to launch now.
    Rtl(CommandArgs),
    /// Stop the mission: return to launch and land.
    Abort(CommandArgs),
    /// Fly to a target candidate `watch` showed, then resume the route.
    ConfirmTarget(TargetArgs),
    /// Say a target candidate is not a target.
    RejectTarget(TargetArgs),
    /// Follow a target candidate (in FLY_MISSION).
    Follow(TargetArgs),
    /// Stop following and resume the mission.
    Release(CommandArgs),
    /// Check an audit log's hash chain; names the first bad line.
    AuditVerify { file: PathBuf },
}

#[derive(Args, Debug)]
struct TargetArgs {
    /// The candidate's id, as `watch` shows it ("target candidate ID: …").
    #[arg(long, value_name = "ID")]
    candidate: String,
    #[command(flatten)]
    common: CommandArgs,
}

#[derive(Args, Debug)]
struct CommandArgs {
    /// ws://HOST:PORT/ or HOST:PORT.
    url: String,
    /// The private key file (from keygen); its counter lives in FILE.counter.
    #[arg(long)]
    key: PathBuf,
    #[arg(long)]
    operator: String,
    /// Why: recorded in the audit log.
    #[arg(long)]
    rationale: String,
    /// How long to wait for the result.
    #[arg(long, default_value = "10s", value_parser = humantime::parse_duration)]
    timeout: Duration,
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> ExitCode {
    let cli = Cli::parse();
    ExitCode::from(match cli.command {
        Cmd::Keygen { out, operator } => keygen(&out, &operator),
        Cmd::Watch {
            url,
            operator,
            key,
            after,
            json,
        } => watch(&url, &operator, &key, after, json).await,
        Cmd::Launch(c) => command(Action::Launch, c).await,
        Cmd::AckBit(c) => command(Action::AcknowledgeDegradedBit, c).await,
        Cmd::OverrideBattery { floor, common } => {
            command(Action::OverrideBattery { floor_pct: floor }, common).await
        }
        Cmd::Rtl(c) => command(Action::Rtl, c).await,
        Cmd::Abort(c) => command(Action::Abort, c).await,
        Cmd::ConfirmTarget(t) => {
            let candidate_id = t.candidate;
            command(Action::ConfirmTarget { candidate_id }, t.common).await
        }
        Cmd::RejectTarget(t) => {
            let candidate_id = t.candidate;
            command(Action::RejectTarget { candidate_id }, t.common).await
        }
        Cmd::Follow(t) => {
            let candidate_id = t.candidate;
            command(Action::Follow { candidate_id }, t.common).await
        }
        Cmd::Release(c) => command(Action::Release, c).await,
        Cmd::AuditVerify { file } => audit_verify(&file),
    })
}

fn keygen(out: &Path, operator: &str) -> u8 {
    let key = match generate_key() {
        Ok(k) => k,
        Err(e) => {
            eprintln!("keygen: no randomness from the operating system: {e}");
            return LOCAL;
        }
    };
    if let Err(e) = write_key_file(out, &key) {
        eprintln!("keygen: {e}");
        return LOCAL;
    }
    eprintln!(
        "wrote {} (mode 0600); add this to the daemon's configuration:",
        out.display()
    );
    println!("[[operator.operators]]");
    println!("id = {operator:?}");
    println!("public_key = {:?}", public_key_text(&key.verifying_key()));
    ACCEPTED
}

fn client_code(e: &ClientError) -> u8 {
    match e {
        ClientError::Connect { .. } | ClientError::Refused { .. } | ClientError::Closed(_) => {
            CONNECTION
        }
        ClientError::Protocol(_) => CONNECTION,
        ClientError::Timeout(_) => TIMEOUT,
        ClientError::Key(_) | ClientError::Counter { .. } => LOCAL,
    }
}

async fn command(action: Action, args: CommandArgs) -> u8 {
    let signer = match Signer::from_key_file(&args.key, &args.operator) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return client_code(&e);
        }
    };
    let hello = Hello {
        v: PROTOCOL_VERSION,
        operator_id: args.operator.clone(),
        last_seq: None,
        subscribe: false,
    };
    let mut client = match Client::connect_signed(&args.url, hello, signer.signing_key()).await {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{e}");
            return client_code(&e);
        }
    };
    // Signed after connecting, so the time stamp is fresh when it arrives.
    let signed = match signer.sign(action, &args.rationale) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return client_code(&e);
        }
    };
    let result = client.command(&signed, args.timeout).await;
    client.close().await;
    match result {
        Ok(r) => {
            print_result(&r);
            if r.accepted() { ACCEPTED } else { REJECTED }
        }
        Err(e) => {
            eprintln!("{} {}: {e}", signed.action, signed.id());
            client_code(&e)
        }
    }
}

fn print_result(r: &CommandResult) {
    let stage = match r.stage {
        mxd_operator::events::Stage::Bridge => "operator bridge",
        mxd_operator::events::Stage::Executor => "executor",
    };
    let verdict = if r.accepted() { "accepted" } else { "rejected" };
    let code = r
        .code
        .as_deref()
        .map(|c| format!(" [{c}]"))
        .unwrap_or_default();
    println!(
        "{} {verdict} by the {stage}{code}: {}",
        r.command_id, r.reason
    );
    if let Some(h) = &r.audit_hash {
        println!("audit line sha256 {h}");
    }
}

async fn watch(url: &str, operator: &str, key: &Path, after: Option<u64>, json: bool) -> u8 {
    let key = match mxd_operator::keys::read_key_file(key) {
        Ok(k) => k,
        Err(e) => {
            eprintln!("{e}");
            return LOCAL;
        }
    };
    let mut watcher = Watcher::with_key(url, operator, after, key);
    let mut console = Console::new(
        std::io::stdout().is_terminal(),
        &mxd_operator::client::normalise_url(url),
        operator,
    );
    let mut out = std::io::stdout();
    let mut backoff = Duration::from_millis(250);
    loop {
        match watcher.next().await {
            Ok(item) => {
                backoff = Duration::from_millis(250);
                if json {
                    print_json(&item);
                    continue;
                }
                let text = match item {
                    WatchItem::Connected(w) => {
                        let mut text = format!(
                            "connected: resuming from seq {} (daemon has up to {}, acked {})",
                            w.resume_from, w.last_seq, w.acked
                        );
                        if let Some((a, b)) = w.skipped {
                            text.push_str(&format!(
                                "\nnote: seq {a}..={b} were acknowledged by another ground station and are not re-sent"
                            ));
                        }
                        if w.refused_pending > 0 {
                            text.push_str(&format!(
                                "\nOVERFLOW: {} events refused while the queue was full (report follows when there is room)",
                                w.refused_pending
                            ));
                        }
                        console.message(&text)
                    }
                    WatchItem::Event(e) => console.event(&e),
                    WatchItem::Telemetry(t) => console.telemetry(&t),
                    WatchItem::CommandResult(r) => console.command_result(&r),
                    WatchItem::Disconnected(reason) => {
                        console.message(&format!("disconnected ({reason}); reconnecting"))
                    }
                };
                let _ = out.write_all(text.as_bytes());
                let _ = out.flush();
            }
            Err(ClientError::Refused { code, reason }) => {
                eprintln!("the daemon refused: {reason} ({code})");
                return CONNECTION;
            }
            Err(e) => {
                eprintln!("{e}; retrying in {backoff:?}");
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        }
    }
}

fn print_json(item: &WatchItem) {
    let text = match item {
        WatchItem::Connected(w) => serde_json::to_string(w),
        WatchItem::Event(e) => serde_json::to_string(e),
        WatchItem::Telemetry(t) => serde_json::to_string(t),
        WatchItem::CommandResult(r) => serde_json::to_string(r),
        WatchItem::Disconnected(reason) => {
            serde_json::to_string(&serde_json::json!({ "disconnected": reason }))
        }
    };
    println!("{}", text.unwrap_or_default());
}

fn audit_verify(file: &Path) -> u8 {
    match verify_audit(file) {
        Ok(s) => {
            println!(
                "{}: intact, {} lines ({} accepted, {} rejected, {} notes); head sha256 {}",
                file.display(),
                s.lines,
                s.accepted,
                s.rejected,
                s.notes,
                s.head
            );
            ACCEPTED
        }
        Err(e @ AuditError::TornLastLine { .. }) => {
            println!("{}: {e}; every line before it verifies", file.display());
            TORN
        }
        Err(e @ AuditError::Io { .. }) => {
            eprintln!("{e}");
            LOCAL
        }
        Err(e) => {
            println!("{}: TAMPERED: {e}", file.display());
            REJECTED
        }
    }
}
