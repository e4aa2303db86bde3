#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Typed Zenoh topics, liveliness and queryables between two sessions on loopback.

use std::net::TcpListener;
use std::sync::mpsc;
use std::time::Duration;

use messages::{Health, HealthState, Names, NodeName, Room};
use transport::{Bus, BusConfig, ZenohMode};

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Both sessions sign as node "n" and trust it for every health key.
fn identity(names: &Names) -> transport::Identity {
    let signer = messages::Signer::new(
        "n",
        names.room().clone(),
        &messages::SecretKey::from_bytes([5; 32]),
        1,
    );
    let mut trust = messages::Trust::new(names.room().clone());
    trust.add(
        "n",
        messages::Role::Node,
        signer.public_key(),
        vec!["health/detector-left".into()],
    );
    transport::Identity::new(Some(signer), Some(trust))
}

fn open_bus(
    names: &Names,
    mode: ZenohMode,
    listen: &[String],
    connect: &[String],
    low_latency: bool,
) -> Bus {
    Bus::open(
        &BusConfig {
            mode,
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            low_latency,
            tls: None,
            remote_links: false,
            credentials: None,
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        identity(names),
    )
    .unwrap()
}

fn pair(test: &str) -> (Bus, Bus) {
    let names = Names::new(Room::new(&format!("t-{test}-{}", std::process::id())).unwrap());
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let a = open_bus(
        &names,
        ZenohMode::Router,
        std::slice::from_ref(&hub),
        &[],
        true,
    );
    let b = open_bus(&names, ZenohMode::Client, &[], &[hub], true);
    (a, b)
}

/// The tests that flood a router with 60 MB of previews run one at a time: two at once on
/// two cores starve each other's gate clients (a gate rate of 58 a second was seen).
fn flooding() -> std::sync::MutexGuard<'static, ()> {
    static FLOOD: std::sync::Mutex<()> = std::sync::Mutex::new(());
    FLOOD
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn health(n: u64) -> Health {
    Health {
        node: "n".into(),
        produced_ns: n as i64,
        state: HealthState::Ok,
        rate_hz: 1.0,
        skipped_frames: n,
        latency_p50_ns: 0,
        latency_max_ns: 0,
        detail: String::new(),
    }
}

#[test]
fn typed_messages_and_garbage_cross_between_sessions() {
    let (a, b) = pair("typed");
    let node = NodeName::new("detector-left").unwrap();
    let topic = a.names().health(&node);
    let (tx, rx) = mpsc::channel();
    let _sub = b
        .subscribe(&b.names().health_all(), move |key, message| {
            let _ = tx.send((key.to_owned(), message));
        })
        .unwrap();
    let publisher = a.publisher(&topic).unwrap();
    // Publish until the subscription has been propagated; each wait is bounded.
    let mut received = None;
    for n in 0..200 {
        publisher.put(&health(n)).unwrap();
        if let Ok(got) = rx.recv_timeout(Duration::from_millis(25)) {
            received = Some(got);
            break;
        }
    }
    let (key, message) = received.expect("no message within 5 s");
    assert_eq!(key, topic.key());
    assert_eq!(message.unwrap().node, "n");

    // This wire version, then bytes that are no Health.
    let mut garbage = messages::WIRE_VERSION.to_le_bytes().to_vec();
    garbage.extend([0xff, 0xff, 0xff]);
    publisher.put_bytes(garbage).unwrap();
    let garbage = loop {
        let (_, message) = rx
            .recv_timeout(Duration::from_secs(5))
            .expect("garbage arrives");
        if let Err(error) = message {
            break error;
        }
    };
    assert!(
        garbage.to_string().contains("not a sealed message"),
        "{garbage}"
    );
    // Sealed by someone the trust file does not know: refused too.
    let stranger = messages::Signer::new(
        "mallory",
        a.names().room().clone(),
        &messages::SecretKey::from_bytes([6; 32]),
        1,
    );
    publisher
        .put_bytes(stranger.seal(topic.key(), 1, 0, &messages::encode(&health(1))))
        .unwrap();
    let refused = loop {
        let (_, message) = rx
            .recv_timeout(Duration::from_secs(5))
            .expect("the stranger's message arrives");
        if let Err(error) = message {
            break error;
        }
    };
    assert!(refused.to_string().contains("mallory"), "{refused}");
}

#[test]
fn a_publisher_knows_whether_another_client_subscribes() {
    // The graph's shape: a router, and the publisher and the subscriber clients of it.
    let names = Names::new(Room::new(&format!("t-matching-{}", std::process::id())).unwrap());
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let open =
        |mode, listen: &[String], connect: &[String]| open_bus(&names, mode, listen, connect, true);
    let _router = open(ZenohMode::Router, std::slice::from_ref(&hub), &[]);
    let a = open(ZenohMode::Client, &[], std::slice::from_ref(&hub));
    let b = open(ZenohMode::Client, &[], std::slice::from_ref(&hub));
    let node = NodeName::new("detector-left").unwrap();
    let publisher = a.publisher(&a.names().health(&node)).unwrap();
    let until = |want: bool| {
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        while publisher.has_subscribers() != want {
            assert!(
                std::time::Instant::now() < deadline,
                "has_subscribers stayed {} for 5 s",
                !want
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    assert!(!publisher.has_subscribers(), "nobody subscribes yet");
    let subscription = b.subscribe(&b.names().health_all(), |_, _| {}).unwrap();
    until(true);
    drop(subscription);
    until(false);
}

#[test]
fn liveliness_shows_a_node_and_its_departure() {
    let (a, b) = pair("alive");
    let (tx, rx) = mpsc::channel();
    let _watch = b
        .watch_alive(move |node, alive| {
            let _ = tx.send((node, alive));
        })
        .unwrap();
    let name = NodeName::new("solver").unwrap();
    let token = a.declare_alive(&name).unwrap();
    assert_eq!(
        rx.recv_timeout(Duration::from_secs(5)).unwrap(),
        (name.clone(), true)
    );
    drop(token);
    assert_eq!(
        rx.recv_timeout(Duration::from_secs(5)).unwrap(),
        (name, false)
    );
}

#[test]
fn a_queryable_serves_a_file() {
    let (a, b) = pair("query");
    let key = a.names().calibration();
    let _served = a.serve(&key, b"format = 1".to_vec()).unwrap();
    // The queryable's declaration reaches the other session asynchronously: ask until it
    // answers, within a bound.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let mut answer = None;
    while answer.is_none() && std::time::Instant::now() < deadline {
        match b.fetch(&key, Duration::from_millis(200)) {
            Ok(bytes) => answer = Some(bytes),
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    assert_eq!(answer.expect("an answer within 10 s"), b"format = 1");
}

#[test]
fn a_queued_queryable_answers_a_recordings_chunk_over_a_low_latency_link() {
    // A low-latency link does not fragment: here an answer of 49,100 bytes never arrived,
    // and the link broke (nothing arrived after it). The recorder's chunks stay well below.
    let (a, b) = pair("chunks");
    let key = b.names().recordings_all();
    let (_served, requests) = b.serve_queue(&key, 4).unwrap();
    std::thread::spawn(move || {
        while let Ok(request) = requests.recv() {
            match request.key().rsplit('/').next().unwrap().parse::<usize>() {
                Ok(size) => request.answer(vec![7u8; size]),
                Err(_) => request.refuse("not a size"),
            }
        }
    });
    let chunk = |size: usize| a.names().recording_chunk("x.mcap", size as u64);
    let ask = |key: &str| a.fetch(key, Duration::from_millis(500));
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while ask(&chunk(10)).is_err() {
        assert!(
            std::time::Instant::now() < deadline,
            "no answer within 10 s"
        );
    }
    let size = recording_chunk_bytes();
    for _ in 0..3 {
        assert_eq!(ask(&chunk(size)).unwrap().len(), size);
    }
    match ask(&format!("{key}/x").replace("**/", "")) {
        Err(transport::BusError::ErrorReply { reply, .. }) => assert_eq!(reply, "not a size"),
        other => panic!("{other:?}"),
    }
}

/// `recording::remote::CHUNK_BYTES` (the transport does not depend on the recordings).
fn recording_chunk_bytes() -> usize {
    32 * 1024
}

/// The control room's case (docs/clinic.md): a router whose own links are low-latency (so it
/// runs without QoS) forwards droppable messages to a client that offers no low-latency link.
/// When that client stalls, the router drops what its queue to it cannot take; once the
/// client reads again, what is published afterwards must reach it. Zenoh 1.10.2 marked the
/// queue congested under the message's priority but cleared it under the queue's, so every
/// droppable message to that client was dropped from then on (patches/zenoh-transport).
#[test]
fn a_client_that_stalled_hears_the_room_again() {
    let _alone = flooding();
    let names = Names::new(Room::new(&format!("t-stall-{}", std::process::id())).unwrap());
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let open = |mode, listen: &[String], connect: &[String], low_latency| {
        open_bus(&names, mode, listen, connect, low_latency)
    };
    let _router = open(ZenohMode::Router, std::slice::from_ref(&hub), &[], true);
    // Not low-latency either: a low-latency link does not fragment.
    let publisher_bus = open(ZenohMode::Client, &[], std::slice::from_ref(&hub), false);
    let listener = open(ZenohMode::Client, &[], std::slice::from_ref(&hub), false);

    let flood_key = format!("eyegate/{}/flood", names.room().as_str());
    let after_key = format!("eyegate/{}/after", names.room().as_str());
    let (tx, rx) = mpsc::channel::<String>();
    let stalled = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let stall = stalled.clone();
    let _subscription = listener
        .subscribe_raw(
            &format!("eyegate/{}/*", names.room().as_str()),
            move |key, _| {
                // A client too slow to read: the router's link to it backs up.
                while stall.load(std::sync::atomic::Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(5));
                }
                let _ = tx.send(key.to_owned());
            },
        )
        .unwrap();
    let flood = publisher_bus.raw_dropping_publisher(&flood_key).unwrap();
    let after = publisher_bus.raw_dropping_publisher(&after_key).unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while !flood.has_subscribers() {
        assert!(
            std::time::Instant::now() < deadline,
            "the listener never subscribed"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Large messages (fragmented) while the listener stalls, far more than the link's
    // socket buffers and the router's queue hold: the router has to drop.
    for _ in 0..2000 {
        flood.put_bytes(vec![7; 30_000]).unwrap();
    }
    stalled.store(false, std::sync::atomic::Ordering::Relaxed);
    // The backlog drains; then small messages, as the gate's, must come through.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    let mut heard = false;
    let mut floods = 0;
    while !heard && std::time::Instant::now() < deadline {
        after.put_bytes(vec![1; 64]).unwrap();
        let until = std::time::Instant::now() + Duration::from_millis(20);
        while let Ok(key) =
            rx.recv_timeout(until.saturating_duration_since(std::time::Instant::now()))
        {
            if key == after_key {
                heard = true;
                break;
            }
            floods += 1;
        }
    }
    eprintln!("flood messages heard: {floods} of 2000");
    assert!(
        heard,
        "after its stall the listener heard nothing published for 10 s"
    );
}

/// A client whose link stops taking anything (a cut link to another host, before its lease
/// runs out) while a new client joins: the router sends the newcomer's subscription to every
/// client interested in it, the stalled one too, and a declaration may not be dropped. Zenoh
/// waits for room in the stalled link's queue holding the routing tables, so until that wait
/// ends nothing is routed: the newcomer hears nothing and the gate stalls for everyone.
#[test]
fn a_stalled_client_holds_up_neither_the_room_nor_a_newcomer() {
    stalled_client_holds_up_nothing("newcomer", false);
}

/// The same on one host: the gate's producer and consumer and the previews' publisher are the
/// host's own nodes (low-latency links), the stalled client an observer of the room (the
/// monitor, the launcher). A low-latency link writes each message through to its socket in
/// the thread that routes it, so an observer on one that stops reading stops the router's
/// reading of the previews' publisher and of everything behind it (measured: the beam client
/// heard 0 gate messages in the second, the newcomer none in 10 s). Observers therefore take
/// queued links, which the router drops from when they are full (the recorder, which must
/// lose nothing, does not: nodekit::Seat::Archive).
#[test]
fn a_stalled_observer_of_the_host_holds_up_neither_the_gate_nor_a_newcomer() {
    stalled_client_holds_up_nothing("observer", true);
}

/// `local`: the gate's and the previews' clients on low-latency links as a host's nodes are;
/// otherwise queued, as processes of another host.
fn stalled_client_holds_up_nothing(test: &str, local: bool) {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::time::Instant;

    let _alone = flooding();
    let names = Names::new(Room::new(&format!("t-{test}-{}", std::process::id())).unwrap());
    let room = names.room().as_str().to_owned();
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let open = |mode, listen: &[String], connect: &[String], low_latency| {
        open_bus(&names, mode, listen, connect, low_latency)
    };
    let _router = open(ZenohMode::Router, std::slice::from_ref(&hub), &[], true);
    let gate_bus = open(ZenohMode::Client, &[], std::slice::from_ref(&hub), true);
    let preview_bus = open(ZenohMode::Client, &[], std::slice::from_ref(&hub), local);
    let stalled_bus = open(ZenohMode::Client, &[], std::slice::from_ref(&hub), false);
    let beam_bus = open(ZenohMode::Client, &[], std::slice::from_ref(&hub), local);

    let gate_key = format!("eyegate/{room}/gate");
    let preview_key = format!("eyegate/{room}/preview/left");
    // The stalled client, as a monitor: it hears the room and publishes its commands, so the
    // router tells it of every new subscriber of them.
    let stalled = Arc::new(AtomicBool::new(true));
    let stall = stalled.clone();
    let _stalled_subscription = stalled_bus
        .subscribe_raw(&format!("eyegate/{room}/**"), move |_, _| {
            while stall.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(5));
            }
        })
        .unwrap();
    let _command = stalled_bus
        .raw_publisher(&format!("eyegate/{room}/command"))
        .unwrap();
    let beam_heard = Arc::new(AtomicU64::new(0));
    let heard = beam_heard.clone();
    let _beam_subscription = beam_bus
        .subscribe_raw(&gate_key, move |_, _| {
            heard.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap();

    // The gate at 1 kHz throughout.
    let running = Arc::new(AtomicBool::new(true));
    let gate_thread = {
        let running = running.clone();
        let gate = gate_bus.raw_dropping_publisher(&gate_key).unwrap();
        std::thread::spawn(move || {
            while running.load(Ordering::Relaxed) {
                gate.put_bytes(vec![1; 64]).unwrap();
                std::thread::sleep(Duration::from_millis(1));
            }
        })
    };
    let deadline = Instant::now() + Duration::from_secs(5);
    while beam_heard.load(Ordering::Relaxed) == 0 {
        assert!(
            Instant::now() < deadline,
            "the beam client never heard the gate"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Previews until the router's queue to the stalled client is full, from a thread of
    // their own: on a low-latency link a put waits while the router does not read.
    let preview = preview_bus.raw_dropping_publisher(&preview_key).unwrap();
    let (previews_done, previews_rx) = mpsc::channel::<()>();
    std::thread::spawn(move || {
        for _ in 0..2000 {
            preview.put_bytes(vec![7; 30_000]).unwrap();
        }
        let _ = previews_done.send(());
    });
    let previews = previews_rx.recv_timeout(Duration::from_secs(10));

    // A newcomer subscribes to the whole room, as a control-room probe would.
    let before = beam_heard.load(Ordering::Relaxed);
    let joined = Instant::now();
    let (tx, rx) = mpsc::channel::<Instant>();
    let newcomer = open(ZenohMode::Client, &[], std::slice::from_ref(&hub), false);
    let _newcomer_subscription = newcomer
        .subscribe_raw(&format!("eyegate/{room}/**"), move |key, _| {
            if key.ends_with("/gate") {
                let _ = tx.send(Instant::now());
            }
        })
        .unwrap();
    // The beam client's gate over the second the newcomer joins in.
    std::thread::sleep(Duration::from_millis(1000));
    let in_window = beam_heard.load(Ordering::Relaxed) - before;
    let first = rx.recv_timeout(Duration::from_secs(10));
    running.store(false, Ordering::Relaxed);
    stalled.store(false, Ordering::Relaxed);
    gate_thread.join().unwrap();
    let first = first.map(|t| t.duration_since(joined));
    eprintln!(
        "newcomer's first gate: {first:?} after it opened; the beam client's in the second \
         it opened in: {in_window}"
    );
    assert!(
        previews.is_ok(),
        "2000 previews were not put in 10 s: the router stopped reading their publisher"
    );
    let first = first.expect("the newcomer heard no gate in 10 s");
    assert!(
        first < Duration::from_millis(500),
        "the newcomer's first gate came {first:?} after it opened"
    );
    assert!(
        in_window > 300,
        "the beam client heard {in_window} gate messages in 1 s"
    );
}
