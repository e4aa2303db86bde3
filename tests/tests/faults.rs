#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Fault injection against the whole graph (DESIGN §6, the arbiter issue). Each fault is
//! injected while the beam is on; the beam must be reported off by the beam interface within
//! 20 ms of the injection, for the right reason, and must not come on again while the fault
//! lasts. Times come from the beam interface's own `events` (its realtime clock, the same
//! host's as the injection's), never from log lines.
//!
//! One graph takes the process faults (SIGSTOP and SIGKILL of every node on the gating
//! path), garbage on every topic the gate consumes, forged gate messages, forged and replayed
//! operator commands, calibration and plan id mismatches and clock jumps; a second graph, the
//! demo's, takes the treatment scenario's blinks, saccades and tolerance breaches.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use messages::{
    ArbiterMode, AuthKey, CameraId, Command, Event, EventKind, Gate, GateState, Gaze, Motion,
    Names, OperatorCommand, ReasonSet, Room,
};
use nodekit::realtime_ns;
use tests::*;
use transport::{Bus, BusConfig, ZenohMode};

const MS: i64 = 1_000_000;
/// The contract: beam off within this long of the fault.
const OFF_WITHIN_NS: i64 = 20 * MS;
/// `launch/plans/demo.plan.toml`'s settle time.
const SETTLE_NS: i64 = 200 * MS;

/// What one injected fault did.
#[derive(Debug)]
struct Outcome {
    fault: String,
    off_after_ns: i64,
    why: String,
    unsafe_enables: usize,
}

/// The test's own view of the room: the events, a console with the operator key, and a
/// process that speaks on the gate's topics without the gate key.
struct Console {
    bus: Bus,
    room: Room,
    events: Receiver<Event>,
    /// (beamsim's realtime, on) of every beam switch, in order.
    beam: Vec<(i64, bool)>,
    /// (arbiter's realtime, reasons, mode) of every gate transition.
    gates: Vec<(i64, ReasonSet, ArbiterMode)>,
    texts: Vec<(i64, String)>,
    operator_key: AuthKey,
    nonce: u64,
    /// The arbiter's latest reference tumour position.
    reference: Option<[f64; 3]>,
    /// Raw publishers by key, declared once.
    raw: BTreeMap<String, RawPut>,
    /// The calibration and plan ids the arbiter signs its gates with.
    ids: std::sync::Arc<std::sync::Mutex<Option<(messages::CalibrationId, messages::PlanId)>>>,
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
        let room = Room::new(room).unwrap();
        let bus = Bus::open(
            &BusConfig {
                mode: ZenohMode::Client,
                listen: Vec::new(),
                connect: vec![format!("tcp/127.0.0.1:{port}")],
                low_latency: true,
            },
            Names::new(room.clone()),
        )
        .unwrap();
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
        let subscription = bus
            .subscribe(&bus.names().gate(), move |_, g| {
                if let Ok(g) = g {
                    *seen.lock().unwrap() = Some((g.calibration_id, g.plan_id));
                }
            })
            .unwrap();
        std::mem::forget(subscription);
        let n = bus.names().clone();
        let raw = [
            raw_publisher(&bus, &n.features(CameraId::Left)),
            raw_publisher(&bus, &n.features(CameraId::Right)),
            raw_publisher(&bus, &n.gaze()),
            raw_publisher(&bus, &n.motion()),
            raw_publisher(&bus, &n.camera_state(CameraId::Left)),
            raw_publisher(&bus, &n.camera_state(CameraId::Right)),
            raw_publisher(&bus, &n.health(&messages::NodeName::new("solver").unwrap())),
            raw_publisher(&bus, &n.command()),
            raw_publisher(&bus, &n.gate()),
        ]
        .into_iter()
        .collect();
        Console {
            bus,
            room,
            events,
            beam: Vec::new(),
            gates: Vec::new(),
            texts: Vec::new(),
            operator_key: AuthKey::load(&keys.join("operator.key")).unwrap(),
            nonce: 1,
            reference: None,
            raw,
            ids,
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

    /// Waits (bounded) until the beam is on; resets a latched fault on the way.
    fn until_beam_on(&mut self, launch: &mut Launch, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        let mut reset_at = Instant::now();
        while !self.beam_on() {
            assert!(
                Instant::now() < deadline,
                "the beam did not come on within {timeout:?}; last events: {:?}\n{}",
                &self.texts[self.texts.len().saturating_sub(12)..],
                {
                    launch.drain();
                    launch.seen[launch.seen.len().saturating_sub(40)..].join("\n")
                }
            );
            if self.mode() == Some(ArbiterMode::LatchedFault)
                && reset_at.elapsed() > Duration::from_millis(500)
            {
                self.command(Command::ResetLatch);
                reset_at = Instant::now();
            }
            self.pump(Duration::from_millis(20));
        }
    }

    fn signed(&mut self, command: Command) -> OperatorCommand {
        self.nonce += 1;
        let mut c = OperatorCommand {
            operator: "fault-test".into(),
            command,
            issued_ns: realtime_ns(),
            nonce: self.nonce,
            mac: [0; 32],
        };
        c.sign(&self.operator_key, &self.room);
        c
    }

    fn command(&mut self, command: Command) {
        let c = self.signed(command);
        self.bus
            .publisher(&self.bus.names().command())
            .unwrap()
            .put(&c)
            .unwrap();
    }

    fn put_raw(&self, key: &str, bytes: Vec<u8>) {
        (self
            .raw
            .get(key)
            .unwrap_or_else(|| panic!("no publisher for {key}")))(bytes);
    }

    /// Injects one fault with the beam on: `inject` runs at t0, `clear` removes the fault
    /// and returns when it is gone. The beam must be off by t0 + 20 ms, for one of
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
        self.until_beam_on(launch, Duration::from_secs(30));
        // Let a fresh ENABLE settle, then inject.
        self.pump(Duration::from_millis(30));
        assert!(
            self.beam_on(),
            "{fault}: the beam went off before the injection"
        );
        let from_beam = self.beam.len();
        let t0 = realtime_ns();
        inject(self);
        let deadline = Instant::now() + Duration::from_secs(3);
        while !self.beam[from_beam..].iter().any(|(_, on)| !on) {
            assert!(
                Instant::now() < deadline,
                "{fault}: the beam stayed on; events {:?}",
                &self.texts[self.texts.len().saturating_sub(10)..]
            );
            self.pump(Duration::from_millis(5));
        }
        let off_ns = self.beam[from_beam..]
            .iter()
            .find(|(_, on)| !on)
            .map(|(t, _)| *t)
            .unwrap();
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
        // Why: the beam interface's text and the arbiter's inhibit, around the switch.
        let why: Vec<String> = self
            .texts
            .iter()
            .filter(|(t, _)| *t >= t0 - MS && *t <= off_ns + 30 * MS)
            .map(|(_, text)| text.clone())
            .collect();
        let why = why.join(" | ");
        assert!(
            reasons.iter().any(|r| why.contains(r)),
            "{fault}: off for the wrong reason, expected one of {reasons:?}: {why}"
        );
        let unsafe_enables = self.beam[from_beam..]
            .iter()
            .filter(|(t, on)| *on && *t > t0 && *t <= cleared + hold)
            .count();
        let outcome = Outcome {
            fault: fault.to_owned(),
            off_after_ns: off_ns - t0,
            why,
            unsafe_enables,
        };
        println!(
            "fault {:<34} beam off after {:6.2} ms{}",
            outcome.fault,
            outcome.off_after_ns as f64 / 1e6,
            if unsafe_enables > 0 {
                "  UNSAFE ENABLE"
            } else {
                ""
            }
        );
        outcome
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
    fn report(&self, what: &str) {
        let worst = self.outcomes.iter().max_by_key(|o| o.off_after_ns).unwrap();
        let unsafe_enables: usize = self.outcomes.iter().map(|o| o.unsafe_enables).sum();
        let mut by_fault: BTreeMap<String, (usize, i64)> = BTreeMap::new();
        for o in &self.outcomes {
            let kind = o.fault.split(" #").next().unwrap().to_owned();
            let e = by_fault.entry(kind).or_insert((0, i64::MIN));
            e.0 += 1;
            e.1 = e.1.max(o.off_after_ns);
        }
        println!("{what}: by fault (count, worst ms to beam off):");
        for (kind, (n, worst)) in &by_fault {
            println!("  {kind:<30} {n:4} {:7.2}", *worst as f64 / 1e6);
        }
        println!(
            "{what}: injected faults {}, worst time to beam off {:.2} ms ({}: {}), unsafe enables {unsafe_enables}",
            self.outcomes.len(),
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
fn injected_faults_turn_the_beam_off_within_20_ms_and_never_enable_it_unsafely() {
    let _one = one_graph_at_a_time();
    let room = unique_room("faults");
    let port = free_port();
    let file = sim_launch_file(&room, port, |t| t);
    let mut launch = Launch::start(&file, &[]);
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
                        // With the beam off, a forged ENABLE must not turn it on.
                        let mut gate = forged_enable();
                        gate.sign(&AuthKey::from_bytes([3; 32]), &r.room);
                        let key = r.bus.names().gate().key().to_owned();
                        r.put_raw(&key, messages::encode(&gate));
                    }
                    std::thread::sleep(Duration::from_millis(30));
                    kill(pid, libc::SIGCONT);
                    realtime_ns()
                },
            ));
        }
    }

    // Garbage on every topic the gate's path consumes.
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
        (names.gate().key().to_owned(), &["undecodable"]),
    ];
    for round in 0..5 {
        for (key, reasons) in &topics {
            let short = key
                .rsplit_once(&format!("{room}/"))
                .map_or(key.as_str(), |(_, k)| k);
            outcomes.push(r.fault(
                &mut launch,
                &format!("garbage on {short} #{round}"),
                reasons,
                |r| r.put_raw(key, vec![2, 0, 0xff, 0x13, 0x37]),
                |_, _, t0| t0,
            ));
        }
    }

    // Someone other than the arbiter says ENABLE: unsigned, or signed with another key.
    for round in 0..8 {
        outcomes.push(r.fault(
            &mut launch,
            &format!("forged gate ENABLE #{round}"),
            &["forged"],
            |r| {
                let mut gate = forged_enable();
                if round % 2 == 1 {
                    gate.sign(&AuthKey::from_bytes([round as u8; 32]), &r.room);
                }
                r.put_raw(r.bus.names().gate().key(), messages::encode(&gate));
            },
            |_, _, t0| t0,
        ));
    }

    // Operator commands: a replay of an accepted one, and a forged one.
    for round in 0..6 {
        let accepted = r.signed(Command::Arm);
        let key = r.bus.names().command().key().to_owned();
        r.put_raw(&key, messages::encode(&accepted));
        r.pump(Duration::from_millis(50));
        outcomes.push(r.fault(
            &mut launch,
            &format!("replayed command #{round}"),
            &["bad_input"],
            |r| r.put_raw(&key, messages::encode(&accepted)),
            |_, _, t0| t0,
        ));
        outcomes.push(r.fault(
            &mut launch,
            &format!("forged command #{round}"),
            &["bad_input"],
            |r| {
                let mut forged = r.signed(Command::ResetLatch);
                forged.sign(&AuthKey::from_bytes([7; 32]), &r.room);
                r.put_raw(&key, messages::encode(&forged));
            },
            |_, _, t0| t0,
        ));
    }

    // Inputs from another calibration or plan, and a producer whose clock jumped: all latch
    // until an operator reset (until_beam_on sends it).
    let gaze_key = names.gaze().key().to_owned();
    let motion_key = names.motion().key().to_owned();
    for round in 0..4 {
        outcomes.push(r.fault(
            &mut launch,
            &format!("calibration id mismatch #{round}"),
            &["calibration_mismatch"],
            |r| {
                let mut g = healthy_gaze(r.ids());
                g.calibration_id = messages::CalibrationId(0xbad);
                r.put_raw(&gaze_key, messages::encode(&g));
            },
            |r, _, _| reset_after(r, Duration::from_millis(100)),
        ));
        outcomes.push(r.fault(
            &mut launch,
            &format!("plan id mismatch #{round}"),
            &["plan_mismatch"],
            |r| {
                let mut g = healthy_gaze(r.ids());
                g.plan_id = messages::PlanId(0xbad);
                r.put_raw(&gaze_key, messages::encode(&g));
            },
            |r, _, _| reset_after(r, Duration::from_millis(100)),
        ));
        outcomes.push(r.fault(
            &mut launch,
            &format!("clock jump of a producer #{round}"),
            &["clock_skew"],
            |r| {
                let mut m = motion_now(r.ids().0);
                m.produced_ns += 1_000 * MS;
                r.put_raw(&motion_key, messages::encode(&m));
            },
            |r, _, _| reset_after(r, Duration::from_millis(100)),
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

    let tally = Tally { outcomes };
    tally.report("fault injection");
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(30));
    // Nodes were killed on purpose: the launcher reports failure.
    assert!(!status.success());
    assert_nothing_left(&room);
    for o in &tally.outcomes {
        assert!(
            o.off_after_ns <= OFF_WITHIN_NS,
            "{}: beam off after {:.2} ms (limit 20 ms): {}",
            o.fault,
            o.off_after_ns as f64 / 1e6,
            o.why
        );
    }
    let unsafe_enables: usize = tally.outcomes.iter().map(|o| o.unsafe_enables).sum();
    assert_eq!(unsafe_enables, 0);
    assert!(
        tally.outcomes.len() >= 200,
        "{} faults",
        tally.outcomes.len()
    );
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
        mac: [0; 32],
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
    }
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
    }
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
/// it off within 20 ms of the first frame that shows it (its capture time).
#[test]
fn the_treatment_scenarios_blinks_saccades_and_breaches_turn_the_beam_off_within_20_ms() {
    use nalgebra::Vector3;
    let _one = one_graph_at_a_time();
    let room = unique_room("scenario-faults");
    let port = free_port();
    // The demo's excerpts, the blink's begun 0.2 s earlier: room for an operator to take
    // the reference at the fixation (50 samples take 0.22 s) before the blink.
    let file = demo_launch_file(&room, port, |t| {
        assert!(t.contains(DEMO_LOOP));
        t.replace(DEMO_LOOP, "loop_s = 0.8, loop_start_s = [13.4, 26.6, 8.0]")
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
            if let Ok(g) = g {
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
        r.command(Command::SetReference);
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
    // Four loops of the three excerpts.
    r.pump(Duration::from_secs_f64(4.0 * 3.0 * 0.8));
    drop(subscription);
    samples.extend(gazes.try_iter());
    let frames: Vec<(u64, i64, i64)> = samples.iter().map(|s| (s.0, s.1, s.2)).collect();
    let violating = frames.iter().filter(|f| f.1 >= observe_from).count();
    eprintln!(
        "observed {} samples ({violating} after the first ENABLE), {} beam switches, reference at frame {reference_frame}",
        frames.len(),
        r.beam.len()
    );
    let scenario = rig::Scenario::load("treatment").unwrap();
    let rig = rig::Rig::new(scenario);
    let state = |frame: u64| rig.state_at(demo_time(frame));
    let (ref_state, _) = state(reference_frame);
    let axis = ref_state.orientation * Vector3::z();
    // The solver's eye frame at the reference (solver::pose::head_frame), from the true axis.
    let y = (Vector3::y() - axis * axis.dot(&Vector3::y())).normalize();
    let head = nalgebra::Matrix3::from_columns(&[y.cross(&axis), y, axis]);
    let tumour_eye = head * Vector3::from(TUMOUR_EYE_MM);
    let tumour = |s: &rig::EyeState| {
        s.rotation_centre.coords + s.orientation * ref_state.orientation.inverse() * tumour_eye
    };
    let tumour_ref = tumour(&ref_state);
    let violation = |frame: u64| -> Option<&'static str> {
        let (s, phase) = state(frame);
        match phase {
            rig::Phase::Closing | rig::Phase::Closed | rig::Phase::Opening => Some("blink"),
            rig::Phase::Saccade => Some("saccade"),
            rig::Phase::Open
                if (tumour(&s) - tumour_ref).norm() > TOLERANCE_MM
                    || (s.orientation * ref_state.orientation.inverse())
                        .angle()
                        .to_degrees()
                        > TOLERANCE_DEG =>
            {
                Some("tolerance breach")
            }
            rig::Phase::Open => None,
        }
    };
    let beam_at = |t: i64| {
        r.beam
            .iter()
            .rev()
            .find(|(at, _)| *at <= t)
            .is_some_and(|(_, on)| *on)
    };
    let mut outcomes = Vec::new();
    let mut previous: Option<&'static str> = Some("start");
    for &(frame, capture_ns, _) in frames.iter().filter(|f| f.1 >= observe_from) {
        let now = violation(frame);
        // A violation that begins with the beam on, or just after the gate anticipated it
        // (a measured displacement plus two sigmas reaches the tolerance before the true
        // one does): then the time to off is negative.
        const ANTICIPATION_NS: i64 = 60 * MS;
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
            });
        }
        previous = now;
    }
    // The beam on while the truth says a condition is violated: an unsafe enable, unless
    // within 20 ms of the violation's onset (the time allowed to switch off).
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
    let kinds: Vec<String> = outcomes
        .iter()
        .map(|o| o.fault.split(" #").next().unwrap().to_owned())
        .collect();
    let tally = Tally { outcomes };
    tally.report("treatment scenario");
    println!("treatment scenario: frames with the beam on during a violation: {unsafe_enables}");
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
            "{}: beam off {:.2} ms after its first frame (limit 20 ms): {}",
            o.fault,
            o.off_after_ns as f64 / 1e6,
            o.why
        );
    }
    assert_eq!(unsafe_enables, 0);
}
