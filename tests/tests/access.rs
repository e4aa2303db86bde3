#![allow(clippy::unwrap_used, clippy::expect_used)] // A failed setup is a failed test.
//! The routers' access control (cli/src/access.rs), tried action by action: a router started
//! with the policy `eyegate access --write` makes for a launch file, and a session per
//! identity of the file. Every identity puts on every key of the room and subscribes to
//! every key; each allowed action must pass and every other be refused. ACL mistakes fail
//! silently (a denied subscription is just one that never receives), so the table of who
//! may do what is written out here, apart from the code that makes the rules.
//!
//! A refusal is judged once every allowed delivery of the same round has arrived (the
//! router decided the refused ones in the same pass), and 300 ms more for a delivery to
//! drain from its link.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tests::*;
use transport::{Bus, BusConfig, Credentials, Identity, ZenohMode};

const SETTLE: Duration = Duration::from_millis(300);

/// The file: one node of each kind (and one camera, one detector), the player admitted.
fn launch_file(room: &str, port: u16) -> std::path::PathBuf {
    let text = format!(
        r#"room = "{room}"
keys = "keys"
generate_keys = true
playback = true

[zenoh]
listen = ["tcp/127.0.0.1:{port}"]

[[node]]
name = "camera-left"
run = "camera"
args = {{ camera = "left" }}

[[node]]
name = "detector-left"
run = "detector"
args = {{ camera = "left" }}

[[node]]
name = "watchdog"
run = "watchdog"

[[node]]
name = "solver"
run = "solver"

[[node]]
name = "arbiter"
run = "arbiter"

[[node]]
name = "beamsim"
run = "beamsim"

[[node]]
name = "recorder"
run = "recorder"

[[node]]
name = "monitor"
run = "monitor"
"#
    );
    let path = scratch_dir(room).join("access.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Who may put what: the policy, as the design gives it (keys below `eyegate/<room>/`).
fn may_put(user: &str, key: &str) -> bool {
    let own_health = key == format!("health/{user}");
    match user {
        "camera-left" => key == "camera/left" || key == "events" || own_health,
        "detector-left" => ["features/left", "preview/left", "events"].contains(&key) || own_health,
        "watchdog" => key == "motion" || key == "events" || own_health,
        "solver" => key == "gaze" || key == "events" || own_health,
        "arbiter" => ["gate", "reference", "events"].contains(&key) || own_health,
        "beamsim" | "recorder" | "eyegate" => key == "events" || own_health,
        "monitor" => key == "command" || key == "events" || own_health,
        // Commands, and a session's steps (`eyegate session`).
        "operator.operator" => key == "command" || key == "events",
        "player" => key != "command" && key != "unknown",
        other => panic!("no such user {other}"),
    }
}

/// Who may subscribe to what.
fn may_read(user: &str, key: &str) -> bool {
    match user {
        "camera-left" => key == "command",
        "detector-left" => key == "reference",
        "watchdog" | "player" => false,
        "solver" => key.starts_with("features/") || key == "reference",
        "arbiter" => {
            ["gaze", "motion", "command"].contains(&key)
                || key.starts_with("camera/")
                || key.starts_with("health/")
        }
        "beamsim" => key == "gate",
        "recorder" | "monitor" | "eyegate" => true,
        // The answers, and what a session checks and watches (the detectors' features for
        // its calibration check).
        "operator.operator" => {
            ["events", "gaze", "gate"].contains(&key)
                || key.starts_with("camera/")
                || key.starts_with("features/")
                || key.starts_with("health/")
        }
        other => panic!("no such user {other}"),
    }
}

const USERS: [&str; 11] = [
    "camera-left",
    "detector-left",
    "watchdog",
    "solver",
    "arbiter",
    "beamsim",
    "recorder",
    "monitor",
    "eyegate",
    "operator.operator",
    "player",
];

/// Every key of the room a message travels on, and one the room does not have.
fn room_keys(user: &str) -> Vec<String> {
    let mut keys: Vec<String> = [
        "camera/left",
        "camera/right",
        "features/left",
        "features/right",
        "preview/left",
        "preview/right",
        "motion",
        "gaze",
        "gate",
        "reference",
        "command",
        "events",
        "health/arbiter",
        "unknown",
    ]
    .map(str::to_owned)
    .to_vec();
    if user != "arbiter" {
        keys.push(format!("health/{user}"));
    }
    keys
}

fn user_of(keys: &RoomKeys, user: &str) -> Credentials {
    keys.credentials(match user {
        "eyegate" => BusUser::Launcher,
        "player" => BusUser::Player,
        "operator.operator" => BusUser::Operator("operator"),
        node => BusUser::Node(node),
    })
}

fn session(room: &str, port: u16, credentials: Option<Credentials>) -> Bus {
    open(room, port, credentials).unwrap()
}

fn open(
    room: &str,
    port: u16,
    credentials: Option<Credentials>,
) -> Result<Bus, transport::BusError> {
    Bus::open(
        &BusConfig {
            mode: ZenohMode::Client,
            listen: Vec::new(),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            low_latency: true,
            tls: None,
            remote_links: false,
            credentials,
            policy: None,
            receive_buffer: None,
        },
        messages::Names::new(messages::Room::new(room).unwrap()),
        Identity::default(),
    )
}

/// (key below the room, payload) of every sample a subscription received.
type Seen = Arc<Mutex<Vec<(String, Vec<u8>)>>>;

fn record(bus: &Bus, room: &str, key: &str) -> (transport::Subscription, Seen) {
    let seen: Seen = Arc::default();
    (record_into(bus, room, key, seen.clone()), seen)
}

fn record_into(bus: &Bus, room: &str, key: &str, store: Seen) -> transport::Subscription {
    let prefix = format!("eyegate/{room}/");
    bus.subscribe_raw(&format!("{prefix}{key}"), move |key, bytes| {
        let key = key.strip_prefix(&prefix).unwrap_or(key).to_owned();
        store.lock().unwrap().push((key, bytes.to_vec()));
    })
    .unwrap()
}

fn put(bus: &Bus, room: &str, key: &str, payload: Vec<u8>) {
    bus.raw_publisher(&format!("eyegate/{room}/{key}"))
        .unwrap()
        .put_bytes(payload)
        .unwrap();
}

/// Waits until `done` holds (bounded), then the settle time.
fn wait_then_settle(what: &str, timeout: Duration, done: impl Fn() -> bool) {
    wait_then_settle_or(what, timeout, done, String::new)
}

fn wait_then_settle_or(
    what: &str,
    timeout: Duration,
    done: impl Fn() -> bool,
    state: impl Fn() -> String,
) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(
            Instant::now() < deadline,
            "{what}: not within {timeout:?} {}",
            state()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(SETTLE);
}

struct Router(std::process::Child);

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn every_identity_may_do_what_the_policy_allows_and_nothing_else() {
    let room = unique_room("access");
    let port = free_port();
    let file = launch_file(&room, port);
    let policy_dir = scratch_dir(&room).join("policy");
    let shown = eyegate(&[
        "access",
        file.to_str().unwrap(),
        "--write",
        policy_dir.to_str().unwrap(),
    ]);
    let shown_text = text(&shown);
    assert!(shown.status.success(), "{shown_text}");
    assert!(
        shown_text.contains("everything not listed is denied"),
        "{shown_text}"
    );
    let written: Vec<String> = shown_text
        .lines()
        .find_map(|l| l.trim().strip_prefix("written: "))
        .expect("the router's files")
        .split(' ')
        .map(str::to_owned)
        .collect();
    let _router = Router(
        std::process::Command::new(bin_dir().join("router"))
            .args([
                "--room",
                &room,
                "--listen",
                &format!("tcp/127.0.0.1:{port}"),
            ])
            .args(&written)
            .spawn()
            .unwrap(),
    );
    let keys = RoomKeys(file.parent().unwrap().join("keys"));

    // Puts: the launcher's user reads everything; every identity puts a marker on every key.
    let witness = session(&room, port, Some(user_of(&keys, "eyegate")));
    let (_all, seen) = record(&witness, &room, "**");
    let sessions: Vec<(String, Bus)> = USERS
        .iter()
        .map(|u| (u.to_string(), session(&room, port, Some(user_of(&keys, u)))))
        .collect();
    // No user, or a known user with a wrong password: the router refuses the link, and a
    // client without a router has no session.
    let strangers = [
        ("no user", None),
        (
            "a wrong password",
            Some(Credentials {
                user: "arbiter".into(),
                password: "0".repeat(64),
            }),
        ),
    ];
    for (label, credentials) in strangers {
        assert!(
            open(&room, port, credentials).is_err(),
            "{label}: the router took the link"
        );
    }
    // The sessions' routes settle asynchronously: the witness sees a first put from each
    // identity before the round (on a key it may put), so a refusal is not a late route.
    for (user, bus) in &sessions {
        let key = if *user == "operator.operator" {
            "command".to_owned()
        } else {
            "events".to_owned()
        };
        let hello = format!("hello|{user}").into_bytes();
        let deadline = Instant::now() + Duration::from_secs(15);
        loop {
            put(bus, &room, &key, hello.clone());
            if seen.lock().unwrap().iter().any(|(_, p)| *p == hello) {
                break;
            }
            assert!(Instant::now() < deadline, "{user}: no route to the witness");
            // The operator's commands are limited to 20 a second per link.
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    seen.lock().unwrap().clear();
    // Each link takes 20 commands a second: the round's follows the hellos by more.
    std::thread::sleep(Duration::from_millis(100));
    let mut allowed = BTreeSet::new();
    for (user, bus) in &sessions {
        for key in room_keys(user) {
            if may_put(user, &key) {
                allowed.insert(format!("{user}|{key}"));
            }
            put(bus, &room, &key, format!("{user}|{key}").into_bytes());
        }
    }
    let received = || -> BTreeSet<String> {
        seen.lock()
            .unwrap()
            .iter()
            .map(|(_, p)| String::from_utf8_lossy(p).into_owned())
            // A hello put twice may arrive after the round began.
            .filter(|p| !p.starts_with("hello|"))
            .collect()
    };
    wait_then_settle("every allowed put", Duration::from_secs(15), || {
        allowed.is_subset(&received())
    });
    let leaked: Vec<String> = received().difference(&allowed).cloned().collect();
    assert!(leaked.is_empty(), "refused puts that passed: {leaked:?}");
    eprintln!(
        "access: {} allowed puts passed, the rest of {} refused",
        allowed.len(),
        sessions
            .iter()
            .map(|(u, _)| room_keys(u).len())
            .sum::<usize>()
    );
    let by_name = |name: &str| &sessions.iter().find(|(u, _)| u == name).unwrap().1;
    let (player, console) = (by_name("player"), by_name("operator.operator"));
    // The round's commands were the links' last within the rate.
    std::thread::sleep(Duration::from_millis(100));
    // Sizes and rates on ingress: a gate message larger than any, and a burst of commands.
    // A preview's bound (a sealed message's, 72 KiB) binds on the gateways' links: a
    // low-latency link carries a message only up to its batch (30 KiB passed here, 50 KiB
    // did not), and a larger one closes the sender's link before any rule sees it.
    seen.lock().unwrap().clear();
    put(player, &room, "gate", vec![b'g'; 20 * 1024]);
    put(player, &room, "gate", vec![b'G'; 4 * 1024]);
    put(player, &room, "preview/left", vec![b'P'; 30 * 1024]);
    for n in 0..10 {
        put(console, &room, "command", format!("burst|{n}").into_bytes());
    }
    let sizes = || -> Vec<(String, usize)> {
        seen.lock()
            .unwrap()
            .iter()
            .map(|(k, p)| (k.clone(), p.len()))
            .collect()
    };
    wait_then_settle(
        "the messages within bounds",
        Duration::from_secs(15),
        || {
            let s = sizes();
            s.contains(&("gate".into(), 4 * 1024))
                && s.contains(&("preview/left".into(), 30 * 1024))
        },
    );
    let s = sizes();
    assert!(
        !s.contains(&("gate".into(), 20 * 1024)),
        "an oversized gate passed: {s:?}"
    );
    let commands = s.iter().filter(|(k, _)| k == "command").count();
    assert!(
        (1..10).contains(&commands),
        "{commands} of a burst of 10 commands passed"
    );
    eprintln!("access: sizes bounded; {commands} of a burst of 10 commands passed");
    drop(sessions);

    // Subscriptions: each identity subscribes to each key; the player and an operator's
    // console (the only ones who may) put a marker on every key.
    let readers: Vec<(String, Bus)> = USERS
        .iter()
        .map(|u| (u.to_string(), session(&room, port, Some(user_of(&keys, u)))))
        .collect();
    let read_keys: Vec<String> = room_keys("solver")
        .into_iter()
        .filter(|k| k != "unknown")
        .collect();
    let mut subscriptions = Vec::new();
    let mut inboxes: BTreeMap<String, Seen> = BTreeMap::new();
    for (user, bus) in &readers {
        let inbox: Seen = Arc::default();
        for key in &read_keys {
            subscriptions.push(record_into(bus, &room, key, inbox.clone()));
        }
        inboxes.insert(user.clone(), inbox);
    }
    let player = session(&room, port, Some(user_of(&keys, "player")));
    let console = session(&room, port, Some(user_of(&keys, "operator.operator")));
    let expected: BTreeSet<String> = USERS
        .iter()
        .flat_map(|u| {
            read_keys
                .iter()
                .filter(|k| may_read(u, k))
                .map(move |k| format!("{u}|{k}"))
        })
        .collect();
    let got = || -> BTreeSet<String> {
        inboxes
            .iter()
            .flat_map(|(u, inbox)| {
                inbox
                    .lock()
                    .unwrap()
                    .iter()
                    .map(|(k, _)| format!("{u}|{k}"))
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    // Markers again and again until every allowed reader has one of each of its keys
    // (a new subscription's route takes a moment), then one more round and the settle.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        for key in &read_keys {
            let producer = if key == "command" { &console } else { &player };
            put(producer, &room, key, format!("s|{key}").into_bytes());
        }
        if expected.is_subset(&got()) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "allowed subscriptions that received nothing: {:?}",
            expected.difference(&got()).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(SETTLE);
    let leaked: Vec<String> = got().difference(&expected).cloned().collect();
    assert!(
        leaked.is_empty(),
        "refused subscriptions that received: {leaked:?}"
    );
    eprintln!(
        "access: {} allowed subscriptions received, every other of {} refused",
        expected.len(),
        USERS.len() * read_keys.len()
    );

    // Files: only the recorder and the monitor may fetch the plan; a detector may not serve.
    let launcher = session(&room, port, Some(user_of(&keys, "eyegate")));
    let _plan = launcher
        .serve(&format!("eyegate/{room}/plan"), b"the plan".to_vec())
        .unwrap();
    let detector = session(&room, port, Some(user_of(&keys, "detector-left")));
    let _forged = detector
        .serve(&format!("eyegate/{room}/launch"), b"forged".to_vec())
        .unwrap();
    let recorder = session(&room, port, Some(user_of(&keys, "recorder")));
    let deadline = Instant::now() + Duration::from_secs(15);
    let plan = loop {
        match recorder.fetch(&format!("eyegate/{room}/plan"), Duration::from_secs(1)) {
            Ok(plan) => break plan,
            Err(e) => assert!(Instant::now() < deadline, "the recorder's plan: {e}"),
        }
    };
    assert_eq!(plan, b"the plan");
    for user in ["detector-left", "arbiter", "player"] {
        let asker = session(&room, port, Some(user_of(&keys, user)));
        let answer = asker.fetch(&format!("eyegate/{room}/plan"), Duration::from_secs(1));
        assert!(answer.is_err(), "{user} fetched the plan");
    }
    let answer = recorder.fetch(&format!("eyegate/{room}/launch"), Duration::from_secs(1));
    assert!(
        answer.is_err(),
        "a detector served the launch file: {answer:?}"
    );

    // Recordings: the recorder serves its closed recordings and the monitor may ask for
    // them; no other identity may ask, and no other may serve them.
    let index = format!("eyegate/{room}/recordings/index/0123abcd");
    let served = recorder
        .serve(
            &format!("eyegate/{room}/recordings/**"),
            b"an index".to_vec(),
        )
        .unwrap();
    let monitor = session(&room, port, Some(user_of(&keys, "monitor")));
    let deadline = Instant::now() + Duration::from_secs(15);
    let answer = loop {
        match monitor.fetch(&index, Duration::from_secs(1)) {
            Ok(answer) => break answer,
            Err(e) => assert!(Instant::now() < deadline, "the monitor's index: {e}"),
        }
    };
    assert_eq!(answer, b"an index");
    for user in ["detector-left", "arbiter", "beamsim", "player", "eyegate"] {
        let asker = session(&room, port, Some(user_of(&keys, user)));
        let answer = asker.fetch(&index, Duration::from_secs(1));
        assert!(answer.is_err(), "{user} fetched the recordings' index");
    }
    drop(served);
    let _forged = detector
        .serve(&format!("eyegate/{room}/recordings/**"), b"forged".to_vec())
        .unwrap();
    let answer = monitor.fetch(&index, Duration::from_secs(1));
    assert!(
        answer.is_err(),
        "a detector served the recordings: {answer:?}"
    );

    // Liveliness: a detector may hold its own token, not the arbiter's.
    let watcher = session(&room, port, Some(user_of(&keys, "arbiter")));
    let alive: Arc<Mutex<BTreeSet<String>>> = Arc::default();
    let store = alive.clone();
    let _watch = watcher
        .watch_alive(move |node, up| {
            if up {
                store.lock().unwrap().insert(node.to_string());
            }
        })
        .unwrap();
    let name = |n: &str| messages::NodeName::new(n).unwrap();
    let _forged_token = detector.declare_alive(&name("arbiter")).unwrap();
    let _own_token = detector.declare_alive(&name("detector-left")).unwrap();
    wait_then_settle("the detector's own token", Duration::from_secs(15), || {
        alive.lock().unwrap().contains("detector-left")
    });
    assert!(
        !alive.lock().unwrap().contains("arbiter"),
        "a detector declared the arbiter alive"
    );
}
