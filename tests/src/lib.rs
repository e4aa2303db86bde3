#![allow(clippy::unwrap_used, clippy::expect_used)] // Test support: a failed setup is a failed test.
//! Helpers for multi-process tests: the built binaries, unique rooms and ports, a running
//! `eyegate launch` whose output can be waited on, always with a bound.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::{self, Receiver};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

pub mod browser;
pub mod netns;

/// Runs `eyegate` with `args` to its end, with nothing on its standard input.
pub fn eyegate(args: &[&str]) -> Output {
    Command::new(bin_dir().join("eyegate"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run eyegate")
}

/// What a command printed, standard output then standard error.
pub fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// Whole graphs share the machine's two cores: one at a time keeps their timing honest.
static GRAPH: Mutex<()> = Mutex::new(());

pub fn one_graph_at_a_time() -> MutexGuard<'static, ()> {
    GRAPH.lock().unwrap_or_else(|p| p.into_inner())
}

/// The directory of the workspace's built binaries (`target/<profile>`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf();
    assert!(
        dir.join("eyegate").is_file(),
        "no eyegate in {}: build the workspace first (cargo build --release --workspace)",
        dir.display()
    );
    dir
}

pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

static SEQ: AtomicU32 = AtomicU32::new(0);

/// A room name no other test or run uses.
pub fn unique_room(test: &str) -> String {
    format!(
        "t-{test}-{}-{}",
        std::process::id(),
        SEQ.fetch_add(1, Ordering::SeqCst)
    )
}

pub fn scratch_dir(room: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("eyegate-{room}"));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The loop of `launch/sim.toml`'s cameras: a blink, a saccade and an excursion of the
/// treatment scenario.
pub const DEMO_LOOP: &str = "loop_s = 0.8, loop_start_s = [13.6, 26.6, 8.0]";

/// `launch/sim.toml` moved to its own room and port, its cameras on a short loop of steady
/// fixation (pre-rendering the demo's blink and saccade takes too long for every test), with
/// `edit` applied to the text.
pub fn sim_launch_file(room: &str, port: u16, edit: impl FnOnce(String) -> String) -> PathBuf {
    demo_launch_file(room, port, |text| {
        assert!(text.contains(DEMO_LOOP), "launch/sim.toml changed its loop");
        edit(text.replace(DEMO_LOOP, "loop_s = 0.3, loop_start_s = [13.5]"))
    })
}

/// The camera rate of graph tests whose subject is not the gate's timing: half the clinical
/// 224 fps, so that the graph, the test and the machine's other work fit two cores of a slow
/// VM (there the 224 fps graph alone needs 110–190 % of 200 % by the day, BENCHMARKS.md,
/// and the kernel's real-time throttling then stalls every node for 50 ms). The fault suite runs at 224 fps.
pub const FUNCTIONAL_FPS: u32 = 112;

/// The steps every whole treatment session (`eyegate session`) records, in order.
pub const SESSION_STEPS: [&str; 11] = [
    "open",
    "QA keys",
    "QA cameras",
    "QA eye safety",
    "QA arbiter",
    "QA calibration check",
    "QA beam interface",
    "subject calibration",
    "reference",
    "treatment",
    "close",
];

/// `text` (a launch file from [`sim_launch_file`] or its kin) with both cameras at `fps`, and
/// the watchdog and the arbiter told the frame period (their stall and gaze deadlines).
pub fn at_rate(text: String, fps: u32) -> String {
    let period_ms = 1000.0 / f64::from(fps);
    assert_eq!(
        text.matches("fps = 224,").count(),
        2,
        "launch/sim.toml changed its cameras"
    );
    assert!(
        text.contains("run = \"watchdog\"\nrestart") && text.contains("args = { auto_arm = true }"),
        "launch/sim.toml changed its watchdog or arbiter"
    );
    text.replace("fps = 224,", &format!("fps = {fps},"))
        .replace(
            "run = \"watchdog\"\n",
            &format!("run = \"watchdog\"\nargs = {{ frame_period_ms = {period_ms} }}\n"),
        )
        .replace(
            "args = { auto_arm = true }",
            &format!("args = {{ frame_period_ms = {period_ms}, auto_arm = true }}"),
        )
}

/// A test of one line of a graph's output.
pub type LineMatch<'a> = &'a dyn Fn(&str) -> bool;

/// The recorder's block of `launch/sim.toml` (its last node).
const RECORDER_BLOCK: &str = "\n[[node]]\nname = \"recorder\"";
const MONITOR_BLOCK: &str = "\n[[node]]\nname = \"monitor\"";

/// `launch/sim.toml` as the demo runs it, moved to its own room and port, without its
/// monitor and its recorder (a graph test would write tens of MB a second), with `edit` applied.
pub fn demo_launch_file(room: &str, port: u16, edit: impl FnOnce(String) -> String) -> PathBuf {
    recording_launch_file(room, port, None, edit)
}

/// Like [`demo_launch_file`], with the recorder writing into `recordings` if given.
pub fn recording_launch_file(
    room: &str,
    port: u16,
    recordings: Option<&Path>,
    edit: impl FnOnce(String) -> String,
) -> PathBuf {
    let mut text = std::fs::read_to_string(workspace().join("launch/sim.toml")).unwrap();
    // A test starts its own monitor, on its own port, where it wants one: the launch file
    // keeps it (so the room's keys include it) on a host of its own.
    let monitor = text
        .find(MONITOR_BLOCK)
        .expect("launch/sim.toml has its monitor after its recorder");
    let monitor_block = "\n[[node]]\nname = \"monitor\"\nrun = \"monitor\"\nhost = \"control\"\n";
    text.truncate(monitor);
    let at = text
        .find(RECORDER_BLOCK)
        .expect("launch/sim.toml has its recorder last");
    assert!(
        text.contains("wait_subscribers = 3"),
        "launch/sim.toml changed its cameras"
    );
    match recordings {
        Some(dir) => {
            text = text.replace(
                "dir = \"recordings\"",
                &format!("dir = \"{}\"", dir.display()),
            )
        }
        None => {
            text.truncate(at);
            // Without the recorder the cameras have two frame subscribers.
            text = text.replace("wait_subscribers = 3", "wait_subscribers = 2");
        }
    }
    text.push_str(monitor_block);
    let path = scratch_dir(room).join("sim.toml");
    std::fs::write(&path, edit(moved(&text, room, port))).unwrap();
    path
}

/// A launch file of `launch/` moved to `room` and the router's `port`, its calibration and
/// plan named by absolute paths (the moved file lives in a scratch folder).
pub fn moved(text: &str, room: &str, port: u16) -> String {
    text.replace("room = \"room1\"", &format!("room = \"{room}\""))
        .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{port}"))
        .replace(
            "calibration = \"rig/",
            &format!("calibration = \"{}/launch/rig/", workspace().display()),
        )
        .replace(
            "plan = \"plans/",
            &format!("plan = \"{}/launch/plans/", workspace().display()),
        )
}

/// The lines of a child's output stream, as they come, on a channel.
pub fn lines_of(stream: impl std::io::Read + Send + 'static) -> Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// A running `eyegate launch`, its output lines (stdout and stderr) on a channel.
pub struct Launch {
    pub child: Child,
    lines: Receiver<String>,
    pub seen: Vec<String>,
}

impl Launch {
    pub fn start(launch_file: &Path, extra: &[&str]) -> Launch {
        Launch::start_with_env(launch_file, extra, &[])
    }

    /// [`Launch::start`] with variables in the launcher's (and so its nodes') environment.
    pub fn start_with_env(launch_file: &Path, extra: &[&str], env: &[(&str, &Path)]) -> Launch {
        let mut command = Command::new(bin_dir().join("eyegate"));
        command
            .arg("launch")
            .arg(launch_file)
            .args(extra)
            .envs(env.iter().map(|(k, v)| (*k, v.as_os_str())));
        Launch::spawn(command)
    }

    /// `eyegate launch FILE --host HOST` as that host: inside network namespace `netns`,
    /// with shared memory of its own (a tmpfs on /dev/shm and /tmp/iceoryx2, seen only
    /// there), as on a machine of its own.
    pub fn start_host(netns: &str, launch_file: &Path, host: &str, extra: &[&str]) -> Launch {
        Launch::start_host_with_env(netns, launch_file, host, extra, &[])
    }

    /// [`Launch::start_host`] with `env` set for the host's every process.
    pub fn start_host_with_env(
        netns: &str,
        launch_file: &Path,
        host: &str,
        extra: &[&str],
        env: &[(&str, &str)],
    ) -> Launch {
        let mut command = Command::new("ip");
        command.envs(env.iter().copied());
        command.args(["netns", "exec", netns, "sh", "-c"]);
        // `ip netns exec` gives the command a mount namespace of its own: these mounts stay
        // inside it. `exec` keeps the launcher the process the test signals.
        command.arg(
            "mount -t tmpfs eyegate-shm /dev/shm && mkdir -p /tmp/iceoryx2 && \
             mount -t tmpfs eyegate-iox /tmp/iceoryx2 && exec \"$0\" \"$@\"",
        );
        command
            .arg(bin_dir().join("eyegate"))
            .arg("launch")
            .arg(launch_file)
            .args(["--host", host])
            .args(extra);
        Launch::spawn(command)
    }

    /// Any eyegate command (or a launcher), its output lines collected as a graph's are.
    pub fn spawn(mut command: Command) -> Launch {
        use std::os::unix::process::CommandExt;
        command
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // A test killed before its drop (a timeout, a ^C) takes its graph with it: a
        // real-time graph left running would starve every test after it.
        // SAFETY: prctl is async-signal-safe and touches only the child.
        unsafe {
            command.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) == 0 {
                    Ok(())
                } else {
                    Err(std::io::Error::last_os_error())
                }
            });
        }
        let mut child = command.spawn().expect("start eyegate");
        let (tx, rx) = mpsc::channel();
        for stream in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let tx = tx.clone();
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream);
                let mut buffer = Vec::new();
                loop {
                    buffer.clear();
                    match reader.read_until(b'\n', &mut buffer) {
                        Ok(0) | Err(_) => break,
                        Ok(_) => {
                            let line = String::from_utf8_lossy(&buffer).trim_end().to_owned();
                            if tx.send(line).is_err() {
                                break;
                            }
                        }
                    }
                }
            });
        }
        Launch {
            child,
            lines: rx,
            seen: Vec::new(),
        }
    }

    /// Moves every line read so far into `seen` without waiting.
    pub fn drain(&mut self) {
        while let Ok(line) = self.lines.try_recv() {
            self.seen.push(line);
        }
    }

    /// A mark in the output: [`Launch::wait_for_since`] also looks at the lines read after it.
    pub fn mark(&self) -> usize {
        self.seen.len()
    }

    /// Like [`Launch::wait_for`], but a line read since `mark` (while waiting for something
    /// else) counts too: lines of different nodes arrive in no fixed order.
    pub fn wait_for_since(
        &mut self,
        mark: usize,
        what: &str,
        timeout: Duration,
        matches: impl Fn(&str) -> bool,
    ) -> (String, Instant) {
        if let Some(line) = self.seen[mark.min(self.seen.len())..]
            .iter()
            .find(|l| matches(l))
        {
            return (line.clone(), Instant::now());
        }
        self.wait_for(what, timeout, matches)
    }

    /// The last `n` lines read, for a failure's message.
    pub fn last_lines(&self, n: usize) -> String {
        self.seen[self.seen.len().saturating_sub(n)..].join("\n")
    }

    /// Waits (bounded) for a line matching `matches`; returns it and when it was read.
    pub fn wait_for(
        &mut self,
        what: &str,
        timeout: Duration,
        matches: impl Fn(&str) -> bool,
    ) -> (String, Instant) {
        self.try_wait_for(timeout, matches).unwrap_or_else(|| {
            panic!(
                "no {what} within {timeout:?}; output so far:\n{}",
                self.seen.join("\n")
            )
        })
    }

    /// [`Launch::wait_for`] that returns `None` at the deadline, for a test that shows the
    /// other hosts' output before failing.
    pub fn try_wait_for(
        &mut self,
        timeout: Duration,
        matches: impl Fn(&str) -> bool,
    ) -> Option<(String, Instant)> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = self.lines.recv_timeout(left).ok()?;
            let hit = matches(&line);
            self.seen.push(line.clone());
            if hit {
                return Some((line, Instant::now()));
            }
        }
    }

    /// The pid of a node, from the launcher's "started <node> (pid N)" line.
    pub fn pid_of(&mut self, node: &str) -> u32 {
        let needle = format!("[eyegate] started {node} (pid ");
        let in_seen = self
            .seen
            .iter()
            .rev()
            .find(|l| l.starts_with(&needle))
            .cloned();
        let line = match in_seen {
            Some(line) => line,
            None => {
                self.wait_for(&format!("start of {node}"), Duration::from_secs(20), |l| {
                    l.starts_with(&needle)
                })
                .0
            }
        };
        line[needle.len()..]
            .trim_end_matches(')')
            .parse()
            .expect("pid")
    }

    /// Lets the graph run for `time` once both cameras stream (the rig pre-renders its loop
    /// first, for seconds on a loaded machine), then stops it with SIGTERM and returns the
    /// launcher's exit status.
    pub fn stream_for(&mut self, time: Duration) -> ExitStatus {
        self.stream_until(None, time)
    }

    /// Like [`Launch::stream_for`], but the time starts once a line matching `first` (what it
    /// waits for, and the line) has come, within a minute of both cameras streaming: a busy
    /// machine takes longer to get there, never less far.
    pub fn stream_until(
        &mut self,
        first: Option<(&str, LineMatch<'_>)>,
        time: Duration,
    ) -> ExitStatus {
        // From the launch's first line: a camera may have started before this call.
        let mark = 0;
        for side in ["left", "right"] {
            // "camera left: sim backend, 1280x1024 Mono8 at 224 fps on ..."
            let streaming = format!("camera {side}: sim backend, ");
            self.wait_for_since(
                mark,
                &format!("camera {side} streaming"),
                Duration::from_secs(180),
                |l| l.contains(&streaming),
            );
        }
        if let Some((what, matches)) = first {
            self.wait_for_since(mark, what, Duration::from_secs(60), matches);
        }
        let end = Instant::now() + time;
        while Instant::now() < end {
            self.drain();
            std::thread::sleep(Duration::from_millis(50));
        }
        self.signal(libc::SIGTERM);
        self.wait_exit(Duration::from_secs(30))
    }

    pub fn signal(&self, signal: libc::c_int) {
        // SAFETY: plain syscall on our child.
        unsafe { libc::kill(self.child.id() as libc::pid_t, signal) };
    }

    /// Waits (bounded) for the launcher to exit, collecting the rest of its output.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            while let Ok(line) = self.lines.try_recv() {
                self.seen.push(line);
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                // Drain what the reader threads still hold.
                while let Ok(line) = self.lines.recv_timeout(Duration::from_millis(200)) {
                    self.seen.push(line);
                }
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "eyegate did not exit within {timeout:?}:\n{}",
                self.seen.join("\n")
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Launch {
    /// A test that failed still stops its graph the launcher's way (SIGTERM: nodes stopped,
    /// shared memory removed), so its leftovers do not burden the tests after it; SIGKILL
    /// only if that takes too long.
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            kill(self.child.id(), libc::SIGTERM);
            let deadline = Instant::now() + Duration::from_secs(15);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

pub fn kill(pid: u32, signal: libc::c_int) {
    // SAFETY: plain syscall.
    unsafe { libc::kill(pid as libc::pid_t, signal) };
}

/// Files of a room's shared memory still present.
pub fn shared_memory_of(room: &str) -> Vec<String> {
    let prefix = format!("eg_{room}_");
    let mut found = Vec::new();
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/nodes",
        "/tmp/iceoryx2/services",
    ] {
        if let Ok(entries) = std::fs::read_dir(dir) {
            for entry in entries.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                if name.starts_with(&prefix) {
                    found.push(format!("{dir}/{name}"));
                }
            }
        }
    }
    found
}

/// Processes whose command line mentions the room (nodes get `--room <room>`).
pub fn processes_of(room: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return pids;
    };
    for entry in entries.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) {
            let words: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
            if words
                .windows(2)
                .any(|w| w[0] == b"--room" && w[1] == room.as_bytes())
            {
                pids.push(pid);
            }
        }
    }
    pids
}

/// After a launch has stopped: no node of the room runs and none of its shared memory is left.
pub fn assert_nothing_left(room: &str) {
    let processes = processes_of(room);
    assert!(processes.is_empty(), "nodes left running: {processes:?}");
    let files = shared_memory_of(room);
    assert!(files.is_empty(), "shared memory left: {files:?}");
}

/// `127.0.0.<n>` as an address of `lo`, added if missing (as root, or with sudo without a
/// password): aravis' fake GigE Vision cameras answer on an interface's address, one each
/// (two on one address clash on the control port). Loopback only.
pub fn loopback_address(n: u8) -> String {
    let address = format!("127.0.0.{n}");
    let shown = Command::new("ip")
        .args(["-4", "-o", "addr", "show", "dev", "lo"])
        .output()
        .expect("ip (iproute2)");
    if String::from_utf8_lossy(&shown.stdout).contains(&format!("inet {address}/")) {
        return address;
    }
    let add = ["addr", "add", &format!("{address}/32"), "dev", "lo"];
    let root = Command::new("ip").args(add).status();
    let added = root.is_ok_and(|s| s.success())
        || Command::new("sudo")
            .arg("-n")
            .arg("ip")
            .args(add)
            .status()
            .is_ok_and(|s| s.success());
    assert!(
        added,
        "cannot add {address} to lo: the fake GigE Vision cameras need it (run as root, or \
         give sudo without a password)"
    );
    address
}

/// A fake GigE Vision camera in a process of its own (killed when dropped), found by aravis'
/// discovery before this returns.
pub struct FakeGv {
    pub child: std::process::Child,
    pub serial: String,
    pub address: String,
}

impl FakeGv {
    /// aravis' own fake camera (`arv-fake-gv-camera-0.8`, package aravis-tools): its ramp
    /// pattern, `lost_per_thousand` stream packets dropped.
    pub fn aravis(address: &str, serial: &str, lost_per_thousand: u32) -> FakeGv {
        let child = Command::new("arv-fake-gv-camera-0.8")
            .args(["-i", address, "-s", serial, "-r"])
            .arg(lost_per_thousand.to_string())
            .stdout(Stdio::null())
            .spawn()
            .expect("arv-fake-gv-camera-0.8 (Debian package aravis-tools)");
        FakeGv::found(child, address, serial)
    }

    /// The synthetic rig's camera through `fake-gv-camera`.
    pub fn rig(address: &str, serial: &str, camera: &str, fps: f64) -> FakeGv {
        let child = Command::new(bin_dir().join("fake-gv-camera"))
            .args(["--camera", camera, "--address", address, "--serial", serial])
            .arg("--fps")
            .arg(fps.to_string())
            .stdout(Stdio::null())
            .spawn()
            .expect("fake-gv-camera");
        FakeGv::found(child, address, serial)
    }

    fn found(mut child: std::process::Child, address: &str, serial: &str) -> FakeGv {
        let deadline = Instant::now() + Duration::from_secs(20);
        while genicam::find(serial).is_err() {
            if let Ok(Some(status)) = child.try_wait() {
                panic!("the fake camera {serial} on {address} exited: {status}");
            }
            assert!(
                Instant::now() < deadline,
                "the fake camera {serial} on {address} is not discoverable after 20 s"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        FakeGv {
            child,
            serial: serial.to_owned(),
            address: address.to_owned(),
        }
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for FakeGv {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Who a test's session joins a launched router as: the routers admit only the launch
/// file's users, each with its rights (cli/src/access.rs).
#[derive(Clone, Copy, Debug)]
pub enum BusUser<'a> {
    /// The launcher's user: reads everything of its host.
    Launcher,
    /// The player's, where the file sets `playback = true`: puts every recorded key.
    Player,
    /// An operator's console: puts commands, reads events.
    Operator(&'a str),
    /// A node of the file, as itself.
    Node(&'a str),
    /// Another host's processes (every host's share it: the certificate tells hosts apart).
    Host,
}

/// A room's keys directory as `eyegate keys generate` and `generate_keys` make it.
pub struct RoomKeys(pub PathBuf);

impl RoomKeys {
    pub fn trust(&self) -> messages::Trust {
        messages::Trust::load(&self.0.join("trust.toml")).unwrap()
    }

    /// A signer with a node's key of the room (as if it were that node: for tests that
    /// speak for a node, e.g. a replay of a recorded ENABLE needs no key at all).
    pub fn node(&self, name: &str) -> messages::Signer {
        let secret = messages::SecretKey::load(&self.0.join(format!("nodes/{name}.key"))).unwrap();
        messages::Signer::new_run(name, self.trust().room().clone(), &secret).unwrap()
    }

    pub fn operator(&self, name: &str) -> messages::Signer {
        let secret =
            messages::SecretKey::load(&self.0.join(format!("operators/{name}.key"))).unwrap();
        messages::Signer::new_run(name, self.trust().room().clone(), &secret).unwrap()
    }

    /// The user and password a session gives a launched router as `user` (derived from
    /// the user's key as cli/src/access.rs does).
    pub fn credentials(&self, user: BusUser) -> transport::Credentials {
        let room = self.trust().room().as_str().to_owned();
        let key = |file: &str| messages::SecretKey::load(&self.0.join(file)).unwrap();
        let (name, password) = match user {
            BusUser::Launcher => (
                "eyegate".to_owned(),
                key("nodes/eyegate.key").bus_password(&room),
            ),
            BusUser::Player => (
                "player".to_owned(),
                key("nodes/eyegate.key").bus_password(&format!("{room}/player")),
            ),
            BusUser::Operator(name) => (
                format!("operator.{name}"),
                key(&format!("operators/{name}.key")).bus_password(&room),
            ),
            BusUser::Host => (
                "host".to_owned(),
                key("nodes/eyegate.key").bus_password(&format!("{room}/host")),
            ),
            BusUser::Node(name) => (
                name.to_owned(),
                key(&format!("nodes/{name}.key")).bus_password(&room),
            ),
        };
        transport::Credentials {
            user: name,
            password,
        }
    }

    /// The arguments a node is given by the launcher for its identity.
    pub fn node_args(&self, name: &str) -> Vec<String> {
        vec![
            "--key".into(),
            self.0
                .join(format!("nodes/{name}.key"))
                .display()
                .to_string(),
            "--trust".into(),
            self.0.join("trust.toml").display().to_string(),
        ]
    }
}

/// A client of a room's router as `user`, signing as `signer` (an operator's console,
/// usually) and verifying against the room's trust file.
pub fn room_bus(
    room: &str,
    port: u16,
    keys: &RoomKeys,
    signer: Option<messages::Signer>,
    user: BusUser,
) -> transport::Bus {
    transport::Bus::open(
        &transport::BusConfig {
            mode: transport::ZenohMode::Client,
            listen: Vec::new(),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            low_latency: true,
            tls: None,
            remote_links: false,
            credentials: Some(keys.credentials(user)),
            policy: None,
            receive_buffer: None,
        },
        messages::Names::new(messages::Room::new(room).unwrap()),
        transport::Identity::new(signer, Some(keys.trust())),
    )
    .unwrap()
}

/// Keys for a room of single nodes started by hand (no launcher): `eyegate keys generate`
/// on a launch file naming `nodes` as (name, binary, camera).
pub fn room_keys(room: &str, nodes: &[(&str, &str, Option<&str>)]) -> RoomKeys {
    let dir = scratch_dir(room);
    let mut text = format!("room = \"{room}\"\n");
    for (name, run, camera) in nodes {
        text.push_str(&format!("\n[[node]]\nname = \"{name}\"\nrun = \"{run}\"\n"));
        if let Some(camera) = camera {
            text.push_str(&format!("args = {{ camera = \"{camera}\" }}\n"));
        }
    }
    let launch = dir.join("keys-launch.toml");
    std::fs::write(&launch, text).unwrap();
    let keys = dir.join("keys");
    let _ = std::fs::remove_dir_all(&keys);
    let made = Command::new(bin_dir().join("eyegate"))
        .args(["keys", "generate"])
        .arg(&keys)
        .arg("--launch")
        .arg(&launch)
        .output()
        .unwrap();
    assert!(made.status.success(), "{made:?}");
    RoomKeys(keys)
}
