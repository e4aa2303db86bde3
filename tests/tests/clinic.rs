#![allow(clippy::unwrap_used, clippy::expect_used)] // A failed setup is a failed test.
//! `launch/clinic.toml` on three hosts made of network namespaces: the treatment PC, the
//! beam PC and the control-room PC, their routers joined by mutual TLS with a lab CA. The
//! beam comes on across the link; strangers on the clinic's network receive nothing; a cut
//! control link leaves the gate alone; a cut beam link turns the beam off by the dead-man
//! rule, and it comes back only with a fresh ENABLE once the link is back.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use tests::netns::Hosts;
use tests::{Launch, bin_dir, eyegate, scratch_dir, text, unique_room, workspace};

/// The clinic's launch file for this test: its own room, its files in `scratch`, the
/// functional camera rate on a short loop of steady fixation, no recorder (it would write
/// tens of MB a second for nothing this test reads).
fn clinic_file(room: &str, scratch: &Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(workspace().join("launch/clinic.toml")).unwrap();
    let at = text
        .find("\n[[node]]\nname = \"recorder\"")
        .expect("launch/clinic.toml has its recorder");
    let end = at + 1 + text[at + 1..].find("\n[[node]]").unwrap();
    let mut text = format!("{}{}", &text[..at], &text[end..]);
    let period_ms = 1000.0 / f64::from(tests::FUNCTIONAL_FPS);
    for (from, to) in [
        (
            tests::DEMO_LOOP,
            "loop_s = 0.3, loop_start_s = [13.5]".to_owned(),
        ),
        ("wait_subscribers = 3", "wait_subscribers = 2".to_owned()),
        ("fps = 224,", format!("fps = {},", tests::FUNCTIONAL_FPS)),
        (
            "run = \"watchdog\"\nhost = \"treatment\"\n",
            format!(
                "run = \"watchdog\"\nhost = \"treatment\"\nargs = {{ frame_period_ms = {period_ms} }}\n"
            ),
        ),
        (
            "args = { auto_arm = true }",
            format!("args = {{ frame_period_ms = {period_ms}, auto_arm = true }}"),
        ),
        (
            "keys = \"clinic-keys\"",
            format!("keys = \"{}/keys\"", scratch.display()),
        ),
        ("\"pki/", format!("\"{}/pki/", scratch.display())),
    ] {
        assert!(
            text.contains(from),
            "launch/clinic.toml changed: no {from:?}"
        );
        text = text.replace(from, &to);
    }
    let path = scratch.join("clinic.toml");
    std::fs::write(&path, tests::moved(&text, room, 7447)).unwrap();
    path
}

fn run_ok(args: &[&str]) -> String {
    let output = eyegate(args);
    let shown = text(&output);
    assert!(
        output.status.success(),
        "eyegate {}: {shown}",
        args.join(" ")
    );
    shown
}

/// The lab PKI of the clinic's addresses: the treatment PC is dialled at one address per link.
fn make_pki(dir: &Path) {
    let dir = dir.to_str().unwrap();
    run_ok(&["pki", "init", dir]);
    for (host, ips) in [
        ("treatment", &["10.77.1.1", "10.77.2.1"][..]),
        ("beam", &["10.77.1.2"]),
        ("control", &["10.77.2.2"]),
    ] {
        let mut args = vec!["pki", "issue", dir, "--name", host];
        for ip in ips {
            args.extend(["--ip", ip]);
        }
        run_ok(&args);
    }
}

/// What a `bus_probe` in `netns` received of the room in 1.5 s, as (samples, gate samples);
/// a probe whose session could not even open received nothing.
fn probe(netns: &str, room: &str, endpoint: &str, tls: Option<[&Path; 3]>) -> (u64, u64) {
    let mut command = Command::new("ip");
    command
        .args(["netns", "exec", netns])
        .arg(bin_dir().join("bus_probe"))
        .args(["--connect", endpoint, "--room", room, "--for-ms", "1500"]);
    if let Some(files) = tls {
        command.arg("--tls").args(files);
    }
    let output = command.output().expect("run bus_probe");
    if !output.status.success() {
        return (0, 0);
    }
    let line = String::from_utf8_lossy(&output.stdout);
    let report: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    let gate = report["keys"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.ends_with("/gate"))
        .map(|(_, v)| v.as_u64().unwrap())
        .sum();
    (report["received"].as_u64().unwrap(), gate)
}

#[test]
fn the_clinic_runs_on_three_hosts_over_mutual_tls_and_a_cut_beam_link_turns_the_beam_off() {
    let _graph = tests::one_graph_at_a_time();
    let room = unique_room("clinic");
    let scratch = scratch_dir(&room);
    let pki = scratch.join("pki");
    make_pki(&pki);
    let file = clinic_file(&room, &scratch);
    let file_arg = file.to_str().unwrap();
    run_ok(&[
        "keys",
        "generate",
        scratch.join("keys").to_str().unwrap(),
        "--launch",
        file_arg,
    ]);

    // The whole file is checked, every host's certificates among it.
    let checked = run_ok(&["check", file_arg]);
    assert!(
        checked.contains("ok (beam, control, treatment)"),
        "{checked}"
    );
    // A treatment certificate of the clinic's CA that does not name the control link's
    // address is refused.
    let pki_arg = pki.to_str().unwrap();
    run_ok(&[
        "pki",
        "issue",
        pki_arg,
        "--name",
        "one-link",
        "--ip",
        "10.77.1.1",
    ]);
    let text_wrong = std::fs::read_to_string(&file)
        .unwrap()
        .replace("/pki/treatment.", "/pki/one-link.");
    let wrong_file = scratch.join("wrong.toml");
    std::fs::write(&wrong_file, text_wrong).unwrap();
    let refused = eyegate(&["check", wrong_file.to_str().unwrap()]);
    let shown = text(&refused);
    assert!(!refused.status.success(), "{shown}");
    assert!(shown.contains("does not name 10.77.2.1"), "{shown}");

    let hosts = Hosts::new(&["treatment", "beam", "control"]);
    let beam_link = hosts.link(
        ("treatment", "vtb0", "10.77.1.1/24"),
        ("beam", "vtb1", "10.77.1.2/24"),
    );
    let control_link = hosts.link(
        ("treatment", "vtc0", "10.77.2.1/24"),
        ("control", "vtc1", "10.77.2.2/24"),
    );
    let mut treatment = Launch::start_host(hosts.ns("treatment"), &file, "treatment", &[]);
    let mut beam = Launch::start_host(hosts.ns("beam"), &file, "beam", &[]);
    let mut control = Launch::start_host(hosts.ns("control"), &file, "control", &[]);

    // The beam PC's beam comes on from the treatment PC's arbiter, across the TLS link.
    let minutes = Duration::from_secs(240);
    beam.wait_for("the beam on across the link", minutes, |l| {
        l.contains("BEAM ON")
    });
    treatment.drain();
    control.drain();

    // Who receives the room on the beam link: the beam PC's certificate (the control that
    // the probe works), then strangers.
    let ca = pki.join("ca.pem");
    let (own_cert, own_key) = (pki.join("beam.pem"), pki.join("beam.key"));
    let beam_ns = hosts.ns("beam");
    let (all, gate) = probe(
        beam_ns,
        &room,
        "tls/10.77.1.1:7448",
        Some([&ca, &own_cert, &own_key]),
    );
    assert!(
        all > 0 && gate > 0,
        "a host of the clinic received {all} samples, {gate} of the gate"
    );
    let stranger = scratch.join("stranger-pki");
    let stranger_arg = stranger.to_str().unwrap();
    run_ok(&["pki", "init", stranger_arg, "--name", "not the clinic"]);
    run_ok(&[
        "pki",
        "issue",
        stranger_arg,
        "--name",
        "laptop",
        "--ip",
        "10.77.1.2",
    ]);
    let (laptop_cert, laptop_key) = (stranger.join("laptop.pem"), stranger.join("laptop.key"));
    for (who, endpoint, tls) in [
        ("no certificate", "tls/10.77.1.1:7448", None),
        (
            "a certificate of another CA (trusting the clinic's)",
            "tls/10.77.1.1:7448",
            Some([&ca, &laptop_cert, &laptop_key]),
        ),
        ("plain TCP", "tcp/10.77.1.1:7447", None),
    ] {
        let (all, _) = probe(
            beam_ns,
            &room,
            endpoint,
            tls.map(|[a, b, c]| [a.as_path(), b, c]),
        );
        assert_eq!(
            all, 0,
            "a client with {who} received {all} samples of the room"
        );
    }

    // The control link cut: the gate goes on as before, on the treatment PC and at the beam
    // PC (the treatment PC's router never writes to another host's socket: its gateway does,
    // and drops what it cannot send). Gate messages a second on each host's own router,
    // against the same count just before the cut; and the beam on at its end. (Three hosts
    // share this machine's two cores: a momentary beam-off is counted, not refused.)
    let local = "tcp/127.0.0.1:7447";
    let treatment_ns = hosts.ns("treatment");
    let before = [
        probe(treatment_ns, &room, local, None).1,
        probe(beam_ns, &room, local, None).1,
    ];
    let mark = beam.mark();
    control_link.set_up(false);
    let during = [
        probe(treatment_ns, &room, local, None).1,
        probe(beam_ns, &room, local, None).1,
    ];
    control_link.set_up(true);
    beam.drain();
    let offs = beam.seen[mark..]
        .iter()
        .filter(|l| l.contains("BEAM OFF"))
        .count();
    eprintln!(
        "gate messages in 1.5 s (treatment, beam): {before:?} before the control link's cut, \
         {during:?} during it; {offs} momentary beam-offs during it"
    );
    for (host, (b, d)) in ["treatment", "beam"].iter().zip(before.iter().zip(&during)) {
        assert!(
            *b > 0 && *d * 2 >= *b,
            "host {host}: {d} gate messages during the control link's cut, {b} before"
        );
    }
    if let Some(last) = beam.seen[mark..]
        .iter()
        .rev()
        .find(|l| l.contains("BEAM O"))
        && last.contains("BEAM OFF")
    {
        let mark = beam.mark();
        beam.wait_for_since(
            mark,
            "the beam on after the control cut",
            Duration::from_secs(2),
            |l| l.contains("BEAM ON"),
        );
    }

    // The beam link cut: the held ENABLE expires and the beam goes off, saying why.
    let mark = beam.mark();
    let cut = Instant::now();
    beam_link.set_up(false);
    let (line, seen_at) = beam.wait_for_since(mark, "the beam off", Duration::from_secs(5), |l| {
        l.contains("BEAM OFF")
    });
    let took = seen_at.duration_since(cut);
    eprintln!("beam link cut: beam off {took:?} after the cut: {line}");
    assert!(line.contains("expired: no fresh gate message"), "{line}");
    // The dead-man's own bound is 10 ms from the last ENABLE (the fault suite measures it);
    // this is the line as the test reads it, through the launcher's log.
    assert!(
        took < Duration::from_secs(1),
        "beam off {took:?} after the cut"
    );
    // Off for as long as the link is down.
    let mark = beam.mark();
    std::thread::sleep(Duration::from_secs(2));
    beam.drain();
    assert!(
        !beam.seen[mark..].iter().any(|l| l.contains("BEAM ON")),
        "the beam came on with its link cut:\n{}",
        beam.seen[mark..].join("\n")
    );
    // Restored: on again with the arbiter's next fresh ENABLE, once both gateways have
    // closed the old link and the beam PC's has dialled again.
    let mark = beam.mark();
    let restored = Instant::now();
    beam_link.set_up(true);
    let (line, seen_at) =
        beam.wait_for_since(mark, "the beam on again", Duration::from_secs(60), |l| {
            l.contains("BEAM ON")
        });
    eprintln!(
        "beam link restored: beam on {:?} later: {line}",
        seen_at.duration_since(restored)
    );

    for launch in [&mut control, &mut beam, &mut treatment] {
        launch.signal(libc::SIGTERM);
    }
    for (host, launch) in [
        ("control", &mut control),
        ("beam", &mut beam),
        ("treatment", &mut treatment),
    ] {
        let status = launch.wait_exit(Duration::from_secs(30));
        assert!(
            status.success(),
            "host {host}: {status}\n{}",
            launch.seen.join("\n")
        );
    }
    drop(hosts);
    let _ = std::fs::remove_dir_all(&scratch);
}
