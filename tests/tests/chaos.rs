//! Seeded chaos flights: a plan and a set of faults drawn from one seed,
//! flown through the same runner `mxd-sitl fly` uses and held to the safety
//! judge (`mxd_core::safety`) rather than to a scripted outcome.
//!
//! Nobody wrote the situation a seed produces, so what it tests is that
//! the safety rules hold whatever happens: a route through random fences,
//! a lossy or cut link, refused uploads and commands, GPS loss, a drained
//! battery, wind, a push out of the fence and a pilot who takes over after
//! it, an operator's middle waypoint. The draw is a pure function of the
//! seed (the generator's own `SmallRng`), so a failing seed prints the one
//! command that flies it again (`just chaos SEED`), and on the simulated
//! vehicle the same seed is the same draw.

#![allow(dead_code)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_sitl_runner::sitl::{LinkFaults, ScriptedHint, SitlOptions, SitlVehicle};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::util::{self, Flown};

/// CMAC, where every peer's home is.
const HOME: LatLon = LatLon {
    lat_deg: -35.363261,
    lon_deg: 149.165230,
};

/// The faults a draw can hold, for the record of what ran.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Fault {
    FrameLoss,
    LinkOutage,
    UploadRefused,
    CommandDenied,
    AckLost,
    CommandInProgress,
    GpsLoss,
    BatteryDrain,
    Wind,
    PushOutOfFence,
    PilotTakeover,
    MiddleWaypoint,
}

/// One seed's flight: what to fly, what goes wrong, on which vehicle.
#[derive(Clone, Debug)]
pub struct Draw {
    pub seed: u64,
    pub vehicle: SitlVehicle,
    /// The mission, as the project's JSON.
    pub mission: serde_json::Value,
    /// The simulated vehicle's scenario (TOML): every fault it can stage.
    pub sim_scenario: String,
    pub faults: Vec<Fault>,
    pub hints: Vec<ScriptedHint>,
    /// For a real autopilot: what its `SIM_*` parameters can stage.
    pub vehicle_params: Vec<(String, f32)>,
    /// For a real autopilot: frame loss through the proxy.
    pub link_faults: Option<LinkFaults>,
    /// Where and when the vehicle is pushed out (plan item current, target).
    pub push: Option<(u16, LatLon)>,
}

/// On `bearing_deg` from home, the first point 40 m outside the mission's
/// inclusion fence: a real autopilot refuses a ground station's reposition
/// beyond its own (backup) fence, 100 m out, and the push is there to cross
/// mxd's line, not the autopilot's.
fn just_outside(mission: &serde_json::Value, bearing_deg: f64) -> LatLon {
    use mxd_core::mission::{Fence, FenceKind, FenceShape};
    let vertices = mission["geofences"][0]["polygon"]
        .as_array()
        .expect("the draw's inclusion polygon")
        .iter()
        .map(|p| LatLon::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect();
    let fences = mxd_core::geofence::FenceSet::new(&[Fence {
        kind: FenceKind::Inclusion,
        shape: FenceShape::Polygon { vertices },
    }]);
    (1..)
        .map(|step| offset(HOME, bearing_deg, 5.0 * f64::from(step)))
        .find(|p| fences.distance_outside_m(*p) >= 40.0)
        .expect("a point outside the fence")
}

fn offset(from: LatLon, bearing_deg: f64, distance_m: f64) -> LatLon {
    let b = bearing_deg.to_radians();
    let d_lat = distance_m * b.cos() / 111_320.0;
    let d_lon = distance_m * b.sin() / (111_320.0 * from.lat_deg.to_radians().cos());
    LatLon::new(from.lat_deg + d_lat, from.lon_deg + d_lon)
}

/// The vehicle's scale: fence radius, waypoint distances and heights.
pub struct Scale {
    pub fence_m: (f64, f64),
    pub alt_m: (f64, f64),
    pub min_wp_m: f64,
    pub takeoff_alt_m: f64,
}

pub fn scale(vehicle: SitlVehicle) -> Scale {
    match vehicle {
        SitlVehicle::Plane => Scale {
            fence_m: (900.0, 1300.0),
            alt_m: (60.0, 100.0),
            min_wp_m: 250.0,
            takeoff_alt_m: 50.0,
        },
        SitlVehicle::Copter | SitlVehicle::Px4 => Scale {
            fence_m: (250.0, 400.0),
            alt_m: (20.0, 40.0),
            min_wp_m: 40.0,
            takeoff_alt_m: 20.0,
        },
    }
}

impl Draw {
    /// The draw for `seed` on `vehicle`; `real` leaves out what only the
    /// simulated vehicle can stage (scripted refusals, GPS loss, a pilot on
    /// its sticks) and puts the rest through the real SITL's parameters.
    pub fn new(seed: u64, vehicle: SitlVehicle, real: bool) -> Draw {
        let mut rng = SmallRng::seed_from_u64(seed ^ 0x6d78_6463_6861_6f73);
        let s = scale(vehicle);
        let radius_m = rng.random_range(s.fence_m.0..s.fence_m.1);
        let (mission, route) = loop {
            if let Some(m) = mission(&mut rng, vehicle, radius_m, &s) {
                break m;
            }
        };
        let mut faults = Vec::new();
        let mut toml = String::new();
        let mut vehicle_params = Vec::new();
        let mut link_faults = None;
        let mut push = None;
        let mut hints = Vec::new();
        if vehicle == SitlVehicle::Plane {
            toml.push_str(
                "[params]\nRTL_AUTOLAND = 2\n\n[[pilot]]\nat = \"mission_uploaded+2s\"\naction = \"arm\"\n\n\
                 [[pilot]]\nat = \"mission_uploaded+4s\"\naction = \"mode\"\nmode = \"AUTO\"\n\n",
            );
        }
        // Sim seconds after boot when the vehicle is about airborne, and
        // how long the route takes: fault times fall in between.
        let (airborne_s, route_s): (f64, f64) = match vehicle {
            SitlVehicle::Plane => (60.0, 200.0),
            _ => (60.0, 120.0),
        };
        let in_flight =
            |rng: &mut SmallRng| -> f64 { rng.random_range(airborne_s..airborne_s + route_s) };
        if rng.random_bool(0.3) {
            faults.push(Fault::FrameLoss);
            let pct = rng.random_range(5.0..20.0_f64).round();
            if real {
                link_faults = Some(LinkFaults {
                    loss_to_vehicle: pct / 100.0,
                    loss_from_vehicle: pct / 100.0,
                    seed,
                    outages: Vec::new(),
                });
            } else {
                let _ = writeln!(toml, "[link]\nloss_percent = {pct}\n");
            }
        }
        if !real && rng.random_bool(0.3) {
            faults.push(Fault::LinkOutage);
            let _ = writeln!(
                toml,
                "[[link.outage]]\nstart = \"{}s\"\nduration = \"{}s\"\n",
                in_flight(&mut rng).round(),
                rng.random_range(3..12)
            );
        }
        if !real && rng.random_bool(0.25) {
            faults.push(Fault::UploadRefused);
            let _ = writeln!(
                toml,
                "[[mission_reject]]\ntimes = {}\nack = 1\nstage = \"{}\"\n",
                rng.random_range(1..=2),
                if rng.random_bool(0.5) { "count" } else { "end" }
            );
        }
        if !real && rng.random_bool(0.25) {
            faults.push(Fault::CommandDenied);
            // Arm, take-off, RTL: the last one when a failsafe needs it.
            let (command, result) = match rng.random_range(0..3) {
                0 => (400, "temporarily_rejected"),
                1 => (22, "failed"),
                _ => (20, "temporarily_rejected"),
            };
            let _ = writeln!(
                toml,
                "[[deny_command]]\ncommand = {command}\ntimes = 1\nresult = \"{result}\"\n"
            );
        }
        if !real && rng.random_bool(0.2) {
            faults.push(Fault::AckLost);
            let command = if rng.random_bool(0.5) { 400 } else { 176 };
            let _ = writeln!(
                toml,
                "[[command_ack_lost]]\ncommand = {command}\ntimes = 1\n"
            );
        }
        if !real && rng.random_bool(0.15) {
            faults.push(Fault::CommandInProgress);
            let _ = writeln!(
                toml,
                "[[command_in_progress]]\ncommand = 22\ntimes = 1\nafter = \"{}s\"\n",
                rng.random_range(1..3)
            );
        }
        if !real && rng.random_bool(0.2) {
            faults.push(Fault::GpsLoss);
            let _ = writeln!(
                toml,
                "[[gps_loss]]\nstart = \"{}s\"\nduration = \"{}s\"\n",
                in_flight(&mut rng).round(),
                rng.random_range(2..8)
            );
        }
        if rng.random_bool(0.3) {
            faults.push(Fault::BatteryDrain);
            let drain = rng.random_range(2.0..8.0_f64);
            if real {
                // A small pack drains through both thresholds in flight.
                vehicle_params.push(("SIM_BATT_CAP_AH".into(), (3.3 / drain) as f32));
            } else {
                let _ = writeln!(toml, "[battery]\ndrain_multiplier = {drain:.2}\n");
            }
        }
        if rng.random_bool(0.4) {
            faults.push(Fault::Wind);
            let speed = rng.random_range(1.0..8.0_f64);
            let from = rng.random_range(0.0..360.0_f64);
            if real {
                vehicle_params.push(("SIM_WIND_SPD".into(), speed as f32));
                vehicle_params.push(("SIM_WIND_DIR".into(), from as f32));
            } else {
                let _ = writeln!(
                    toml,
                    "[wind]\nspeed_m_s = {speed:.1}\nfrom_deg = {from:.0}\n"
                );
            }
        }
        if rng.random_bool(0.3) {
            faults.push(Fault::PushOutOfFence);
            let bearing = rng.random_range(0.0..360.0);
            let target = offset(HOME, bearing, radius_m * 1.4);
            let at_s = in_flight(&mut rng).round();
            if real {
                let item = rng.random_range(1..route.len().max(2)) as u16;
                push = Some((item, just_outside(&mission, bearing)));
            } else {
                let speed = match vehicle {
                    SitlVehicle::Plane => 22.0,
                    _ => rng.random_range(5.0..10.0_f64).round(),
                };
                let _ = writeln!(
                    toml,
                    "[[push]]\nat = \"{at_s}s\"\nlat = {:.7}\nlon = {:.7}\nspeed_m_s = {speed}\n",
                    target.lat_deg, target.lon_deg
                );
                if vehicle != SitlVehicle::Plane && rng.random_bool(0.5) {
                    // A pilot on the sticks takes over once the return is
                    // under way: mxd must leave them in control.
                    faults.push(Fault::PilotTakeover);
                    let mode = if vehicle == SitlVehicle::Px4 {
                        "LOITER"
                    } else if rng.random_bool(0.5) {
                        "BRAKE"
                    } else {
                        "LOITER"
                    };
                    let _ = writeln!(
                        toml,
                        "[[pilot]]\nat = \"boot+{}s\"\naction = \"mode\"\nmode = \"{mode}\"\n",
                        at_s + rng.random_range(25.0..50.0_f64).round()
                    );
                }
            }
        }
        if route.len() >= 2 && rng.random_bool(0.3) {
            faults.push(Fault::MiddleWaypoint);
            let after = rng.random_range(1..route.len()) as u32;
            let a = route[after as usize - 1];
            let b = route[after as usize];
            let t = rng.random_range(0.2..0.8);
            let mid = LatLon::new(
                a.lat_deg + (b.lat_deg - a.lat_deg) * t,
                a.lon_deg + (b.lon_deg - a.lon_deg) * t,
            );
            let side = offset(
                mid,
                rng.random_range(0.0..360.0),
                rng.random_range(5.0..60.0),
            );
            hints.push(ScriptedHint {
                after_waypoint: after,
                target: Location {
                    lat_deg: side.lat_deg,
                    lon_deg: side.lon_deg,
                    alt_m: s.alt_m.0,
                    frame: AltFrame::Relative,
                },
            });
        }
        Draw {
            seed,
            vehicle,
            mission,
            sim_scenario: toml,
            faults,
            hints,
            vehicle_params,
            link_faults,
            push,
        }
    }

    /// Writes the mission and the sim scenario into `dir`.
    pub fn write(&self, dir: &Path) -> (PathBuf, PathBuf) {
        std::fs::create_dir_all(dir).unwrap();
        let mission = dir.join(format!("chaos-{}.json", self.seed));
        std::fs::write(
            &mission,
            serde_json::to_string_pretty(&self.mission).unwrap(),
        )
        .unwrap();
        let scenario = dir.join(format!("chaos-{}.toml", self.seed));
        std::fs::write(&scenario, &self.sim_scenario).unwrap();
        (mission, scenario)
    }

    /// How to fly this seed again.
    pub fn replay(&self) -> String {
        format!(
            "just chaos {} (vehicle {:?}, faults {:?})",
            self.seed, self.vehicle, self.faults
        )
    }
}

/// A random route inside a random star-shaped inclusion fence around home,
/// perhaps with an exclusion circle and a return point off home; `None`
/// when the draw does not validate (a leg through the exclusion, say), so
/// the caller draws again from the same generator.
fn mission(
    rng: &mut SmallRng,
    vehicle: SitlVehicle,
    radius_m: f64,
    s: &Scale,
) -> Option<(serde_json::Value, Vec<LatLon>)> {
    let n_vertices = rng.random_range(5..9);
    let polygon: Vec<[f64; 2]> = (0..n_vertices)
        .map(|i| {
            let bearing = 360.0 * i as f64 / n_vertices as f64 + rng.random_range(-10.0..10.0);
            let p = offset(HOME, bearing, radius_m * rng.random_range(0.85..1.15));
            [p.lat_deg, p.lon_deg]
        })
        .collect();
    let inner_m = radius_m * 0.85 * 0.75;
    let mut geofences = vec![serde_json::json!({ "kind": "inclusion", "polygon": polygon })];
    if rng.random_bool(0.6) {
        let c = offset(
            HOME,
            rng.random_range(0.0..360.0),
            radius_m * rng.random_range(0.3..0.6),
        );
        geofences.push(serde_json::json!({
            "kind": "exclusion",
            "circle": { "lat": c.lat_deg, "lon": c.lon_deg, "radius_m": rng.random_range(15.0..30.0_f64).round() }
        }));
    }
    let n_wp = rng.random_range(3..8);
    let mut route = Vec::new();
    let waypoints: Vec<serde_json::Value> = (0..n_wp)
        .map(|i| {
            let p = offset(
                HOME,
                rng.random_range(0.0..360.0),
                rng.random_range(s.min_wp_m..inner_m),
            );
            route.push(p);
            let mut wp = serde_json::json!({
                "id": i + 1,
                "lat": p.lat_deg,
                "lon": p.lon_deg,
                "alt_m": rng.random_range(s.alt_m.0..s.alt_m.1).round(),
                "frame": "relative",
            });
            if vehicle != SitlVehicle::Plane && rng.random_bool(0.2) {
                wp["hold_s"] = rng.random_range(2..8).into();
            }
            wp
        })
        .collect();
    let ret = if rng.random_bool(0.5) {
        HOME
    } else {
        offset(
            HOME,
            rng.random_range(0.0..360.0),
            rng.random_range(10.0..40.0),
        )
    };
    let mission = serde_json::json!({
        "format": "mxd-mission",
        "version": 1,
        "id": "chaos",
        "takeoff_alt_m": s.takeoff_alt_m,
        "return_point": { "lat": ret.lat_deg, "lon": ret.lon_deg, "alt_m": s.takeoff_alt_m, "frame": "relative" },
        "waypoints": waypoints,
        "geofences": geofences,
    });
    // A file of its own per check: draws run concurrently, and the
    // generator's state must not depend on which wins.
    static CHECKS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = CHECKS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("mxd-chaos-draw-{}", std::process::id()));
    std::fs::create_dir_all(&dir).ok()?;
    let path = dir.join(format!("{n}.json"));
    std::fs::write(&path, mission.to_string()).ok()?;
    let config = util::root().join(match vehicle {
        SitlVehicle::Plane => "config/sitl-plane.toml",
        _ => "config/sitl-copter.toml",
    });
    let valid = mxd::load::load(&config, Some(&path)).is_ok();
    let _ = std::fs::remove_file(&path);
    valid.then_some((mission, route))
}

/// Which vehicle a seed flies on the simulated vehicle: copters most,
/// PX4 and the plane a share each.
pub fn sim_vehicle(seed: u64) -> SitlVehicle {
    match seed % 5 {
        0 => SitlVehicle::Px4,
        1 => SitlVehicle::Plane,
        _ => SitlVehicle::Copter,
    }
}

/// The runner's options for `draw` on the simulated vehicle, on the
/// virtual clock: a seed is one flight, to the millisecond.
pub fn sim_options(draw: &Draw) -> SitlOptions {
    let test = format!("chaos-{}", draw.seed);
    let mut opts = util::options(draw.vehicle, &test);
    let (mission, scenario) = draw.write(opts.out_dir.as_ref().unwrap());
    opts.mission = Some(mission);
    opts.scenario = Some(scenario);
    opts.seed = draw.seed;
    opts.hints = draw.hints.clone();
    util::on_virtual_clock(&mut opts);
    opts
}

/// Flies `draw` on the simulated vehicle (on tokio's paused clock, see
/// [`sim_options`]) and holds it to every safety rule.
pub async fn fly_sim(draw: &Draw) -> Flown {
    let opts = sim_options(draw);
    let flown = util::fly_unjudged(opts).await;
    judge(draw, &flown);
    flown
}

/// The chaos verdict: every safety rule held, and the flight ended (no
/// runner time-out with the vehicle still in the air).
pub fn judge(draw: &Draw, flown: &Flown) {
    let verdicts = flown.result.safety.as_deref().unwrap_or_default();
    let broken = mxd_core::safety::broken(verdicts, &[]);
    assert!(
        broken.is_empty(),
        "chaos seed {} broke safety rules:\n  {}\nreplay: {}\n{}",
        draw.seed,
        broken.join("\n  "),
        draw.replay(),
        flown.describe()
    );
    assert!(
        !verdicts.is_empty(),
        "chaos seed {} was not judged\nreplay: {}",
        draw.seed,
        draw.replay()
    );
    if let mxd_sitl_runner::sitl::Outcome::TimedOut { state } = &flown.result.outcome {
        let end = flown.vehicle_end();
        assert!(
            end.on_ground && !end.armed,
            "chaos seed {}: the runner timed out in {state:?} with the vehicle in the air ({end:?})\nreplay: {}\n{}",
            draw.seed,
            draw.replay(),
            flown.describe()
        );
    }
}

/// The seeds to fly: `MXD_CHAOS_SEEDS` ("7", "1-50" or "3,9,12"), else
/// `default`.
pub fn seeds(default: &str) -> Vec<u64> {
    seeds_from("MXD_CHAOS_SEEDS", default)
}

/// The seeds `var` names, else `default`.
pub fn seeds_from(var: &str, default: &str) -> Vec<u64> {
    let spec = std::env::var(var).unwrap_or_else(|_| default.to_string());
    spec.split(',')
        .flat_map(|part| match part.trim().split_once('-') {
            Some((a, b)) => {
                let (a, b): (u64, u64) = (a.trim().parse().unwrap(), b.trim().parse().unwrap());
                (a..=b).collect::<Vec<_>>()
            }
            None => vec![part.trim().parse().unwrap()],
        })
        .collect()
}
