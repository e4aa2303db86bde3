//! `solver`: pairs both cameras' features by frame_id and publishes the eye pose.

mod pairing;
mod skeleton;

use std::sync::mpsc;
use std::time::Duration;

use clap::Parser;

use messages::{CameraId, Features, HealthState};
use nodekit::{HealthReporter, NodeArgs, NodeContext, Shutdown, realtime_ns};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate gaze solver node: stereo eye pose from both detectors"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
}

// Inputs move by value through a bounded channel: a few hundred bytes copied beat an
// allocation per sample.
#[allow(clippy::large_enum_variant)]
enum Input {
    Features(Features),
    Garbage(String),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "solver")?;
    let (tx, rx) = mpsc::sync_channel::<Input>(256);
    let mut subscriptions = Vec::new();
    for camera in CameraId::BOTH {
        let tx = tx.clone();
        let topic = context.names.features(camera);
        subscriptions.push(context.bus.subscribe(&topic, move |key, message| {
            let input = match message {
                Ok(features) => Input::Features(features),
                Err(error) => Input::Garbage(format!("{key}: {error}")),
            };
            // Never block Zenoh's thread; a full queue means we are far behind anyway.
            let _ = tx.try_send(input);
        })?);
    }
    let publisher = context.bus.publisher(&context.names.gaze())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let mut pairing = pairing::Pairing::new();
    let mut garbage = 0u64;

    while !shutdown.requested() {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(Input::Features(features)) => {
                for outcome in pairing.push(features) {
                    let gaze = skeleton::solve(outcome, realtime_ns());
                    publisher.put(&gaze)?;
                    health.handled(gaze.produced_ns - gaze.stamp.capture_ns);
                }
            }
            Ok(Input::Garbage(what)) => {
                garbage += 1;
                eprintln!("solver: dropped undecodable features {what}");
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        let state = if garbage > 0 {
            HealthState::Degraded
        } else {
            HealthState::Ok
        };
        let unpaired = pairing.unpaired();
        health.maybe_report(realtime_ns(), state, || {
            format!("{unpaired} unpaired, {garbage} undecodable")
        })?;
    }
    Ok(())
}
