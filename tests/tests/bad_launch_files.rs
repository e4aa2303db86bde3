#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! A bad launch file is refused in one line naming the file, the line and the key, and
//! nothing is started.

use std::process::Command;

use tests::*;

/// Line (1-based) of the first line containing `needle` in the launch file that was refused.
fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .expect("needle in the file")
        + 1
}

fn refuse(edit: impl FnOnce(String) -> String) -> (String, String) {
    let room = unique_room("bad");
    let file = sim_launch_file(&room, free_port(), edit);
    let output = Command::new(bin_dir().join("eyegate"))
        .arg("launch")
        .arg(&file)
        .args(["--for", "5s"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8(output.stderr).unwrap();
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.contains(file.to_str().unwrap()), "{stderr}");
    assert!(processes_of(&room).is_empty());
    (stderr, std::fs::read_to_string(&file).unwrap())
}

#[test]
fn an_unknown_key_is_named_with_its_line() {
    let (e, text) = refuse(|t| {
        t.replace(
            "restart = \"on-failure\"\nrealtime = 50",
            "restart = \"on-failure\"\nrealtme = 50",
        )
    });
    assert!(
        e.contains(&format!(
            ":{}: key `realtme`: unknown field",
            line_of(&text, "realtme")
        )),
        "{e}"
    );
}

#[test]
fn a_cpu_this_host_does_not_have_is_named_with_its_line() {
    let (e, text) = refuse(|t| {
        assert!(
            t.contains("realtime = 50\ncpus = [1]\n"),
            "launch/sim.toml moved its solver"
        );
        t.replacen(
            "realtime = 50\ncpus = [1]\n",
            "realtime = 50\ncpus = [1000]\n",
            1,
        )
    });
    assert!(
        e.contains(&format!(
            ":{}: key `cpus`: CPU 1000 is not one this launcher may run on",
            line_of(&text, "cpus = [1000]")
        )),
        "{e}"
    );
}

#[test]
fn a_bad_node_argument_is_named_with_its_line() {
    let (e, text) = refuse(|t| t.replacen("fps = 224", "fps = 5000", 1));
    assert!(
        e.contains(&format!(
            ":{}: key `args.fps`:",
            line_of(&text, "fps = 5000")
        )),
        "{e}"
    );
    assert!(e.contains("outside 1..=1000"), "{e}");
}

#[test]
fn an_unknown_node_argument_is_refused() {
    let (e, _) = refuse(|t| {
        t.replacen(
            "args = { camera = \"left\" }",
            "args = { camera = \"left\", colour = \"red\" }",
            1,
        )
    });
    assert!(
        e.contains("key `args`") || e.contains("key `args.colour`"),
        "{e}"
    );
    assert!(e.contains("--colour"), "{e}");
}

#[test]
fn a_bad_restart_policy_is_refused() {
    let (e, text) =
        refuse(|t| t.replacen("restart = \"on-failure\"", "restart = \"sometimes\"", 1));
    assert!(
        e.contains(&format!(
            ":{}: key `restart`: unknown variant `sometimes`",
            line_of(&text, "sometimes")
        )),
        "{e}"
    );
}

#[test]
fn a_missing_binary_is_refused() {
    let (e, _) = refuse(|t| t.replacen("run = \"solver\"", "run = \"solvr\"", 1));
    assert!(e.contains("key `run`") && e.contains("no binary"), "{e}");
}

#[test]
fn a_loop_past_the_end_of_its_scenario_is_refused() {
    let (e, text) = refuse(|t| t.replacen("loop_start_s = [", "loop_start_s = [59.9, ", 1));
    assert!(
        e.contains(&format!(
            ":{}: key `args.loop_start_s`:",
            line_of(&text, "59.9")
        )),
        "{e}"
    );
    assert!(e.contains("runs past the end"), "{e}");
}

#[test]
fn auto_arm_with_a_real_camera_is_refused() {
    let (e, text) = refuse(|t| {
        let camera = "args = { camera = \"left\", backend = \"sim\"";
        assert!(t.contains(camera), "the sim cameras changed");
        t.replacen(
            camera,
            "args = { camera = \"left\", backend = \"aravis\", device = \"EGT-1\"",
            1,
        )
    });
    assert!(e.contains("auto_arm is for the synthetic rig alone"), "{e}");
    assert!(e.contains("camera-left"), "{e}");
    assert!(
        e.contains(&format!(":{}:", line_of(&text, "name = \"arbiter\""))),
        "{e}"
    );
}
