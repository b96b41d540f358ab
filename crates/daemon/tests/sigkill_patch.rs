//! The daemon process killed with SIGKILL right after a middle-waypoint
//! patch reached the simulated copter, and started again: it adopts the
//! mission the vehicle flies (the patched one, from the flight record or,
//! when the record cannot say, by reading the vehicle's list), so every
//! progress it reports names the patched plan's waypoint, it sees the
//! patched landing item as the landing, and the flight ends in DONE. Read
//! against the mission as loaded, this patch's landing item is a waypoint
//! and the executor would never leave FLY_MISSION. The second flight makes
//! the record unreadable after the kill. `real_ardupilot.rs` flies the
//! first on real ArduCopter.

mod common;
use common::patch_restart::{Flyer, fly};
use common::simulated_copter;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_right_after_a_patch_then_restart_adopts_the_patched_mission() {
    fly(
        "record",
        Flyer::Sim(simulated_copter(10.0, 11).await),
        10.0,
        false,
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_after_a_patch_with_the_record_corrupted_reads_the_vehicles_mission() {
    fly(
        "corrupt",
        Flyer::Sim(simulated_copter(10.0, 11).await),
        10.0,
        true,
    )
    .await;
}
