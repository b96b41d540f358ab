//! `mxd-sim`: run one simulated vehicle on a UDP or TCP endpoint until Ctrl-C.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use mxd_sitl::{Endpoint, Profile, Scenario, SimConfig, Timing};

#[derive(Debug, Parser)]
#[command(
    name = "mxd-sim",
    about = "Simulated ArduPilot/PX4 vehicle for mxd integration tests"
)]
struct Args {
    /// copter | plane | px4
    #[arg(long, default_value = "copter")]
    profile: Profile,
    /// ardupilot (real boot-to-ready times) | fast (2 s)
    #[arg(long, default_value = "ardupilot")]
    timing: Timing,
    /// Sim seconds per wall second ("inf" = as fast as possible).
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Fault-injection scenario (TOML, see sitl/README.md).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Home as LAT,LON,ALT_AMSL (default CMAC -35.363261,149.165230,584).
    #[arg(long)]
    home: Option<String>,
    /// Start GPS time at 2026-01-01 instead of the host clock, so two runs
    /// with one seed send identical bytes.
    #[arg(long)]
    fixed_clock: bool,
    #[arg(long, conflicts_with_all = ["udp_in", "tcp"])]
    udp_out: Option<std::net::SocketAddr>,
    #[arg(long, conflicts_with_all = ["udp_out", "tcp"])]
    udp_in: Option<std::net::SocketAddr>,
    #[arg(long, conflicts_with_all = ["udp_out", "udp_in"])]
    tcp: Option<std::net::SocketAddr>,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .init();
    let args = Args::parse();
    let mut cfg = SimConfig::new(args.profile);
    cfg.timing = args.timing;
    cfg.speedup = args.speedup;
    cfg.seed = args.seed;
    if !args.fixed_clock {
        // Like ArduPilot SITL: GPS time starts at the host's clock.
        cfg.boot_unix_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(mxd_sitl::config::DEFAULT_BOOT_UNIX_US);
    }
    if let Some(path) = &args.scenario {
        cfg.scenario = Scenario::from_file(path)?;
    }
    if let Some(h) = &args.home {
        let parts: Vec<f64> = h
            .split(',')
            .map(|p| p.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("--home {h:?}: expected LAT,LON,ALT"))?;
        let [lat, lon, alt] = parts[..] else {
            anyhow::bail!("--home {h:?}: expected three numbers LAT,LON,ALT");
        };
        cfg.home = mxd_sitl::GeoPoint {
            lat_deg: lat,
            lon_deg: lon,
            alt_amsl_m: alt,
        };
    }
    let endpoint = match (args.udp_out, args.udp_in, args.tcp) {
        (Some(a), _, _) => Endpoint::UdpOut(a),
        (_, Some(a), _) => Endpoint::UdpIn(a),
        (_, _, Some(a)) => Endpoint::TcpListen(a),
        _ => Endpoint::UdpOut("127.0.0.1:14550".parse()?),
    };
    let handle = mxd_sitl::spawn(cfg, endpoint).await?;
    tracing::info!(addr = %handle.local_addr(), ?endpoint, "mxd-sim running");
    eprintln!("mxd-sim: {:?} on {}", endpoint, handle.local_addr());
    tokio::signal::ctrl_c().await?;
    let s = handle.stop().await?;
    eprintln!(
        "mxd-sim: stopped after {:.1} sim-s ({:.1} wall-s), rx {} tx {}",
        s.sim_time_s, s.wall_time_s, s.rx_messages, s.tx_messages
    );
    Ok(())
}
