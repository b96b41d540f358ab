//! Signed command in → `command_result` out, over the loopback WebSocket.
//!
//! The daemon side is the real `OperatorServer`; the executor is a test
//! double that answers every verified command at once from the task that
//! reads `Inbound`, so the figure is the operator link's own cost: framing,
//! size and version checks, JSON, ed25519 `verify_strict`, the bridge's
//! audit line (the counter's durable record) appended with fsync, the
//! executor's audit line written, the `command_result` event queued with
//! fsync and then both lines synced at once (the `rtl`'s own line waits for
//! the decision: two fsyncs; before issue 19's part 7
//! the replay counter was also replaced atomically, an fsync of the file
//! and one of the folder, and the reply did not wait for the event), and
//! the hops between the connection task, the hub thread and the `Inbound`
//! reader. The command is an `rtl`, so it takes the safety lane (verified
//! in the connection task, executor first). The client is the library client on the same machine;
//! signing happens before the clock starts. Each sample is one command,
//! timed from just before its frame is written to the moment its result
//! has been read and parsed; the commands go one after another. Run twice:
//! with the state directory on the disk (ext4 here: fsync is real) and on
//! tmpfs (fsync is free), so the share of durability is visible. The
//! rate limit is lifted: 1 050 commands back to back are far above a
//! ground station's 20/s (at that limit the bench could not run at all).
//! `cargo bench -p mxd-operator --bench command_round_trip`.
//!
//! Issue 19 (full table in `docs/reliability.md`): per command 5 fsyncs
//! and a rename before, 2 fsyncs after (`strace -c`); back to back with
//! the old binary on the shared 2-core machine, disk p50 / p99 before
//! 11-14 / 25-35 ms when busy and 1.9-2.3 / 4-9 ms when quieter, after
//! 0.9-8 / 1.7-16 ms; tmpfs p50 0.2-0.3 ms either way.

use std::path::Path;
use std::time::{Duration, Instant};

use ed25519_dalek::SigningKey;
use mxd_operator::Action;
use mxd_operator::client::{Client, CounterFile, Signer};
use mxd_operator::config::ServerConfig;
use mxd_operator::keys::{AuthorizedOperator, public_key_text};
use mxd_operator::server::{Inbound, OperatorServer, unix_ms};
use mxd_operator::wire::{Hello, PROTOCOL_VERSION};

const WARM_UP: usize = 50;
const SAMPLES: usize = 1000;

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

async fn run(where_: &str, base: &Path) -> anyhow::Result<()> {
    let dir = tempfile::tempdir_in(base)?;
    let key = SigningKey::from_bytes(&[9; 32]);
    let mut config = ServerConfig::new(
        "127.0.0.1:0".parse()?,
        dir.path().join("state"),
        vec![AuthorizedOperator::new(
            "bench",
            public_key_text(&key.verifying_key()),
            mxd_operator::keys::Role::Pilot,
        )],
    );
    // The commands go back to back, far above a ground station's rate; the
    // rate limit is not what is measured.
    config.limits.message_rate = 1e6;
    config.limits.message_burst = 1_000_000;
    let (handle, mut inbound) = OperatorServer::start(config).await?;
    let h = handle.clone();
    let executor = tokio::spawn(async move {
        while let Some(m) = inbound.recv().await {
            if let Inbound::Command(c) = m {
                let _ = h.command_result(c.id().clone(), Ok("done".into()));
            }
        }
    });
    let signer = Signer::new(key, "bench", CounterFile::new(dir.path().join("counter")))
        .with_vehicle(mxd_operator::config::TEST_VEHICLE);
    let mut client = Client::connect_signed(
        &handle.url(),
        Hello {
            v: PROTOCOL_VERSION,
            operator_id: "bench".into(),
            last_seq: None,
            subscribe: false,
        },
        signer.signing_key(),
    )
    .await?;
    let mut samples = Vec::with_capacity(SAMPLES);
    for i in 0..WARM_UP + SAMPLES {
        let command = signer.sign_with(i as u64 + 1, unix_ms(), Action::Rtl, "bench");
        let start = Instant::now();
        let result = client.command(&command, Duration::from_secs(5)).await?;
        let elapsed = start.elapsed();
        anyhow::ensure!(result.accepted(), "not accepted: {result:?}");
        if i >= WARM_UP {
            samples.push(elapsed);
        }
    }
    client.close().await;
    handle.shutdown().await;
    drop(handle);
    executor.await?;
    samples.sort();
    let mean = samples.iter().sum::<Duration>() / samples.len() as u32;
    println!(
        "command round trip, state on {where_}: p50 {:?}  p99 {:?}  max {:?}  mean {:?}  (n = {}, after {} warm-up)",
        percentile(&samples, 0.50),
        percentile(&samples, 0.99),
        samples[samples.len() - 1],
        mean,
        samples.len(),
        WARM_UP,
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    println!(
        "Signed command -> command_result over loopback WebSocket, one at a time; \
         the executor is a test double answering at once (see the bench's module docs)."
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(run("disk (temp dir, fsync real)", &std::env::temp_dir()))?;
    if Path::new("/dev/shm").is_dir() {
        rt.block_on(run("tmpfs (/dev/shm, fsync free)", Path::new("/dev/shm")))?;
    }
    Ok(())
}
