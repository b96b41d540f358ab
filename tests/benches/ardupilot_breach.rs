//! Fence crossing -> RTL on real ArduCopter SITL, mxd and ArduPilot's own
//! fence side by side, on the same polygon (the breach scenario's inclusion
//! fence).
//!
//! mxd: each sample is one flight of the breach scenario through the whole
//! daemon (a ground station repositions the copter out of the fence between
//! waypoints 3 and 4), read from the flight's tlog. The crossing is where
//! the reported track crosses the fence edge, interpolated between the last
//! GLOBAL_POSITION_INT inside and the first outside (50 Hz while armed), in
//! the vehicle's time (`time_boot_ms`); the response ends at mxd's
//! COMMAND_LONG NAV_RETURN_TO_LAUNCH on the wire. Its two parts are kept
//! apart: the wait for the first outside sample is vehicle time (the stream
//! period, whatever the speed-up), mxd's reaction from that sample to the
//! RTL is mxd's own wall time (both as they crossed mxd's socket). Their sum
//! is what a real vehicle would see, SITL's speed-up not scaling it.
//!
//! ArduPilot: one SITL with FENCE_ENABLE=1, FENCE_ACTION=1 (RTL), FENCE_TYPE=4
//! and the polygon uploaded as its fence; a ground station flies it across
//! the edge and back in GUIDED again and again. The response ends at the
//! first HEARTBEAT showing RTL (asked for at 50 Hz), placed in vehicle time
//! at the first GLOBAL_POSITION_INT after it (so up to 20 ms late): all of
//! it is the autopilot's own time, which SITL's speed-up does not distort.
//!
//! Run by `just bench-ardupilot`: `BENCH_BREACH_FLIGHTS` mxd flights
//! (default 30, `BENCH_BREACH_PARALLEL` at a time, default 3) and
//! `BENCH_FENCE_CROSSINGS` of ArduPilot's fence (default 30), at SITL
//! speed-up 4.

#[path = "../tests/util.rs"]
mod util;

#[path = "../tests/autopilots.rs"]
mod autopilots;

#[path = "../tests/scenarios.rs"]
mod scenarios;

#[path = "../tests/judge.rs"]
mod judge;

use std::path::Path;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};
use mxd_core::executor::Variant;
use mxd_core::geofence::FenceSet;
use mxd_core::intent::Intent;
use mxd_core::mission::build::build_plan;
use mxd_core::position::LatLon;
use mxd_core::telemetry::FlightMode;
use mxd_link::frame::FrameParser;
use mxd_link::telemetry::StreamRate;
use mxd_link::tlog::read_tlog;
use mxd_link::{CommandReply, ConnectionSpec, Link, LinkConfig};
use mxd_sitl_runner::sitl::SitlVehicle;

use autopilots::{RealSitl, RealVehicle};
use scenarios::{Peer, PushOut, Scenario, fly_on};

const PUSH_TO: LatLon = LatLon {
    lat_deg: -35.3585,
    lon_deg: 149.1667,
};
const ALT_M: f64 = 30.0;

struct Frame {
    unix_us: u64,
    compid: u8,
    msg: MavMessage,
}

fn frames(path: &Path) -> Vec<Frame> {
    let records = read_tlog(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = Vec::new();
    for r in records {
        let mut parser = FrameParser::new();
        parser.push(&r.frame);
        while let Some(frame) = parser.next_frame() {
            if let Ok((h, msg)) = frame.result {
                out.push(Frame {
                    unix_us: r.unix_us,
                    compid: h.component_id,
                    msg,
                });
            }
        }
    }
    out
}

/// One GLOBAL_POSITION_INT from the autopilot.
#[derive(Copy, Clone)]
struct Fix {
    /// Index in the frames.
    at: usize,
    unix_us: u64,
    boot_ms: f64,
    p: LatLon,
    airborne: bool,
}

fn fixes(frames: &[Frame]) -> Vec<Fix> {
    frames
        .iter()
        .enumerate()
        .filter_map(|(at, f)| match &f.msg {
            MavMessage::GLOBAL_POSITION_INT(p) if f.compid == 1 => Some(Fix {
                at,
                unix_us: f.unix_us,
                boot_ms: f64::from(p.time_boot_ms),
                p: LatLon::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7),
                airborne: p.relative_alt > 2_000,
            }),
            _ => None,
        })
        .collect()
}

/// The point a fraction `f` of the way from `a` to `b`.
fn lerp(a: LatLon, b: LatLon, f: f64) -> LatLon {
    LatLon::new(
        a.lat_deg + (b.lat_deg - a.lat_deg) * f,
        a.lon_deg + (b.lon_deg - a.lon_deg) * f,
    )
}

/// The fraction of the way from `inside` to `outside` where the fence edge is.
fn edge_fraction(fences: &FenceSet, inside: LatLon, outside: LatLon) -> f64 {
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..40 {
        let mid = (lo + hi) / 2.0;
        if fences.check_point(lerp(inside, outside, mid)).is_ok() {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (lo + hi) / 2.0
}

/// Every airborne crossing from inside to outside: (the inside fix, the
/// first outside fix, the crossing in vehicle ms).
fn crossings(fences: &FenceSet, fixes: &[Fix]) -> Vec<(Fix, Fix, f64)> {
    fixes
        .windows(2)
        .filter(|w| {
            w[1].airborne
                && fences.check_point(w[0].p).is_ok()
                && fences.check_point(w[1].p).is_err()
        })
        .map(|w| {
            let f = edge_fraction(fences, w[0].p, w[1].p);
            (w[0], w[1], w[0].boot_ms + f * (w[1].boot_ms - w[0].boot_ms))
        })
        .collect()
}

/// One mxd flight: (crossing -> first outside sample in vehicle ms, that
/// sample -> RTL on the wire in wall ms, the sample period there in ms).
fn mxd_sample(flown: &util::Flown) -> (f64, f64, f64) {
    let fences = FenceSet::new(&flown.mission().fences);
    let frames = frames(&flown.result.report_dir.join("flight.tlog"));
    let fixes = fixes(&frames);
    let &(inside, outside, crossed) = crossings(&fences, &fixes)
        .first()
        .unwrap_or_else(|| panic!("the tlog shows no crossing\n{}", flown.describe()));
    let rtl = frames[outside.at..]
        .iter()
        .find(|f| {
            f.compid == 191
                && matches!(&f.msg, MavMessage::COMMAND_LONG(c)
                    if c.command == MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH)
        })
        .unwrap_or_else(|| {
            panic!(
                "no RTL on the wire after the crossing\n{}",
                flown.describe()
            )
        });
    (
        outside.boot_ms - crossed,
        (rtl.unix_us - outside.unix_us) as f64 / 1000.0,
        outside.boot_ms - inside.boot_ms,
    )
}

/// ArduPilot's own fence: crossing -> HEARTBEAT in RTL, vehicle ms, per crossing.
async fn ardupilot_fence(mission: mxd_core::mission::Mission, n: usize) -> Vec<f64> {
    let set = FenceSet::new(&mission.fences);
    let sitl = RealSitl::start(RealVehicle::ArduCopter, autopilots::SPEEDUP);
    let tlog = std::env::temp_dir().join(format!("mxd-bench-fence-{}.tlog", std::process::id()));
    let mut config = LinkConfig {
        default_system_id: 255,
        fixed_system_id: true,
        component_id: 190,
        tlog_path: Some(tlog.clone()),
        ..LinkConfig::default()
    };
    config.streams.push(StreamRate {
        message_id: 0,
        rate_hz: 50.0,
        armed_rate_hz: None,
        only_from: None,
    });
    let spec = ConnectionSpec::parse(&sitl.connection()).expect("connection");
    let (link, _events) = Link::connect(&spec, config).await.expect("link");
    let mut telemetry = link.telemetry();
    tokio::time::timeout(
        Duration::from_secs(120),
        telemetry.wait_for(|t| t.position.is_some()),
    )
    .await
    .expect("a position within 120 s")
    .expect("telemetry");
    let home = telemetry.borrow().position.expect("position");
    let home = LatLon::new(home.lat_deg, home.lon_deg);
    // Where the line from home to the scenario's push-out point crosses the
    // edge; the ground station flies 25 m either side of it.
    let f = edge_fraction(&set, home, PUSH_TO);
    let edge = lerp(home, PUSH_TO, f);
    let metres = home.distance_m(&PUSH_TO);
    let step = 25.0 / metres;
    let inside = lerp(home, PUSH_TO, f - step);
    let outside = lerp(home, PUSH_TO, f + step);
    eprintln!(
        "ArduPilot fence: edge at {:.6},{:.6}, {:.0} m from home",
        edge.lat_deg,
        edge.lon_deg,
        metres * f
    );
    let plan = build_plan(&mission, Variant::Multirotor);
    link.upload_plan(&plan).await.expect("fence upload");
    let param = |name: &str, value: f32| {
        let link = &link;
        let name = mxd_link::param::ParamName::new(name).expect("param name");
        async move {
            link.set_param(&name, value).await.expect("param set");
        }
    };
    param("FENCE_TYPE", 4.0).await;
    param("FENCE_ACTION", 1.0).await;
    let retry = |intent: Intent| {
        let link = &link;
        async move {
            for _ in 0..60 {
                if link.command(intent).await == CommandReply::Accepted {
                    return;
                }
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
            panic!("{intent:?} refused for a minute");
        }
    };
    retry(Intent::SetMode(FlightMode::Guided)).await;
    retry(Intent::Arm).await;
    retry(Intent::Takeoff { alt_m: ALT_M }).await;
    tokio::time::timeout(
        Duration::from_secs(60),
        telemetry.wait_for(|t| t.position.is_some_and(|p| p.alt_rel_m > ALT_M - 2.0)),
    )
    .await
    .expect("at altitude")
    .expect("telemetry");
    let go = |to: LatLon| Intent::Reposition {
        lat_deg: to.lat_deg,
        lon_deg: to.lon_deg,
        alt_rel_m: ALT_M,
    };
    let at =
        |t: &mxd_core::telemetry::Telemetry| t.position.map(|p| LatLon::new(p.lat_deg, p.lon_deg));
    let started = Instant::now();
    for k in 0..n {
        // ArduCopter refuses a GUIDED target outside its enabled fence, so
        // the fence is enabled once the copter is on its way out, 10 m
        // inside the edge, and disabled again for the way back in.
        retry(go(inside)).await;
        telemetry
            .wait_for(|t| at(t).is_some_and(|p| p.distance_m(&inside) < 3.0))
            .await
            .expect("telemetry");
        retry(go(outside)).await;
        telemetry
            .wait_for(|t| at(t).is_some_and(|p| p.distance_m(&edge) < 10.0))
            .await
            .expect("telemetry");
        param("FENCE_ENABLE", 1.0).await;
        tokio::time::timeout(
            Duration::from_secs(60),
            telemetry.wait_for(|t| t.mode == Some(FlightMode::Rtl)),
        )
        .await
        .unwrap_or_else(|_| panic!("crossing {}: ArduPilot's fence never chose RTL", k + 1))
        .expect("telemetry");
        param("FENCE_ENABLE", 0.0).await;
        retry(Intent::SetMode(FlightMode::Guided)).await;
    }
    println!(
        "ArduPilot fence: {n} crossings flown in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    link.shutdown().await;
    drop(sitl);
    let frames = frames(&tlog);
    let fixes = fixes(&frames);
    // Each crossing's RTL is the first HEARTBEAT in RTL after its last
    // inside sample (ArduPilot may act before a sample shows it outside),
    // and before the next crossing.
    let crossed = crossings(&set, &fixes);
    let mut out = Vec::new();
    for (k, &(inside, _, at_ms)) in crossed.iter().enumerate() {
        let until = crossed.get(k + 1).map_or(frames.len(), |c| c.0.at);
        let rtl = (inside.at..until).find(|&i| {
            matches!(&frames[i].msg, MavMessage::HEARTBEAT(h)
                if frames[i].compid == 1 && h.custom_mode == 6)
        });
        if let Some(i) = rtl
            && let Some(next) = fixes.iter().find(|x| x.at > i)
        {
            out.push(next.boot_ms - at_ms);
        }
    }
    let _ = std::fs::remove_file(&tlog);
    out
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i]
}

fn summary(label: &str, mut v: Vec<f64>) {
    v.sort_by(|a, b| a.total_cmp(b));
    println!(
        "  {label}: N {}, p50 {:.1} ms, p99 {:.1} ms, min {:.1} ms, max {:.1} ms",
        v.len(),
        quantile(&v, 0.5),
        quantile(&v, 0.99),
        v[0],
        v[v.len() - 1]
    );
}

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let flights = env("BENCH_BREACH_FLIGHTS", 30);
    let parallel = env("BENCH_BREACH_PARALLEL", 3).max(1);
    let fence_crossings = env("BENCH_FENCE_CROSSINGS", 30).max(1);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    let mut s = Scenario::new("bench-breach", SitlVehicle::Copter);
    s.push_out = Some(PushOut {
        when_current: 4,
        to: PUSH_TO,
        alt_rel_m: ALT_M,
    });
    let started = Instant::now();
    let mut flown = Vec::new();
    runtime.block_on(async {
        while flown.len() < flights {
            let batch = parallel.min(flights - flown.len());
            let handles: Vec<_> = (0..batch)
                .map(|k| {
                    // A report folder each: it is named after the scenario.
                    let mut s = s.clone();
                    s.name = Box::leak(format!("bench-breach-{}", flown.len() + k).into_boxed_str());
                    tokio::spawn(
                        async move { fly_on(&s, Peer::Real(RealVehicle::ArduCopter)).await },
                    )
                })
                .collect();
            for h in handles {
                let f = h.await.expect("a bench flight");
                let (detect, react, period) = mxd_sample(&f);
                println!(
                    "mxd flight {}: crossing -> first outside sample {detect:.1} ms (vehicle, period {period:.0} ms), -> RTL on the wire {react:.1} ms (wall)",
                    flown.len() + 1
                );
                flown.push((f, detect, react, period));
            }
        }
    });
    let mxd_secs = started.elapsed().as_secs_f64();
    let started = Instant::now();
    // The breach scenario's mission and fence, as its flights load them.
    let mission = mxd::load::load(
        &util::root().join("config/sitl-copter.toml"),
        util::options(SitlVehicle::Copter, "bench-breach")
            .mission
            .as_deref(),
    )
    .expect("the bench mission loads")
    .mission;
    let own = runtime.block_on(ardupilot_fence(mission, fence_crossings));
    let own_secs = started.elapsed().as_secs_f64();
    println!(
        "fence crossing -> RTL, real ArduCopter SITL at speed-up {} (seed target: 500 ms):",
        autopilots::SPEEDUP
    );
    if flown.is_empty() {
        println!("mxd: no flights asked for (BENCH_BREACH_FLIGHTS=0)");
    } else {
        println!(
            "mxd through the whole daemon, {} flights in {mxd_secs:.0} s, crossing interpolated between GLOBAL_POSITION_INT samples, RTL = mxd's COMMAND_LONG on the wire (tlog):",
            flown.len()
        );
        summary(
            "crossing -> RTL on the wire (vehicle-time wait + mxd wall-time reaction)",
            flown.iter().map(|f| f.1 + f.2).collect(),
        );
        summary(
            "  of which crossing -> first outside sample (vehicle time)",
            flown.iter().map(|f| f.1).collect(),
        );
        summary(
            "  of which first outside sample -> RTL (mxd, wall time)",
            flown.iter().map(|f| f.2).collect(),
        );
        summary(
            "  position sample period at the crossing",
            flown.iter().map(|f| f.3).collect(),
        );
    }
    println!(
        "ArduPilot's own fence (FENCE_ENABLE=1, FENCE_ACTION=1, FENCE_TYPE=4, same polygon), {} crossings in {own_secs:.0} s with its boot, RTL = first HEARTBEAT in RTL (50 Hz), in vehicle time to the next sample (+0..20 ms):",
        own.len()
    );
    summary("crossing -> RTL mode (vehicle time)", own);
}
