//! The Debian packages the build needs, installed when missing (apt-get as root, sudo
//! otherwise), so a fresh machine needs nothing done by hand.

use std::process::{Command, Stdio};

/// Build and test dependencies: libclang for bindgen (iceoryx2, opencv), OpenCV and aravis
/// with their pkg-config files, libusb for aravis' USB3 Vision.
pub const NEEDED: &[&str] = &[
    "pkg-config",
    "clang",
    "libclang-dev",
    "libopencv-dev",
    "libaravis-dev",
    "libusb-1.0-0-dev",
];

fn installed(package: &str) -> bool {
    Command::new("dpkg-query")
        .args(["-W", "-f=${Status}", package])
        .stderr(Stdio::null())
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).contains("install ok installed"))
        .unwrap_or(false)
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

fn run(program: &str, args: &[&str]) -> Result<(), String> {
    let status = Command::new(program)
        .args(args)
        .env("DEBIAN_FRONTEND", "noninteractive")
        .status()
        .map_err(|e| format!("cannot run {program}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{program} {} failed ({status})", args.join(" ")))
    }
}

/// What the tests need besides: Debian's Chromium for the monitor's browser tests
/// (playwright-core drives it; its own browser download does not work here), aravis' fake
/// GigE Vision camera (aravis-tools), `ip` (iproute2) for the camera tests and the clinic's
/// network namespaces, libfaketime (faketime) for its host whose clock is off, curl for its
/// control room's page, iptables for its lossy link, and Node.js where the machine has none.
const FOR_TESTS: &[&str] = &[
    "chromium",
    "aravis-tools",
    "iproute2",
    "faketime",
    "curl",
    "iptables",
];
const NODE: &[&str] = &["nodejs", "npm"];

pub fn ensure() -> Result<(), String> {
    ensure_these(NEEDED)
}

pub fn ensure_for_tests() -> Result<(), String> {
    let mut wanted: Vec<&str> = NEEDED.iter().chain(FOR_TESTS).copied().collect();
    let has_node = Command::new("node")
        .arg("--version")
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !has_node {
        wanted.extend(NODE);
    }
    ensure_these(&wanted)
}

fn ensure_these(needed: &[&str]) -> Result<(), String> {
    if Command::new("dpkg-query")
        .arg("--version")
        .stdout(Stdio::null())
        .status()
        .is_err()
    {
        eprintln!(
            "xtask: not a Debian system; make sure these are installed: {}",
            needed.join(" ")
        );
        return Ok(());
    }
    let missing: Vec<&str> = needed.iter().copied().filter(|p| !installed(p)).collect();
    if missing.is_empty() {
        return Ok(());
    }
    eprintln!("xtask: installing {}", missing.join(" "));
    let mut install = vec!["install", "-y", "--no-install-recommends"];
    install.extend(&missing);
    if is_root() {
        run("apt-get", &["update", "-q"])?;
        run("apt-get", &install)
    } else if Command::new("sudo")
        .args(["-n", "true"])
        .status()
        .is_ok_and(|s| s.success())
    {
        run("sudo", &["-n", "apt-get", "update", "-q"])?;
        let mut with_sudo = vec!["-n", "apt-get"];
        with_sudo.extend(&install);
        run("sudo", &with_sudo)
    } else {
        Err(format!(
            "these Debian packages are missing and I can neither run apt-get as root nor sudo \
             without a password: {0}\n  install them with: sudo apt-get install {0}",
            missing.join(" ")
        ))
    }
}
