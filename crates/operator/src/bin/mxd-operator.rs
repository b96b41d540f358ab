//! `mxd-operator`: the operator's command line, a thin shell over
//! `mxd_operator::client` and `mxd_operator::audit`.
//!
//! Exit codes: 0 accepted (or the audit log is intact), 1 rejected (or the
//! log was tampered with), 2 usage, 3 connection failed or refused, 4 no
//! result in time, 5 a local file (key, counter) unusable, 6 the audit log's
//! last line is torn (a crash) and everything before it intact.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use mxd_operator::audit::{AuditError, verify_audit};
use mxd_operator::client::{Client, ClientError, Signer, WatchItem, Watcher};
use mxd_operator::command::Action;
use mxd_operator::events::OutboundEvent;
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
    /// Print events live; reconnects and resumes after drops.
    Watch {
        /// ws://HOST:PORT/ or HOST:PORT.
        url: String,
        #[arg(long)]
        operator: String,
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
    /// Check an audit log's hash chain; names the first bad line.
    AuditVerify { file: PathBuf },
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
            after,
            json,
        } => watch(&url, &operator, after, json).await,
        Cmd::Launch(c) => command(Action::Launch, c).await,
        Cmd::AckBit(c) => command(Action::AcknowledgeDegradedBit, c).await,
        Cmd::OverrideBattery { floor, common } => {
            command(Action::OverrideBattery { floor_pct: floor }, common).await
        }
        Cmd::Rtl(c) => command(Action::Rtl, c).await,
        Cmd::Abort(c) => command(Action::Abort, c).await,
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
    let mut client = match Client::connect(&args.url, hello).await {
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

fn describe(event: &OutboundEvent) -> String {
    match event {
        OutboundEvent::StateChanged { from, to } => format!("state {from} -> {to}"),
        OutboundEvent::BitReport { overall, lines } => {
            let mut s = format!("BIT {overall}");
            for l in lines {
                s.push_str(&format!(
                    "\n    {:<20} {:<9} {}",
                    l.item, l.verdict, l.reason
                ));
            }
            s
        }
        OutboundEvent::Alert {
            severity,
            alert,
            message,
        } => format!("alert {severity:?} {alert}: {message}"),
        OutboundEvent::HealthChanged {
            component,
            color,
            reason,
        } => format!("health {component} {color}: {reason}"),
        OutboundEvent::CommandResult {
            command_id,
            status,
            stage,
            reason,
        } => format!("command {command_id} {status:?} by {stage:?}: {reason}"),
        OutboundEvent::TargetCandidate(c) => format!(
            "target candidate {} {} at {:.6},{:.6} confidence {:.2} ({})",
            c.candidate_id, c.class, c.lat_deg, c.lon_deg, c.confidence, c.status
        ),
        OutboundEvent::Overflow { refused, kinds, .. } => {
            format!("OVERFLOW: {refused} events were refused while the queue was full: {kinds:?}")
        }
    }
}

async fn watch(url: &str, operator: &str, after: Option<u64>, json: bool) -> u8 {
    let mut watcher = Watcher::new(url, operator, after);
    let mut backoff = Duration::from_millis(250);
    loop {
        match watcher.next().await {
            Ok(item) => {
                backoff = Duration::from_millis(250);
                if json {
                    print_json(&item);
                    continue;
                }
                match item {
                    WatchItem::Connected(w) => {
                        println!(
                            "connected: resuming from seq {} (daemon has up to {}, acked {})",
                            w.resume_from, w.last_seq, w.acked
                        );
                        if let Some((a, b)) = w.skipped {
                            println!(
                                "note: seq {a}..={b} were acknowledged by another ground station and are not re-sent"
                            );
                        }
                        if w.refused_pending > 0 {
                            println!(
                                "OVERFLOW: {} events refused while the queue was full (report follows when there is room)",
                                w.refused_pending
                            );
                        }
                    }
                    WatchItem::Event(e) => {
                        println!("#{:<6} {} {}", e.seq, e.time_ms, describe(&e.event))
                    }
                    WatchItem::Telemetry(t) => {
                        let o = &t.overlay;
                        println!(
                            "        telemetry {} {} {} alt {:?} m battery {:?} %",
                            o.state.as_deref().unwrap_or("-"),
                            o.mode.as_deref().unwrap_or("-"),
                            if o.armed { "armed" } else { "disarmed" },
                            o.alt_rel_m,
                            o.battery_pct
                        );
                    }
                    WatchItem::CommandResult(r) => print_result(&r),
                    WatchItem::Disconnected(reason) => {
                        println!("disconnected ({reason}); reconnecting");
                    }
                }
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
