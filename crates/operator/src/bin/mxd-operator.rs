//! `mxd-operator`: the operator's command line, a thin shell over
//! `mxd_operator::client`, `mxd_operator::console` (what `watch` prints),
//! `mxd_operator::web` (the browser console) and `mxd_operator::audit`.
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
use mxd_operator::audit::{AuditAnchor, AuditError, verify_audit_to};
use mxd_operator::client::{Client, ClientError, Signer, WatchItem, Watcher};
use mxd_operator::command::Action;
use mxd_operator::console::Console;
use mxd_operator::keys::{generate_key, public_key_text, write_key_file};
use mxd_operator::web::{ConsoleConfig, ConsoleServer};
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
    /// The console in a browser: serves a page on localhost that shows the
    /// flight (map, state, health, BIT, alerts, events) and signs its
    /// button presses with the key here; open the address it prints.
    Console {
        /// ws://HOST:PORT/ or HOST:PORT of the daemon.
        url: String,
        /// The private key file (from keygen); its counter lives in FILE.counter.
        #[arg(long)]
        key: PathBuf,
        #[arg(long)]
        operator: String,
        /// Where to serve the page (keep it on loopback: the page can sign).
        #[arg(long, default_value = "127.0.0.1:8700")]
        listen: std::net::SocketAddr,
        /// A folder of map tiles Z/X/Y.png to draw under the map (none: a metric grid).
        #[arg(long)]
        tiles: Option<PathBuf>,
        /// How long a command waits for its result.
        #[arg(long, default_value = "10s", value_parser = humantime::parse_duration)]
        timeout: Duration,
    },
    /// Arm and take off with the mission the daemon holds; the signature
    /// names it (its file's SHA-256), so it launches that mission only.
    Launch {
        /// The mission file planned (hashed here).
        #[arg(
            long,
            value_name = "FILE",
            conflicts_with = "mission_sha256",
            required_unless_present = "mission_sha256"
        )]
        mission: Option<PathBuf>,
        /// Or its SHA-256, as the BIT report shows it.
        #[arg(long, value_name = "HEX")]
        mission_sha256: Option<String>,
        #[command(flatten)]
        common: CommandArgs,
    },
    /// Acknowledge a DEGRADED BIT report (the id `watch` shows).
    AckBit {
        #[arg(long, value_name = "ID")]
        report: String,
        #[command(flatten)]
        common: CommandArgs,
    },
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
    /// Check an audit log's hash chain (every segment); names the first bad line.
    AuditVerify {
        file: PathBuf,
        /// N:HEAD from an event's `audit` field: the log must hold line N
        /// with that hash.
        #[arg(long, value_name = "N:HEAD")]
        anchor: Option<AuditAnchor>,
    },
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
    /// The vehicle to sign for; by default the one that answers. Given,
    /// the command is signed for it whatever answers.
    #[arg(long, value_name = "ID")]
    vehicle: Option<String>,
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
        Cmd::Console {
            url,
            key,
            operator,
            listen,
            tiles,
            timeout,
        } => console(url, &key, operator, listen, tiles, timeout).await,
        Cmd::Launch {
            mission,
            mission_sha256,
            common,
        } => {
            let mission_sha256 = match (mission, mission_sha256) {
                (Some(path), _) => match std::fs::read(&path) {
                    Ok(bytes) => mxd_operator::command::mission_sha256(&bytes),
                    Err(e) => {
                        eprintln!("mission {}: {e}", path.display());
                        return ExitCode::from(LOCAL);
                    }
                },
                (None, Some(hash)) => hash.to_ascii_lowercase(),
                (None, None) => unreachable!("clap requires one"),
            };
            command(Action::Launch { mission_sha256 }, common).await
        }
        Cmd::AckBit { report, common } => {
            command(
                Action::AcknowledgeDegradedBit {
                    bit_report_id: report,
                },
                common,
            )
            .await
        }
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
        Cmd::AuditVerify { file, anchor } => audit_verify(&file, anchor.as_ref()),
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
    let vehicle = args
        .vehicle
        .clone()
        .unwrap_or_else(|| client.welcome().vehicle_id.clone());
    let signer = signer.with_vehicle(vehicle);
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

async fn console(
    url: String,
    key: &Path,
    operator: String,
    listen: std::net::SocketAddr,
    tiles: Option<PathBuf>,
    timeout: Duration,
) -> u8 {
    let signer = match Signer::from_key_file(key, &operator) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return client_code(&e);
        }
    };
    let server = match ConsoleServer::start(ConsoleConfig {
        url,
        signer,
        listen,
        tiles,
        command_timeout: timeout,
    })
    .await
    {
        Ok(s) => s,
        Err(e) => {
            eprintln!("console: {e}");
            return LOCAL;
        }
    };
    println!("console: open http://{}/", server.local_addr());
    let _ = std::io::stdout().flush();
    server.wait().await;
    CONNECTION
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

fn audit_verify(file: &Path, anchor: Option<&AuditAnchor>) -> u8 {
    match verify_audit_to(file, anchor) {
        Ok(s) => {
            let anchored = anchor.map_or(String::new(), |a| {
                format!("; line {} matches the anchor", a.n)
            });
            println!(
                "{}: intact, {} lines in {} segment(s) ({} accepted, {} rejected, {} notes); head sha256 {}{anchored}",
                file.display(),
                s.lines,
                s.segments,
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
