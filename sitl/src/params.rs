//! A small ArduPilot/PX4 parameter table. The values are the firmware defaults
//! that change behaviour the daemon can see (speeds, RTL altitude, failsafes,
//! battery capacity), so a PARAM_SET really changes how the vehicle flies.

use crate::profile::Profile;

#[derive(Debug, Clone)]
pub struct Param {
    pub name: &'static str,
    pub value: f32,
    /// true for integer-typed parameters (sent as INT32 like ArduPilot's ints).
    pub integer: bool,
}

#[derive(Debug, Clone)]
pub struct Params {
    table: Vec<Param>,
}

const fn i(name: &'static str, value: f32) -> Param {
    Param {
        name,
        value,
        integer: true,
    }
}
const fn f(name: &'static str, value: f32) -> Param {
    Param {
        name,
        value,
        integer: false,
    }
}

impl Params {
    pub fn defaults(profile: Profile, capacity_mah: f64) -> Self {
        let mut table = match profile {
            Profile::ArduCopter => vec![
                i("MAV_SYSID", 1.0),
                i("MAV_GCS_SYSID", 255.0),
                f("WPNAV_SPEED", 1000.0),
                f("WPNAV_SPEED_UP", 250.0),
                f("WPNAV_SPEED_DN", 150.0),
                f("WPNAV_ACCEL", 250.0),
                f("WPNAV_RADIUS", 200.0),
                i("LAND_SPEED", 50.0),
                i("RTL_ALT", 1500.0),
                i("RTL_ALT_FINAL", 0.0),
                i("RTL_LOIT_TIME", 5000.0),
                i("DISARM_DELAY", 10.0),
                i("FS_GCS_ENABLE", 0.0),
                f("FS_GCS_TIMEOUT", 5.0),
                // Real ArduCopter 4.7 SITL: fence off, all three kinds
                // (altitude, home circle, polygons) selected, RTL on breach.
                i("FENCE_ENABLE", 0.0),
                i("FENCE_TYPE", 7.0),
                i("FENCE_ACTION", 1.0),
                i("RALLY_INCL_HOME", 1.0),
                i("ARMING_CHECK", 1.0),
                // ArduPilot SITL's wind: speed, and where it blows from.
                f("SIM_WIND_SPD", 0.0),
                f("SIM_WIND_DIR", 180.0),
            ],
            Profile::ArduPlane => vec![
                i("MAV_SYSID", 1.0),
                i("MAV_GCS_SYSID", 255.0),
                f("AIRSPEED_CRUISE", 22.0),
                f("AIRSPEED_MIN", 10.0),
                f("AIRSPEED_MAX", 30.0),
                // The landing's: ArduPlane's defaults, LAND_FLARE_SEC as
                // its SITL parameter file sets it.
                f("TECS_LAND_ARSPD", -1.0),
                f("TECS_SINK_MAX", 5.0),
                f("TECS_LAND_SINK", 0.25),
                f("LAND_FLARE_ALT", 3.0),
                f("LAND_FLARE_SEC", 3.0),
                i("WP_RADIUS", 50.0),
                i("WP_LOITER_RAD", 80.0),
                i("RTL_RADIUS", 0.0),
                i("RTL_AUTOLAND", 0.0),
                i("ALT_HOLD_RTL", 10000.0),
                i("ROLL_LIMIT_DEG", 65.0),
                f("LAND_DISARMDELAY", 20.0),
                i("FS_GCS_ENABL", 0.0),
                f("FS_LONG_TIMEOUT", 5.0),
                // Real ArduPlane 4.7 SITL: fence off, polygons only, RTL.
                i("FENCE_ENABLE", 0.0),
                i("FENCE_TYPE", 4.0),
                i("FENCE_ACTION", 1.0),
                i("ARMING_CHECK", 1.0),
                f("SIM_WIND_SPD", 0.0),
                f("SIM_WIND_DIR", 180.0),
            ],
            Profile::Px4Quad => vec![
                i("MAV_SYS_ID", 1.0),
                f("MPC_XY_CRUISE", 5.0),
                f("MPC_Z_VEL_MAX_UP", 3.0),
                f("MPC_Z_VEL_MAX_DN", 1.5),
                f("MPC_LAND_SPEED", 0.7),
                f("RTL_RETURN_ALT", 30.0),
                f("MPC_Z_V_AUTO_UP", 1.0),
                f("MPC_TKO_SPEED", 1.5),
                f("MPC_ACC_HOR", 1.5),
                f("MIS_TAKEOFF_ALT", 2.5),
                f("NAV_ACC_RAD", 2.0),
                f("COM_DISARM_LAND", 2.0),
                f("COM_DISARM_PRFLT", 10.0),
                // PX4's geofence: hold on a breach, at the line.
                i("GF_ACTION", 2.0),
                i("GF_PREDICT", 0.0),
                i("GF_SOURCE", 0.0),
            ],
        };
        let cap = if profile == Profile::Px4Quad {
            f("BAT1_CAPACITY", capacity_mah as f32)
        } else {
            i("BATT_CAPACITY", capacity_mah as f32)
        };
        table.push(cap);
        Params { table }
    }

    /// Whether any profile has a parameter of this name.
    pub fn known_anywhere(name: &str) -> bool {
        [Profile::ArduCopter, Profile::ArduPlane, Profile::Px4Quad]
            .into_iter()
            .any(|p| Params::defaults(p, 3300.0).index_of(name).is_some())
    }

    pub fn get(&self, name: &str) -> Option<f32> {
        self.table.iter().find(|p| p.name == name).map(|p| p.value)
    }

    /// Looks up `name`, falling back to `default` when this profile has no such parameter.
    pub fn get_or(&self, name: &str, default: f64) -> f64 {
        self.get(name).map_or(default, f64::from)
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.table.iter().position(|p| p.name == name)
    }

    pub fn by_index(&self, index: usize) -> Option<&Param> {
        self.table.get(index)
    }

    pub fn len(&self) -> usize {
        self.table.len()
    }

    pub fn is_empty(&self) -> bool {
        self.table.is_empty()
    }

    /// Sets an existing parameter; unknown names are ignored like ArduPilot does.
    pub fn set(&mut self, name: &str, value: f32) -> Option<usize> {
        let idx = self.index_of(name)?;
        let p = &mut self.table[idx];
        p.value = if p.integer { value.round() } else { value };
        Some(idx)
    }
}
