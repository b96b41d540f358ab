//! `mxd-conformance`: run the conformance probes against the real autopilot SITL binaries
//! (`record` writes the fixtures, `live` diffs a fresh recording against them) or against the
//! simulated vehicle in-process (`sim`, what `cargo test --test conformance` checks).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use mxd_sitl::Profile;
use mxd_sitl::conformance::{self, diff, real};

#[derive(Debug, Parser)]
#[command(
    name = "mxd-conformance",
    about = "Conformance probes: simulated vehicle vs real autopilots"
)]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, clap::Args)]
struct RealArgs {
    /// Profiles to run (default all): arducopter, arduplane, px4.
    #[arg(long = "profile", value_parser = parse_profile)]
    profiles: Vec<Profile>,
    /// Directory with ardupilot/ and px4/ (default $MXD_AUTOPILOTS or /work/shared/autopilots).
    #[arg(long)]
    autopilots: Option<PathBuf>,
    /// ArduPilot instance for the copter (ports 5760+10N); the plane uses the next one.
    #[arg(long, default_value_t = 10)]
    ardupilot_instance: u16,
    #[arg(long, default_value_t = 4)]
    px4_instance: u16,
    /// Sim seconds per wall second for ArduPilot SITL.
    #[arg(long, default_value_t = 10.0)]
    ardupilot_speedup: f64,
    #[arg(long, default_value_t = 5.0)]
    px4_speedup: f64,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Record the real autopilots and write the fixtures.
    Record {
        #[command(flatten)]
        real: RealArgs,
        /// Where to write <profile>/recording.json (default sitl/conformance/fixtures).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Record the real autopilots and diff against the committed fixtures (drift check).
    Live {
        #[command(flatten)]
        real: RealArgs,
        /// Also write the live recordings here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Diff two recordings (EXPECTED's tolerances apply).
    Diff { expected: PathBuf, actual: PathBuf },
    /// Record the simulated vehicle in-process and judge it against the fixtures.
    Sim {
        #[arg(long = "profile", value_parser = parse_profile)]
        profiles: Vec<Profile>,
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn parse_profile(s: &str) -> Result<Profile, String> {
    s.parse::<Profile>().map_err(|e| e.to_string())
}

fn profiles(p: &[Profile]) -> Vec<Profile> {
    if p.is_empty() {
        conformance::PROFILES.to_vec()
    } else {
        p.to_vec()
    }
}

fn record_real(a: &RealArgs, profile: Profile) -> anyhow::Result<serde_json::Value> {
    let dir = a.autopilots.clone().unwrap_or_else(real::autopilots_dir);
    let (instance, speedup) = match profile {
        Profile::ArduCopter => (a.ardupilot_instance, a.ardupilot_speedup),
        Profile::ArduPlane => (a.ardupilot_instance + 1, a.ardupilot_speedup),
        Profile::Px4Quad => (a.px4_instance, a.px4_speedup),
    };
    let cfg = real::RealConfig {
        profile,
        instance,
        speedup,
    };
    let started = std::time::Instant::now();
    let (ap, mut link) = real::start(&dir, cfg)?;
    eprintln!("mxd-conformance: {} ...", ap.description);
    let rec =
        conformance::record(&mut link, profile, &ap.description, speedup).with_context(|| {
            format!(
                "recording {} (SITL output: {})",
                cfg.what(),
                ap.log.display()
            )
        })?;
    eprintln!(
        "mxd-conformance: {} recorded in {:.0} s wall, {} s vehicle time",
        cfg.what(),
        started.elapsed().as_secs_f64(),
        rec["meta"]["vehicle_time_at_end_s"]
    );
    for (section, v) in rec.as_object().into_iter().flatten() {
        if let Some(e) = v.get("error") {
            eprintln!("mxd-conformance: {} {section}: {e}", cfg.what());
        }
    }
    Ok(rec)
}

fn write(path: &std::path::Path, v: &serde_json::Value) -> anyhow::Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    std::fs::write(path, conformance::to_pretty(v))
        .with_context(|| format!("writing {}", path.display()))
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match run(Args::parse()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("mxd-conformance: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(args: Args) -> anyhow::Result<bool> {
    match args.cmd {
        Cmd::Record { real: r, out } => {
            let dir = r.autopilots.clone().unwrap_or_else(real::autopilots_dir);
            let ps = profiles(&r.profiles);
            for p in &ps {
                real::check_installed(&dir, *p)?;
            }
            let out = out.unwrap_or_else(|| conformance::conformance_dir().join("fixtures"));
            for p in ps {
                let rec = record_real(&r, p)?;
                let path = out.join(conformance::profile_key(p)).join("recording.json");
                write(&path, &rec)?;
                eprintln!("mxd-conformance: wrote {}", path.display());
            }
            Ok(true)
        }
        Cmd::Live { real: r, out } => {
            let dir = r.autopilots.clone().unwrap_or_else(real::autopilots_dir);
            let ps = profiles(&r.profiles);
            for p in &ps {
                real::check_installed(&dir, *p)?;
            }
            let mut ok = true;
            for p in ps {
                let fixture = conformance::load_fixture(p)?;
                let rec = record_real(&r, p)?;
                if let Some(o) = &out {
                    write(
                        &o.join(conformance::profile_key(p)).join("recording.json"),
                        &rec,
                    )?;
                }
                let d = diff::diff(&fixture, &rec);
                if d.is_empty() {
                    println!(
                        "{}: live recording matches the fixture",
                        conformance::profile_key(p)
                    );
                } else {
                    ok = false;
                    println!(
                        "{}: the real autopilot drifted from its fixture ({} differences):",
                        conformance::profile_key(p),
                        d.len()
                    );
                    for x in d {
                        println!("  {x}");
                    }
                }
            }
            Ok(ok)
        }
        Cmd::Diff { expected, actual } => {
            let read = |p: &PathBuf| -> anyhow::Result<serde_json::Value> {
                let t = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                serde_json::from_str(&t)
                    .with_context(|| format!("{} is not a recording", p.display()))
            };
            let d = diff::diff(&read(&expected)?, &read(&actual)?);
            for x in &d {
                println!("{x}");
            }
            Ok(d.is_empty())
        }
        Cmd::Sim { profiles: ps, out } => {
            let known = conformance::known_differences()?;
            let mut ok = true;
            for p in profiles(&ps) {
                let rec = conformance::record_sim(p);
                if let Some(o) = &out {
                    write(
                        &o.join(conformance::profile_key(p)).join("recording.json"),
                        &rec,
                    )?;
                }
                let fixture = conformance::load_fixture(p)?;
                let v = diff::judge(
                    conformance::profile_key(p),
                    diff::diff(&fixture, &rec),
                    &known,
                );
                println!(
                    "{}: {} unexplained, {} known, {} stale",
                    conformance::profile_key(p),
                    v.unexplained.len(),
                    v.explained.len(),
                    v.stale.len()
                );
                print!("{v}");
                ok &= v.ok();
            }
            Ok(ok)
        }
    }
}
