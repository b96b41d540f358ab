//! How long a mission upload to the simulated vehicle takes, for 10, 100 and
//! 500 NAV_WAYPOINT items, over loopback UDP.
//!
//! The simulated ArduCopter answers every MISSION_ITEM_INT as soon as it
//! arrives (its 1 s re-request timer only matters when a frame is lost, and
//! no loss is injected), so speedup 1 measures the protocol round trips, not
//! sim time. Two figures per size, because the executor pays both: the
//! mission-only upload (`LinkHandle::upload_mission`: COUNT, one REQUEST and
//! ITEM per item, ACK) and the full `upload_plan`, which adds the
//! verification download (REQUEST_LIST, COUNT, one REQUEST and ITEM per
//! item, ACK) and compares every item. Reported as median [min–max] over
//! repeated uploads to one vehicle on one link, after one warm-up upload per
//! size. Run with `cargo bench -p mxd --bench mission_upload`.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use mxd_core::mission::{MissionPlan, PlanItem};
use mxd_core::position::{AltFrame, Location};
use mxd_link::{ConnectionSpec, Link, LinkConfig, LinkEvent, LinkHandle};
use mxd_sitl::{Endpoint, Profile, SimConfig};

/// Mission sizes and how many timed uploads of each kind per size.
const CASES: [(usize, usize); 3] = [(10, 51), (100, 21), (500, 11)];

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
                acceptance_radius_m: 2.0,
            }
        })
        .collect();
    MissionPlan {
        items,
        fences: Vec::new(),
        rally: Vec::new(),
    }
}

struct Spread {
    median_ms: f64,
    min_ms: f64,
    max_ms: f64,
}

fn spread(mut samples_ms: Vec<f64>) -> Spread {
    samples_ms.sort_by(f64::total_cmp);
    Spread {
        median_ms: samples_ms[samples_ms.len() / 2],
        min_ms: samples_ms[0],
        max_ms: samples_ms[samples_ms.len() - 1],
    }
}

fn show(items: usize, s: &Spread) -> String {
    format!(
        "{items} items {:.1} ms [{:.1}–{:.1}]",
        s.median_ms, s.min_ms, s.max_ms
    )
}

async fn verified_ms(link: &LinkHandle, plan: &MissionPlan) -> Result<f64> {
    let t0 = Instant::now();
    let report = link.upload_plan(plan).await?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    if !report.verified || report.mission_items != plan.items.len() {
        bail!(
            "upload_plan reported {report:?} for {} items",
            plan.items.len()
        );
    }
    Ok(ms)
}

async fn mission_only_ms(link: &LinkHandle, plan: &MissionPlan) -> Result<f64> {
    let t0 = Instant::now();
    link.upload_mission(&plan.items).await?;
    Ok(t0.elapsed().as_secs_f64() * 1e3)
}

async fn run() -> Result<()> {
    let mut sim_config = SimConfig::fast(Profile::ArduCopter);
    sim_config.speedup = 1.0;
    let sim = mxd_sitl::spawn(sim_config, Endpoint::UdpIn("127.0.0.1:0".parse()?)).await?;
    let spec = ConnectionSpec::parse(&format!("udpout:{}", sim.local_addr()))?;
    let (link, mut events) = Link::connect(&spec, LinkConfig::default()).await?;
    tokio::time::timeout(Duration::from_secs(10), async {
        while let Some(event) = events.recv().await {
            if matches!(event, LinkEvent::Up { .. }) {
                return Ok(());
            }
        }
        bail!("the link closed before the vehicle's first heartbeat")
    })
    .await
    .context("no heartbeat from the simulated vehicle within 10 s")??;
    let drain = tokio::spawn(async move { while events.recv().await.is_some() {} });

    let mut verified = Vec::new();
    let mut mission_only = Vec::new();
    for (items, runs) in CASES {
        let plan = plan(items);
        verified_ms(&link, &plan)
            .await
            .with_context(|| format!("warm-up upload of {items} items"))?;
        let (mut v, mut m) = (Vec::new(), Vec::new());
        for _ in 0..runs {
            v.push(verified_ms(&link, &plan).await?);
            m.push(mission_only_ms(&link, &plan).await?);
        }
        verified.push((items, spread(v)));
        mission_only.push((items, spread(m)));
    }
    let runs: Vec<String> = CASES.iter().map(|(_, r)| r.to_string()).collect();
    let line = |label: &str, cases: &[(usize, Spread)]| {
        let figures: Vec<String> = cases.iter().map(|(n, s)| show(*n, s)).collect();
        println!(
            "mission upload, {label} (ArduCopter sim, fast timing, speedup 1, loopback UDP, no loss): {} (median [min–max] of {} runs)",
            figures.join(", "),
            runs.join("/")
        );
    };
    line("verified by download (upload_plan)", &verified);
    line("mission only (upload_mission)", &mission_only);
    if let Some((n, s)) = mission_only.last() {
        println!(
            "mission upload: {:.2} ms per item mission only, {:.2} ms per item with verification, at {n} items",
            s.median_ms / *n as f64,
            verified.last().map_or(0.0, |(_, v)| v.median_ms) / *n as f64
        );
    }

    link.shutdown().await;
    drain.abort();
    let summary = sim.stop().await?;
    println!(
        "mission upload: the vehicle received {} and sent {} messages in {:.1} s",
        summary.rx_messages, summary.tx_messages, summary.wall_time_s
    );
    Ok(())
}

fn main() -> Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(run())
}
