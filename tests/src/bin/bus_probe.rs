//! `bus_probe`: a stranger on a clinic's network, for the deployment tests. It joins one
//! endpoint as a Zenoh client (with the certificates it is given, or none), listens to a
//! room for a while and prints one JSON line: how many samples of which keys reached it.
//! A probe that receives nothing proves a refusal only beside one that receives something.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use messages::{Names, Room};
use transport::{Bus, BusConfig, Identity, TlsFiles, ZenohMode};

const USAGE: &str = "bus_probe --connect ENDPOINT --room ROOM --for-ms N [--tls CA CERT KEY]";

fn main() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let (mut connect, mut room, mut for_ms, mut tls) = (None, None, 2000u64, None);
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
            other => return Err(format!("unknown argument {other:?}\n{USAGE}")),
        }
    }
    let connect = connect.ok_or(USAGE)?;
    let room = Room::new(&room.ok_or(USAGE)?).map_err(|e| e.to_string())?;
    let names = Names::new(room);
    let bus = Bus::open(
        &BusConfig {
            mode: ZenohMode::Client,
            listen: Vec::new(),
            connect: vec![connect],
            low_latency: true,
            tls,
            gateway: false,
        },
        names.clone(),
        Identity::default(),
    )
    .map_err(|e| format!("{e:#}"))?;
    let seen: Arc<Mutex<BTreeMap<String, u64>>> = Arc::default();
    let counts = Arc::clone(&seen);
    let _subscription = bus
        .subscribe_raw(&names.everything(), move |key, _| {
            let mut counts = counts.lock().unwrap_or_else(|e| e.into_inner());
            *counts.entry(key.to_owned()).or_default() += 1;
        })
        .map_err(|e| format!("{e:#}"))?;
    std::thread::sleep(Duration::from_millis(for_ms));
    let counts = seen.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let received: u64 = counts.values().sum();
    println!(
        "{}",
        serde_json::json!({ "received": received, "keys": counts })
    );
    Ok(())
}
