//! `solver`: pairs both cameras' features by frame_id and publishes the eye pose.
//! `eyegate solve` runs the same method over `eyegate detect` output.

use std::sync::mpsc;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;

use calibration::plan::Plan;
use gaze::pairing::Pairing;
use gaze::solve::{OpticsSource, Settings, Solver};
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

/// Longest a sample's work may take (its refined fit is ~0.25 ms here): about one frame
/// period.
const SAMPLE_BUDGET_NS: i64 = 4_000_000;

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let settings = match &cli.node.plan {
        Some(path) => Settings::for_plan(&Plan::load(path)?),
        None => Settings::default(),
    };
    if cli.node.check_args {
        if cli.node.calibration.is_none() {
            anyhow::bail!("the solver needs --calibration (the launch file's `calibration`)");
        }
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "solver")?;
    let calibration = context
        .calibration
        .as_ref()
        .context("the solver needs --calibration (the launch file's `calibration`)")?;
    let mut solver = Solver::new(calibration, settings);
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
    // The arbiter's reference epoch: re-based on once both cameras' features carry it.
    let announced = nodekit::ReferenceWatch::open(&context)?;
    let publisher = context.bus.publisher(&context.names.gaze())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let mut pairing = Pairing::new();
    let mut garbage = 0u64;
    let mut garbage_log = nodekit::Throttle::new();

    let mut over_budget = 0u64;
    while !shutdown.requested() {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(Input::Features(features)) => {
                solver.announce(announced.epoch());
                for outcome in pairing.push(features) {
                    let started = nodekit::thread_cpu_ns();
                    let mut gaze = solver.gaze(&outcome, realtime_ns());
                    // A sample whose work took too long is published as missing, never
                    // late. Its own CPU time: a preemption is not the sample's cost.
                    if nodekit::thread_cpu_ns() - started > SAMPLE_BUDGET_NS {
                        over_budget += 1;
                        gaze.pose = Err(messages::MissingReason::BadInput);
                        gaze.confidence = 0.0;
                    }
                    publisher.put(&gaze)?;
                    health.handled(gaze.produced_ns - gaze.stamp.capture_ns);
                    let before = solver.optics().1;
                    solver.learn();
                    let (optics, source) = solver.optics();
                    // Said once, when the learnt optics first take over.
                    if matches!(source, OpticsSource::Window(_))
                        && !matches!(before, OpticsSource::Window(_))
                    {
                        eprintln!(
                            "solver: the subject's optics learnt on {source:?} favourable samples: R {:.3} mm, K {:.3} mm (n {:.4} known)",
                            optics.cornea_radius_mm,
                            optics.pupil_to_cornea_mm,
                            optics.refractive_index
                        );
                    }
                }
            }
            Ok(Input::Garbage(what)) => {
                garbage += 1;
                if let Some(n) = garbage_log.occurred() {
                    eprintln!("solver: refused features ({n} so far): {what}");
                }
                // What the features would have said is unknown: say so, so the gate
                // inhibits now rather than on the next sample.
                let now = realtime_ns();
                publisher.put(&messages::Gaze {
                    stamp: messages::FrameStamp {
                        capture_ns: now,
                        ..Default::default()
                    },
                    produced_ns: now,
                    calibration_id: context.calibration_id(),
                    plan_id: context.plan_id(),
                    source: messages::GazeSource::Stereo,
                    pose: Err(messages::MissingReason::BadInput),
                    confidence: 0.0,
                    reference_epoch: 0,
                    optics_calibrated: solver.optics_calibrated(),
                })?;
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
            format!("{unpaired} unpaired, {garbage} refused inputs, {over_budget} over budget")
        })?;
    }
    Ok(())
}
