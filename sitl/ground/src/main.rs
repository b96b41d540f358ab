//! `mxd-ground`: the reference ground server on its own (`just ground`).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Result;
use clap::Parser;
use mxd_ground::{Fault, GroundConfig, GroundServer};

/// Missions and MapObjects over HTTP for the mission client, with fault
/// switches for tests (docs/ground-server.md).
#[derive(Parser, Debug)]
#[command(name = "mxd-ground", version)]
struct Args {
    /// The API's address.
    #[arg(long, default_value = "127.0.0.1:8700")]
    listen: SocketAddr,
    /// The fault-switch endpoint (PUT /fault); off unless given.
    #[arg(long)]
    admin: Option<SocketAddr>,
    /// The SQLite database (created if missing).
    #[arg(long, default_value = "ground.sqlite")]
    db: PathBuf,
    /// Load every *.json and *.plan mission in this folder at start.
    #[arg(long)]
    missions: Option<PathBuf>,
}

#[tokio::main]
async fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let args = Args::parse();
    let config = GroundConfig {
        listen: args.listen,
        admin_listen: args.admin,
        database: args.db.clone(),
        missions_dir: args.missions,
        mission_limits: Default::default(),
        fault: Fault::None,
    };
    let server = GroundServer::start(config).await?;
    println!("mxd-ground: API on http://{}", server.local_addr());
    if let Some(admin) = server.admin_addr() {
        println!("mxd-ground: fault switch on http://{admin}/fault");
    }
    println!("mxd-ground: database {}", args.db.display());
    tokio::signal::ctrl_c().await?;
    server.stop().await;
    Ok(())
}
