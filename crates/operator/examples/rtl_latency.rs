//! How long a signed RTL takes to reach the executor and come back decided:
//! `just attack`'s measuring stick (`tests/attack/attack_flood.py`).
//!
//! One signed, subscribing session; `--count` RTLs one after another, each
//! timed from the moment it is sent to its `command_result` from the
//! executor (the decision, whatever it is: the first RTL is obeyed, the rest
//! are "already returning"; the decision comes back after its audit lines
//! are on disk). Each sample's counter and unix send time are printed too,
//! so the daemon's log ("operator command", same counter) gives the time to
//! the executor itself. Counters are kept in memory (no fsync per sample):
//! this tool's key copy is its own. Heartbeats go on meanwhile, and any
//! LinkDegraded alert seen is counted. Prints one JSON line.
//!
//! `rtl_latency URL --operator ID --key FILE [--count N] [--gap-ms MS] [--label TEXT]`

use std::path::PathBuf;
use std::time::{Duration, Instant};

use mxd_operator::client::{Client, Signer};
use mxd_operator::events::Stage;
use mxd_operator::wire::{Hello, PROTOCOL_VERSION, ServerMessage};
use mxd_operator::{Action, OutboundEvent};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64) * p).ceil() as usize;
    sorted[i.clamp(1, sorted.len()) - 1]
}

#[tokio::main(flavor = "current_thread")]
async fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let url = args
        .get(1)
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("usage: rtl_latency URL --operator ID --key FILE"))?;
    let operator = arg(&args, "--operator").unwrap_or_else(|| "sitl-operator".into());
    let key = PathBuf::from(arg(&args, "--key").ok_or_else(|| anyhow::anyhow!("--key FILE"))?);
    let count: usize = arg(&args, "--count").map_or(Ok(100), |c| c.parse())?;
    let gap = Duration::from_millis(arg(&args, "--gap-ms").map_or(Ok(20), |c| c.parse())?);
    let label = arg(&args, "--label").unwrap_or_default();

    let signer = Signer::from_key_file(&key, operator.clone())?;
    let hello = Hello {
        v: PROTOCOL_VERSION,
        operator_id: operator,
        last_seq: None,
        subscribe: true,
    };
    // Under a flood the connection can be evicted before its hello is in:
    // it tries again, as a ground station would, and says how often.
    let connecting = Instant::now();
    let mut attempts = 0;
    let mut client = loop {
        attempts += 1;
        match Client::connect_signed(&url, hello.clone(), signer.signing_key()).await {
            Ok(c) => break c,
            Err(e) if attempts < 50 => {
                eprintln!("connect attempt {attempts}: {e}");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            Err(e) => return Err(e.into()),
        }
    };
    let connect_ms = connecting.elapsed().as_secs_f64() * 1000.0;
    // Sign for the vehicle that answered, as every ground station does.
    let signer = signer.with_vehicle(client.welcome().vehicle_id.clone());
    let mut samples = Vec::with_capacity(count);
    let mut sent_at = Vec::with_capacity(count);
    let mut counter = mxd_operator::server::unix_ms();
    let mut ended = None;
    let mut acked = 0;
    let (mut accepted, mut refused_at_bridge, mut degraded) = (0, 0, 0);
    let mut reasons = std::collections::BTreeMap::<String, usize>::new();
    for _ in 0..count {
        counter = (counter + 1).max(mxd_operator::server::unix_ms());
        let command = signer.sign_with(
            counter,
            mxd_operator::server::unix_ms(),
            Action::Rtl,
            "just attack: RTL latency",
        );
        let sent = Instant::now();
        let sent_unix_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        let result = match client.command(&command, Duration::from_secs(10)).await {
            Ok(r) => r,
            Err(e) => {
                // The flight ended (the daemon stops at DONE): report what was timed.
                ended = Some(e.to_string());
                break;
            }
        };
        samples.push(sent.elapsed().as_secs_f64() * 1000.0);
        sent_at.push(serde_json::json!({"counter": counter, "sent_unix_us": sent_unix_us}));
        if result.stage == Stage::Bridge {
            refused_at_bridge += 1;
        } else if result.accepted() {
            accepted += 1;
        }
        *reasons.entry(result.reason.clone()).or_default() += 1;
        // Whatever else came meanwhile: events acknowledged, alerts noted.
        let until = Instant::now() + gap;
        while let Some(m) = client
            .recv_timeout(until.saturating_duration_since(Instant::now()))
            .await?
        {
            if let ServerMessage::Event(e) = m {
                if e.seq <= acked {
                    continue;
                }
                acked = e.seq;
                if matches!(&e.event, OutboundEvent::Alert { message, .. } if message.contains("degraded"))
                {
                    degraded += 1;
                }
                if client.ack(e.seq).await.is_err() {
                    break;
                }
            }
        }
        if let Err(e) = client.heartbeat().await {
            ended = Some(e.to_string());
            break;
        }
    }
    client.close().await;
    let mut sorted = samples.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "{}",
        serde_json::json!({
            "label": label,
            "count": samples.len(),
            "p50_ms": percentile(&sorted, 0.50),
            "p99_ms": percentile(&sorted, 0.99),
            "max_ms": sorted.last().copied().unwrap_or(f64::NAN),
            "executor_accepted": accepted,
            "refused_at_bridge": refused_at_bridge,
            "degraded_alerts": degraded,
            "reasons": reasons,
            "sent": sent_at,
            "connect_attempts": attempts,
            "ended_early": ended,
            "connect_ms": connect_ms,
        })
    );
    Ok(())
}
