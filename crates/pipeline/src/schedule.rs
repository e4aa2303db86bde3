//! What the recorded graph did, and when: the recording's first pass. Which frames each
//! detector and the watchdog took (the newest-frame channels and the detectors' pacing
//! choose them by timing), the order in which the solver decided its pairs, and the
//! arbiter's timeline of inputs on the recorded times.

use std::collections::BTreeMap;

use messages::{
    CameraId, CameraState, Features, Gate, Gaze, Health, MissingReason, Motion, MotionFlags,
    OperatorCommand, ReferenceEpoch, TopicKind,
};
use recording::{Damage, Entry, RecorderStats, Recording};

/// A recorded result of one frame: when it was produced, and what re-processing must
/// carry over from it (the reference epoch a detector measured against).
#[derive(Clone, Copy, Debug)]
pub struct Live {
    pub produced_ns: i64,
    pub reference_epoch: u64,
}

/// One pair decision of the recorded solver, in the order it made them.
#[derive(Clone, Copy, Debug)]
pub struct Pair {
    pub frame_id: u64,
    /// The partner never came (`NoStereo`): the camera whose features stood alone.
    pub alone: Option<CameraId>,
    pub produced_ns: i64,
}

/// One input of the recorded arbiter. Where it arrived is known exactly for a gaze sample
/// (the arbiter answers each at once) and for a watchdog verdict that a gate message names
/// (it holds its receipt); a verdict no gate message named (the next one came before the
/// next gate message) at its production, but not before the last gate message that held an
/// older one. The others are taken at their production on this host's clock: the
/// recorder, below the gating priorities, may get them much later than the arbiter did. An
/// operator's command, from another host's clock, at the recorder's arrival.
#[derive(Clone, Debug)]
pub enum Arrival {
    /// The gaze of this frame, when the arbiter answered it.
    Gaze(u64),
    /// A camera's watchdog verdict on this frame.
    Motion(CameraId, u64),
    /// The watchdog's report that a camera stopped streaming after this frame (timing
    /// alone decides it: no frame for two periods).
    Stall {
        camera: CameraId,
        stamp: messages::FrameStamp,
        calibration_id: messages::CalibrationId,
        produced_ns: i64,
    },
    Health(Health),
    Camera(CameraState),
    Command(OperatorCommand),
    /// A host's clock against the arbiter's host's.
    HostClock(messages::ClockOffset),
    /// A moment the arbiter published a gate message. Its ticks in between changed nothing:
    /// every tick that inhibits or restarts the settle time publishes.
    Tick,
}

/// A recorded result, parsed once: as it was recorded (for comparing) and as its message.
fn result<T: serde::de::DeserializeOwned>(data: &[u8]) -> Option<(serde_json::Value, T)> {
    let value: serde_json::Value = serde_json::from_slice(data).ok()?;
    let message = T::deserialize(&value).ok()?;
    Some((value, message))
}

/// The recorded run's schedule, from every message but the frames.
#[derive(Default)]
pub struct Schedule {
    /// Per camera, the frames its detector took.
    pub features: [BTreeMap<u64, Live>; 2],
    /// Per camera, the frames the watchdog judged (its stall reports repeat a frame: not
    /// counted).
    pub motion: [BTreeMap<u64, Live>; 2],
    /// The solver's decisions in order.
    pub pairs: Vec<Pair>,
    /// The arbiter's inputs and publications by their time.
    pub timeline: Vec<(i64, Arrival)>,
    /// Every reference epoch the arbiter announced, by time, and the distinct ones in the
    /// order they came.
    pub announced: Vec<(i64, u64)>,
    pub epochs: Vec<u64>,
    /// The recorded results, as JSON, for comparing.
    pub recorded: Vec<(TopicKind, serde_json::Value)>,
    pub damage: Vec<Damage>,
    /// The recording's first and last message time.
    pub span_ns: Option<(i64, i64)>,
    /// Which file of its session the recording is (0: the first, begun with the graph).
    pub file_index: Option<u32>,
}

impl Schedule {
    /// Reads every message of `recording` but its frames; `progress` gets the bytes read.
    pub fn read(recording: &Recording, progress: &mut dyn FnMut(u64)) -> Schedule {
        let mut s = Schedule::default();
        // The first gate message of each frame's gaze: when the arbiter answered it.
        let mut answered: BTreeMap<u64, i64> = BTreeMap::new();
        let mut gaze_logged: Vec<(i64, u64)> = Vec::new();
        // The watchdog's verdicts (camera, produced), and what the gate messages say of them:
        // each one's receipt by (camera, produced), and per camera which verdict each gate
        // message held (by its production) when.
        let mut verdicts: Vec<(CameraId, i64, Arrival)> = Vec::new();
        let mut received: BTreeMap<(usize, i64), i64> = BTreeMap::new();
        let mut holding: [Vec<(i64, Option<i64>)>; 2] = Default::default();
        let stats_topic = recording::layout::Channels::new(recording.names()).stats();
        recording.entries_ahead(|entries| {
            while let Some(entry) = entries.next() {
                progress(entries.offset());
                let entry = match entry {
                    Ok(entry) => entry,
                    Err(damage) => {
                        s.damage.push(damage);
                        continue;
                    }
                };
                let Entry::Message {
                    channel,
                    log_ns,
                    data,
                    ..
                } = entry
                else {
                    continue;
                };
                let Some(kind) = &channel.kind else {
                    if s.file_index.is_none()
                        && channel.topic == stats_topic
                        && let Ok(stats) = serde_json::from_slice::<RecorderStats>(&data)
                    {
                        s.file_index = Some(stats.file_index);
                    }
                    continue;
                };
                s.span_ns = Some(match s.span_ns {
                    Some((first, last)) => (first.min(log_ns), last.max(log_ns)),
                    None => (log_ns, log_ns),
                });
                match kind {
                    TopicKind::Features(camera) => {
                        let Some((value, f)) = result::<Features>(&data) else {
                            continue;
                        };
                        s.features[camera.index()]
                            .entry(f.stamp.frame_id)
                            .or_insert(Live {
                                produced_ns: f.produced_ns,
                                reference_epoch: f.reference_epoch,
                            });
                        s.recorded.push((kind.clone(), value));
                    }
                    TopicKind::Motion => {
                        let Some((value, m)) = result::<Motion>(&data) else {
                            continue;
                        };
                        s.recorded.push((kind.clone(), value));
                        if m.flags.contains(MotionFlags::CAMERA_STALLED) {
                            let stall = Arrival::Stall {
                                camera: m.camera,
                                stamp: m.stamp,
                                calibration_id: m.calibration_id,
                                produced_ns: m.produced_ns,
                            };
                            verdicts.push((m.camera, m.produced_ns, stall));
                            continue;
                        }
                        let first = s.motion[m.camera.index()]
                            .insert(
                                m.stamp.frame_id,
                                Live {
                                    produced_ns: m.produced_ns,
                                    reference_epoch: 0,
                                },
                            )
                            .is_none();
                        if first {
                            let arrival = Arrival::Motion(m.camera, m.stamp.frame_id);
                            verdicts.push((m.camera, m.produced_ns, arrival));
                        }
                    }
                    TopicKind::Gaze => {
                        let Some((value, g)) = result::<Gaze>(&data) else {
                            continue;
                        };
                        let frame_id = g.stamp.frame_id;
                        // A missing sample for a refused input names no frame of a camera.
                        if frame_id == 0 {
                            continue;
                        }
                        s.recorded.push((kind.clone(), value));
                        let alone = (g.pose == Err(MissingReason::NoStereo)).then(|| {
                            if s.features[0].contains_key(&frame_id) {
                                CameraId::Left
                            } else {
                                CameraId::Right
                            }
                        });
                        s.pairs.push(Pair {
                            frame_id,
                            alone,
                            produced_ns: g.produced_ns,
                        });
                        gaze_logged.push((log_ns, frame_id));
                    }
                    TopicKind::Gate => {
                        let Some((value, g)) = result::<Gate>(&data) else {
                            continue;
                        };
                        s.recorded.push((kind.clone(), value));
                        if let Some(stamp) = g.stamp {
                            answered.entry(stamp.frame_id).or_insert(g.produced_ns);
                        }
                        for (camera, held) in g.motion.iter().enumerate() {
                            if let Some(held) = held {
                                received
                                    .entry((camera, held.produced_ns))
                                    .or_insert(held.received_ns);
                            }
                            holding[camera].push((g.produced_ns, held.map(|h| h.produced_ns)));
                        }
                        s.timeline.push((g.produced_ns, Arrival::Tick));
                    }
                    TopicKind::Health(_) => {
                        if let Ok(h) = serde_json::from_slice::<Health>(&data) {
                            s.timeline.push((h.produced_ns, Arrival::Health(h)));
                        }
                    }
                    TopicKind::CameraState(_) => {
                        if let Ok(c) = serde_json::from_slice::<CameraState>(&data) {
                            s.timeline.push((c.produced_ns, Arrival::Camera(c)));
                        }
                    }
                    TopicKind::Command => {
                        if let Ok(c) = serde_json::from_slice::<OperatorCommand>(&data) {
                            s.timeline.push((log_ns, Arrival::Command(c)));
                        }
                    }
                    TopicKind::Reference => {
                        if let Ok(r) = serde_json::from_slice::<ReferenceEpoch>(&data) {
                            s.announced.push((r.produced_ns, r.epoch));
                            if !s.epochs.contains(&r.epoch) {
                                s.epochs.push(r.epoch);
                            }
                        }
                    }
                    TopicKind::Clock(_) => {
                        if let Ok(c) = serde_json::from_slice::<messages::ClockOffset>(&data) {
                            s.timeline.push((log_ns, Arrival::HostClock(c)));
                        }
                    }
                    TopicKind::Preview(_) | TopicKind::Events => {}
                }
            }
        });
        // Each gaze sample reached the arbiter when it answered it (the recorder's arrival
        // where no answer was recorded).
        for (logged, frame_id) in gaze_logged {
            let at = answered.get(&frame_id).copied().unwrap_or(logged);
            s.timeline.push((at, Arrival::Gaze(frame_id)));
        }
        for held in &mut holding {
            held.sort_by_key(|(at, _)| *at);
        }
        for (camera, produced_ns, arrival) in verdicts {
            let at = received
                .get(&(camera.index(), produced_ns))
                .copied()
                .unwrap_or_else(|| unnamed_arrival(&holding[camera.index()], produced_ns));
            s.timeline.push((at, arrival));
        }
        // By time; at one instant the gaze first (the arbiter answered it at that instant),
        // then the gate messages it published; otherwise as recorded (the sort is stable).
        let rank = |a: &Arrival| match a {
            Arrival::Gaze(_) => 0,
            Arrival::Tick => 2,
            _ => 1,
        };
        s.timeline.sort_by_key(|(at, a)| (*at, rank(a)));
        s.announced.sort_by_key(|(at, _)| *at);
        s
    }
}

/// When the arbiter received a verdict (produced at `produced_ns`) that no gate message
/// named: not before its production, and after the last gate message that held an older
/// verdict of its camera (or none), before the first that held this one or a newer.
/// `holding`: per gate message by time, the production of the verdict it held; within one
/// arbiter run it only grows (an arbiter restarted in the file holds none again, and the
/// search may then take either run's gate messages: it only moves a verdict's arrival
/// within that run's first moments).
fn unnamed_arrival(holding: &[(i64, Option<i64>)], produced_ns: i64) -> i64 {
    let newer = holding.partition_point(|(_, held)| held.is_none_or(|h| h < produced_ns));
    match newer.checked_sub(1).map(|i| holding[i].0) {
        Some(last_older) => produced_ns.max(last_older + 1),
        None => produced_ns,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // Tests: a failed step is a failed test.
    use super::*;
    use messages::{
        ArbiterMode, CalibrationId, EyeState, FrameStamp, GateState, MotionHeld, Names, PlanId,
        ReasonSet, Room, encode,
    };
    use recording::{RecordingWriter, Session, WriterOptions};

    fn motion(frame_id: u64, produced_ns: i64) -> Motion {
        Motion {
            camera: CameraId::Left,
            stamp: FrameStamp {
                frame_id,
                capture_ns: produced_ns - 500,
                frame_published_ns: produced_ns - 400,
            },
            produced_ns,
            calibration_id: CalibrationId(7),
            eye_state: EyeState::Open,
            flags: MotionFlags::default(),
            angular_speed_deg_s: 0.0,
            lid_aperture: 1.0,
            frames_dropped: 0,
            confidence: 1.0,
            watched_px: [0, 0, 64, 48],
        }
    }

    fn gate(seq: u64, produced_ns: i64, held: Option<(u64, i64, i64)>) -> Gate {
        Gate {
            seq,
            state: GateState::Inhibit,
            mode: ArbiterMode::Disarmed,
            reasons: ReasonSet::EMPTY,
            produced_ns,
            valid_until_ns: produced_ns + 10_000,
            stamp: None,
            calibration_id: CalibrationId(7),
            plan_id: PlanId(9),
            motion: [
                held.map(|(frame_id, produced_ns, received_ns)| MotionHeld {
                    frame_id,
                    produced_ns,
                    received_ns,
                }),
                None,
            ],
        }
    }

    /// Motion verdicts delayed on their way to the arbiter arrive, in the schedule, when
    /// the arbiter received them, not when they were produced (the recorder's copies came
    /// at other times again).
    #[test]
    fn motion_arrives_when_the_arbiter_received_it() {
        let dir = std::env::temp_dir().join(format!("eyegate-schedule-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("motion.mcap");
        let names = Names::new(Room::new("room1").unwrap());
        let session = Session {
            software_version: "test".into(),
            started_ns: 1,
            ..Session::default()
        };
        let mut writer =
            RecordingWriter::create(&path, &names, &WriterOptions::default(), &session).unwrap();
        let (motion_key, gate_key) = (
            names.motion().key().to_owned(),
            names.gate().key().to_owned(),
        );
        let mut bus = |key: &str, bytes: Vec<u8>, at: i64| {
            assert!(writer.write_bus(key, &bytes, at).unwrap());
        };
        // Frame 5 produced at 1000, received at 9000; 6 and 7 came together before 15000;
        // the gate at 10000 still held 5, the one at 20000 held 7.
        bus(&motion_key, encode(&motion(5, 1_000)), 30_000);
        bus(&motion_key, encode(&motion(6, 2_000)), 30_001);
        bus(&motion_key, encode(&motion(7, 3_000)), 30_002);
        bus(
            &gate_key,
            encode(&gate(1, 10_000, Some((5, 1_000, 9_000)))),
            30_003,
        );
        bus(
            &gate_key,
            encode(&gate(2, 20_000, Some((7, 3_000, 15_000)))),
            30_004,
        );
        writer.finish(&RecorderStats::default()).unwrap();

        let recording = Recording::open(&path).unwrap();
        let schedule = Schedule::read(&recording, &mut |_| {});
        let motion: Vec<(i64, u64)> = schedule
            .timeline
            .iter()
            .filter_map(|(at, a)| match a {
                Arrival::Motion(CameraId::Left, f) => Some((*at, *f)),
                _ => None,
            })
            .collect();
        assert_eq!(motion, [(9_000, 5), (10_001, 6), (15_000, 7)]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_unnamed_verdict_arrives_after_the_gates_that_held_older_ones() {
        // Gates at 10, 20, 30 holding verdicts produced at 5, 5, 25.
        let holding = [(10, Some(5)), (20, Some(5)), (30, Some(25))];
        // Produced at 8, superseded by 25 before the gate at 30: it came after the gate at
        // 20 (which still held 5), whatever its production says.
        assert_eq!(unnamed_arrival(&holding, 8), 21);
        // Produced after the last older holder: its own production stands.
        assert_eq!(unnamed_arrival(&holding, 22), 22);
        // Before any gate message: its production.
        assert_eq!(unnamed_arrival(&[(10, Some(5))], 3), 3);
        assert_eq!(unnamed_arrival(&[], 3), 3);
        // Gates that held none yet count as older.
        assert_eq!(unnamed_arrival(&[(10, None), (20, Some(9))], 4), 11);
    }
}
