#![allow(clippy::unwrap_used, clippy::expect_used)] // A failed setup is a failed test.
//! One mutual-TLS link between two hosts (network namespaces) full of data both ways, cut
//! for three leases and restored: the client on the far host receives again once the cable
//! is back. The transport's own recovery, without the graph: when the clinic test's beam
//! stays off after its link came back, this says whether the link or the room is to blame.

use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use tests::netns::Hosts;
use tests::{bin_dir, eyegate, lines_of, scratch_dir, text, unique_room};

/// A message's size: a few of them fill a socket's buffer in a fraction of the lease.
const BYTES: &str = "16000";

fn run_ok(args: &[&str]) {
    let output = eyegate(args);
    assert!(
        output.status.success(),
        "eyegate {}: {}",
        args.join(" "),
        text(&output)
    );
}

/// `bus_probe ARGS...` in `netns`, its stdout lines on a channel, killed when dropped.
struct Probe {
    child: Child,
    lines: Receiver<String>,
}

impl Probe {
    fn start(netns: &str, args: &[&str]) -> Probe {
        use std::os::unix::process::CommandExt;
        let mut command = Command::new("ip");
        command
            .args(["netns", "exec", netns])
            .arg(bin_dir().join("bus_probe"))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        // SAFETY: prctl is async-signal-safe and touches only the child.
        unsafe {
            command.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        let mut child = command.spawn().expect("run bus_probe");
        let lines = lines_of(child.stdout.take().unwrap());
        Probe { child, lines }
    }

    /// Waits (bounded) until the probe has received more than `than` samples; how many.
    fn wait_beyond(&self, than: u64, within: Duration, what: &str) -> u64 {
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = self
                .lines
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("{what}: no more than {than} samples in {within:?}"));
            let report: serde_json::Value = serde_json::from_str(&line).unwrap();
            if let Some(so_far) = report["so_far"].as_u64()
                && so_far > than
            {
                return so_far;
            }
        }
    }

    /// The count of its latest report so far.
    fn latest(&self) -> u64 {
        let mut latest = None;
        while let Ok(line) = self.lines.try_recv() {
            let report: serde_json::Value = serde_json::from_str(&line).unwrap();
            if let Some(n) = report["so_far"].as_u64() {
                latest = Some(n);
            }
        }
        latest.expect("the probe's reports while the link was cut")
    }
}

impl Drop for Probe {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn a_cut_tls_link_full_of_data_carries_again_once_restored() {
    let room = unique_room("tls-link");
    let scratch = scratch_dir(&room);
    let pki = scratch.join("pki");
    let dir = pki.to_str().unwrap();
    run_ok(&["pki", "init", dir]);
    run_ok(&["pki", "issue", dir, "--name", "near", "--ip", "10.77.9.1"]);
    run_ok(&["pki", "issue", dir, "--name", "far", "--ip", "10.77.9.2"]);
    let file = |name: &str| pki.join(name).to_str().unwrap().to_owned();

    let hosts = Hosts::new(&["near", "far"]);
    let link = hosts.link(
        ("near", "vtl0", "10.77.9.1/24"),
        ("far", "vtl1", "10.77.9.2/24"),
    );
    let mut router = Command::new("ip")
        .args(["netns", "exec", hosts.ns("near")])
        .arg(bin_dir().join("router"))
        .args(["--room", &room, "--remote-links"])
        .args([
            "--listen",
            "tcp/127.0.0.1:7447",
            "--listen",
            "tls/10.77.9.1:7448",
        ])
        .args(["--tls-ca", &file("ca.pem")])
        .args([
            "--tls-cert",
            &file("near.pem"),
            "--tls-key",
            &file("near.key"),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::inherit())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run the router");
    let router_lines = lines_of(router.stderr.take().unwrap());
    let started = Instant::now();
    while !router_lines
        .recv_timeout(Duration::from_secs(30))
        .expect("the router's first line within 30 s")
        .contains("routing room")
    {
        assert!(started.elapsed() < Duration::from_secs(30), "router start");
    }

    // 1.6 MB/s each way: the near host floods the far one's subscription, the far host
    // floods back.
    let for_ms = "120000";
    let _near = Probe::start(
        hosts.ns("near"),
        &[
            "--connect",
            "tcp/127.0.0.1:7447",
            "--room",
            &room,
            "--for-ms",
            for_ms,
            "--put",
            "flood/near",
            "--put-bytes",
            BYTES,
            "--drop",
        ],
    );
    let far = Probe::start(
        hosts.ns("far"),
        &[
            "--connect",
            "tls/10.77.9.1:7448",
            "--room",
            &room,
            "--for-ms",
            for_ms,
            "--tls",
            &file("ca.pem"),
            &file("far.pem"),
            &file("far.key"),
            "--subscribe",
            "flood/near",
            "--put",
            "flood/far",
            "--put-bytes",
            BYTES,
            "--drop",
            "--every-ms",
            "100",
        ],
    );
    let before = far.wait_beyond(20, Duration::from_secs(30), "the far host before the cut");

    // Cut for three leases: both ends close the link with their sockets full.
    link.set_up(false);
    std::thread::sleep(Duration::from_secs(3));
    let cut = far.latest();
    assert!(cut >= before);
    let restored = Instant::now();
    link.set_up(true);
    let after = far.wait_beyond(
        cut + 20,
        Duration::from_secs(30),
        "the far host once the link was restored",
    );
    eprintln!(
        "tls link restored: the far host received again {:?} later ({cut} -> {after} samples)",
        restored.elapsed()
    );
    let _ = router.kill();
    let _ = router.wait();
}
