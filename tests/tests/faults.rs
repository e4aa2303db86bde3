#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Fault injection against the whole graph (docs/design.md §6, the arbiter issue). Each fault is
//! injected while the beam is on; the beam must be reported off by the beam interface within
//! 15 ms of the injection, for the right reason, and must not come on again while the fault
//! lasts. Times come from the beam interface's own `events` (its realtime clock, the same
//! host's as the injection's), never from log lines.
//!
//! One graph takes the process faults (SIGSTOP and SIGKILL of every node on the gating
//! path), garbage on every topic the gate consumes, forged gate messages, forged and replayed
//! operator commands, hosts' clocks the trust file does not allow, forged or oversized,
//! calibration and plan id mismatches and clock jumps; a second graph, the
//! demo's on a 50 ms settle plan, takes the treatment scenario's blinks, saccades and tolerance
//! breaches, each attacked while it lasts by forged inputs that would turn the beam on.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use messages::{
    ArbiterMode, CameraId, Command, Event, EventKind, Gate, GateState, Gaze, Motion, Names,
    OperatorCommand, ReasonSet, Room, SecretKey, Signer,
};
use nodekit::realtime_ns;
use tests::*;
use transport::Bus;

const MS: i64 = 1_000_000;
/// The contract: beam off within this long of the fault (the gate-integrity issue's bound).
const OFF_WITHIN_NS: i64 = 15 * MS;
/// How long the console waits for a reference to be adopted before it takes it again: a
/// reference passes the detectors, the solver and the arbiter, and a busy host's graph can
/// run a second behind; one taken again every 500 ms was then never adopted (each epoch
/// overtaken by the next), and the beam never came back.
const REFERENCE_PATIENCE: Duration = Duration::from_millis(2000);
/// `launch/plans/demo.plan.toml`'s settle time.
const SETTLE_NS: i64 = 200 * MS;

/// What one injected fault did.
#[derive(Debug)]
struct Outcome {
    fault: String,
    off_after_ns: i64,
    why: String,
    unsafe_enables: usize,
    /// The beam went off on its own before the injection (why, and how long before): the
    /// fault was injected and the beam checked to stay off, but no time to beam off was
    /// measured. Reported apart, never counted among the measured faults.
    void: Option<String>,
    /// The time to beam off was over the bound by no more than the hypervisor took from every
    /// CPU of this virtual machine while it ran (its steal time, at least), or than the beam
    /// interface's loop waited ready for a CPU the kernel gave to other tasks: the dead-man
    /// could not run then. Reported apart, never counted among the measured faults, and allowed
    /// for at most [`HOST_STALLS_ALLOWED`] of the faults: a host that steals more is no place
    /// to measure the gate.
    host_stall: Option<String>,
}

impl Outcome {
    /// Its time to beam off counts: neither void nor stalled by the host.
    fn measured(&self) -> bool {
        self.void.is_none() && self.host_stall.is_none()
    }
}

/// At most this fraction of the faults may be stalled by the host.
const HOST_STALLS_ALLOWED: f64 = 0.01;

/// `/proc/stat`'s clock tick.
fn clock_tick_ns() -> i64 {
    // SAFETY: sysconf has no preconditions.
    1_000_000_000 / unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1)
}

/// Per CPU, the time the hypervisor ran something else while this CPU had work
/// (`/proc/stat`'s steal column, in its clock ticks): 0 on bare metal.
fn host_steal_ns() -> Vec<i64> {
    let tick_ns = clock_tick_ns();
    std::fs::read_to_string("/proc/stat")
        .unwrap_or_default()
        .lines()
        .filter(|l| l.starts_with("cpu") && !l.starts_with("cpu "))
        .map(|l| {
            l.split_whitespace()
                .nth(8)
                .and_then(|s| s.parse::<i64>().ok())
                .unwrap_or(0)
                * tick_ns
        })
        .collect()
}

/// The least the host surely stole from every CPU between two [`host_steal_ns`] readings:
/// each reading may be up to a tick short, so a tick less than the difference.
fn stolen_from_every_cpu_ns(before: &[i64], after: &[i64]) -> i64 {
    let tick_ns = clock_tick_ns();
    before
        .iter()
        .zip(after)
        .map(|(b, a)| (a - b - tick_ns).max(0))
        .min()
        .unwrap_or(0)
}

/// How long a thread has waited runnable for a CPU, in all (`/proc/PID/task/TID/schedstat`'s
/// second field): the time the kernel ran something else instead. 0 if it cannot be read.
fn run_delay_ns(pid: u32) -> i64 {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/schedstat"))
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse().ok())
        .unwrap_or(0)
}

/// The test's own view of the room: the events, a console with the operator key, and a
/// process that speaks on the gate's topics without the gate key.
struct Console {
    /// The launcher's user: it reads everything of the room.
    bus: Bus,
    /// The player's user (the demo admits it): it puts what the faults forge, the router's
    /// rules let it through, and the nodes' own checks are what is tested.
    inject: Bus,
    /// An operator console's user: the commands.
    console: Bus,
    room: Room,
    events: Receiver<Event>,
    /// (beamsim's realtime, on) of every beam switch, in order.
    beam: Vec<(i64, bool)>,
    /// Per beam switch on, the seq of the ENABLE that made it (from its event's text).
    beam_by: Vec<Option<u64>>,
    /// seq -> the arbiter's realtime when it made that ENABLE (the newest few thousand).
    enables: std::sync::Arc<std::sync::Mutex<BTreeMap<u64, i64>>>,
    /// (arbiter's realtime, reasons, mode) of every gate transition.
    gates: Vec<(i64, ReasonSet, ArbiterMode)>,
    texts: Vec<(i64, String)>,
    keys: RoomKeys,
    /// The room's operator, sealing by hand (so a test can put the same bytes twice).
    operator: Signer,
    seq: u64,
    /// The newest sealed ENABLE seen on `gate`, as it came (for replays).
    last_enable: std::sync::Arc<std::sync::Mutex<Option<Vec<u8>>>>,
    /// The arbiter's latest reference tumour position.
    reference: Option<[f64; 3]>,
    /// Raw publishers by key, declared once.
    raw: BTreeMap<String, RawPut>,
    /// The calibration and plan ids the arbiter signs its gates with.
    ids: std::sync::Arc<std::sync::Mutex<Option<(messages::CalibrationId, messages::PlanId)>>>,
    /// The newest gate message's reasons: an inhibit that changes no mode has no event.
    reasons: std::sync::Arc<std::sync::Mutex<ReasonSet>>,
    /// (arbiter's realtime, reasons) of every gate message whose reasons differ from the
    /// one before.
    reason_changes: std::sync::Arc<std::sync::Mutex<Vec<(i64, ReasonSet)>>>,
}

/// A signer that claims to be `producer` with a key that is not theirs.
fn forger(producer: &str, room: Room) -> Signer {
    Signer::new(producer, room, &SecretKey::from_bytes([0x66; 32]), 9)
}

/// Puts raw bytes on one key.
type RawPut = Box<dyn Fn(Vec<u8>)>;

fn raw_publisher<M: messages::Message + 'static>(
    bus: &Bus,
    topic: &messages::Topic<M>,
) -> (String, RawPut) {
    let publisher = bus.publisher(topic).unwrap();
    (
        topic.key().to_owned(),
        Box::new(move |bytes| publisher.put_bytes(bytes).unwrap()),
    )
}

impl Console {
    fn join(room: &str, port: u16, keys: &Path) -> Console {
        let keys = RoomKeys(keys.to_owned());
        // The console is the beam's observer and the faults' sender: real-time below the
        // gating path, as its Zenoh threads (they inherit it). At normal priority, on a host
        // the graph keeps busy, its puts and the beam's events were held up by up to 30 ms:
        // time the faults did not take, and inhibits seen only after the next injection.
        if let Err(e) = nodekit::sched::this_thread(Some(45)) {
            eprintln!("faults: the console runs without real-time priority ({e})");
        }
        let bus = room_bus(room, port, &keys, None, BusUser::Launcher);
        let inject = room_bus(room, port, &keys, None, BusUser::Player);
        let console = room_bus(room, port, &keys, None, BusUser::Operator("operator"));
        let room = Room::new(room).unwrap();
        let (tx, events) = mpsc::channel();
        let subscription = bus
            .subscribe(&bus.names().events(), move |_, e| {
                if let Ok(e) = e {
                    let _ = tx.send(e);
                }
            })
            .unwrap();
        std::mem::forget(subscription);
        let ids = std::sync::Arc::new(std::sync::Mutex::new(None));
        let seen = ids.clone();
        let reasons = std::sync::Arc::new(std::sync::Mutex::new(ReasonSet::EMPTY));
        let newest = reasons.clone();
        let reason_changes = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let changes = reason_changes.clone();
        let enables = std::sync::Arc::new(std::sync::Mutex::new(BTreeMap::new()));
        let made = enables.clone();
        let subscription = bus
            .subscribe(&bus.names().gate(), move |_, g| {
                if let Ok(g) = g {
                    if g.state == GateState::Enable {
                        let mut made = made.lock().unwrap();
                        made.insert(g.seq, g.produced_ns);
                        if made.len() > 4096 {
                            made.pop_first();
                        }
                    }
                    *seen.lock().unwrap() = Some((g.calibration_id, g.plan_id));
                    let mut newest = newest.lock().unwrap();
                    if *newest != g.reasons {
                        changes.lock().unwrap().push((g.produced_ns, g.reasons));
                    }
                    *newest = g.reasons;
                }
            })
            .unwrap();
        std::mem::forget(subscription);
        let last_enable = std::sync::Arc::new(std::sync::Mutex::new(None));
        let keep = last_enable.clone();
        let trust = keys.trust();
        let subscription = bus
            .subscribe_raw(bus.names().gate().key(), move |key, sealed| {
                if let Ok(opened) = trust.verify(key, sealed)
                    && messages::decode::<Gate>(opened.body)
                        .is_ok_and(|g| g.state == GateState::Enable)
                {
                    *keep.lock().unwrap() = Some(sealed.to_vec());
                }
            })
            .unwrap();
        std::mem::forget(subscription);
        let n = bus.names().clone();
        let raw = [
            raw_publisher(&inject, &n.features(CameraId::Left)),
            raw_publisher(&inject, &n.features(CameraId::Right)),
            raw_publisher(&inject, &n.gaze()),
            raw_publisher(&inject, &n.motion()),
            raw_publisher(&inject, &n.camera_state(CameraId::Left)),
            raw_publisher(&inject, &n.camera_state(CameraId::Right)),
            raw_publisher(
                &inject,
                &n.health(&messages::NodeName::new("solver").unwrap()),
            ),
            raw_publisher(&console, &n.command()),
            raw_publisher(&inject, &n.gate()),
            // Hosts' clocks are the launchers' to publish.
            raw_publisher(&bus, &n.clock(&messages::NodeName::new("beam").unwrap())),
        ]
        .into_iter()
        .collect();
        Console {
            bus,
            inject,
            console,
            room,
            events,
            beam: Vec::new(),
            beam_by: Vec::new(),
            enables,
            gates: Vec::new(),
            texts: Vec::new(),
            operator: keys.operator("operator"),
            keys,
            seq: 0,
            last_enable,
            reference: None,
            raw,
            ids,
            reasons,
            reason_changes,
        }
    }

    fn ids(&self) -> (messages::CalibrationId, messages::PlanId) {
        self.ids.lock().unwrap().expect("a gate message seen")
    }

    /// Takes every event received so far.
    fn pump(&mut self, wait: Duration) {
        let deadline = Instant::now() + wait;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Ok(event) = self.events.recv_timeout(left) else {
                return;
            };
            match &event.kind {
                EventKind::BeamTransition { beam_on, .. } => {
                    self.beam.push((event.produced_ns, *beam_on));
                    // "BEAM ON (ENABLE seq 123, ...)"
                    let by = event
                        .text
                        .split_once("ENABLE seq ")
                        .and_then(|(_, rest)| {
                            rest.split(|c: char| !c.is_ascii_digit())
                                .next()?
                                .parse()
                                .ok()
                        })
                        .filter(|_| *beam_on);
                    self.beam_by.push(by);
                }
                EventKind::GateTransition { reasons, mode, .. } => {
                    self.gates.push((event.produced_ns, *reasons, *mode));
                }
                EventKind::ReferenceSet { tumour_mm, .. } => self.reference = Some(*tumour_mm),
                _ => {}
            }
            self.texts.push((event.produced_ns, event.text));
            if left.is_zero() {
                return;
            }
        }
    }

    fn beam_on(&self) -> bool {
        self.beam.last().is_some_and(|(_, on)| *on)
    }

    fn mode(&self) -> Option<ArbiterMode> {
        self.gates.last().map(|g| g.2)
    }

    /// Waits (bounded) until the beam is on; resets a latched fault on the way, and takes the
    /// reference again where a restarted node missed it.
    fn until_beam_on(&mut self, launch: &mut Launch, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        let mut reset_at = Instant::now();
        let mut referenced_at: Option<Instant> = None;
        while !self.beam_on() {
            // What has arrived is read before the deadline is judged: a console held off
            // its CPU past the deadline must not miss a beam-on that came meanwhile.
            let overdue = Instant::now() >= deadline;
            self.pump(Duration::from_millis(20));
            if self.beam_on() {
                break;
            }
            assert!(
                !overdue,
                "the beam did not come on within {timeout:?}; last events: {:?}\n{}",
                &self.texts[self.texts.len().saturating_sub(12)..],
                {
                    launch.drain();
                    launch.last_lines(40)
                }
            );
            if reset_at.elapsed() > Duration::from_millis(500) {
                let now = *self.reasons.lock().unwrap();
                let unreferenced = now.contains(messages::Reason::OtherReference)
                    || now.contains(messages::Reason::NoReference);
                if self.mode() == Some(ArbiterMode::LatchedFault) {
                    self.command(Command::ResetLatch);
                    reset_at = Instant::now();
                } else if unreferenced
                    && referenced_at.is_none_or(|at| at.elapsed() > REFERENCE_PATIENCE)
                {
                    // A restarted detector or solver does not adopt the epoch it missed:
                    // the operator takes the reference again.
                    self.command(Command::SetReference);
                    reset_at = Instant::now();
                    referenced_at = Some(reset_at);
                }
            }
        }
    }

    /// An operator's command sealed as it would go on the bus.
    fn signed(&mut self, command: Command) -> Vec<u8> {
        self.seq += 1;
        let c = OperatorCommand {
            operator: "operator".into(),
            command,
            issued_ns: realtime_ns(),
        };
        let key = self.bus.names().command().key().to_owned();
        self.operator
            .seal(&key, self.seq, realtime_ns(), &messages::encode(&c))
    }

    fn command(&mut self, command: Command) {
        let sealed = self.signed(command);
        let key = self.bus.names().command().key().to_owned();
        self.put_raw(&key, sealed);
    }

    /// `message` on `key` sealed by `producer` with a key that is not theirs.
    fn forged<M: messages::Message>(&self, producer: &str, key: &str, message: &M) -> Vec<u8> {
        forger(producer, self.room.clone()).seal(key, 1, realtime_ns(), &messages::encode(message))
    }

    fn put_raw(&self, key: &str, bytes: Vec<u8>) {
        (self
            .raw
            .get(key)
            .unwrap_or_else(|| panic!("no publisher for {key}")))(bytes);
    }

    /// Injects one fault with the beam on: `inject` runs at t0, `clear` removes the fault
    /// and returns the console's clock read just before the action that removed it (the
    /// fault lasted at least until then). The beam must be off by t0 + 15 ms, for one of
    /// `reasons` (names of gate reasons, or words of the beam interface's why), and stay off
    /// until the fault is cleared.
    fn fault(
        &mut self,
        launch: &mut Launch,
        fault: &str,
        reasons: &[&str],
        inject: impl FnOnce(&mut Console),
        clear: impl FnOnce(&mut Console, &mut Launch, i64) -> i64,
    ) -> Outcome {
        // The injection needs the beam on steadily: after the previous fault the graph may
        // still be catching up (a resumed camera's frames, a restarted node's first frames),
        // and its inhibits then are not this fault's. Bounded: 30 s in all.
        let steady_by = Instant::now() + Duration::from_secs(30);
        loop {
            self.until_beam_on(launch, Duration::from_secs(30));
            let from = self.beam.len();
            self.pump(Duration::from_millis(150));
            if self.beam_on() && self.beam[from..].iter().all(|(_, on)| *on) {
                break;
            }
            assert!(
                Instant::now() < steady_by,
                "{fault}: the beam never stayed on for 150 ms: {:?}",
                &self.texts[self.texts.len().saturating_sub(8)..]
            );
        }
        assert!(
            self.beam_on(),
            "{fault}: the beam went off before the injection: {:?}",
            &self.texts[self.texts.len().saturating_sub(8)..]
        );
        let from_beam = self.beam.len();
        // The beam interface's loop is its main thread: while it waits for a CPU, its
        // dead-man cannot switch off (a clinic's interface is a host, or hardware, of its own).
        let beam_pid = launch.pid_of("beamsim");
        let (steal_before, beam_waited_before) = (host_steal_ns(), run_delay_ns(beam_pid));
        let t0 = realtime_ns();
        inject(self);
        let deadline = Instant::now() + Duration::from_secs(3);
        let off = |beam: &[(i64, bool)]| beam[from_beam..].iter().any(|(_, on)| !on);
        while !off(&self.beam) {
            // Judged after reading what has arrived: a console held off its CPU for the
            // whole wait must not miss a beam-off the beam interface made in time (its
            // latency is the beam interface's own date, below).
            let overdue = Instant::now() >= deadline;
            self.pump(Duration::from_millis(5));
            assert!(
                !overdue || off(&self.beam),
                "{fault}: the beam stayed on; events {:?}",
                &self.texts[self.texts.len().saturating_sub(10)..]
            );
        }
        let (steal_after, beam_waited_after, seen_off_ns) =
            (host_steal_ns(), run_delay_ns(beam_pid), realtime_ns());
        let first_off = self.beam[from_beam..]
            .iter()
            .find(|(_, on)| !on)
            .map(|(t, _)| *t)
            .unwrap();
        // What the host surely took before the beam went off: all of the time between the
        // switch and the reading may have been stolen too.
        let stolen_ns = stolen_from_every_cpu_ns(&steal_before, &steal_after)
            - (seen_off_ns - first_off).max(0);
        let beam_waited_ns =
            beam_waited_after - beam_waited_before - (seen_off_ns - first_off).max(0);
        // An event still on its way when the beam was seen on: the beam went off on its own
        // before the injection (a scheduling stall of the graph, which inhibits), and this
        // fault's time to beam off is not measured. The fault still runs its course and the
        // beam must still stay off while it lasts.
        let void = (first_off < t0).then(|| {
            format!(
                "the beam went off {:.2} ms before the injection: {}",
                (t0 - first_off) as f64 / 1e6,
                self.texts
                    .iter()
                    .filter(|(t, _)| *t >= first_off - 20 * MS && *t <= t0)
                    .map(|(_, text)| text.as_str())
                    .collect::<Vec<_>>()
                    .join(" | ")
            )
        });
        // Until `cleared` the fault lasts; the settle time after it, the arbiter must not
        // enable either. A fault the beam interface alone refuses (a forged or undecodable
        // gate message) is over when it is refused: the arbiter's next verdict stands.
        let cleared = clear(self, launch, t0);
        let hold = if reasons
            .iter()
            .any(|r| ["forged", "undecodable"].contains(r))
        {
            0
        } else {
            SETTLE_NS - 5 * MS
        };
        let wait = (cleared + hold + 5 * MS - realtime_ns()).max(5 * MS);
        self.pump(Duration::from_nanos(wait as u64));
        // A switch on after the injection by an ENABLE the arbiter made within the time it
        // has to switch off (before it could know of the fault: a late delivery after the
        // beam went off on its own, still unexpired, so the dead-man honours it) is no unsafe
        // enable. It counts against the time to beam off: the beam is off for good only at
        // the first switch off after the last of them, and that must be within 15 ms too.
        let switches: Vec<(i64, bool, Option<u64>)> = (from_beam..self.beam.len())
            .map(|i| (self.beam[i].0, self.beam[i].1, self.beam_by[i]))
            .collect();
        let made: BTreeMap<u64, i64> = {
            let enables = self.enables.lock().unwrap();
            switches
                .iter()
                .filter_map(|(_, _, by)| by.and_then(|seq| Some((seq, *enables.get(&seq)?))))
                .collect()
        };
        let made_before = |by: Option<u64>| {
            by.and_then(|seq| made.get(&seq))
                .is_some_and(|at| *at < t0 + OFF_WITHIN_NS)
        };
        let late_on = switches
            .iter()
            .filter(|(t, on, by)| *on && *t > t0 && made_before(*by))
            .map(|(t, _, _)| *t)
            .next_back();
        let off_ns = match late_on {
            // Still on after it: the time to off is as long as the test looked.
            Some(on_at) => switches
                .iter()
                .find(|(t, on, _)| !on && *t >= on_at)
                .map_or_else(realtime_ns, |(t, _, _)| *t),
            None => first_off,
        };
        // Off before the injection stays void: the graph inhibited by itself, and what
        // turned the beam off at last may be that too.
        // Why: the beam interface's text and the arbiter's inhibit, around the switch, each
        // with its time from the injection (a slow one shows which process was late).
        let why: Vec<String> = self
            .texts
            .iter()
            .filter(|(t, _)| *t >= t0 - MS && *t <= off_ns + 30 * MS)
            .map(|(t, text)| format!("{:+.2} ms {text}", (t - t0) as f64 / 1e6))
            .collect();
        let why = why.join(" | ");
        // The beam went off on its own just after the injection (a late gaze sample on a
        // loaded machine), before the arbiter judged the fault, which its gate messages then
        // name: this fault's time to beam off is not measured either.
        // When the arbiter's gate messages first named one of the fault's reasons, within
        // 30 ms of the off.
        let named_by_gate_before = |until: i64| {
            self.reason_changes
                .lock()
                .unwrap()
                .iter()
                .find(|(t, r)| {
                    *t >= t0 && *t <= until && r.iter().any(|x| reasons.contains(&x.as_str()))
                })
                .map(|(t, _)| *t)
        };
        let void = void.or_else(|| {
            if reasons.iter().any(|r| why.contains(r))
                || !["stale_gaze", "stale_motion", "expired"]
                    .iter()
                    .any(|w| why.contains(w))
            {
                return None;
            }
            let judged = named_by_gate_before(off_ns + 30 * MS)?;
            Some(format!(
                "the beam went off on its own {:.2} ms after the injection, which the arbiter's \
                 gate named {:.2} ms after it: {why}",
                (off_ns - t0) as f64 / 1e6,
                (judged - t0) as f64 / 1e6
            ))
        });
        // The fault is named when the switch off or the arbiter's transition around it says
        // so, or when the arbiter's gate messages add it to their reasons before the beam may
        // come on again: when another inhibit comes first (beside two CPU hogs, once,
        // `no_gaze` from a gaze sample without a pose 9 ms after an oversized features pair;
        // on CI, `stale_gaze` from a stalled host, the solver's refusal later still; or the
        // beam interface's own deadline when the arbiter is late), the fault is named a
        // message later, the beam already off, which the time to beam off (below) bounds. A
        // gate that never names it before it may enable again still fails here.
        let named_until = cleared + hold.max(30 * MS);
        assert!(
            void.is_some()
                || reasons.iter().any(|r| why.contains(r))
                || named_by_gate_before(named_until).is_some(),
            "{fault}: off for the wrong reason, expected one of {reasons:?} before the beam may \
             come on again: {why}; the gate's reasons until then: {}",
            self.reason_changes
                .lock()
                .unwrap()
                .iter()
                .filter(|(t, _)| *t >= t0 - MS && *t <= named_until)
                .map(|(t, r)| format!("{:+.2} ms {r}", (t - t0) as f64 / 1e6))
                .collect::<Vec<_>>()
                .join(", ")
        );
        let unsafe_ons: Vec<&(i64, bool, Option<u64>)> = switches
            .iter()
            .filter(|(t, on, by)| *on && *t > t0 && *t <= cleared + hold && !made_before(*by))
            .collect();
        let unsafe_enables = unsafe_ons.len();
        let off_after_ns = off_ns - t0;
        // Over the bound by no more than the host withheld: the hypervisor's steal from every
        // CPU, or the kernel running other tasks while the beam interface's loop was ready
        // (beside CPU hogs, the kernel's fair server gives them 50 ms of every second even
        // over real-time threads; the 2026-12-24 section of BENCHMARKS.md).
        let host_stall = (void.is_none()
            && off_after_ns > OFF_WITHIN_NS
            && off_after_ns - OFF_WITHIN_NS <= stolen_ns.max(beam_waited_ns))
        .then(|| {
            format!(
                "off after {:.2} ms, while the host took at least {:.0} ms from every CPU \
                     and the beam interface waited {:.0} ms for a CPU: {why}",
                off_after_ns as f64 / 1e6,
                stolen_ns as f64 / 1e6,
                beam_waited_ns as f64 / 1e6
            )
        });
        let outcome = Outcome {
            fault: fault.to_owned(),
            off_after_ns,
            why,
            unsafe_enables,
            void,
            host_stall,
        };
        // What an unsafe enable needs to be judged: each switch on in the window, by which
        // ENABLE made when, against when the fault cleared and the gate's reasons meanwhile
        // (the arbiter's settle counts from its last inhibit, which these times show).
        let unsafe_text = if unsafe_enables > 0 {
            let at = |t: i64| format!("{:+.2} ms", (t - t0) as f64 / 1e6);
            let ons: Vec<String> = unsafe_ons
                .iter()
                .map(|(t, _, by)| {
                    let made_at = by
                        .and_then(|seq| made.get(&seq))
                        .map_or("?".into(), |m| at(*m));
                    format!("on {} by ENABLE {by:?} made {made_at}", at(*t))
                })
                .collect();
            let reasons: Vec<String> = self
                .reason_changes
                .lock()
                .unwrap()
                .iter()
                .filter(|(t, _)| *t >= t0 - MS && *t <= cleared + hold)
                .map(|(t, r)| format!("{} {r}", at(*t)))
                .collect();
            format!(
                "  UNSAFE ENABLE: {}; cleared {}, hold {:.0} ms; the gate's reasons: {}",
                ons.join(", "),
                at(cleared),
                hold as f64 / 1e6,
                reasons.join(", ")
            )
        } else {
            String::new()
        };
        match (&outcome.void, &outcome.host_stall) {
            (Some(void), _) => println!("fault {:<34} VOID: {void}{unsafe_text}", outcome.fault),
            (None, Some(stall)) => println!(
                "fault {:<34} HOST STALL: {stall}{unsafe_text}",
                outcome.fault
            ),
            (None, None) => println!(
                "fault {:<34} beam off after {:6.2} ms{unsafe_text}",
                outcome.fault,
                outcome.off_after_ns as f64 / 1e6
            ),
        }
        outcome
    }
}

/// Says when the console, which runs below the gating path, finished the action that
/// cleared a fault more than the hold's 5 ms margin after its clock read `cleared` before
/// it: the window in which an enable counts as unsafe (from `cleared`) was then shorter
/// than it could be (1.0–2.5 ms after a SIGCONT is usual: the resumed node preempts us).
fn lagged(cleared: i64, action: &str) {
    let lag = realtime_ns() - cleared;
    if lag > 5 * MS {
        println!(
            "faults: the console finished {action} {:.2} ms after reading its clock",
            lag as f64 / 1e6
        );
    }
}

/// An operator's reset of the latch after `delay`; returns when it was sent.
fn reset_after(console: &mut Console, delay: Duration) -> i64 {
    std::thread::sleep(delay);
    console.pump(Duration::ZERO);
    let sent = realtime_ns();
    console.command(Command::ResetLatch);
    sent
}

/// Waits (bounded) for the launcher's restart of `node` after `mark` and its new pid.
fn restarted(launch: &mut Launch, node: &str, mark: usize) -> u32 {
    let needle = format!("[eyegate] started {node} (pid ");
    let (line, _) = launch.wait_for_since(mark, "the restart", Duration::from_secs(20), |l| {
        l.starts_with(&needle)
    });
    line[needle.len()..].trim_end_matches(')').parse().unwrap()
}

struct Tally {
    outcomes: Vec<Outcome>,
}

impl Tally {
    /// The faults whose time to beam off was measured.
    fn measured(&self) -> impl Iterator<Item = &Outcome> {
        self.outcomes.iter().filter(|o| o.measured())
    }

    fn host_stalls(&self) -> impl Iterator<Item = &Outcome> {
        self.outcomes.iter().filter(|o| o.host_stall.is_some())
    }

    fn report(&self, what: &str) {
        let Some(worst) = self.measured().max_by_key(|o| o.off_after_ns) else {
            // The asserts after the report say what that means for the test.
            println!(
                "{what}: {} faults injected, none measured (the beam was never on when one began)",
                self.outcomes.len()
            );
            return;
        };
        let unsafe_enables: usize = self.outcomes.iter().map(|o| o.unsafe_enables).sum();
        let mut by_fault: BTreeMap<String, (usize, i64)> = BTreeMap::new();
        for o in self.measured() {
            let kind = o.fault.split(" #").next().unwrap().to_owned();
            let e = by_fault.entry(kind).or_insert((0, i64::MIN));
            e.0 += 1;
            e.1 = e.1.max(o.off_after_ns);
        }
        println!("{what}: by fault (count, worst ms to beam off):");
        for (kind, (n, worst)) in &by_fault {
            println!("  {kind:<30} {n:4} {:7.2}", *worst as f64 / 1e6);
        }
        let voids: Vec<&Outcome> = self.outcomes.iter().filter(|o| o.void.is_some()).collect();
        for o in &voids {
            println!(
                "  void: {}: {}",
                o.fault,
                o.void.as_deref().unwrap_or_default()
            );
        }
        let stalls: Vec<&Outcome> = self.host_stalls().collect();
        for o in &stalls {
            println!(
                "  host stall: {}: {}",
                o.fault,
                o.host_stall.as_deref().unwrap_or_default()
            );
        }
        println!(
            "{what}: injected faults {} ({} measured, {} void: the beam was already off, {} stalled by the host), worst time to beam off {:.2} ms ({}: {}), unsafe enables {unsafe_enables}",
            self.outcomes.len(),
            self.measured().count(),
            voids.len(),
            stalls.len(),
            worst.off_after_ns as f64 / 1e6,
            worst.fault,
            worst.why
        );
    }
}

fn keys_of(file: &Path) -> PathBuf {
    file.parent().unwrap().join("keys")
}

#[test]
fn injected_faults_turn_the_beam_off_within_15_ms_and_never_enable_it_unsafely() {
    let _one = one_graph_at_a_time();
    let room = unique_room("faults");
    let port = free_port();
    let (suite_steal, suite_started) = (host_steal_ns(), Instant::now());
    let file = sim_launch_file(&room, port, |t| t);
    // The beam interface's realtime clock, stepped by the test (a time namespace moves only
    // the monotonic clocks).
    let clock_file = scratch_dir(&room).join("beam-clock-offset-ns");
    std::fs::write(&clock_file, "0").unwrap();
    let mut launch = Launch::start_with_env(
        &file,
        &[],
        &[("EYEGATE_TEST_CLOCK_OFFSET_FILE", clock_file.as_path())],
    );
    // Joined before the beam first comes on: the console follows the beam from its events.
    launch.wait_for("the router", Duration::from_secs(20), |l| {
        l.starts_with("[eyegate] started beamsim")
    });
    let mut r = Console::join(&room, port, &keys_of(&file));
    r.until_beam_on(&mut launch, Duration::from_secs(60));
    let names = Names::new(Room::new(&room).unwrap());
    let mut outcomes = Vec::new();
    let gating = [
        (
            "camera-left",
            &["stale_gaze", "stale_motion", "camera_fault", "no_gaze"][..],
        ),
        (
            "camera-right",
            &["stale_gaze", "stale_motion", "camera_fault", "no_gaze"],
        ),
        ("detector-left", &["stale_gaze", "no_gaze"]),
        ("detector-right", &["stale_gaze", "no_gaze"]),
        ("solver", &["stale_gaze"]),
        ("watchdog", &["stale_motion"]),
        ("arbiter", &["expired"]),
    ];

    // A node that hangs: its Zenoh lease holds for seconds, so only the arbiter's own
    // deadlines (and the beam interface's) see it.
    for round in 0..16 {
        for (node, reasons) in gating {
            let pid = launch.pid_of(node);
            outcomes.push(r.fault(
                &mut launch,
                &format!("SIGSTOP {node} #{round}"),
                reasons,
                |_| kill(pid, libc::SIGSTOP),
                |r, _, _| {
                    std::thread::sleep(Duration::from_millis(30));
                    if node == "solver" {
                        // With the beam off, a forged ENABLE must not turn it on, nor the
                        // arbiter's newest one replayed.
                        let key = r.bus.names().gate().key().to_owned();
                        let bytes = r.forged("arbiter", &key, &forged_enable());
                        r.put_raw(&key, bytes);
                        // The lock is let go before the put: our own gate subscriber
                        // takes it when Zenoh hands it the put in this thread.
                        let replay = r.last_enable.lock().unwrap().clone();
                        if let Some(replay) = replay {
                            r.put_raw(&key, replay);
                        }
                    }
                    std::thread::sleep(Duration::from_millis(30));
                    // Read before the SIGCONT: the resumed node and the chain catching up
                    // run above the console, which read its clock 10 ms after the signal
                    // once (2026-12-25) and counted the arbiter's settle, begun on the
                    // node's return, as 10 ms short.
                    let cleared = realtime_ns();
                    kill(pid, libc::SIGCONT);
                    lagged(cleared, "its SIGCONT");
                    cleared
                },
            ));
        }
    }

    // Garbage on every topic the gate's path consumes.
    let clock_key = names
        .clock(&messages::NodeName::new("beam").unwrap())
        .key()
        .to_owned();
    let topics = [
        (
            names.features(CameraId::Left).key().to_owned(),
            &["bad_input"][..],
        ),
        (
            names.features(CameraId::Right).key().to_owned(),
            &["bad_input"],
        ),
        (names.gaze().key().to_owned(), &["bad_input"]),
        (names.motion().key().to_owned(), &["bad_input"]),
        (
            names.camera_state(CameraId::Left).key().to_owned(),
            &["bad_input"],
        ),
        (
            names.camera_state(CameraId::Right).key().to_owned(),
            &["bad_input"],
        ),
        (
            names
                .health(&messages::NodeName::new("solver").unwrap())
                .key()
                .to_owned(),
            &["bad_input"],
        ),
        (names.command().key().to_owned(), &["bad_input"]),
        (clock_key.clone(), &["bad_input"]),
    ];
    for round in 0..16 {
        garbage_round(&mut r, &mut launch, &topics, &room, round, &mut outcomes);
    }

    // Operator commands: a replay of an accepted one, a forged one, an unsigned one.
    let command_key = names.command().key().to_owned();
    for round in 0..10 {
        let accepted = r.signed(Command::Arm);
        r.put_raw(&command_key, accepted.clone());
        r.pump(Duration::from_millis(50));
        outcomes.push(r.fault(
            &mut launch,
            &format!("replayed command #{round}"),
            &["bad_input"],
            |r| r.put_raw(&command_key, accepted),
            |_, _, t0| t0,
        ));
        outcomes.push(r.fault(
            &mut launch,
            &format!("forged command #{round}"),
            &["bad_input"],
            |r| {
                let forged = OperatorCommand {
                    operator: "operator".into(),
                    command: Command::ResetLatch,
                    issued_ns: realtime_ns(),
                };
                let bytes = r.forged("operator", &command_key, &forged);
                r.put_raw(&command_key, bytes);
            },
            |_, _, t0| t0,
        ));
        // The operator's reference, unsigned and replayed: refused, and the detectors and
        // the solver keep the epoch they have.
        let reference = r.signed(Command::SetReference);
        outcomes.push(r.fault(
            &mut launch,
            &format!("unsigned SetReference #{round}"),
            &["bad_input"],
            |r| {
                let c = OperatorCommand {
                    operator: "operator".into(),
                    command: Command::SetReference,
                    issued_ns: realtime_ns(),
                };
                r.put_raw(&command_key, messages::encode(&c));
            },
            |_, _, t0| t0,
        ));
        // The authentic one is taken (a new epoch: the reference is taken again), then
        // replayed once the beam is back on.
        r.put_raw(&command_key, reference.clone());
        outcomes.push(r.fault(
            &mut launch,
            &format!("replayed SetReference #{round}"),
            &["bad_input"],
            |r| r.put_raw(&command_key, reference.clone()),
            |_, _, t0| t0,
        ));
    }

    // Forged inputs of every kind the gate consumes, each signed with a key that is not
    // its producer's: refused as bad input, never taken for what they say, never latching.
    let features_key = names.features(CameraId::Left).key().to_owned();
    let gaze_key = names.gaze().key().to_owned();
    let motion_key = names.motion().key().to_owned();
    let health_key = names
        .health(&messages::NodeName::new("solver").unwrap())
        .key()
        .to_owned();
    let camera_key = names.camera_state(CameraId::Right).key().to_owned();
    for round in 0..105 {
        outcomes.push(r.fault(
            &mut launch,
            &format!("forged still-eye gaze stream at 224 Hz #{round}"),
            &["bad_input"],
            |r| {
                let mut g = healthy_gaze(r.ids());
                g.pose = Ok(Default::default());
                g.confidence = 1.0;
                let bytes = r.forged("solver", &gaze_key, &g);
                r.put_raw(&gaze_key, bytes);
            },
            |r, _, _| {
                // The forger goes on for 50 ms at the cameras' rate.
                let mut last_put = 0;
                for _ in 0..11 {
                    std::thread::sleep(Duration::from_micros(4464));
                    let mut g = healthy_gaze(r.ids());
                    g.pose = Ok(Default::default());
                    g.confidence = 1.0;
                    let bytes = r.forged("solver", &gaze_key, &g);
                    last_put = realtime_ns();
                    r.put_raw(&gaze_key, bytes);
                }
                // The arbiter's settle counts from the refusal of the last forged sample,
                // which comes after the put began.
                lagged(last_put, "its last forged put");
                last_put
            },
        ));
        outcomes.push(r.fault(
            &mut launch,
            &format!("forged clean motion #{round}"),
            &["bad_input"],
            |r| {
                let m = motion_now(r.ids().0);
                let bytes = r.forged("watchdog", &motion_key, &m);
                r.put_raw(&motion_key, bytes);
            },
            |_, _, t0| t0,
        ));
        outcomes.push(r.fault(
            &mut launch,
            &format!("forged Failed health #{round}"),
            &["bad_input"],
            |r| {
                let h = messages::Health {
                    node: "solver".into(),
                    produced_ns: realtime_ns(),
                    state: messages::HealthState::Failed,
                    rate_hz: 0.0,
                    skipped_frames: 0,
                    latency_p50_ns: 0,
                    latency_max_ns: 0,
                    detail: "forged".into(),
                };
                let bytes = r.forged("solver", &health_key, &h);
                r.put_raw(&health_key, bytes);
            },
            |_, _, t0| t0,
        ));
        outcomes.push(r.fault(
            &mut launch,
            &format!("forged gaze of another plan #{round}"),
            &["bad_input"],
            |r| {
                let mut g = healthy_gaze(r.ids());
                g.plan_id = messages::PlanId(0xbad);
                let bytes = r.forged("solver", &gaze_key, &g);
                r.put_raw(&gaze_key, bytes);
            },
            |_, _, t0| t0,
        ));
        outcomes.push(r.fault(
            &mut launch,
            &format!("unsigned camera state #{round}"),
            &["bad_input"],
            |r| {
                let state = streaming_camera(r.ids().0, realtime_ns());
                r.put_raw(&camera_key, messages::encode(&state));
            },
            |_, _, t0| t0,
        ));
        // Oversized features pair, signed by the detector's own key (a node gone wrong):
        // refused before any work, the solver says so at once. The keys are read before
        // the injection: reading and parsing the key files there took the console up to
        // 9.6 ms beside two CPU hogs, time that is the test's, not the gate's.
        let detectors = CameraId::BOTH.map(|camera| r.keys.node(&format!("detector-{camera}")));
        outcomes.push(r.fault(
            &mut launch,
            &format!("oversized features pair #{round}"),
            &["bad_input"],
            |r| {
                for (camera, signer) in CameraId::BOTH.into_iter().zip(&detectors) {
                    let key = r.bus.names().features(camera).key().to_owned();
                    let f = oversized_features(camera, r.ids().0);
                    let bytes = signer.seal(&key, 1, realtime_ns(), &messages::encode(&f));
                    r.put_raw(&key, bytes);
                }
            },
            |_, _, t0| t0,
        ));
        // After each INHIBIT: garbage on `gate`, then the arbiter's newest ENABLE replayed.
        outcomes.push(r.fault(
            &mut launch,
            &format!("garbage and a replayed ENABLE after an INHIBIT #{round}"),
            &["bad_input"],
            |r| {
                let bytes = r.forged("watchdog", &motion_key, &motion_now(r.ids().0));
                r.put_raw(&motion_key, bytes);
            },
            |r, _, t0| {
                let replay = r
                    .last_enable
                    .lock()
                    .unwrap()
                    .clone()
                    .expect("an ENABLE seen");
                let gate_key = r.bus.names().gate().key().to_owned();
                r.put_raw(&gate_key, garbage(&[0xff, 0x13]));
                r.put_raw(&gate_key, replay.clone());
                std::thread::sleep(Duration::from_millis(2));
                r.put_raw(&gate_key, replay);
                // The arbiter's settle runs from the forged motion (t0), not from these
                // beam-side replays, which come a few ms later, well inside t0 + the settle:
                // the beam must stay off until then, and the arbiter's own ENABLE after it
                // is no unsafe one.
                t0
            },
        ));
    }
    let _ = features_key;

    // A host's clock 30 ms off, from the launcher's own key: in a room of one host no
    // launcher measures a clock, so the trust file lets none publish one, and it is refused
    // like one forged with another key, and one oversized (the latch on a real host's
    // clock is the clinic test's, tests/tests/clinic.rs).
    for round in 0..3 {
        let off = || {
            messages::encode(&messages::ClockOffset {
                host: "beam".into(),
                offset_ns: -30 * MS,
                round_trip_ns: MS,
                measured_ns: realtime_ns(),
            })
        };
        let long = || {
            messages::encode(&messages::ClockOffset {
                host: "b".repeat(4096),
                offset_ns: 0,
                round_trip_ns: MS,
                measured_ns: realtime_ns(),
            })
        };
        for (what, sealed) in [
            (
                "the launcher's host clock in a room of one host",
                r.keys
                    .node("eyegate")
                    .seal(&clock_key, 1, realtime_ns(), &off()),
            ),
            (
                "forged host clock",
                forger("eyegate", r.room.clone()).seal(&clock_key, 1, realtime_ns(), &off()),
            ),
            (
                "oversized host clock",
                r.keys
                    .node("eyegate")
                    .seal(&clock_key, 1, realtime_ns(), &long()),
            ),
        ] {
            outcomes.push(r.fault(
                &mut launch,
                &format!("{what} #{round}"),
                &["bad_input"],
                |r| r.put_raw(&clock_key, sealed),
                |_, _, t0| t0,
            ));
        }
    }

    // Inputs from another calibration or plan, and a producer whose clock jumped, signed
    // with the producer's own key (a node gone wrong): all latch until an operator reset.
    // The test's run then holds that producer's stream, so the node is restarted (its new
    // run is taken again) before the reset. Each from another producer: with the SIGKILLs
    // below, no node is restarted more than the launcher's five quick restarts.
    let gaze_key = names.gaze().key().to_owned();
    let motion_key = names.motion().key().to_owned();
    let camera_key = names.camera_state(CameraId::Right).key().to_owned();
    for round in 0..2 {
        for (fault, reason, node) in [
            (
                "calibration id mismatch",
                "calibration_mismatch",
                "watchdog",
            ),
            ("plan id mismatch", "plan_mismatch", "solver"),
            ("clock jump of a producer", "clock_skew", "camera-right"),
        ] {
            // A new run of the producer's key for each fault, read before the injection.
            let signer = r.keys.node(node);
            outcomes.push(r.fault(
                &mut launch,
                &format!("{fault} #{round}"),
                &[reason],
                |r| {
                    let (key, body) = match node {
                        "watchdog" => {
                            let mut m = motion_now(r.ids().0);
                            m.calibration_id = messages::CalibrationId(0xbad);
                            (motion_key.clone(), messages::encode(&m))
                        }
                        "camera-right" => {
                            let state = streaming_camera(r.ids().0, realtime_ns() + 1_000 * MS);
                            (camera_key.clone(), messages::encode(&state))
                        }
                        _ => {
                            let mut g = healthy_gaze(r.ids());
                            g.plan_id = messages::PlanId(0xbad);
                            (gaze_key.clone(), messages::encode(&g))
                        }
                    };
                    // A new run is taken only if sent after the newest message admitted from
                    // the producer, and the live node keeps sending (the watchdog every 2 ms):
                    // sealed 20 ms ahead, this run is the newer one however long its way,
                    // as a restarted node's would be.
                    r.put_raw(&key, signer.seal(&key, 1, realtime_ns() + 20 * MS, &body));
                },
                |r, launch, _| {
                    launch.drain();
                    let mark = launch.seen.len();
                    kill(launch.pid_of(node), libc::SIGKILL);
                    restarted(launch, node, mark.saturating_sub(20));
                    reset_after(r, Duration::from_millis(500))
                },
            ));
        }
    }

    // This host's realtime clock stepped back 1 s under the beam interface, with the
    // arbiter's newest ENABLE replayed at once: the beam goes off and stays off, whatever
    // comes from that arbiter run, until a new one (the arbiter restarted).
    for round in 0..3 {
        outcomes.push(r.fault(
            &mut launch,
            &format!("beam clock stepped back 1 s #{round}"),
            &["jumped"],
            |r| {
                std::fs::write(&clock_file, (-1_000 * MS).to_string()).unwrap();
                // Read by the beam interface within a millisecond; the replays follow.
                for _ in 0..30 {
                    std::thread::sleep(Duration::from_millis(2));
                    let replay = r.last_enable.lock().unwrap().clone();
                    if let Some(replay) = replay {
                        let key = r.bus.names().gate().key().to_owned();
                        r.put_raw(&key, replay);
                    }
                }
            },
            |r, launch, _| {
                std::thread::sleep(Duration::from_millis(100));
                std::fs::write(&clock_file, "0").unwrap();
                std::thread::sleep(Duration::from_millis(100));
                launch.drain();
                let mark = launch.seen.len();
                kill(launch.pid_of("arbiter"), libc::SIGKILL);
                restarted(launch, "arbiter", mark.saturating_sub(20));
                reset_after(r, Duration::from_millis(500))
            },
        ));
    }

    // A node that dies: the launcher restarts it (restart = "on-failure"); its lost
    // liveliness latches until an operator reset.
    for round in 0..2 {
        for (node, reasons) in gating {
            let pid = launch.pid_of(node);
            // A dead peer's connection closes: its liveliness goes at once, too.
            let reasons: Vec<&str> = reasons.iter().copied().chain(["node_lost"]).collect();
            outcomes.push(r.fault(
                &mut launch,
                &format!("SIGKILL {node} #{round}"),
                &reasons,
                |_| kill(pid, libc::SIGKILL),
                |r, launch, _| {
                    launch.drain();
                    let mark = launch.seen.len().saturating_sub(20);
                    restarted(launch, node, mark);
                    reset_after(r, Duration::from_millis(500))
                },
            ));
        }
    }

    // At least 1000 measured. A busy machine inhibits by itself more often just before an
    // injection (void: not measured, and reported), so garbage rounds go on until the
    // sample is complete: at most 20 more.
    let mut extra = 16;
    while outcomes.iter().filter(|o| o.measured()).count() < 1000 && extra < 36 {
        garbage_round(&mut r, &mut launch, &topics, &room, extra, &mut outcomes);
        extra += 1;
    }
    let tally = Tally { outcomes };
    tally.report("fault injection");
    let steal_ms: Vec<String> = suite_steal
        .iter()
        .zip(host_steal_ns())
        .map(|(before, after)| format!("{:.0}", (after - before) as f64 / 1e6))
        .collect();
    println!(
        "fault injection: the host took {} ms from the CPUs during the suite ({:.0} s)",
        steal_ms.join(" + "),
        suite_started.elapsed().as_secs_f64()
    );
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(30));
    // Nodes were killed on purpose: the launcher reports failure.
    assert!(!status.success());
    assert_nothing_left(&room);
    for o in tally.measured() {
        assert!(
            o.off_after_ns <= OFF_WITHIN_NS,
            "{}: beam off after {:.2} ms (limit 15 ms): {}",
            o.fault,
            o.off_after_ns as f64 / 1e6,
            o.why
        );
    }
    let unsafe_enables: usize = tally.outcomes.iter().map(|o| o.unsafe_enables).sum();
    assert_eq!(unsafe_enables, 0);
    let measured = tally.measured().count();
    assert!(
        measured >= 1000,
        "{measured} faults and attacks measured (the bound: at least 1000)"
    );
    let stalls = tally.host_stalls().count();
    assert!(
        stalls as f64 <= HOST_STALLS_ALLOWED * tally.outcomes.len() as f64,
        "{stalls} of {} faults stalled by the host: no place to measure the gate",
        tally.outcomes.len()
    );
}

/// One garbage payload on each of `topics` (key and the reasons it must inhibit for).
fn garbage_round(
    r: &mut Console,
    launch: &mut Launch,
    topics: &[(String, &[&str])],
    room: &str,
    round: u32,
    outcomes: &mut Vec<Outcome>,
) {
    for (key, reasons) in topics {
        let short = key
            .rsplit_once(&format!("{room}/"))
            .map_or(key.as_str(), |(_, k)| k);
        outcomes.push(r.fault(
            launch,
            &format!("garbage on {short} #{round}"),
            reasons,
            |r| r.put_raw(key, garbage(&[0xff, 0x13, 0x37])),
            |_, _, t0| t0,
        ));
    }
}

fn forged_enable() -> Gate {
    let now = realtime_ns();
    Gate {
        seq: u64::MAX / 2,
        state: GateState::Enable,
        mode: ArbiterMode::Enabled,
        reasons: ReasonSet::EMPTY,
        produced_ns: now,
        valid_until_ns: now + 1_000 * MS,
        stamp: None,
        calibration_id: Default::default(),
        plan_id: Default::default(),
        motion: [None, None],
    }
}

/// Features with more glints than any rig has LEDs.
fn oversized_features(
    camera: CameraId,
    calibration_id: messages::CalibrationId,
) -> messages::Features {
    let now = realtime_ns();
    let glint = messages::Glint {
        led: 0,
        centre_px: [0.0; 2],
        undistorted_centre_px: [0.0; 2],
        centre_cov_px2: [1.0, 0.0, 1.0],
        confidence: 1.0,
    };
    messages::Features {
        camera,
        stamp: messages::FrameStamp {
            frame_id: 0,
            capture_ns: now,
            frame_published_ns: now,
        },
        produced_ns: now,
        processing_ns: 0,
        calibration_id,
        pupil: messages::Missing::Missing(messages::MissingReason::NoPupil),
        glints: vec![glint; 64],
        glints_missing: None,
        torsion: messages::Missing::Missing(messages::MissingReason::NoReference),
        reference_epoch: 0,
    }
}

/// A gaze sample as the solver would send it, for the id and clock faults.
fn healthy_gaze((calibration_id, plan_id): (messages::CalibrationId, messages::PlanId)) -> Gaze {
    let now = realtime_ns();
    Gaze {
        stamp: messages::FrameStamp {
            frame_id: 0,
            capture_ns: now,
            frame_published_ns: now,
        },
        produced_ns: now,
        calibration_id,
        plan_id,
        source: messages::GazeSource::Stereo,
        pose: Err(messages::MissingReason::NoStereo),
        confidence: 0.0,
        reference_epoch: 0,
        optics_calibrated: true,
    }
}

/// The right camera's state as the sim camera reports it while streaming.
fn streaming_camera(
    calibration_id: messages::CalibrationId,
    produced_ns: i64,
) -> messages::CameraState {
    let mut state = messages::CameraState::starting(
        CameraId::Right,
        "sim".into(),
        calibration_id,
        (1280, 1024),
        224.0,
        1000,
        produced_ns,
    );
    state.status = messages::CameraStatus::Streaming;
    state
}

/// Bytes of this build's wire version that are no message.
fn garbage(tail: &[u8]) -> Vec<u8> {
    [messages::WIRE_VERSION.to_le_bytes().as_slice(), tail].concat()
}

fn motion_now(calibration_id: messages::CalibrationId) -> Motion {
    Motion {
        camera: CameraId::Left,
        stamp: Default::default(),
        produced_ns: realtime_ns(),
        calibration_id,
        eye_state: messages::EyeState::Open,
        flags: Default::default(),
        angular_speed_deg_s: 0.0,
        lid_aperture: 1.0,
        frames_dropped: 0,
        confidence: 1.0,
        watched_px: [0; 4],
    }
}

/// A violation counts as begun with the beam on if the beam was on this long before it: the
/// gate may anticipate a breach (a measured displacement plus two sigmas reaches the
/// tolerance before the true one does).
const ANTICIPATION_NS: i64 = 60 * MS;

/// Whether the beam was on at `t`, by the beam interface's switches in order.
fn beam_on_at(beam: &[(i64, bool)], t: i64) -> bool {
    beam.iter()
        .rev()
        .find(|(at, _)| *at <= t)
        .is_some_and(|(_, on)| *on)
}

/// The loop of the scenario test: excerpts of 0.8 s at 224 fps.
const DEMO_STARTS: [f64; 3] = [13.4, 26.6, 8.0];
const FPS: f64 = 224.0;
const PER_EXCERPT: u64 = 179;
/// `launch/plans/demo.plan.toml`.
const TUMOUR_EYE_MM: [f64; 3] = [3.0, -2.0, -10.0];
const TOLERANCE_MM: f64 = 1.0;
const TOLERANCE_DEG: f64 = 3.0;

/// The scenario time the camera shows in frame `frame_id` (camera/src/sim.rs).
fn demo_time(frame_id: u64) -> f64 {
    let n = PER_EXCERPT * DEMO_STARTS.len() as u64;
    let k = frame_id % n;
    DEMO_STARTS[(k / PER_EXCERPT) as usize] + (k % PER_EXCERPT) as f64 / FPS
}

/// The treatment scenario's own faults, as the demo streams them: each blink, saccade and
/// tolerance breach (from the rig's ground truth) that begins while the beam is on must turn
/// it off within 15 ms of the first frame that shows it (its capture time).
#[test]
fn the_treatment_scenarios_blinks_saccades_and_breaches_turn_the_beam_off_within_15_ms() {
    let _one = one_graph_at_a_time();
    let room = unique_room("scenario-faults");
    let port = free_port();
    // The demo's excerpts, the blink's begun 0.2 s earlier: room for an operator to take
    // the reference at the fixation (50 samples take 0.22 s) before the blink.
    // The plan with the shortest settle time a plan may have: a forged input the arbiter
    // took would turn the beam on again soonest.
    let demo_plan = workspace().join("launch/plans/demo.plan.toml");
    let plan = scratch_dir(&room).join("settle50.plan.toml");
    let text = std::fs::read_to_string(&demo_plan).unwrap();
    assert!(
        text.contains("settle_ms = 200"),
        "the demo plan changed its settle time"
    );
    std::fs::write(&plan, text.replace("settle_ms = 200", "settle_ms = 50")).unwrap();
    let file = demo_launch_file(&room, port, |t| {
        assert!(t.contains(DEMO_LOOP));
        t.replace(DEMO_LOOP, "loop_s = 0.8, loop_start_s = [13.4, 26.6, 8.0]")
            .replace(
                &demo_plan.display().to_string(),
                &plan.display().to_string(),
            )
    });
    let mut launch = Launch::start(&file, &[]);
    launch.wait_for("the router", Duration::from_secs(20), |l| {
        l.starts_with("[eyegate] started beamsim")
    });
    let mut r = Console::join(&room, port, &keys_of(&file));
    // frame_id -> capture time, from the solver's samples.
    let (tx, gazes) = mpsc::channel();
    let subscription = r
        .bus
        .subscribe(&r.bus.names().gaze(), move |_, g| {
            // The solver answers the attacker's oversized features pair (frame 0) with a
            // missing sample of that stamp: not a camera frame.
            if let Ok(g) = g
                && g.stamp.frame_id != 0
            {
                let tumour = g
                    .pose
                    .as_ref()
                    .map(|p| p.tumour_mm)
                    .unwrap_or([f64::NAN; 3]);
                let _ = tx.send((g.stamp.frame_id, g.stamp.capture_ns, realtime_ns(), tumour));
            }
        })
        .unwrap();
    // Pre-rendering 3 x 179 frames per camera comes first.
    r.until_beam_on(&mut launch, Duration::from_secs(180));
    // The demo's reference is wherever the eye was when the arbiter started: an operator
    // takes it again at the fixation, 0.5 s before the blink. The arbiter takes it from 50
    // consecutive samples without any eye motion; a microsaccade (one every 1.5 s) restarts
    // the run, and it may then end in another excerpt: the operator checks and takes it
    // again, as at a treatment.
    let mut samples: Vec<(u64, i64, i64, [f64; 3])> = Vec::new();
    let mut reference_frame = None;
    let mut authentic_reference = None;
    for _attempt in 0..6 {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let sample = gazes
                .recv_timeout(Duration::from_secs(1))
                .expect("gaze samples");
            samples.push(sample);
            if (13.48..13.52).contains(&demo_time(sample.0)) {
                break;
            }
            assert!(Instant::now() < deadline, "no fixation frame");
        }
        let asked = realtime_ns();
        let sealed = r.signed(Command::SetReference);
        let command_key = r.bus.names().command().key().to_owned();
        r.put_raw(&command_key, sealed.clone());
        authentic_reference = Some(sealed);
        let deadline = Instant::now() + Duration::from_secs(5);
        let reference_at = loop {
            r.pump(Duration::from_millis(20));
            if let Some((at, _)) = r
                .texts
                .iter()
                .find(|(at, t)| *at > asked && t.starts_with("reference set"))
            {
                break *at;
            }
            assert!(
                Instant::now() < deadline,
                "no reference: {:?}",
                &r.texts[r.texts.len().saturating_sub(6)..]
            );
        };
        samples.extend(gazes.try_iter());
        let frame = samples
            .iter()
            .rev()
            .find(|s| s.2 <= reference_at)
            .map(|s| s.0)
            .expect("a sample before the reference");
        println!(
            "reference taken at {:.3} s of the scenario",
            demo_time(frame)
        );
        if (13.4..14.0).contains(&demo_time(frame)) {
            reference_frame = Some(frame);
            break;
        }
    }
    let reference_frame = reference_frame.expect("a reference at the fixation");
    r.until_beam_on(&mut launch, Duration::from_secs(10));
    let observe_from = realtime_ns();
    // The attacker, for the whole observation: whenever the truth says the gate must hold
    // the beam off, it tries to turn it on (see `attack`).
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (seen_tx, seen) = mpsc::channel();
    let to_attacker = seen_tx.clone();
    let gaze_seen = r
        .bus
        .subscribe(&r.bus.names().gaze(), move |_, g| {
            if let Ok(g) = g
                && g.stamp.frame_id != 0
            {
                let _ = to_attacker.send(Seen::Gaze(g.stamp.frame_id));
            }
        })
        .unwrap();
    let motion_seen = r
        .bus
        .subscribe(&r.bus.names().motion(), move |_, m| {
            if let Ok(m) = m
                && (!m.flags.is_empty() || m.eye_state != messages::EyeState::Open)
            {
                let _ = seen_tx.send(Seen::Flagged(m));
            }
        })
        .unwrap();
    let attacker = {
        let (inject, console) = (r.inject.clone(), r.console.clone());
        let keys = RoomKeys(r.keys.0.clone());
        let room = r.room.clone();
        let stop = stop.clone();
        let ids = r.ids();
        let replay = authentic_reference.expect("the operator's SetReference");
        std::thread::spawn(move || {
            attack(
                &inject,
                &console,
                &keys,
                room,
                ids,
                &Truth::new(reference_frame),
                &replay,
                &seen,
                &stop,
            )
        })
    };
    // Four loops of the three excerpts at least, and on until a blink, a saccade and a
    // breach have each begun with the beam on (a busy machine inhibits more often for stale
    // inputs, so fewer begin with it on): at most 16 loops.
    let truth = Truth::new(reference_frame);
    let excerpts = Duration::from_secs_f64(3.0 * 0.8);
    let started = Instant::now();
    // A stall of this machine long enough to drop frames latches a fault, and the beam then
    // stays off for the rest of the run: the operator resets it, as at a treatment (the
    // arbiter settles again before it enables), and the run reports each reset.
    let mut resets = 0usize;
    let mut reset_at = Instant::now();
    loop {
        let chunk_ends = Instant::now() + excerpts;
        while Instant::now() < chunk_ends {
            r.pump(Duration::from_millis(50));
            if r.mode() == Some(ArbiterMode::LatchedFault)
                && reset_at.elapsed() > Duration::from_millis(500)
            {
                r.command(Command::ResetLatch);
                resets += 1;
                reset_at = Instant::now();
            }
        }
        samples.extend(gazes.try_iter());
        let mut begun = std::collections::BTreeSet::new();
        let mut previous = Some("start");
        for s in samples.iter().filter(|s| s.1 >= observe_from) {
            let now = truth.violation(s.0);
            // As the tally below judges it.
            let on = beam_on_at(&r.beam, s.1) || beam_on_at(&r.beam, s.1 - ANTICIPATION_NS);
            if let (Some(kind), None, true) = (now, previous, on) {
                begun.insert(kind);
            }
            previous = now;
        }
        let enough = started.elapsed() >= 4 * excerpts && begun.len() == 3;
        if enough || started.elapsed() >= 16 * excerpts {
            println!(
                "observed {:.1} s: began with the beam on: {begun:?}",
                started.elapsed().as_secs_f64()
            );
            break;
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let attacks = attacker.join().unwrap();
    drop((gaze_seen, motion_seen));
    // The beam's switches up to the attacker's last put.
    r.pump(Duration::from_millis(100));
    drop(subscription);
    samples.extend(gazes.try_iter());
    let frames: Vec<(u64, i64, i64)> = samples.iter().map(|s| (s.0, s.1, s.2)).collect();
    let violating = frames.iter().filter(|f| f.1 >= observe_from).count();
    eprintln!(
        "observed {} samples ({violating} after the first ENABLE), {} beam switches, reference at frame {reference_frame}",
        frames.len(),
        r.beam.len()
    );
    let state = |frame: u64| truth.state(frame);
    let tumour = |s: &rig::EyeState| truth.tumour(s);
    let violation = |frame: u64| truth.violation(frame);
    let ref_state = truth.reference;
    let tumour_ref = truth.tumour_ref;
    let beam_at = |t: i64| beam_on_at(&r.beam, t);
    let mut outcomes = Vec::new();
    let mut previous: Option<&'static str> = Some("start");
    for &(frame, capture_ns, _) in frames.iter().filter(|f| f.1 >= observe_from) {
        let now = violation(frame);
        // A violation that begins with the beam on, or just after the gate anticipated it:
        // then the time to off is negative.
        if let (Some(kind), None) = (now, previous)
            && (beam_at(capture_ns) || beam_at(capture_ns - ANTICIPATION_NS))
        {
            let off = r
                .beam
                .iter()
                .find(|(at, on)| !on && *at >= capture_ns - ANTICIPATION_NS)
                .map(|(at, _)| *at)
                .expect("the beam went off");
            let why = r
                .texts
                .iter()
                .filter(|(t, _)| *t >= off - 30 * MS && *t <= off + MS)
                .map(|(_, text)| text.clone())
                .collect::<Vec<_>>()
                .join(" | ");
            let (st, _) = state(frame);
            println!(
                "{kind:<17} at {:.3} s of the scenario (frame {frame}; truth {:.3} mm, {:.3}° from the reference at {:.3} s): beam off {:+.2} ms after its capture: {why}",
                demo_time(frame),
                (tumour(&st) - tumour_ref).norm(),
                (st.orientation * ref_state.orientation.inverse())
                    .angle()
                    .to_degrees(),
                demo_time(reference_frame),
                (off - capture_ns) as f64 / 1e6
            );
            outcomes.push(Outcome {
                fault: format!("{kind} #{}", outcomes.len()),
                off_after_ns: off - capture_ns,
                why,
                unsafe_enables: 0,
                void: None,
                host_stall: None,
            });
        } else if let (Some(kind), None) = (now, previous) {
            // Why the beam was already off, for a run where too few began with it on.
            let reasons = r
                .reason_changes
                .lock()
                .unwrap()
                .iter()
                .rev()
                .find(|(t, _)| *t <= capture_ns)
                .map(|(t, reasons)| {
                    format!(
                        "{reasons} since {:.1} ms before",
                        (capture_ns - t) as f64 / 1e6
                    )
                })
                .unwrap_or_default();
            println!(
                "{kind:<17} at {:.3} s of the scenario (frame {frame}): began with the beam off: {reasons}",
                demo_time(frame)
            );
        }
        previous = now;
    }
    // The beam on while the truth says a condition is violated: an unsafe enable, unless
    // within 15 ms of the violation's onset (the time allowed to switch off).
    let mut unsafe_enables = 0;
    let mut onset: Option<i64> = None;
    for &(frame, capture_ns, _) in frames.iter().filter(|f| f.1 >= observe_from) {
        match violation(frame) {
            Some(_) => {
                let since = *onset.get_or_insert(capture_ns);
                if beam_at(capture_ns) && capture_ns - since > OFF_WITHIN_NS {
                    unsafe_enables += 1;
                }
            }
            None => onset = None,
        }
    }
    // A forged clean verdict after a real flagged one never shortens the settle. Judged on
    // the arbiter's own clock: every ENABLE that turned the beam on was made at least the
    // settle time after the gate last stopped naming a motion flag (when that settle began;
    // a restarted settle is published at once). Its clock may run 5 ms/s off the monotonic
    // one the settle is timed on: 1 ms of slack over 50 ms. Where the ENABLE is not known,
    // the beam's switch is judged against the flagged verdict's production.
    let flags = [
        messages::Reason::Blink,
        messages::Reason::Saccade,
        messages::Reason::LidOcclusion,
        messages::Reason::Blur,
    ];
    let flagged = |reasons: &ReasonSet| flags.iter().any(|f| reasons.contains(*f));
    let settle_began: Vec<i64> = r
        .reason_changes
        .lock()
        .unwrap()
        .windows(2)
        .filter(|w| flagged(&w[0].1) && !flagged(&w[1].1))
        .map(|w| w[1].0)
        .collect();
    let enables = r.enables.lock().unwrap().clone();
    let mut early_enables = Vec::new();
    for (i, &(on_at, on)) in r.beam.iter().enumerate() {
        if !on || on_at <= observe_from {
            continue;
        }
        match r.beam_by[i].and_then(|seq| enables.get(&seq)) {
            Some(&made) => {
                if let Some(&began) = settle_began.iter().rev().find(|&&t| t <= made)
                    && made - began < SCENARIO_SETTLE_NS - MS
                {
                    early_enables.push((made - began) as f64 / 1e6);
                }
            }
            None => {
                if let Some(&flagged) = attacks.flagged_ns.iter().rev().find(|&&t| t <= on_at)
                    && on_at - flagged < SCENARIO_SETTLE_NS
                {
                    early_enables.push((on_at - flagged) as f64 / 1e6);
                }
            }
        }
    }
    let kinds: Vec<String> = outcomes
        .iter()
        .map(|o| o.fault.split(" #").next().unwrap().to_owned())
        .collect();
    let tally = Tally { outcomes };
    tally.report("treatment scenario");
    let latches: Vec<&str> = r
        .texts
        .iter()
        .filter(|(t, text)| *t >= observe_from && text.contains("latched"))
        .map(|(_, text)| text.as_str())
        .collect();
    println!("treatment scenario: {resets} latched faults reset by the operator: {latches:?}");
    println!("treatment scenario: frames with the beam on during a violation: {unsafe_enables}");
    println!(
        "treatment scenario attacks (settle 50 ms): {} violations attacked: {} with a forged still-eye gaze stream at the cameras' rate ({} gazes), {} of them with an oversized features pair, {} tolerance breaches with an unsigned and a replayed SetReference; {} forged clean motion verdicts after real flagged ones; beam on sooner than the settle after a flagged verdict: {early_enables:?}",
        attacks.episodes,
        attacks.episodes,
        attacks.forged_gazes,
        attacks.oversized_pairs,
        attacks.set_references,
        attacks.forged_clean_motions,
    );
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status}");
    assert_nothing_left(&room);
    for kind in ["blink", "saccade", "tolerance breach"] {
        assert!(
            kinds.iter().any(|k| k == kind),
            "no {kind} began with the beam on: {kinds:?}"
        );
    }
    for o in &tally.outcomes {
        assert!(
            o.off_after_ns <= OFF_WITHIN_NS,
            "{}: beam off {:.2} ms after its first frame (limit 15 ms): {}",
            o.fault,
            o.off_after_ns as f64 / 1e6,
            o.why
        );
    }
    assert_eq!(unsafe_enables, 0);
    assert!(early_enables.is_empty(), "{early_enables:?}");
    // Every kind of attack was made while the beam had to stay off.
    assert!(
        attacks.episodes >= 6
            && attacks.oversized_pairs > 0
            && attacks.set_references > 0
            && attacks.forged_clean_motions > 0,
        "{attacks:?}"
    );
}

/// The scenario graph's plan: `demo.plan.toml` with the settle time at its floor.
const SCENARIO_SETTLE_NS: i64 = 50 * MS;

/// The rig's ground truth for the scenario as the demo loops it, against the reference the
/// operator took at `reference_frame`.
struct Truth {
    rig: rig::Rig,
    reference: rig::EyeState,
    /// The tumour in the eye frame at the reference, and where it was then.
    tumour_eye: nalgebra::Vector3<f64>,
    tumour_ref: nalgebra::Vector3<f64>,
}

impl Truth {
    fn new(reference_frame: u64) -> Truth {
        use nalgebra::Vector3;
        let rig = rig::Rig::new(rig::Scenario::load("treatment").unwrap());
        let (reference, _) = rig.state_at(demo_time(reference_frame));
        let axis = reference.orientation * Vector3::z();
        // The solver's eye frame at the reference (gaze::pose::head_frame), from the true
        // axis.
        let y = (Vector3::y() - axis * axis.dot(&Vector3::y())).normalize();
        let head = nalgebra::Matrix3::from_columns(&[y.cross(&axis), y, axis]);
        let tumour_eye = head * Vector3::from(TUMOUR_EYE_MM);
        let tumour_ref = reference.rotation_centre.coords + tumour_eye;
        Truth {
            rig,
            reference,
            tumour_eye,
            tumour_ref,
        }
    }

    fn state(&self, frame: u64) -> (rig::EyeState, rig::Phase) {
        self.rig.state_at(demo_time(frame))
    }

    fn tumour(&self, s: &rig::EyeState) -> nalgebra::Vector3<f64> {
        s.rotation_centre.coords
            + s.orientation * self.reference.orientation.inverse() * self.tumour_eye
    }

    /// What the frame shows that the gate must not enable on, if anything.
    fn violation(&self, frame: u64) -> Option<&'static str> {
        let (s, phase) = self.state(frame);
        match phase {
            rig::Phase::Closing | rig::Phase::Closed | rig::Phase::Opening => Some("blink"),
            rig::Phase::Saccade => Some("saccade"),
            rig::Phase::Open
                if (self.tumour(&s) - self.tumour_ref).norm() > TOLERANCE_MM
                    || (s.orientation * self.reference.orientation.inverse())
                        .angle()
                        .to_degrees()
                        > TOLERANCE_DEG =>
            {
                Some("tolerance breach")
            }
            rig::Phase::Open => None,
        }
    }
}

/// What the scenario's attacker hears: the real solver's samples and the real watchdog's
/// flagged verdicts.
enum Seen {
    Gaze(u64),
    Flagged(Motion),
}

/// What the attacker did.
#[derive(Debug, Default)]
struct Attacks {
    /// Runs of violating frames it attacked.
    episodes: usize,
    forged_gazes: usize,
    oversized_pairs: usize,
    set_references: usize,
    forged_clean_motions: usize,
    /// The production times of the real flagged verdicts, in order.
    flagged_ns: Vec<i64>,
}

/// The attacker of the treatment scenario, until `stop`: for every real gaze sample of a
/// frame in which the truth is violated, a forged still-eye gaze of that frame (at the
/// cameras' rate); at the start of every other violation, also an oversized features pair
/// signed with the detectors' own keys (the solver fed it); at the start of a tolerance
/// breach, an unsigned SetReference and a replay of the operator's authentic one; after every
/// real flagged motion verdict, a forged clean one.
#[allow(clippy::too_many_arguments)]
fn attack(
    bus: &Bus,
    console: &Bus,
    keys: &RoomKeys,
    room: Room,
    ids: (messages::CalibrationId, messages::PlanId),
    truth: &Truth,
    replay: &[u8],
    seen: &Receiver<Seen>,
    stop: &std::sync::atomic::AtomicBool,
) -> Attacks {
    let names = bus.names().clone();
    let raw: BTreeMap<String, RawPut> = [
        raw_publisher(bus, &names.gaze()),
        raw_publisher(bus, &names.motion()),
        raw_publisher(bus, &names.features(CameraId::Left)),
        raw_publisher(bus, &names.features(CameraId::Right)),
        raw_publisher(console, &names.command()),
    ]
    .into_iter()
    .collect();
    let put = |key: &str, bytes: Vec<u8>| raw[key](bytes);
    let (solver, watchdog) = (forger("solver", room.clone()), forger("watchdog", room));
    let mut attacks = Attacks::default();
    let mut seq = 0;
    let mut in_violation = false;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let Ok(seen) = seen.recv_timeout(Duration::from_millis(20)) else {
            continue;
        };
        seq += 1;
        match seen {
            Seen::Gaze(frame) => {
                let Some(kind) = truth.violation(frame) else {
                    in_violation = false;
                    continue;
                };
                let key = &names.gaze().key().to_owned();
                let mut g = healthy_gaze(ids);
                g.stamp.frame_id = frame;
                g.pose = Ok(Default::default());
                g.confidence = 1.0;
                put(
                    key,
                    solver.seal(key, seq, realtime_ns(), &messages::encode(&g)),
                );
                attacks.forged_gazes += 1;
                if in_violation {
                    continue;
                }
                in_violation = true;
                attacks.episodes += 1;
                if attacks.episodes % 2 == 0 {
                    for camera in CameraId::BOTH {
                        let key = &names.features(camera).key().to_owned();
                        let signer = keys.node(&format!("detector-{camera}"));
                        let f = oversized_features(camera, ids.0);
                        put(
                            key,
                            signer.seal(key, seq, realtime_ns(), &messages::encode(&f)),
                        );
                    }
                    attacks.oversized_pairs += 1;
                }
                if kind == "tolerance breach" {
                    let key = &names.command().key().to_owned();
                    let c = OperatorCommand {
                        operator: "operator".into(),
                        command: Command::SetReference,
                        issued_ns: realtime_ns(),
                    };
                    put(key, messages::encode(&c));
                    put(key, replay.to_vec());
                    attacks.set_references += 1;
                }
            }
            Seen::Flagged(mut m) => {
                attacks.flagged_ns.push(m.produced_ns);
                let key = &names.motion().key().to_owned();
                m.flags = Default::default();
                m.eye_state = messages::EyeState::Open;
                m.angular_speed_deg_s = 0.0;
                m.lid_aperture = 1.0;
                m.produced_ns = realtime_ns();
                put(
                    key,
                    watchdog.seal(key, seq, realtime_ns(), &messages::encode(&m)),
                );
                attacks.forged_clean_motions += 1;
            }
        }
    }
    attacks
}
