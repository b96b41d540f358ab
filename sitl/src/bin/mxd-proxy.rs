//! `mxd-proxy`: a lossy MAVLink proxy (see `mxd_sitl::proxy`).
//!
//! `mxd-proxy --listen tcp:127.0.0.1:5800 --upstream tcp:127.0.0.1:5760 --loss 0.2`
//! Commands on stdin: `outage on`, `outage off`, `loss TO FROM`, `stats`.
//! Prints the counters every `--report` interval and on exit (SIGINT, SIGTERM).

use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use mxd_sitl::proxy::{Proxy, ProxyConfig, ProxyEndpoint, ProxyHandle};
use tokio::io::{AsyncBufReadExt, BufReader};

#[derive(Parser, Debug)]
#[command(about = "A MAVLink proxy that drops whole frames, per direction, from a seed")]
struct Args {
    /// Where clients connect: tcp:HOST:PORT or udp:HOST:PORT.
    #[arg(long)]
    listen: String,
    /// The vehicle: tcp:HOST:PORT or udp:HOST:PORT (same transport as --listen).
    #[arg(long)]
    upstream: String,
    /// Loss probability both ways unless --loss-to-vehicle / --loss-from-vehicle say otherwise.
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    #[arg(long)]
    loss_to_vehicle: Option<f64>,
    #[arg(long)]
    loss_from_vehicle: Option<f64>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// How often to print the counters (0 s: only on exit).
    #[arg(long, default_value = "10s", value_parser = humantime::parse_duration)]
    report: Duration,
}

fn print_stats(proxy: &ProxyHandle) {
    let s = proxy.stats();
    println!(
        "to vehicle {} frames, {} dropped ({} in outage); from vehicle {} frames, {} dropped ({} in outage); {} connections",
        s.to_vehicle.frames,
        s.to_vehicle.dropped,
        s.to_vehicle.dropped_in_outage,
        s.from_vehicle.frames,
        s.from_vehicle.dropped,
        s.from_vehicle.dropped_in_outage,
        s.connections
    );
}

fn command(proxy: &ProxyHandle, line: &str) -> Result<()> {
    let words: Vec<&str> = line.split_whitespace().collect();
    match words.as_slice() {
        [] => {}
        ["outage", "on"] => proxy.set_outage(true),
        ["outage", "off"] => proxy.set_outage(false),
        ["loss", to, from] => {
            let to: f64 = to.parse().with_context(|| format!("loss {to:?}"))?;
            let from: f64 = from.parse().with_context(|| format!("loss {from:?}"))?;
            proxy.set_loss(to, from)?;
        }
        ["stats"] => print_stats(proxy),
        _ => bail!("unknown command {line:?} (outage on|off, loss TO FROM, stats)"),
    }
    Ok(())
}

#[tokio::main]
async fn main() -> Result<()> {
    let args = Args::parse();
    let listen = ProxyEndpoint::parse(&args.listen).map_err(anyhow::Error::msg)?;
    let upstream = ProxyEndpoint::parse(&args.upstream).map_err(anyhow::Error::msg)?;
    let proxy = Proxy::spawn(ProxyConfig {
        listen,
        upstream,
        loss_to_vehicle: args.loss_to_vehicle.unwrap_or(args.loss),
        loss_from_vehicle: args.loss_from_vehicle.unwrap_or(args.loss),
        seed: args.seed,
    })
    .await
    .with_context(|| format!("starting the proxy on {}", args.listen))?;
    println!(
        "mxd-proxy: {} -> {}",
        proxy.local_addr(),
        proxy.upstream_addr()
    );
    let mut lines = BufReader::new(tokio::io::stdin()).lines();
    let mut stdin_open = true;
    let period = if args.report.is_zero() {
        Duration::from_secs(86_400)
    } else {
        args.report
    };
    let mut report = tokio::time::interval(period);
    report.tick().await;
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("installing the SIGTERM handler")?;
    loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => break,
            _ = term.recv() => break,
            _ = report.tick() => if !args.report.is_zero() { print_stats(&proxy) },
            line = lines.next_line(), if stdin_open => match line {
                Ok(Some(l)) => if let Err(e) = command(&proxy, &l) { eprintln!("mxd-proxy: {e:#}") },
                _ => stdin_open = false,
            },
        }
    }
    print_stats(&proxy);
    proxy.shutdown().await;
    Ok(())
}
