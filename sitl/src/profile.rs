//! Which autopilot the vehicle impersonates: the one word nearly every module asks about, kept
//! apart from the configuration that uses the rest of the crate so that they can all depend on it.

/// Which autopilot firmware and airframe the vehicle impersonates on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    ArduCopter,
    ArduPlane,
    Px4Quad,
}

impl Profile {
    pub fn is_ardupilot(self) -> bool {
        matches!(self, Profile::ArduCopter | Profile::ArduPlane)
    }
    pub fn is_multirotor(self) -> bool {
        matches!(self, Profile::ArduCopter | Profile::Px4Quad)
    }
}
