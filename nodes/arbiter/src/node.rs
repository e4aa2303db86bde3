//! The arbiter's loop: every input through the one inbox into [`gate::Arbiter`], on this
//! process's clocks; what it decides out as signed gate messages, events and reference epochs.

use std::time::Duration;

use gate::GateLogic;
use gate::arbiter::{Arbiter, Input, Output};
use messages::{CameraId, HealthState};
use nodekit::{HealthReporter, Inbox, Next, NodeContext, Shutdown, monotonic_ns, realtime_ns};

const TICK: Duration = Duration::from_nanos(gate::arbiter::TICK_NS as u64);

/// A random, non-zero reference epoch (the gate's own, unguessable per reference).
fn new_epoch() -> u64 {
    let mut epoch = [0u8; 8];
    match messages::random_bytes() {
        Ok(bytes) => epoch.copy_from_slice(&bytes[..8]),
        // The kernel's generator failing is no reason to stop gating: the clock is unique
        // enough to tell two references apart.
        Err(_) => epoch = realtime_ns().to_le_bytes(),
    }
    u64::from_le_bytes(epoch).max(1)
}

pub fn run(
    context: &NodeContext,
    logic: GateLogic,
    auto_arm: bool,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let mut arbiter = Arbiter::new(
        logic,
        context.name.as_str(),
        auto_arm,
        realtime_ns(),
        Box::new(new_epoch),
    );
    let inbox = Inbox::new(1024, TICK, shutdown);
    let (bus, names) = (&context.bus, &context.names);
    // Every input topic: accepted values in, anything else as garbage (it inhibits).
    let _subscriptions = [
        inbox.subscribe(bus, &names.gaze(), Input::Gaze)?,
        inbox.subscribe(bus, &names.motion(), Input::Motion)?,
        inbox.subscribe(bus, &names.health_all(), Input::Health)?,
        inbox.subscribe(bus, &names.camera_state(CameraId::Left), Input::Camera)?,
        inbox.subscribe(bus, &names.camera_state(CameraId::Right), Input::Camera)?,
        inbox.subscribe(bus, &names.command(), Input::Command)?,
        // The other hosts' clocks, as their launchers measure them against this host's.
        inbox.subscribe(bus, &names.clock_all(), Input::HostClock)?,
        inbox.watch_alive(bus, Input::Alive)?,
    ];
    let gate_publisher = context.bus.publisher(&names.gate())?;
    let events = context.bus.publisher(&names.events())?;
    let reference_publisher = context.bus.publisher(&names.reference())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let mut refusals = nodekit::Throttle::new();
    let mut out = Vec::new();

    loop {
        let input = match inbox.next() {
            Next::Input(input) => input,
            Next::Garbage(what) => Input::Garbage(what),
            Next::Tick => Input::Tick,
            Next::Stop => break,
        };
        let (mono, real) = (monotonic_ns(), realtime_ns());
        if let Input::Gaze(gaze) = &input {
            health.handled(real - gaze.stamp.capture_ns);
        }
        arbiter.step(input, mono, real, &mut out);
        for output in out.drain(..) {
            match output {
                Output::Gate(gate) => gate_publisher.put(&gate)?,
                Output::Event(event) => events.put(&event)?,
                Output::Reference(epoch) => reference_publisher.put(&epoch)?,
                Output::Log(line) => eprintln!("arbiter: {line}"),
                Output::Refused(line) => {
                    if let Some(n) = refusals.occurred() {
                        eprintln!("arbiter: {line} ({n} so far)");
                    }
                }
            }
        }
        if arbiter.clock_jumped() {
            // The INHIBIT that says so is out. This run is over: the beam interface refuses
            // it after the same jump, and our validities are dated on a clock that stepped.
            // The launcher's restart is a new run; the restart latches until an operator
            // reset.
            anyhow::bail!(
                "this host's realtime clock jumped: exiting for a new run (the restart latches)"
            );
        }
        let (garbage, refused) = (arbiter.garbage, arbiter.refused);
        let state = HealthState::degraded_if(garbage + refused > 0);
        health.maybe_report(real, state, || {
            format!("{garbage} refused inputs, {refused} refused commands")
        })?;
    }
    Ok(())
}
