//! Uploads N waypoints to a vehicle through `LinkHandle`, one JSON line per run.
//!
//! The mxd side of the ArduPilot upload benchmark (`just bench-ardupilot`):
//! `verify` times `upload_plan` (upload, then the download that checks every
//! item), `noverify` times `upload_mission` (the same transfer without the
//! download). The link is opened once and the vehicle's HOME_POSITION awaited,
//! so each run is one upload on a warm link, as the executor does it. The
//! waypoints carry no acceptance radius: ArduCopter does not store one for
//! NAV_WAYPOINT (it reads back 0), which the verification would report.
//!
//! `cargo run --release -p mxd-link --example upload_client -- CONNECT SIZES RUNS verify|noverify`
//! (SIZES comma-separated, e.g. `10,100,500`; RUNS uploads of each).

use std::time::{Duration, Instant};

use mxd_core::mission::plan::{MissionPlan, PlanItem};
use mxd_core::position::{AltFrame, Location};
use mxd_link::{ConnectionSpec, Link, LinkConfig, LinkEvent};

fn plan(items: usize) -> MissionPlan {
    let home = (-35.363261, 149.165230);
    let items = (0..items)
        .map(|i| {
            let (row, col) = ((i / 25) as f64, (i % 25) as f64);
            PlanItem::Waypoint {
                waypoint_id: u32::try_from(i + 1).ok(),
                location: Location::new(
                    home.0 + row * 4.0e-5,
                    home.1 + col * 4.0e-5,
                    30.0,
                    AltFrame::Relative,
                ),
                hold: Duration::ZERO,
                acceptance_radius_m: 0.0,
            }
        })
        .collect();
    MissionPlan {
        items,
        fences: Vec::new(),
        rally: Vec::new(),
    }
}

fn usage() -> ! {
    eprintln!("usage: upload_client CONNECT SIZES RUNS verify|noverify");
    std::process::exit(2)
}

#[tokio::main]
async fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 4 {
        usage()
    }
    let spec = ConnectionSpec::parse(&args[0]).unwrap_or_else(|e| {
        eprintln!("upload_client: {}: {e}", args[0]);
        std::process::exit(2)
    });
    let sizes: Vec<usize> = args[1]
        .split(',')
        .map(|s| s.parse().unwrap_or_else(|_| usage()))
        .collect();
    let runs: usize = args[2].parse().unwrap_or_else(|_| usage());
    let verify = match args[3].as_str() {
        "verify" => true,
        "noverify" => false,
        _ => usage(),
    };
    let mut config = LinkConfig::default();
    // For the benchmark's stream-rate comparison only: no telemetry streams asked for.
    if std::env::var_os("UPLOAD_CLIENT_NO_STREAMS").is_some() {
        config.streams.clear();
    }
    let (link, mut events) = Link::connect(&spec, config).await.unwrap_or_else(|e| {
        eprintln!("upload_client: {e}");
        std::process::exit(1)
    });
    let up = tokio::time::timeout(Duration::from_secs(30), async {
        while let Some(e) = events.recv().await {
            if matches!(e, LinkEvent::Up { .. }) {
                return true;
            }
        }
        false
    })
    .await;
    if up != Ok(true) {
        eprintln!("upload_client: no vehicle heartbeat on {} in 30 s", args[0]);
        std::process::exit(1)
    }
    tokio::spawn(async move { while events.recv().await.is_some() {} });
    // Let the stream requests settle and HOME_POSITION arrive, as in a flight.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let client = if verify { "mxd" } else { "mxd-noverify" };
    for items in sizes.iter().flat_map(|n| std::iter::repeat_n(*n, runs)) {
        let plan = plan(items);
        let t0 = Instant::now();
        let ok = if verify {
            link.upload_plan(&plan)
                .await
                .map(|_| ())
                .map_err(|e| e.to_string())
        } else {
            link.upload_mission(&plan.items)
                .await
                .map_err(|e| e.to_string())
        };
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        match ok {
            Ok(()) => println!("{{\"client\": \"{client}\", \"items\": {items}, \"ms\": {ms:.2}}}"),
            Err(e) => println!(
                "{{\"client\": \"{client}\", \"items\": {items}, \"ms\": {ms:.2}, \"error\": {:?}}}",
                e
            ),
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    link.shutdown().await;
}
