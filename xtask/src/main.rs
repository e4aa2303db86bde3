//! `cargo xtask <command>`: everything longer than one cargo command, the same here and in CI.

mod camera_bench;
mod packages;
mod soak;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

const USAGE: &str = "\
usage: cargo xtask <command>

commands:
  demo    install what the build needs, build, and run launch/sim.toml (the whole graph on the
          synthetic rig, its recorder and its monitor: the page's address is printed) with a
          live status line until Ctrl-C; prints the run's summary
  test    install what the build needs (and Chromium, playwright-core and aravis-tools for the
          monitor's browser tests and the camera tests), build, and run the whole suite
  build   install what the build and the tests need, and build everything (the demo, the
          tests and the benches share this one build)
  bench   run the benchmarks and print their figures (see BENCHMARKS.md)
  soak    run the demo's launch file (recorder on, the monitor's page open in headless
          Chromium) and report, after --settle seconds (default 60), the gating path's
          latency by stage against its budget (frame -> gate p99 <= 2, p99.9 <= 4,
          max <= 8 ms), frames dropped by any node, results lost, every node's CPU and
          memory, and MB/s recorded; exit 1 if a bound is not met (a benchmark, not a test):
          cargo xtask soak [--for SECONDS] [--settle SECONDS] [--full-hz HZ,...]
            [--recorder 'KEY = VALUE, ...']... [--bin DIR|release]...
          (--recorder: a run with these recorder arguments over the demo's; --bin: a run
          of the build whose binaries are in DIR, `release` this tree's; runs in the
          order given, every build with every recorder)
  camera-bench
          the camera node's aravis backend streaming from aravis' fake GigE Vision camera on
          loopback: frame rate achieved and CPU per frame (cargo xtask camera-bench [--for S])
  lint    the dependency check (no zenoh or iceoryx2 under the algorithm, file and gate
          crates, by cargo tree), cargo fmt --check and clippy with -D warnings
";

/// The checkout `cargo xtask` was run in. `cargo run` sets CARGO_MANIFEST_DIR for the run;
/// the directory baked in at build time can be another clone's when clones share a target
/// dir (cargo then runs the binary the other clone built last).
pub fn workspace() -> PathBuf {
    let here = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    here.parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

pub fn target_dir() -> PathBuf {
    match std::env::var_os("CARGO_TARGET_DIR") {
        Some(dir) => workspace().join(dir),
        None => workspace().join("target"),
    }
}

fn cargo(args: &[&str]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    eprintln!("xtask: cargo {}", args.join(" "));
    let status = Command::new(&cargo)
        .args(args)
        .current_dir(workspace())
        .status()
        .map_err(|e| format!("cannot run {cargo}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("cargo {} failed ({status})", args.join(" ")))
    }
}

/// One build for the demo, the tests and the benches: with every target, so the dependencies
/// are compiled once with the features the tests unify (a `--bins` build would compile zenoh
/// and the rest a second time with another feature set).
pub fn build() -> Result<(), String> {
    packages::ensure()?;
    cargo(&["build", "--release", "--workspace", "--all-targets"])
}

fn demo() -> Result<(), String> {
    build()?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let summary = workspace().join(format!("recordings/demo-{stamp}.summary.json"));
    let eyegate = target_dir().join("release/eyegate");
    eprintln!("xtask: running launch/sim.toml; Ctrl-C stops it");
    if let Some(address) = monitor_address(&workspace().join("launch/sim.toml")) {
        eprintln!(
            "xtask: the control-room monitor: http://{address}/ (open it in a browser; the \
             first ~30 s the cameras pre-render their loop and the page shows NO DATA)"
        );
    }
    let mut command = Command::new(&eyegate);
    command
        .args(["launch", "launch/sim.toml", "--status", "--summary"])
        .arg(&summary)
        .current_dir(workspace());
    // Become eyegate, so Ctrl-C reaches it alone and it stops the graph in order.
    use std::os::unix::process::CommandExt;
    let error = command.exec();
    Err(format!("cannot run {}: {error}", eyegate.display()))
}

/// The monitor's `http` address in a launch file (a line `args = { http = "..." ... }` of
/// its node), to print before the graph starts.
fn monitor_address(launch_file: &Path) -> Option<String> {
    let text = std::fs::read_to_string(launch_file).ok()?;
    let block = &text[text.find("run = \"monitor\"")?..];
    let start = block.find("http = \"")? + "http = \"".len();
    let end = block[start..].find('"')?;
    Some(block[start..start + end].to_owned())
}

/// The standard `mcap` reader from PyPI (and its protobuf decoder), for the recording
/// tests to read files as any other tool would; installed beside the build, not on the host.
fn python_tools() -> Result<PathBuf, String> {
    let dir = target_dir().join("python-site");
    if dir.join("mcap_protobuf").is_dir() && dir.join("mcap").is_dir() {
        return Ok(dir);
    }
    eprintln!(
        "xtask: installing the mcap Python package into {}",
        dir.display()
    );
    let status = Command::new("python3")
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--target",
        ])
        .arg(&dir)
        .args(["mcap==1.6.0", "mcap-protobuf-support==0.6.0"])
        .status()
        .map_err(|e| format!("cannot run python3 -m pip: {e}"))?;
    if status.success() {
        Ok(dir)
    } else {
        Err(format!(
            "pip install of mcap into {} failed ({status})",
            dir.display()
        ))
    }
}

/// playwright-core from npm, beside the build (never on the host), for the monitor's browser
/// tests; it drives Debian's Chromium.
fn node_tools() -> Result<PathBuf, String> {
    let dir = target_dir().join("node-tools");
    let modules = dir.join("node_modules");
    if modules.join("playwright-core/package.json").is_file() {
        return Ok(modules);
    }
    eprintln!("xtask: installing playwright-core into {}", dir.display());
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let status = Command::new("npm")
        .args([
            "install",
            "--no-audit",
            "--no-fund",
            "--no-save",
            "--prefix",
        ])
        .arg(&dir)
        .arg("playwright-core@1.64.1")
        .status()
        .map_err(|e| format!("cannot run npm: {e}"))?;
    if status.success() {
        Ok(modules)
    } else {
        Err(format!(
            "npm install of playwright-core into {} failed ({status})",
            dir.display()
        ))
    }
}

fn test() -> Result<(), String> {
    packages::ensure_for_tests()?;
    build()?;
    let python = python_tools()?;
    let node = node_tools()?;
    // SAFETY: xtask is single-threaded here; the variables are read by the test processes.
    unsafe {
        std::env::set_var("EYEGATE_PYTHONPATH", &python);
        std::env::set_var("EYEGATE_NODE_MODULES", &node);
        // A failed test's message is the last it prints, not a backtrace after it: a log
        // shown by its head and tail (CI's) then still says what failed. The message names
        // the line.
        std::env::set_var("RUST_BACKTRACE", "0");
    }
    // The multi-process tests run the release binaries just built. The fault-injection
    // suite runs last with its report shown: every fault, the worst time to beam off and
    // the unsafe enables. Every test runs whatever failed before it, so that one run shows
    // every failure.
    let suite = cargo(&[
        "test",
        "--release",
        "--workspace",
        "--no-fail-fast",
        "--",
        "--skip",
        "injected_faults_",
        "--skip",
        "the_treatment_scenarios_",
    ]);
    // `--workspace`, as above: `-p tests` alone would unify features differently and
    // build the stack a second time. The injected faults last, so that a log cut to its end
    // still shows their report and what failed.
    let fault_test = |name: &str| {
        cargo(&[
            "test",
            "--release",
            "--workspace",
            "--test",
            "faults",
            "--no-fail-fast",
            "--",
            name,
            "--nocapture",
            "--test-threads",
            "1",
        ])
    };
    let results = [
        suite,
        fault_test("the_treatment_scenarios_"),
        fault_test("injected_faults_"),
    ];
    let failed: Vec<String> = results.into_iter().filter_map(Result::err).collect();
    if failed.is_empty() {
        Ok(())
    } else {
        Err(failed.join("; "))
    }
}

fn bench() -> Result<(), String> {
    packages::ensure()?;
    cargo(&["bench", "--workspace"])
}

/// Crates that must stay free of transport: the algorithms, the files they read, and the
/// gate's decisions, so each runs in a test, a tool or a re-processing without a bus.
const TRANSPORT_FREE: &[&str] = &[
    "messages",
    "imaging",
    "calibration",
    "rig",
    "pupil",
    "gaze",
    "eyewatch",
    "gate",
    "calibrator",
    "recording",
    "pipeline",
    "accounts",
];
const TRANSPORT: &[&str] = &["zenoh", "iceoryx2"];
/// The process on the gating path that every message passes through links only transport.
const ROUTER_FREE_OF: &[&str] = &["opencv", "aravis", "calibrator", "pupil", "gaze", "rig"];

/// The packages in `package`'s normal dependency tree.
fn dependencies(package: &str) -> Result<Vec<String>, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let output = Command::new(&cargo)
        .args(["tree", "-p", package, "-e", "normal", "--prefix", "none"])
        .args(["--format", "{p}"])
        .current_dir(workspace())
        .output()
        .map_err(|e| format!("cannot run {cargo} tree: {e}"))?;
    if !output.status.success() {
        return Err(format!(
            "cargo tree -p {package} failed: {}",
            String::from_utf8_lossy(&output.stderr)
        ));
    }
    Ok(String::from_utf8_lossy(&output.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect())
}

/// `cargo tree` of each transport-free crate holds no transport, and the router's holds no
/// OpenCV, aravis or algorithm.
fn dependency_check() -> Result<(), String> {
    let mut broken = Vec::new();
    let mut check = |package: &str, forbidden: &[&str]| -> Result<(), String> {
        let tree = dependencies(package)?;
        let found: Vec<&str> = forbidden
            .iter()
            .copied()
            .filter(|f| tree.iter().any(|d| d == f))
            .collect();
        if !found.is_empty() {
            broken.push(format!("{package} depends on {}", found.join(" and ")));
        }
        Ok(())
    };
    for package in TRANSPORT_FREE {
        check(package, TRANSPORT)?;
    }
    check("router", ROUTER_FREE_OF)?;
    if broken.is_empty() {
        eprintln!(
            "xtask: no {} under {}; no {} under router",
            TRANSPORT.join(" or "),
            TRANSPORT_FREE.join(", "),
            ROUTER_FREE_OF.join(", ")
        );
        Ok(())
    } else {
        Err(format!("dependency check: {}", broken.join("; ")))
    }
}

fn lint() -> Result<(), String> {
    packages::ensure()?;
    dependency_check()?;
    cargo(&["fmt", "--all", "--check"])?;
    cargo(&[
        "clippy",
        "--release",
        "--workspace",
        "--all-targets",
        "--",
        "-D",
        "warnings",
    ])
}

fn main() -> ExitCode {
    let command = std::env::args().nth(1);
    let result = match command.as_deref() {
        Some("demo") => demo(),
        Some("test") => test(),
        Some("build") => packages::ensure_for_tests().and_then(|()| build()),
        Some("bench") => bench(),
        Some("lint") => lint(),
        Some("soak") => soak::run(&std::env::args().skip(2).collect::<Vec<_>>()),
        Some("camera-bench") => camera_bench::run(&std::env::args().skip(2).collect::<Vec<_>>()),
        Some("-h" | "--help" | "help") => {
            print!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        other => {
            eprint!(
                "{}{USAGE}",
                other
                    .map(|c| format!("xtask: unknown command {c:?}\n"))
                    .unwrap_or_default()
            );
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("xtask: {error}");
            ExitCode::FAILURE
        }
    }
}
