//! The solver's loop: both detectors' features in, paired by frame_id, one gaze sample out
//! per pair (or per refused input, so the gate inhibits at once).

use std::time::Duration;

use gaze::pairing::Pairing;
use gaze::solve::{OpticsSource, Solver};
use messages::{CameraId, HealthState};
use nodekit::{HealthReporter, Inbox, Next, NodeContext, Shutdown, realtime_ns};

/// Longest a sample's work may take (its refined fit is ~0.25 ms here): about one frame
/// period.
const SAMPLE_BUDGET_NS: i64 = 4_000_000;
/// Health is reported even while no features come.
const TICK: Duration = Duration::from_millis(20);

pub fn run(context: &NodeContext, mut solver: Solver, shutdown: Shutdown) -> anyhow::Result<()> {
    let inbox = Inbox::new(256, TICK, shutdown);
    let _subscriptions = CameraId::BOTH
        .map(|camera| inbox.subscribe(&context.bus, &context.names.features(camera), |f| f))
        .into_iter()
        .collect::<Result<Vec<_>, _>>()?;
    // The arbiter's reference epoch: re-based on once both cameras' features carry it.
    let announced = nodekit::ReferenceWatch::open(context)?;
    let publisher = context.bus.publisher(&context.names.gaze())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let mut pairing = Pairing::new();
    let mut garbage = 0u64;
    let mut garbage_log = nodekit::Throttle::new();

    let mut over_budget = 0u64;
    loop {
        match inbox.next() {
            Next::Input(features) => {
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
            Next::Garbage(what) => {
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
            Next::Tick => {}
            Next::Stop => break,
        }
        let state = HealthState::degraded_if(garbage > 0);
        let unpaired = pairing.unpaired();
        health.maybe_report(realtime_ns(), state, || {
            format!("{unpaired} unpaired, {garbage} refused inputs, {over_budget} over budget")
        })?;
    }
    Ok(())
}
