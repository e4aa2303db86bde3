#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! SIGKILL of any node but beamsim during a launch: beamsim reports the beam off, and the
//! launcher reports which node died. (The arbiter issue tightens this to a deadline.)

use std::time::{Duration, Instant};

use tests::*;

fn kill_and_watch(node: &str) {
    let _one = one_graph_at_a_time();
    let room = unique_room(&format!("kill-{node}"));
    let file = sim_launch_file(&room, free_port(), |t| {
        at_rate(t, FUNCTIONAL_FPS).replace("restart = \"on-failure\"", "restart = \"never\"")
    });
    let mut launch = Launch::start(&file, &[]);
    let pid = launch.pid_of(node);
    launch.wait_for("beam on", Duration::from_secs(30), |l| {
        l.contains("[beamsim]") && l.contains("BEAM ON")
    });

    let killed_at = Instant::now();
    let mark = launch.mark();
    kill(pid, libc::SIGKILL);
    let (off, off_at) = launch.wait_for("beam off after the kill", Duration::from_secs(10), |l| {
        l.contains("[beamsim]") && l.contains("BEAM OFF")
    });
    let died = format!("[eyegate] node {node} died: killed by signal 9 (SIGKILL)");
    launch.wait_for_since(
        mark,
        "the launcher's report",
        Duration::from_secs(10),
        |l| l.starts_with(&died),
    );
    // Seen through two pipes and a log thread, so an upper bound of the true time to off.
    println!(
        "killed {node}: beam off seen {:.1} ms later: {off}",
        off_at.duration_since(killed_at).as_secs_f64() * 1e3
    );
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(20));
    assert_eq!(
        status.code(),
        Some(1),
        "a node died: the launch must not report success"
    );
    assert_nothing_left(&room);
}

#[test]
fn killing_a_camera_turns_the_beam_off() {
    kill_and_watch("camera-left");
}

#[test]
fn killing_a_detector_turns_the_beam_off() {
    kill_and_watch("detector-right");
}

#[test]
fn killing_the_watchdog_turns_the_beam_off() {
    kill_and_watch("watchdog");
}

#[test]
fn killing_the_solver_turns_the_beam_off() {
    kill_and_watch("solver");
}

#[test]
fn killing_the_arbiter_turns_the_beam_off() {
    kill_and_watch("arbiter");
}

#[test]
fn a_node_killed_under_on_failure_is_restarted() {
    let _one = one_graph_at_a_time();
    let room = unique_room("restart");
    let file = sim_launch_file(&room, free_port(), |t| at_rate(t, FUNCTIONAL_FPS));
    let mut launch = Launch::start(&file, &[]);
    let first = launch.pid_of("detector-left");
    launch.wait_for("beam on", Duration::from_secs(30), |l| {
        l.contains("[beamsim]") && l.contains("BEAM ON")
    });
    let killed = launch.mark();
    kill(first, libc::SIGKILL);
    launch.wait_for_since(killed, "the restart notice", Duration::from_secs(10), |l| {
        l == "[eyegate] node detector-left died: killed by signal 9 (SIGKILL); restarting"
    });
    let (line, _) = launch.wait_for("the restarted node", Duration::from_secs(10), |l| {
        l.starts_with("[eyegate] started detector-left (pid ")
    });
    let second: u32 = line["[eyegate] started detector-left (pid ".len()..]
        .trim_end_matches(')')
        .parse()
        .unwrap();
    assert_ne!(first, second);
    // A lost node is a system fault: the gate stays latched until an operator reset.
    launch.wait_for_since(
        killed,
        "the latched inhibit",
        Duration::from_secs(10),
        |l| l.contains("latched_fault"),
    );

    // A camera killed while publishing leaves a stale publisher in shared memory; the
    // restarted camera must clean it up and take the channel again.
    let camera = launch.pid_of("camera-left");
    let killed = launch.mark();
    kill(camera, libc::SIGKILL);
    launch.wait_for_since(
        killed,
        "the camera's restart notice",
        Duration::from_secs(10),
        |l| l == "[eyegate] node camera-left died: killed by signal 9 (SIGKILL); restarting",
    );
    launch.wait_for_since(
        killed,
        "the restarted camera publishing",
        Duration::from_secs(30),
        |l| l.starts_with("[camera-left] camera left: sim backend"),
    );
    launch.signal(libc::SIGTERM);
    let status = launch.wait_exit(Duration::from_secs(20));
    assert_eq!(
        status.code(),
        Some(1),
        "a node died: the launch must not report success"
    );
    assert_nothing_left(&room);
}
