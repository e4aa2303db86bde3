//! A bad launch file is refused in one line naming the file, the line and the key, and
//! nothing is started.

use std::process::Command;

use tests::*;

fn refuse(edit: impl FnOnce(String) -> String) -> String {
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
    stderr
}

#[test]
fn an_unknown_key_is_named_with_its_line() {
    let e = refuse(|t| t.replace("restart = \"on-failure\"\nrealtime = 50", "restart = \"on-failure\"\nrealtme = 50"));
    assert!(e.contains(":13: key `realtme`: unknown field"), "{e}");
}

#[test]
fn a_bad_node_argument_is_named_with_its_line() {
    let e = refuse(|t| t.replacen("fps = 224", "fps = 5000", 1));
    assert!(e.contains(":11: key `args.fps`:"), "{e}");
    assert!(e.contains("outside 1..=1000"), "{e}");
}

#[test]
fn an_unknown_node_argument_is_refused() {
    let e = refuse(|t| t.replacen("args = { camera = \"left\" }", "args = { camera = \"left\", colour = \"red\" }", 1));
    assert!(e.contains("key `args`") || e.contains("key `args.colour`"), "{e}");
    assert!(e.contains("--colour"), "{e}");
}

#[test]
fn a_bad_restart_policy_is_refused() {
    let e = refuse(|t| t.replacen("restart = \"on-failure\"", "restart = \"sometimes\"", 1));
    assert!(e.contains(":12: key `restart`: unknown variant `sometimes`"), "{e}");
}

#[test]
fn a_missing_binary_is_refused() {
    let e = refuse(|t| t.replacen("run = \"solver\"", "run = \"solvr\"", 1));
    assert!(e.contains("key `run`") && e.contains("no binary"), "{e}");
}
