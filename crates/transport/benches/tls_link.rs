#![allow(clippy::unwrap_used, clippy::expect_used)] // Benches: a failed setup is a failure.
//! The gate across a link between hosts, over mutual TLS against plain TCP, in one run
//! (`cargo bench -p transport --bench tls_link`): the treatment PC's router (this process)
//! publishes the arbiter's `Gate` at 224 Hz, sealed as on the gating path, to a client
//! process joined as another host's node joins (no low-latency link, 1 s lease), once over
//! `tcp/` and once over `tls/` with certificates of a CA made for the run; both on
//! loopback, so the rows differ by TLS alone (the cable adds the same to each). Each row
//! also gives the CPU time both processes spent during it. Rows alternate, twice each.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use messages::{Gate, Names, Room};
use transport::{Bus, BusConfig, TlsFiles, ZenohMode};

use common::{identity, now_ns, percentiles};

const RATE_HZ: f64 = 224.0;
const SAMPLES: usize = 2000;
const WARM_UP: usize = 50;

/// User + system CPU time of this process, ms.
fn cpu_ms() -> f64 {
    // SAFETY: rusage is plain data filled by the kernel.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointer.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    let ms = |t: libc::timeval| t.tv_sec as f64 * 1e3 + t.tv_usec as f64 / 1e3;
    ms(usage.ru_utime) + ms(usage.ru_stime)
}

/// The run's CA and host certificate in `dir`.
fn tls_files(dir: &Path) -> TlsFiles {
    TlsFiles {
        ca: dir.join("ca.pem"),
        cert: dir.join("host.pem"),
        key: dir.join("host.key"),
    }
}

/// A CA and one certificate for 127.0.0.1, valid as server and client (as `eyegate pki`
/// makes a host's), in `dir`.
fn make_pki(dir: &Path) -> TlsFiles {
    use rcgen::{
        BasicConstraints, CertificateParams, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
        KeyUsagePurpose, SanType,
    };
    std::fs::create_dir_all(dir).unwrap();
    let ca_key = KeyPair::generate().unwrap();
    let mut ca = CertificateParams::default();
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key).unwrap();
    let issuer = Issuer::from_ca_cert_pem(&ca_cert.pem(), ca_key).unwrap();
    let key = KeyPair::generate().unwrap();
    let mut host = CertificateParams::default();
    host.subject_alt_names = vec![SanType::IpAddress([127, 0, 0, 1].into())];
    host.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyEncipherment,
    ];
    host.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    let cert = host.signed_by(&key, &issuer).unwrap();
    let files = tls_files(dir);
    std::fs::write(&files.ca, ca_cert.pem()).unwrap();
    std::fs::write(&files.cert, cert.pem()).unwrap();
    std::fs::write(&files.key, key.serialize_pem()).unwrap();
    files
}

fn gate_message() -> Gate {
    #[allow(dead_code)]
    #[path = "../../../messages/tests/samples/mod.rs"]
    mod samples;
    samples::gate()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

fn spawn_receiver(names: &Names, endpoint: &str, pki: &Path) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .env("EYEGATE_BENCH_ROLE", "receiver")
        .env("EYEGATE_BENCH_ROOM", names.room().as_str())
        .env("EYEGATE_BENCH_ENDPOINT", endpoint)
        .env("EYEGATE_BENCH_PKI", pki)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap()
}

fn receiver() {
    let env = |k: &str| std::env::var(k).unwrap_or_default();
    let names = Names::new(Room::new(&env("EYEGATE_BENCH_ROOM")).unwrap());
    let endpoint = env("EYEGATE_BENCH_ENDPOINT");
    let pki = PathBuf::from(env("EYEGATE_BENCH_PKI"));
    let tls = endpoint.starts_with("tls/").then(|| tls_files(&pki));
    // As another host's node joins the treatment PC's router.
    let bus = Bus::open(
        &BusConfig {
            mode: ZenohMode::Client,
            listen: vec![],
            connect: vec![endpoint],
            low_latency: false,
            tls,
            remote_links: true,
            credentials: None,
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        identity(&names, "arbiter", "gate"),
    )
    .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let _sub = bus
        .subscribe(&names.gate(), move |_, m: Result<Gate, _>| {
            let received = now_ns();
            if let Ok(g) = m {
                let _ = tx.send((g.seq, received - g.produced_ns));
            }
        })
        .unwrap();
    // Ready: the sender starts its clock and its rows on this line.
    println!("ready");
    let mut us = Vec::with_capacity(SAMPLES);
    let mut started = None;
    while us.len() < SAMPLES {
        match rx.recv_timeout(Duration::from_secs(5)) {
            Ok((seq, ns)) if seq >= WARM_UP as u64 => {
                started.get_or_insert_with(cpu_ms);
                us.push(ns as f64 / 1e3)
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let cpu = cpu_ms() - started.unwrap_or_else(cpu_ms);
    println!("{}; receiver CPU {cpu:.0} ms", percentiles(us));
}

fn row(link: &str, pki: &Path) {
    let names = Names::new(Room::new(&format!("bench-tls-{}-{link}", std::process::id())).unwrap());
    let (tcp, tls) = (
        format!("tcp/127.0.0.1:{}", free_port()),
        format!("tls/127.0.0.1:{}", free_port()),
    );
    // The treatment PC's router as the launcher starts it (`router --remote-links`).
    let bus = Bus::open(
        &BusConfig {
            mode: ZenohMode::Router,
            listen: vec![tcp.clone(), tls.clone()],
            connect: vec![],
            low_latency: true,
            tls: Some(tls_files(pki)),
            remote_links: true,
            credentials: None,
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        identity(&names, "arbiter", "gate"),
    )
    .unwrap();
    let publisher = bus.publisher(&names.gate()).unwrap();
    let endpoint = if link == "tls" { tls } else { tcp };
    let mut receiver = spawn_receiver(&names, &endpoint, pki);
    let mut out = std::io::BufReader::new(receiver.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    assert_eq!(line.trim(), "ready", "{link}: the receiver did not start");
    // Its subscription reaches the router.
    std::thread::sleep(Duration::from_secs(1));
    let mut gate = gate_message();
    let start = Instant::now();
    let mut cpu_start = None;
    for i in 0..SAMPLES + WARM_UP {
        let due = start + Duration::from_secs_f64(i as f64 / RATE_HZ);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        if i == WARM_UP {
            cpu_start = Some(cpu_ms());
        }
        gate.seq = i as u64;
        gate.produced_ns = now_ns();
        gate.valid_until_ns = gate.produced_ns + 10_000_000;
        publisher.put(&gate).unwrap();
    }
    let cpu = cpu_ms() - cpu_start.unwrap_or_else(cpu_ms);
    let mut result = String::new();
    std::io::BufRead::read_line(&mut out, &mut result).unwrap();
    let status = receiver.wait().unwrap();
    assert!(status.success(), "{link}: receiver failed");
    println!("  {link:>3}: {}; router CPU {cpu:.0} ms", result.trim());
}

fn main() {
    if std::env::var("EYEGATE_BENCH_ROLE").as_deref() == Ok("receiver") {
        receiver();
        return;
    }
    let pki = std::env::temp_dir().join(format!("eyegate-bench-tls-{}", std::process::id()));
    make_pki(&pki);
    println!(
        "the gate ({} B), treatment PC's router -> another host's client at {RATE_HZ} Hz, \
         {SAMPLES} messages a row, idle:",
        messages::encode(&gate_message()).len()
    );
    for link in ["tcp", "tls", "tcp", "tls"] {
        row(link, &pki);
    }
    let _ = std::fs::remove_dir_all(&pki);
}
