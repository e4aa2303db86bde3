#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Transport latency between two processes, as percentiles (`cargo bench -p transport`):
//! - iceoryx2: a 1280x1024 Mono8 frame, pixels written in place, publish -> subscriber woken;
//! - Zenoh: one hop of a gaze-sized message sent at 224 Hz (paced, not back to back).
//!
//! Each runs idle and with both cores busy (two spinning threads in the publisher process),
//! the latter also with the receiver under SCHED_FIFO when the machine allows it.
//! The receiver is this same binary, re-run with EYEGATE_BENCH_ROLE set.

mod common;

use std::process::{Child, Command};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use messages::{CameraId, FrameHeader, Gaze, Names, Room};
use transport::{
    Bus, BusConfig, FrameGeometry, FramePublisher, FrameSubscriber, FrameWait, ZenohMode,
    open_ipc_node,
};

use common::{identity, now_ns, percentiles, set_fifo};

const RATE_HZ: f64 = 224.0;
const SAMPLES: usize = 2000;

fn names(tag: &str) -> Names {
    Names::new(
        Room::new(&format!("bench-{tag}-{}", std::process::id())).unwrap_or_else(|e| panic!("{e}")),
    )
}

/// Two spinning threads: both cores busy with other work.
fn load() -> (Arc<AtomicBool>, Vec<std::thread::JoinHandle<()>>) {
    let stop = Arc::new(AtomicBool::new(false));
    let threads = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    (stop, threads)
}

fn spawn_receiver(role: &str, room: &Names, endpoint: &str, fifo: bool) -> Child {
    Command::new(std::env::current_exe().unwrap_or_else(|e| panic!("{e}")))
        .env("EYEGATE_BENCH_ROLE", role)
        .env("EYEGATE_BENCH_ROOM", room.room().as_str())
        .env("EYEGATE_BENCH_ENDPOINT", endpoint)
        .env("EYEGATE_BENCH_FIFO", if fifo { "1" } else { "0" })
        .spawn()
        .unwrap_or_else(|e| panic!("receiver: {e}"))
}

fn pace(i: usize, start: Instant) {
    let due = start + Duration::from_secs_f64(i as f64 / RATE_HZ);
    if let Some(wait) = due.checked_duration_since(Instant::now()) {
        std::thread::sleep(wait);
    }
}

fn frames_sender(variant: &str, busy: bool, fifo: bool) {
    let names = names("frames");
    let node =
        open_ipc_node("bench-camera", Some(&names.shm_prefix())).unwrap_or_else(|e| panic!("{e}"));
    let publisher = FramePublisher::create(&node, &names, CameraId::Left, FrameGeometry::FULL)
        .unwrap_or_else(|e| panic!("{e}"));
    let mut receiver = spawn_receiver("frames", &names, "", fifo);
    std::thread::sleep(Duration::from_millis(500));
    let (stop, threads) = if busy {
        load()
    } else {
        (Arc::new(AtomicBool::new(true)), vec![])
    };
    let start = Instant::now();
    for i in 0..SAMPLES + 50 {
        pace(i, start);
        let header = FrameHeader {
            frame_id: i as u64,
            ..FrameHeader::default()
        };
        publisher
            .publish(header, now_ns, |pixels| pixels.fill(i as u8))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    stop.store(true, Ordering::Relaxed);
    threads.into_iter().for_each(|t| t.join().unwrap_or(()));
    let status = receiver.wait().unwrap_or_else(|e| panic!("{e}"));
    assert!(status.success(), "{variant}: receiver failed");
}

fn frames_receiver() {
    let room = std::env::var("EYEGATE_BENCH_ROOM").unwrap_or_default();
    let names = Names::new(Room::new(&room).unwrap_or_else(|e| panic!("{e}")));
    let node = open_ipc_node("bench-detector", Some(&names.shm_prefix()))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut subscriber = FrameSubscriber::open(node, &names, CameraId::Left, FrameGeometry::FULL)
        .unwrap_or_else(|e| panic!("{e}"));
    let mut us = Vec::with_capacity(SAMPLES);
    let deadline = Instant::now() + Duration::from_secs(60);
    while us.len() < SAMPLES && Instant::now() < deadline {
        if let FrameWait::Frame { frame, .. } = subscriber
            .wait_newest(Duration::from_secs(1))
            .unwrap_or_else(|e| panic!("{e}"))
        {
            let woken = now_ns();
            if frame.header().frame_id >= 50 {
                us.push((woken - frame.header().published_ns) as f64 / 1e3);
            }
        }
    }
    println!("  {}", percentiles(us));
}

fn gaze_message() -> Gaze {
    #[allow(dead_code)]
    #[path = "../../../messages/tests/samples/mod.rs"]
    mod samples;
    samples::gaze()
}

fn zenoh_sender(variant: &str, busy: bool, fifo: bool) {
    let names = names("zenoh");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("{e}"));
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let bus = Bus::open(
        &BusConfig {
            mode: ZenohMode::Router,
            listen: vec![endpoint.clone()],
            connect: vec![],
            low_latency: true,
            tls: None,
            remote_links: false,
            credentials: None,
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        identity(&names, "solver", "gaze"),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let publisher = bus
        .publisher(&names.gaze())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut receiver = spawn_receiver("zenoh", &names, &endpoint, fifo);
    std::thread::sleep(Duration::from_secs(2));
    let (stop, threads) = if busy {
        load()
    } else {
        (Arc::new(AtomicBool::new(true)), vec![])
    };
    let mut gaze = gaze_message();
    let start = Instant::now();
    for i in 0..SAMPLES + 50 {
        pace(i, start);
        gaze.stamp.frame_id = i as u64;
        gaze.produced_ns = now_ns();
        publisher.put(&gaze).unwrap_or_else(|e| panic!("{e}"));
    }
    stop.store(true, Ordering::Relaxed);
    threads.into_iter().for_each(|t| t.join().unwrap_or(()));
    let status = receiver.wait().unwrap_or_else(|e| panic!("{e}"));
    assert!(status.success(), "{variant}: receiver failed");
}

fn zenoh_receiver() {
    let room = std::env::var("EYEGATE_BENCH_ROOM").unwrap_or_default();
    let endpoint = std::env::var("EYEGATE_BENCH_ENDPOINT").unwrap_or_default();
    let names = Names::new(Room::new(&room).unwrap_or_else(|e| panic!("{e}")));
    let bus = Bus::open(
        &BusConfig {
            mode: ZenohMode::Client,
            listen: vec![],
            connect: vec![endpoint],
            low_latency: true,
            tls: None,
            remote_links: false,
            credentials: None,
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        identity(&names, "solver", "gaze"),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let (tx, rx) = std::sync::mpsc::channel();
    let _sub = bus
        .subscribe(&names.gaze(), move |_, m: Result<Gaze, _>| {
            let received = now_ns();
            if let Ok(g) = m {
                let _ = tx.send((g.stamp.frame_id, received - g.produced_ns));
            }
        })
        .unwrap_or_else(|e| panic!("{e}"));
    let mut us = Vec::with_capacity(SAMPLES);
    while us.len() < SAMPLES {
        match rx.recv_timeout(Duration::from_secs(5)) {
            Ok((id, ns)) if id >= 50 => us.push(ns as f64 / 1e3),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    println!("  {}", percentiles(us));
}

fn main() {
    // `cargo bench` passes --bench; a filter argument selects nothing here.
    match std::env::var("EYEGATE_BENCH_ROLE").as_deref() {
        Ok("frames") | Ok("zenoh") => {
            if std::env::var("EYEGATE_BENCH_FIFO").as_deref() == Ok("1") && !set_fifo(50) {
                println!("  (SCHED_FIFO refused: running at normal priority)");
            }
            if std::env::var("EYEGATE_BENCH_ROLE").as_deref() == Ok("frames") {
                frames_receiver();
            } else {
                zenoh_receiver();
            }
            return;
        }
        _ => {}
    }
    for (variant, busy, fifo) in [
        ("idle", false, false),
        ("both cores busy", true, false),
        ("both cores busy, receiver SCHED_FIFO", true, true),
    ] {
        println!("iceoryx2 1280x1024 frame, publish -> subscriber woken, {RATE_HZ} Hz, {variant}:");
        frames_sender(variant, busy, fifo);
    }
    for (variant, busy, fifo) in [
        ("idle", false, false),
        ("both cores busy", true, false),
        ("both cores busy, receiver SCHED_FIFO", true, true),
    ] {
        println!(
            "zenoh gaze message ({} B), one hop at {RATE_HZ} Hz, {variant}:",
            messages::encode(&gaze_message()).len()
        );
        zenoh_sender(variant, busy, fifo);
    }
}
