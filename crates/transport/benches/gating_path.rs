#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! The gating path's three Zenoh hops with and without signatures, side by side in one run
//! (`cargo bench -p transport --bench gating_path`): a detector's features -> the solver ->
//! the arbiter's gate -> the beam interface, four processes, each a client of the first
//! one's router as on a host of the graph, the three downstream ones under SCHED_FIFO when
//! the machine allows it. Signed: every message sealed by its producer, opened, verified,
//! checked for freshness and decoded by its consumer, as the nodes do. Unsigned: the same
//! wire bytes put and decoded bare. The latency is from the features' publication to the
//! beam interface's decoding of the gate, 224 Hz, paced.
//!
//! `cargo bench -p transport --bench gating_path -- topology` instead compares the router's
//! extra hop with direct links: the same four processes as a chain of peers, each linked to
//! the one before it alone (gossip off), all signed.
//!
//! Only the transport and the signatures are measured: the relays do no solving. The
//! processes are this same binary, re-run with EYEGATE_BENCH_ROLE set.

mod common;

use std::process::{Child, Command};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use messages::{
    CameraId, Features, Gate, Message, Names, Role, Room, SecretKey, Signer, Topic, Trust,
};
use transport::{Bus, BusConfig, Identity, Publisher, Subscription, ZenohMode};

use common::{now_ns, set_fifo};

#[allow(dead_code)]
#[path = "../../../messages/tests/samples/mod.rs"]
mod samples;

const RATE_HZ: f64 = 224.0;
const SAMPLES: usize = 3000;
const WARM_UP: u64 = 100;

/// The producers of the path, each with its key (fixed seeds: a bench, not a room).
const PRODUCERS: [(&str, u8, &str); 3] = [
    ("detector-left", 1, "features/left"),
    ("solver", 2, "gaze"),
    ("arbiter", 3, "gate"),
];

fn identity(names: &Names, me: &str) -> Identity {
    let room = names.room().clone();
    let mut trust = Trust::new(room.clone());
    let mut signer = None;
    for (name, seed, key) in PRODUCERS {
        let secret = SecretKey::from_bytes([seed; 32]);
        let s = Signer::new(name, room.clone(), &secret, u64::from(seed));
        trust.add(name, Role::Node, s.public_key(), vec![key.into()]);
        if name == me {
            signer = Some(s);
        }
    }
    Identity::new(signer, Some(trust))
}

/// How the path's processes are linked.
#[derive(Clone, Copy, PartialEq)]
enum Topology {
    /// Every process a client of the first one's router, as the nodes of a host are.
    Router,
    /// Each process a peer linked to the one before it alone (gossip off): no router hop.
    Direct,
}

/// The processes' endpoints: the router's, or each peer's own (producer, solver, arbiter).
fn endpoints(topology: Topology) -> Vec<String> {
    let port = || {
        std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .unwrap()
    };
    let count = if topology == Topology::Router { 1 } else { 3 };
    (0..count)
        .map(|_| format!("tcp/127.0.0.1:{}", port()))
        .collect()
}

/// The bus of process `index` of the path (0 producer, 1 solver, 2 arbiter, 3 beam).
fn path_bus(
    names: &Names,
    me: &str,
    topology: Topology,
    endpoints: &[String],
    index: usize,
) -> Bus {
    match topology {
        Topology::Router if index == 0 => {
            bus(names, me, ZenohMode::Router, endpoints[0].clone(), None)
        }
        Topology::Router => bus(
            names,
            me,
            ZenohMode::Client,
            None,
            Some(endpoints[0].clone()),
        ),
        Topology::Direct => bus(
            names,
            me,
            ZenohMode::Peer,
            endpoints.get(index).cloned(),
            index.checked_sub(1).map(|i| endpoints[i].clone()),
        ),
    }
}

fn bus(
    names: &Names,
    me: &str,
    mode: ZenohMode,
    listen: impl Into<Option<String>>,
    connect: Option<String>,
) -> Bus {
    let (listen, connect) = (
        listen.into().into_iter().collect(),
        connect.into_iter().collect(),
    );
    Bus::open(
        &BusConfig {
            mode,
            listen,
            connect,
            low_latency: true,
            tls: None,
            remote_links: false,
            credentials: None,
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        identity(names, me),
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

/// Puts `m` sealed, or its bare wire bytes.
fn put<M: Message>(publisher: &Publisher<M>, m: &M, signed: bool) {
    let put = if signed {
        publisher.put(m)
    } else {
        publisher.put_bytes(messages::encode(m))
    };
    put.unwrap_or_else(|e| panic!("{e}"));
}

/// Hands each message of `topic` to `on`: verified and fresh, or bare bytes decoded.
fn subscribe<M: Message + Send + 'static>(
    bus: &Bus,
    topic: &Topic<M>,
    signed: bool,
    on: impl Fn(M) + Send + Sync + 'static,
) -> Subscription {
    if signed {
        bus.subscribe(topic, move |_, m| on(m.unwrap_or_else(|e| panic!("{e}"))))
    } else {
        bus.subscribe_raw(topic.key(), move |_, bytes| {
            on(messages::decode::<M>(bytes).unwrap_or_else(|e| panic!("{e}")))
        })
    }
    .unwrap_or_else(|e| panic!("{e}"))
}

/// A detector's features with a realistic contour (128 boundary points).
fn features() -> Features {
    let mut f = samples::features();
    if let messages::Missing::Found(pupil) = &mut f.pupil {
        pupil.boundary_px = (0..128)
            .map(|k| {
                let a = k as f32 * std::f32::consts::TAU / 128.0;
                [640.0 + 52.0 * a.cos(), 512.0 + 50.0 * a.sin()]
            })
            .collect();
    }
    f
}

/// The solver's and the arbiter's part: each message in gives one out, its stamp carried.
fn relay(role: &str, names: &Names, topology: Topology, endpoints: &[String], signed: bool) {
    let index = if role == "solver" { 1 } else { 2 };
    let bus = path_bus(names, role, topology, endpoints, index);
    let (tx, rx) = mpsc::channel::<messages::FrameStamp>();
    let _sub = match role {
        "solver" => subscribe(&bus, &names.features(CameraId::Left), signed, move |f| {
            let _ = tx.send(f.stamp);
        }),
        _ => subscribe(&bus, &names.gaze(), signed, move |g| {
            let _ = tx.send(g.stamp);
        }),
    };
    // Ends when no input came for 5 s: the run is over.
    if role == "solver" {
        let out = bus.publisher(&names.gaze()).unwrap();
        let mut gaze = samples::gaze();
        while let Ok(stamp) = rx.recv_timeout(Duration::from_secs(5)) {
            gaze.stamp = stamp;
            gaze.produced_ns = now_ns();
            put(&out, &gaze, signed);
        }
    } else {
        let out = bus.publisher(&names.gate()).unwrap();
        let mut gate = samples::gate();
        while let Ok(stamp) = rx.recv_timeout(Duration::from_secs(5)) {
            gate.stamp = Some(stamp);
            gate.seq += 1;
            gate.produced_ns = now_ns();
            put(&out, &gate, signed);
        }
    }
}

/// The beam interface's part: the path's latency per gate, printed as one line of µs.
fn sink(names: &Names, topology: Topology, endpoints: &[String], signed: bool) {
    let bus = path_bus(names, "beam", topology, endpoints, 3);
    let (tx, rx) = mpsc::channel::<(u64, i64)>();
    let _sub = subscribe(&bus, &names.gate(), signed, move |g: Gate| {
        let now = now_ns();
        if let Some(s) = g.stamp {
            let _ = tx.send((s.frame_id, now - s.frame_published_ns));
        }
    });
    let mut us = Vec::with_capacity(SAMPLES);
    while us.len() < SAMPLES {
        match rx.recv_timeout(Duration::from_secs(10)) {
            Ok((id, ns)) if id >= WARM_UP => us.push((ns as f64 / 1e3).to_string()),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    println!("LATENCIES {}", us.join(" "));
}

fn child(
    role: &str,
    names: &Names,
    topology: Topology,
    endpoints: &[String],
    signed: bool,
) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .env("EYEGATE_BENCH_ROLE", role)
        .env("EYEGATE_BENCH_ROOM", names.room().as_str())
        .env("EYEGATE_BENCH_ENDPOINTS", endpoints.join(" "))
        .env(
            "EYEGATE_BENCH_DIRECT",
            if topology == Topology::Direct {
                "1"
            } else {
                "0"
            },
        )
        .env("EYEGATE_BENCH_SIGNED", if signed { "1" } else { "0" })
        .stdout(if role == "sink" {
            std::process::Stdio::piped()
        } else {
            std::process::Stdio::null()
        })
        .spawn()
        .unwrap()
}

/// One run of the path: the latencies in µs.
fn run(signed: bool, topology: Topology) -> Vec<f64> {
    let names = Names::new(
        Room::new(&format!(
            "bench-path-{}-{}-{}",
            std::process::id(),
            u8::from(signed),
            u8::from(topology == Topology::Direct)
        ))
        .unwrap(),
    );
    let endpoints = endpoints(topology);
    let producer = path_bus(&names, "detector-left", topology, &endpoints, 0);
    let features_out = producer.publisher(&names.features(CameraId::Left)).unwrap();
    let sink = child("sink", &names, topology, &endpoints, signed);
    let relays = [
        child("solver", &names, topology, &endpoints, signed),
        child("arbiter", &names, topology, &endpoints, signed),
    ];
    // Time for the three clients to connect and declare their subscriptions.
    std::thread::sleep(Duration::from_secs(3));
    let mut f = features();
    let start = Instant::now();
    for i in 0..SAMPLES as u64 + WARM_UP + 50 {
        let due = start + Duration::from_secs_f64(i as f64 / RATE_HZ);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        f.stamp.frame_id = i;
        f.stamp.frame_published_ns = now_ns();
        f.produced_ns = f.stamp.frame_published_ns;
        put(&features_out, &f, signed);
    }
    let out = sink.wait_with_output().unwrap();
    for mut r in relays {
        let _ = r.wait();
    }
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .find_map(|l| l.strip_prefix("LATENCIES "))
        .map(|l| {
            l.split_whitespace()
                .filter_map(|v| v.parse().ok())
                .collect()
        })
        .unwrap_or_default()
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((p / 100.0) * (sorted.len() - 1) as f64).round() as usize]
}

fn main() {
    if let Ok(role) = std::env::var("EYEGATE_BENCH_ROLE") {
        let room = std::env::var("EYEGATE_BENCH_ROOM").unwrap();
        let endpoints: Vec<String> = std::env::var("EYEGATE_BENCH_ENDPOINTS")
            .unwrap()
            .split(' ')
            .map(str::to_owned)
            .collect();
        let topology = match std::env::var("EYEGATE_BENCH_DIRECT").as_deref() {
            Ok("1") => Topology::Direct,
            _ => Topology::Router,
        };
        let signed = std::env::var("EYEGATE_BENCH_SIGNED").as_deref() == Ok("1");
        let names = Names::new(Room::new(&room).unwrap());
        if !set_fifo(50) {
            eprintln!("  ({role}: SCHED_FIFO refused: normal priority)");
        }
        match role.as_str() {
            "sink" => sink(&names, topology, &endpoints, signed),
            _ => relay(&role, &names, topology, &endpoints, signed),
        }
        return;
    }
    println!(
        "gating path, features -> solver -> arbiter -> beam interface, {RATE_HZ} Hz, {SAMPLES} samples each, features of {} B:",
        messages::encode(&features()).len()
    );
    // `-- topology`: the router against direct links, both signed as the nodes are; else
    // signed against unsigned through the router.
    let topology = std::env::args().any(|a| a == "topology");
    let runs: Vec<(bool, Topology, &str)> = if topology {
        println!(
            "  (signed; router: every process a client of the first; direct: a chain of peers, gossip off)"
        );
        [
            Topology::Router,
            Topology::Direct,
            Topology::Router,
            Topology::Direct,
        ]
        .into_iter()
        .map(|t| {
            (
                true,
                t,
                if t == Topology::Router {
                    "router"
                } else {
                    "direct"
                },
            )
        })
        .collect()
    } else {
        [false, true, false, true]
            .into_iter()
            .map(|signed| {
                (
                    signed,
                    Topology::Router,
                    if signed { "signed" } else { "unsigned" },
                )
            })
            .collect()
    };
    // Alternated, twice each: a drift of the machine during the run shows as a difference
    // between the two runs of the same kind.
    let mut rows = Vec::new();
    for &(signed, topology, label) in &runs {
        let mut us = run(signed, topology);
        assert!(
            us.len() >= SAMPLES / 2,
            "the path lost its samples ({label})"
        );
        us.sort_by(f64::total_cmp);
        let (p50, p99) = (percentile(&us, 50.0), percentile(&us, 99.0));
        println!(
            "  {label:<9} n={} p50 {p50:.0} us, p99 {p99:.0} us, p99.9 {:.0} us, max {:.0} us",
            us.len(),
            percentile(&us, 99.9),
            percentile(&us, 100.0),
        );
        rows.push((label, p50, p99));
    }
    let mean = |label: &str, k: usize| {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.0 == label)
            .map(|r| if k == 0 { r.1 } else { r.2 })
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let (base, other, what) = if topology {
        ("router", "direct", "direct links change")
    } else {
        ("unsigned", "signed", "signatures add")
    };
    println!(
        "  {what} p50 {:+.0} us, p99 {:+.0} us (means of the two runs each)",
        mean(other, 0) - mean(base, 0),
        mean(other, 1) - mean(base, 1)
    );
}
