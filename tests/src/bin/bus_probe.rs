//! `bus_probe`: a stranger on a clinic's network, for the deployment tests. It joins one
//! endpoint as a Zenoh client (with the certificates it is given, or none), listens to a
//! room for a while and prints one JSON line: how many samples of which keys reached it,
//! and how many of them were another probe's markers. With `--put KEY` it also puts its
//! marker on KEY every 10 ms (a forbidden put is one no probe's `markers` counts), padded to
//! `--put-bytes` bytes, and dropped rather than queued on a busy link with `--drop`. With
//! `--every-ms N` it also prints, every N ms, a JSON line of how many samples reached it so
//! far. A probe that receives nothing proves a refusal only beside one that receives
//! something.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use messages::{Names, Room};
use transport::{Bus, BusConfig, Credentials, Identity, TlsFiles, ZenohMode};

const USAGE: &str = "bus_probe --connect ENDPOINT --room ROOM --for-ms N [--tls CA CERT KEY] \
                     [--user USER --password PASSWORD] [--subscribe KEYEXPR]... [--put KEY]... \
                     [--put-bytes N] [--drop] [--every-ms N]";

/// What a probe puts: no message of the room begins so.
const MARKER: &[u8] = b"bus_probe marker";

fn main() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let (mut connect, mut room, mut for_ms, mut tls) = (None, None, 2000u64, None);
    let (mut user, mut password, mut puts) = (None, None, Vec::new());
    let mut subscribe = Vec::new();
    let (mut put_bytes, mut every_ms, mut drop) = (MARKER.len(), None, false);
    while let Some(flag) = args.next() {
        let mut value = || {
            args.next()
                .ok_or_else(|| format!("{flag} needs a value\n{USAGE}"))
        };
        match flag.as_str() {
            "--connect" => connect = Some(value()?),
            "--room" => room = Some(value()?),
            "--for-ms" => for_ms = value()?.parse().map_err(|e| format!("--for-ms: {e}"))?,
            "--tls" => {
                let mut file = || value().map(PathBuf::from);
                tls = Some(TlsFiles {
                    ca: file()?,
                    cert: file()?,
                    key: file()?,
                });
            }
            "--user" => user = Some(value()?),
            "--password" => password = Some(value()?),
            "--put" => puts.push(value()?),
            "--subscribe" => subscribe.push(value()?),
            "--drop" => drop = true,
            "--put-bytes" => {
                put_bytes = value()?.parse().map_err(|e| format!("--put-bytes: {e}"))?
            }
            "--every-ms" => {
                every_ms = Some(
                    value()?
                        .parse::<u64>()
                        .map_err(|e| format!("--every-ms: {e}"))?,
                )
            }
            other => return Err(format!("unknown argument {other:?}\n{USAGE}")),
        }
    }
    let connect = connect.ok_or(USAGE)?;
    let room = Room::new(&room.ok_or(USAGE)?).map_err(|e| e.to_string())?;
    let names = Names::new(room);
    // Across hosts, as another host's node joins: no low-latency link.
    let remote = tls.is_some();
    let bus = Bus::open(
        &BusConfig {
            mode: ZenohMode::Client,
            listen: Vec::new(),
            connect: vec![connect],
            low_latency: !remote,
            tls,
            remote_links: remote,
            credentials: match (user, password) {
                (Some(user), Some(password)) => Some(Credentials { user, password }),
                (None, None) => None,
                _ => return Err(format!("--user and --password go together\n{USAGE}")),
            },
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        Identity::default(),
    )
    .map_err(|e| format!("{e:#}"))?;
    type Counts = BTreeMap<String, u64>;
    let seen: Arc<Mutex<(Counts, Counts)>> = Arc::default();
    // Below the room; everything of it by default.
    if subscribe.is_empty() {
        subscribe.push("**".to_owned());
    }
    let mut subscriptions = Vec::new();
    for key in &subscribe {
        let counts = Arc::clone(&seen);
        subscriptions.push(
            bus.subscribe_raw(
                &format!("eyegate/{}/{key}", names.room()),
                move |key, bytes| {
                    let mut counts = counts.lock().unwrap_or_else(|e| e.into_inner());
                    *counts.0.entry(key.to_owned()).or_default() += 1;
                    if bytes.starts_with(MARKER) {
                        *counts.1.entry(key.to_owned()).or_default() += 1;
                    }
                },
            )
            .map_err(|e| format!("{e:#}"))?,
        );
    }
    let publishers = puts
        .iter()
        .map(|key| {
            let key = format!("eyegate/{}/{key}", names.room());
            if drop {
                bus.raw_dropping_publisher(&key)
            } else {
                bus.raw_publisher(&key)
            }
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| format!("{e:#}"))?;
    let mut marker = MARKER.to_vec();
    marker.resize(put_bytes.max(MARKER.len()), b'.');
    let start = std::time::Instant::now();
    let until = start + Duration::from_millis(for_ms);
    let mut next_report = every_ms.map(|ms| start + Duration::from_millis(ms));
    let mut put = 0u64;
    while std::time::Instant::now() < until {
        for publisher in &publishers {
            publisher
                .put_bytes(marker.clone())
                .map_err(|e| format!("{e:#}"))?;
            put += 1;
        }
        if let (Some(at), Some(ms)) = (next_report, every_ms)
            && std::time::Instant::now() >= at
        {
            let received: u64 = seen
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .0
                .values()
                .sum();
            println!(
                "{}",
                serde_json::json!({ "at_ms": start.elapsed().as_millis() as u64, "so_far": received })
            );
            next_report = Some(at + Duration::from_millis(ms));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let (counts, markers) = seen.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let received: u64 = counts.values().sum();
    println!(
        "{}",
        serde_json::json!({ "received": received, "keys": counts, "markers": markers, "put": put })
    );
    Ok(())
}
