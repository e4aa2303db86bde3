#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests: a failed setup is a failure.
//! The aravis backend of the camera node against fake GigE Vision cameras on loopback: aravis'
//! own (`arv-fake-gv-camera-0.8`, its ramp pattern, with lost packets) and `fake-gv-camera`
//! (the synthetic rig through the real driver path). Each test starts its own cameras, each
//! on a loopback address of its own.
//!
//! What the fake cannot do: it has no hardware trigger pulses (TriggerSource offers Line0
//! and Software, but nothing drives Line0), no Line/LineSource features (the strobe is
//! reported as lacking, and a strobe command is answered with that), no timers, no chunk
//! data and no temperature. These tests run the cameras free (`--trigger free`); the trigger
//! and strobe code paths run as far as the fake answers them.

use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use messages::{
    CameraId, CameraState, CameraStatus, Command as Order, Event, EventKind, Features, Gaze, Names,
    OperatorCommand, Room,
};
use tests::{
    BusUser, FakeGv, Launch, RoomKeys, bin_dir, free_port, loopback_address, one_graph_at_a_time,
    room_bus, room_keys, scratch_dir, unique_room, workspace,
};
use transport::{Bus, BusConfig, FrameGeometry, FrameSubscriber, FrameWait, ZenohMode};

/// A camera node run on its own (a Zenoh peer listening on `port`), its stderr collected.
struct CameraNode {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl CameraNode {
    fn start(room: &str, port: u16, keys: &RoomKeys, device: &str, extra: &[&str]) -> CameraNode {
        let mut child = Command::new(bin_dir().join("camera"))
            .args([
                "--camera",
                "left",
                "--backend",
                "aravis",
                "--device",
                device,
            ])
            .args(["--room", room, "--zenoh-mode", "peer", "--listen"])
            .arg(format!("tcp/127.0.0.1:{port}"))
            .args(extra)
            .args(keys.node_args("camera-left"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("camera");
        let lines = tests::lines_of(child.stderr.take().unwrap());
        CameraNode {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    fn drain(&mut self) -> String {
        while let Ok(line) = self.lines.try_recv() {
            self.seen.push(line);
        }
        self.seen.join("\n")
    }

    fn wait_for(&mut self, what: &str, timeout: Duration, matches: impl Fn(&str) -> bool) {
        let deadline = Instant::now() + timeout;
        loop {
            match self
                .lines
                .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            {
                Ok(line) => {
                    let hit = matches(&line);
                    self.seen.push(line);
                    if hit {
                        return;
                    }
                }
                Err(_) => panic!("no {what} within {timeout:?}:\n{}", self.seen.join("\n")),
            }
        }
    }

    fn stop(&mut self) {
        tests::kill(self.child.id(), libc::SIGTERM);
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for CameraNode {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The test's console: an operator of the room, on the camera node's peer.
fn peer_bus(room: &str, port: u16, keys: &RoomKeys) -> Bus {
    Bus::open(
        &BusConfig {
            mode: ZenohMode::Peer,
            listen: Vec::new(),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            low_latency: true,
            tls: None,
            remote_links: false,
            credentials: None,
            policy: None,
            receive_buffer: None,
        },
        Names::new(Room::new(room).unwrap()),
        transport::Identity::new(Some(keys.operator("operator")), Some(keys.trust())),
    )
    .unwrap()
}

fn camera_keys(room: &str) -> RoomKeys {
    room_keys(room, &[("camera-left", "camera", Some("left"))])
}

/// The camera states of `camera/left`, as they come.
fn states(bus: &Bus) -> (Receiver<CameraState>, transport::Subscription) {
    let (tx, rx) = mpsc::channel();
    let subscription = bus
        .subscribe(&bus.names().camera_state(CameraId::Left), move |_, s| {
            if let Ok(s) = s {
                let _ = tx.send(s);
            }
        })
        .unwrap();
    (rx, subscription)
}

fn wait_state(
    rx: &Receiver<CameraState>,
    what: &str,
    timeout: Duration,
    matches: impl Fn(&CameraState) -> bool,
) -> CameraState {
    let deadline = Instant::now() + timeout;
    let mut last = None;
    loop {
        match rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(state) if matches(&state) => return state,
            Ok(state) => last = Some(state),
            Err(_) => panic!("no camera state with {what} within {timeout:?}; last: {last:?}"),
        }
    }
}

/// aravis' fake paints pixel (x, y) of its frame n as (x + y + n) mod 255 (gain 0, exposure
/// 10 ms: its brightness scale is 1). A frame with a packet of another frame breaks that.
fn ramp_is_whole(pixels: &[u8], width: usize) -> bool {
    let phase = usize::from(pixels[0]);
    pixels.chunks_exact(width).enumerate().all(|(y, row)| {
        row.iter()
            .enumerate()
            .all(|(x, &p)| usize::from(p) == (phase + x + y) % 255)
    })
}

const RAMP: &[&str] = &[
    "--aoi",
    "320x240",
    "--fps",
    "100",
    "--exposure-us",
    "10000",
    "--gain-db",
    "0",
    "--strobe-line",
    "Line1",
];

/// Frames of the node from shared memory in this process: every frame in order.
fn receive(room: &str, frames: usize, timeout: Duration) -> Vec<(u64, Vec<u8>)> {
    let names = Names::new(Room::new(room).unwrap());
    let geometry = FrameGeometry {
        width_px: 320,
        height_px: 240,
    };
    let deadline = Instant::now() + timeout;
    let mut subscriber = loop {
        let node = transport::open_ipc_node(
            &format!("aravis-test-{}", std::process::id()),
            Some(&names.shm_prefix()),
        )
        .unwrap();
        match FrameSubscriber::open_archiving(node, &names, CameraId::Left, geometry) {
            Ok(s) => break s,
            Err(e) => {
                assert!(Instant::now() < deadline, "no frame channel: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    };
    let mut got = Vec::new();
    while got.len() < frames && Instant::now() < deadline {
        if let FrameWait::Frame { frame, .. } =
            subscriber.wait_next(Duration::from_millis(100)).unwrap()
        {
            got.push((frame.header().frame_id, frame.pixels().to_vec()));
        }
    }
    got
}

#[test]
fn a_fake_gige_camera_streams_into_shared_memory_and_lost_packets_never_make_a_frame() {
    let _graph = one_graph_at_a_time();
    let pid = std::process::id();
    for (n, lost_per_thousand) in [(0u8, 0u32), (1, 10), (2, 50)] {
        let address = loopback_address(40 + n);
        let serial = format!("EGT{pid}R{lost_per_thousand}");
        let fake = FakeGv::aravis(&address, &serial, lost_per_thousand);
        let room = unique_room("aravis");
        let port = free_port();

        // Discovery: `eyegate cameras list` lists it with vendor, model, serial and interface.
        if n == 0 {
            let listed = Command::new(bin_dir().join("eyegate"))
                .args(["cameras", "list"])
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&listed.stdout).into_owned();
            let line = text
                .lines()
                .find(|l| l.contains(&serial))
                .unwrap_or_else(|| panic!("{serial} not listed:\n{text}"));
            for field in ["Aravis", "Fake", "GigEVision", address.as_str()] {
                assert!(line.contains(field), "{field} missing in {line:?}");
            }
        }

        let keys = camera_keys(&room);
        let bus = peer_bus(&room, port, &keys);
        let (state_rx, _states) = states(&bus);
        let mut node = CameraNode::start(&room, port, &keys, &fake.serial, RAMP);
        let frames = receive(&room, 300, Duration::from_secs(40));
        let log = node.drain();
        // Configured through GenICam names, what the camera holds read back and reported.
        for needle in [
            "PixelFormat = Mono8",
            "Width/Height/OffsetX/OffsetY = 320x240+0+0",
            "ExposureTime = 10000 us",
            "AcquisitionFrameRate = 100 fps",
            "LineSelector: the camera has no such feature",
        ] {
            assert!(
                log.contains(needle),
                "{needle:?} not in the node's log:\n{log}"
            );
        }
        let corrupt = frames
            .iter()
            .filter(|(_, pixels)| !ramp_is_whole(pixels, 320))
            .count();
        assert_eq!(
            corrupt, 0,
            "{lost_per_thousand}‰ lost: corrupt frames published"
        );
        assert!(
            frames.windows(2).all(|w| w[1].0 > w[0].0),
            "frame ids not increasing"
        );
        let state = wait_state(
            &state_rx,
            "frames published",
            Duration::from_secs(10),
            // Connected: Streaming, or Stalled between whole frames when most come incomplete.
            |s| s.frames_published >= frames.len() as u64 && s.status != CameraStatus::Disconnected,
        );
        eprintln!(
            "{lost_per_thousand} per thousand packets lost: {} frames received, camera state: \
             {} published, {} incomplete, {} lost, {:.1} fps, clock offset {} ns",
            frames.len(),
            state.frames_published,
            state.incomplete_frames,
            state.lost_frames,
            state.measured_fps,
            state.clock_offset_ns
        );
        assert!(state.backend.starts_with("aravis:"), "{state:?}");
        assert_eq!(state.strobe, None, "the fake has no strobe line: {state:?}");
        if lost_per_thousand == 0 {
            assert!(frames.len() >= 300, "{} frames", frames.len());
        } else {
            // Every frame here has ~52 packets: at 1 % most come whole, at 5 % few.
            assert!(state.incomplete_frames > 0, "loss not reported: {state:?}");
            assert!(frames.len() >= 10, "{} whole frames", frames.len());
        }

        if lost_per_thousand == 0 {
            strobe_commands(&bus, &room, &keys, &mut node);
        }
        node.stop();
        drop(fake);
    }
}

/// An authentic strobe command is carried out as far as the camera allows (the fake lacks the
/// line: refused, saying so), a forged one is refused for its signature, a replayed one as a
/// replay.
fn strobe_commands(bus: &Bus, room: &str, keys: &RoomKeys, node: &mut CameraNode) {
    let (tx, events) = mpsc::channel::<Event>();
    let _events = bus
        .subscribe(&bus.names().events(), move |_, e| {
            if let Ok(e) = e {
                let _ = tx.send(e);
            }
        })
        .unwrap();
    let publisher = bus.publisher(&bus.names().command()).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let room = Room::new(room).unwrap();
    let key = bus.names().command().key().to_owned();
    let operator = keys.operator("operator");
    let forger = messages::Signer::new(
        "operator",
        room.clone(),
        &messages::SecretKey::from_bytes([9; 32]),
        1,
    );
    let sealed = |signer: &messages::Signer, seq: u64| {
        let command = OperatorCommand {
            operator: "operator".into(),
            command: Order::SetStrobe {
                camera: CameraId::Left,
                duration_us: 500,
            },
            issued_ns: nodekit::realtime_ns(),
        };
        signer.seal(
            &key,
            seq,
            nodekit::realtime_ns(),
            &messages::encode(&command),
        )
    };
    let mut send = |bytes: Vec<u8>| {
        publisher.put_bytes(bytes).unwrap();
        let answer = events
            .recv_timeout(Duration::from_secs(5))
            .unwrap_or_else(|_| panic!("no answer to the strobe command:\n{}", node.drain()));
        assert!(
            matches!(answer.kind, EventKind::CommandRejected { .. }),
            "{answer:?}"
        );
        answer.text
    };
    let first = sealed(&operator, 1);
    let lacking = send(first.clone());
    assert!(
        lacking.contains("LineSelector: the camera has no such feature"),
        "{lacking}"
    );
    let forged = send(sealed(&forger, 2));
    assert!(forged.contains("signature"), "{forged}");
    let replayed = send(first);
    assert!(replayed.contains("replay"), "{replayed}");
}

#[test]
fn a_camera_that_vanishes_is_reported_and_found_again() {
    let _graph = one_graph_at_a_time();
    let address = loopback_address(45);
    let serial = format!("EGT{}GONE", std::process::id());
    let mut fake = FakeGv::aravis(&address, &serial, 0);
    let room = unique_room("aravis-gone");
    let port = free_port();
    let keys = camera_keys(&room);
    let bus = peer_bus(&room, port, &keys);
    let (state_rx, _states) = states(&bus);
    let mut node = CameraNode::start(&room, port, &keys, &serial, RAMP);
    let before = receive(&room, 50, Duration::from_secs(30));
    assert!(before.len() >= 50, "{} frames before", before.len());

    fake.kill();
    let gone = wait_state(&state_rx, "the outage", Duration::from_secs(10), |s| {
        s.status == CameraStatus::Disconnected
    });
    node.wait_for("the outage in the log", Duration::from_secs(10), |l| {
        l.contains("lost:")
    });

    let _again = FakeGv::aravis(&address, &serial, 0);
    let back = wait_state(
        &state_rx,
        "the reconnection",
        Duration::from_secs(30),
        |s| {
            s.reconnects == 1
                && s.status == CameraStatus::Streaming
                && s.frames_published > gone.frames_published
        },
    );
    let after = receive(&room, 50, Duration::from_secs(20));
    assert!(
        after.len() >= 50,
        "{} frames after the reconnection",
        after.len()
    );
    assert!(
        after.iter().all(|(_, p)| ramp_is_whole(p, 320)),
        "corrupt frames after the reconnection"
    );
    node.wait_for("the reconnection in the log", Duration::from_secs(5), |l| {
        l.contains("back after")
    });
    eprintln!(
        "outage: disconnected at {} frames, streaming again with {} ({} reconnect)",
        gone.frames_published, back.frames_published, back.reconnects
    );
}

#[test]
fn the_graph_runs_on_two_fake_rig_cameras_through_aravis_and_captures_stereo_pairs() {
    let _graph = one_graph_at_a_time();
    let pid = std::process::id();
    let (left_serial, right_serial) = (format!("EGT{pid}L"), format!("EGT{pid}R"));
    let fps = 30.0;
    let _left = FakeGv::rig(&loopback_address(46), &left_serial, "left", fps);
    let _right = FakeGv::rig(&loopback_address(47), &right_serial, "right", fps);
    let room = unique_room("aravis-graph");
    let port = free_port();
    let file = aravis_launch_file(&room, port, &left_serial, &right_serial);
    let mut launch = Launch::start(&file, &[]);
    let bus = {
        launch.wait_for("the launcher's start", Duration::from_secs(30), |l| {
            l.starts_with(&format!("[eyegate] room {room}:"))
        });
        room_bus(
            &room,
            port,
            &RoomKeys(file.parent().unwrap().join("keys")),
            None,
            BusUser::Launcher,
        )
    };
    let (tx, features) = mpsc::channel::<Features>();
    let _features = bus
        .subscribe(&bus.names().features(CameraId::Left), {
            let tx = tx.clone();
            move |_, f| {
                if let Ok(f) = f {
                    let _ = tx.send(f);
                }
            }
        })
        .unwrap();
    let _features_right = bus
        .subscribe(&bus.names().features(CameraId::Right), move |_, f| {
            if let Ok(f) = f {
                let _ = tx.send(f);
            }
        })
        .unwrap();
    let (gaze_tx, gazes) = mpsc::channel::<Gaze>();
    let _gaze = bus
        .subscribe(&bus.names().gaze(), move |_, g| {
            if let Ok(g) = g {
                let _ = gaze_tx.send(g);
            }
        })
        .unwrap();

    // Pupils found in both cameras' frames, and stereo poses from them.
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut pupils = [0u32; 2];
    while pupils.iter().any(|&n| n < 30) {
        let left = deadline.saturating_duration_since(Instant::now());
        let f = features.recv_timeout(left).unwrap_or_else(|_| {
            launch.drain();
            panic!(
                "pupils found: {pupils:?} within 60 s\n{}",
                launch.seen.join("\n")
            )
        });
        if f.pupil.found().is_some() {
            pupils[f.camera.index()] += 1;
        }
    }
    let mut solved = 0;
    while solved < 10 {
        let g = gazes
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("{solved} stereo poses within 60 s"));
        if g.pose.is_ok() {
            solved += 1;
        }
    }

    // `eyegate cameras capture`: stereo pairs from the running graph into a dated folder.
    let out = scratch_dir(&room).join("captures");
    let captured = Command::new(bin_dir().join("eyegate"))
        .args([
            "cameras",
            "capture",
            "--room",
            &room,
            "--pairs",
            "3",
            "--every-s",
            "0.2",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&captured.stdout).into_owned()
        + &String::from_utf8_lossy(&captured.stderr);
    assert!(captured.status.success(), "{text}");
    let dated: Vec<_> = std::fs::read_dir(&out).unwrap().flatten().collect();
    assert_eq!(dated.len(), 1, "{text}");
    for camera in ["left", "right"] {
        let dir = dated[0].path().join(camera);
        let files: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
        assert_eq!(files.len(), 3, "{}: {text}", dir.display());
        let imaging::Gray {
            width: w,
            height: h,
            ..
        } = imaging::read_pgm(&files[0].path()).unwrap();
        assert_eq!((w, h), (1280, 1024));
    }
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(30));
    let log = launch.seen.join("\n");
    assert!(status.success(), "{log}");
    assert!(log.contains("aravis backend"), "{log}");
}

/// `launch/aravis.toml` for the test's room, port and fake cameras: free-running at 30 fps
/// (the fakes have no trigger line), without its recorder and monitor.
fn aravis_launch_file(room: &str, port: u16, left: &str, right: &str) -> std::path::PathBuf {
    let mut text = std::fs::read_to_string(workspace().join("launch/aravis.toml")).unwrap();
    let recorder = text
        .find("\n[[node]]\nname = \"recorder\"")
        .expect("launch/aravis.toml has its recorder and monitor last");
    text.truncate(recorder);
    for needle in [
        "device = \"EYEGATE-LEFT\"",
        "device = \"EYEGATE-RIGHT\"",
        "fps = 224",
        "trigger = \"Line0\"",
        "wait_subscribers = 3",
    ] {
        assert!(
            text.contains(needle),
            "launch/aravis.toml changed: {needle}"
        );
    }
    let text = text
        .replace("device = \"EYEGATE-LEFT\"", &format!("device = \"{left}\""))
        .replace(
            "device = \"EYEGATE-RIGHT\"",
            &format!("device = \"{right}\""),
        )
        .replace("fps = 224", "fps = 30")
        .replace("trigger = \"Line0\"", "trigger = \"free\"")
        .replace("wait_subscribers = 3", "wait_subscribers = 2");
    let text = tests::moved(&text, room, port);
    let path = scratch_dir(room).join("aravis.toml");
    std::fs::write(&path, text).unwrap();
    path
}
