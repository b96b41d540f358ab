//! A ground station on ArduPilot's second port (SERIAL1, sysid 255): the
//! pilot who arms a plane and selects AUTO at WAIT_AUTO, the bench set-up
//! (parameters), and an independent record of what the vehicle reported
//! (position, mode, MISSION_CURRENT) with the wall time each arrived.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mxd_core::intent::Intent;
use mxd_core::position::LatLon;
use mxd_core::telemetry::{FlightMode, Telemetry};
use mxd_link::{CommandReply, ConnectionSpec, Link, LinkConfig, LinkHandle};

/// One telemetry change as the ground station saw it.
#[derive(Clone, Debug)]
pub struct Sample {
    pub at: Instant,
    pub position: Option<LatLon>,
    pub alt_rel_m: Option<f64>,
    pub mode: Option<FlightMode>,
    pub mission_current: Option<u16>,
}

#[derive(Debug)]
pub struct Pilot {
    pub link: LinkHandle,
    pub samples: Arc<Mutex<Vec<Sample>>>,
    recorder: tokio::task::JoinHandle<()>,
}

impl Drop for Pilot {
    fn drop(&mut self) {
        self.recorder.abort();
    }
}

impl Pilot {
    /// Connects to `spec` and waits for the vehicle's heartbeat there.
    pub async fn connect(spec: &str) -> Pilot {
        let spec = ConnectionSpec::parse(spec).expect("ground station connection");
        let config = LinkConfig {
            default_system_id: 255,
            fixed_system_id: true,
            component_id: 190,
            ..LinkConfig::default()
        };
        let (link, _events) = Link::connect(&spec, config)
            .await
            .expect("ground station link");
        let mut state = link.link_state();
        tokio::time::timeout(Duration::from_secs(120), state.wait_for(|s| s.up))
            .await
            .expect("the vehicle's heartbeat on the ground-station port")
            .expect("ground-station link state");
        let samples = Arc::new(Mutex::new(Vec::new()));
        let recorder = tokio::spawn(record(link.telemetry(), samples.clone()));
        Pilot {
            link,
            samples,
            recorder,
        }
    }

    pub fn telemetry(&self) -> Telemetry {
        self.link.telemetry().borrow().clone()
    }

    pub fn position(&self) -> Option<LatLon> {
        self.telemetry()
            .position
            .map(|p| LatLon::new(p.lat_deg, p.lon_deg))
    }

    pub async fn set_param(&self, name: &str, value: f32) {
        let param = mxd_link::param::ParamName::new(name).unwrap();
        let kept = self
            .link
            .set_param(&param, value)
            .await
            .unwrap_or_else(|e| panic!("setting {name}: {e}"));
        assert_eq!(kept.value, value, "{name} kept as {kept:?}");
    }

    /// Arms and selects AUTO, as a fixed-wing pilot does after the upload;
    /// retries while the vehicle refuses (its checks lag the executor's).
    pub async fn arm_and_auto(&self) {
        for (what, cmd) in [
            ("arm", Intent::Arm),
            ("AUTO", Intent::SetMode(FlightMode::Auto)),
        ] {
            let mut last = None;
            for _ in 0..15 {
                let result = self.link.command(cmd).await;
                if result == CommandReply::Accepted {
                    last = None;
                    break;
                }
                last = Some(result);
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
            if let Some(result) = last {
                panic!("the pilot could not {what}: {result:?}");
            }
        }
    }

    /// Waits up to `timeout` for the telemetry to satisfy `f`.
    pub async fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        f: impl Fn(&Telemetry) -> bool,
    ) -> Telemetry {
        let mut t = self.link.telemetry();
        match tokio::time::timeout(timeout, t.wait_for(|t| f(t))).await {
            Ok(Ok(t)) => t.clone(),
            _ => panic!(
                "{what}: not within {timeout:?}; last telemetry {:?}",
                self.telemetry()
            ),
        }
    }

    /// The samples from `since` on.
    pub fn since(&self, since: Instant) -> Vec<Sample> {
        self.samples
            .lock()
            .unwrap()
            .iter()
            .filter(|s| s.at >= since)
            .cloned()
            .collect()
    }
}

async fn record(
    mut telemetry: tokio::sync::watch::Receiver<Telemetry>,
    samples: Arc<Mutex<Vec<Sample>>>,
) {
    loop {
        let sample = {
            let t = telemetry.borrow_and_update();
            Sample {
                at: Instant::now(),
                position: t.position.map(|p| LatLon::new(p.lat_deg, p.lon_deg)),
                alt_rel_m: t.position.map(|p| p.alt_rel_m),
                mode: t.mode,
                mission_current: t.mission_current,
            }
        };
        samples.lock().unwrap().push(sample);
        if telemetry.changed().await.is_err() {
            return;
        }
    }
}
