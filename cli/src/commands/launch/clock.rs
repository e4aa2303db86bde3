//! The hosts' clocks (docs/clinic.md, "Clocks"): the reference host's launcher (the
//! arbiter's host) answers `clock` queries with its realtime clock, sealed; every other
//! host's launcher asks a burst of times a second and publishes its offset on
//! `clock/<host>`, which the arbiter latches on beyond its bound.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use messages::{ClockOffset, ClockReading, NodeName, Signer, Trust};
use nodekit::realtime_ns;
use transport::{Bus, Publisher, Queryable};

/// How often a host measures its clock.
pub const PERIOD: Duration = Duration::from_secs(1);
/// Round trips a measurement takes the quickest of.
pub const BURST: usize = 5;
/// A round trip slower than this is no measurement (a link that is down or stalled).
const QUERY_TIMEOUT: Duration = Duration::from_millis(500);

/// The reference host's side: each answer is its realtime clock at that moment, sealed by
/// the launcher (the seal's time is the reading).
pub fn serve(bus: &Bus, host: &str) -> anyhow::Result<Queryable> {
    let signer: Arc<Signer> =
        bus.identity().signer.clone().ok_or_else(|| {
            anyhow::anyhow!("the launcher has no key to seal its clock's readings")
        })?;
    let key = bus.names().clock_query();
    let body = messages::encode(&ClockReading {
        host: host.to_owned(),
    });
    let seq = AtomicU64::new(0);
    let sealed_key = key.clone();
    Ok(bus.serve_with(&key, move || {
        let n = seq.fetch_add(1, Ordering::Relaxed) + 1;
        signer.seal(&sealed_key, n, realtime_ns(), &body)
    })?)
}

/// One measurement: the quickest of [`BURST`] round trips, `None` if none was answered
/// with an authentic reading of `reference`.
pub fn measure(bus: &Bus, trust: &Trust, host: &str, reference: &str) -> Option<ClockOffset> {
    let key = bus.names().clock_query();
    let mut best: Option<(i64, i64)> = None;
    for _ in 0..BURST {
        let sent = realtime_ns();
        let Ok(answer) = bus.fetch(&key, QUERY_TIMEOUT) else {
            continue;
        };
        let received = realtime_ns();
        let Ok(opened) = trust.verify(&key, &answer) else {
            continue;
        };
        let from_reference = messages::decode::<ClockReading>(opened.body)
            .is_ok_and(|r| r.host == reference && opened.producer == crate::keys::LAUNCHER);
        if !from_reference {
            continue;
        }
        let round_trip = received - sent;
        // Our clock at the midpoint against the reference's reading.
        let offset = sent + round_trip / 2 - opened.sent_ns;
        if best.is_none_or(|(rtt, _)| round_trip < rtt) {
            best = Some((round_trip, offset));
        }
    }
    best.map(|(round_trip_ns, offset_ns)| ClockOffset {
        host: host.to_owned(),
        offset_ns,
        round_trip_ns,
        measured_ns: realtime_ns(),
    })
}

/// Measures this host's clock every [`PERIOD`] and publishes it until `stop`; each
/// measurement's figures go to `log` when they change by a millisecond or more.
pub fn keep_measuring(
    bus: Bus,
    host: String,
    reference: String,
    stop: Arc<AtomicBool>,
    log: impl Fn(String) + Send + 'static,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let trust = bus
        .trust()
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("the launcher has no trust file to verify the clock"))?;
    let topic = bus.names().clock(&NodeName::new(&host)?);
    let publisher: Publisher<ClockOffset> = bus.publisher(&topic)?;
    Ok(std::thread::Builder::new()
        .name("clock".into())
        .spawn(move || {
            let mut shown: Option<i64> = None;
            while !stop.load(Ordering::Relaxed) {
                if let Some(clock) = measure(&bus, &trust, &host, &reference) {
                    if shown.is_none_or(|s| (s - clock.offset_ns).abs() >= 1_000_000) {
                        shown = Some(clock.offset_ns);
                        log(format!(
                            "[eyegate] clock of host {host}: {:+.2} ms against {reference}'s (round trip {:.2} ms)",
                            clock.offset_ns as f64 / 1e6,
                            clock.round_trip_ns as f64 / 1e6
                        ));
                    }
                    // A failed put only means the router is restarting.
                    let _ = publisher.put(&clock);
                }
                std::thread::sleep(PERIOD);
            }
        })?)
}
