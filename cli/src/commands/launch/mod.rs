//! `eyegate launch`: check everything, start the nodes, supervise, stop, report.

use std::path::{Path, PathBuf};
use std::process::{Command as Process, ExitCode};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;

use messages::{Event, EventKind, Names};
use nodekit::{Shutdown, realtime_ns};
use toml::Spanned;
use transport::{Bus, BusConfig, TlsFiles};

mod awake;
mod clock;
mod shm;
mod status;
mod summary;
mod supervise;

use clap::Args;

use crate::launchfile::{self, Checked, LaunchError, NodeSpec, ZenohSection};
use status::Terminal;
use summary::{Collector, NodeExit};
use supervise::{Happening, LogLine, Plan, Supervised};

#[derive(Args, Debug)]
pub struct LaunchArgs {
    /// The launch file, e.g. launch/sim.toml.
    pub file: PathBuf,
    /// Stop the graph after this long (e.g. 10s, 500ms, 2m).
    #[arg(long = "for", value_name = "DURATION", value_parser = super::parse_duration)]
    pub run_for: Option<Duration>,
    /// Write a JSON summary of the run here when it stops.
    #[arg(long, value_name = "FILE")]
    pub summary: Option<PathBuf>,
    /// Show a live one-line status (gate, frame rates, latency) and the summary at the end.
    #[arg(long)]
    pub status: bool,
    /// The summary's latency figures leave out the first DURATION after the first frame
    /// reached the gate (the graph's start: the reference being taken, caches warming), so
    /// that they describe the steady state.
    #[arg(long, value_name = "DURATION", value_parser = super::parse_duration)]
    pub latency_after: Option<Duration>,
    /// Run the nodes of this host (as named by `host = ...`); default: nodes without a host.
    #[arg(long)]
    pub host: Option<String>,
    /// Time between SIGTERM and SIGKILL when stopping.
    #[arg(long, value_name = "DURATION", default_value = "3s", value_parser = super::parse_duration)]
    pub grace: Duration,
}

/// The launch file, checked, with the plans of this host's nodes.
struct Prepared {
    checked: Checked,
    zenoh: ZenohSection,
    /// Where this host's nodes and the launcher connect: their router's loopback endpoints,
    /// or, on a host without a router, another host's `tls/` endpoints.
    local: Vec<String>,
    /// The host's Zenoh router, a process of its own (it carries the gating path); none on
    /// a host whose processes join another host's router.
    router: Option<Plan>,
    /// This host's certificates, when its processes join another host's router over TLS.
    remote_tls: Option<TlsFiles>,
    plans: Vec<Plan>,
}

/// The router of this host: listens where the nodes connect (loopback) and, on a host
/// others join, on its `tls/` endpoints, at the launch file's `[zenoh] realtime` priority,
/// restarted whenever it stops. It also joins the `connect` endpoints on loopback (other
/// routers of this machine).
///
/// One router carries the whole clinic: other hosts run none, their processes join this one
/// as clients over mutual TLS. Zenoh 1.10.2 loses routes between routers when a link or a
/// subscription comes and goes (docs/clinic.md), so no message crosses from one router to
/// another. Those clients offer no low-latency link, so the router queues and drops what a
/// cut link cannot take and never blocks its other deliveries on another host's socket.
fn router_plan(
    checked: &Checked,
    host: Option<&str>,
    zenoh: &ZenohSection,
    here: bool,
) -> anyhow::Result<Plan> {
    let mut args = vec!["--room".to_owned(), checked.room.to_string()];
    for endpoint in &zenoh.listen {
        args.extend(["--listen".to_owned(), endpoint.clone()]);
    }
    for endpoint in zenoh.connect.iter().filter(|e| is_local(e)) {
        args.extend(["--connect".to_owned(), endpoint.clone()]);
    }
    if zenoh.listen.iter().any(|e| !is_local(e)) {
        let files = host_tls(checked, host, zenoh)?;
        args.extend(tls_args("--tls", &files));
        args.push("--remote-links".to_owned());
    }
    router_process(checked, zenoh, here, "router", args)
}

/// `{prefix}-ca FILE {prefix}-cert FILE {prefix}-key FILE`.
fn tls_args(prefix: &str, files: &TlsFiles) -> Vec<String> {
    [
        ("ca", &files.ca),
        ("cert", &files.cert),
        ("key", &files.key),
    ]
    .into_iter()
    .flat_map(|(part, path)| [format!("{prefix}-{part}"), path.display().to_string()])
    .collect()
}

/// This host's certificates, checked: issued by the clinic's CA, valid, its key's, naming
/// every address other hosts dial it at, and issued to the host's name in the file (the
/// router knows another host's processes by their certificate's common name).
fn host_tls(
    checked: &Checked,
    host: Option<&str>,
    zenoh: &ZenohSection,
) -> anyhow::Result<TlsFiles> {
    let file = checked.source.path.as_path();
    let tls = zenoh.tls.as_ref().with_context(|| {
        format!(
            "{}: a `tls/` endpoint needs the host's `tls = {{ ca, cert, key }}`",
            file.display()
        )
    })?;
    let files = tls_files(checked, tls)?;
    let dialled: Vec<String> = zenoh
        .listen
        .iter()
        .filter_map(|e| launchfile::Endpoint::parse(e))
        .filter(|e| e.protocol == "tls" && !e.is_loopback())
        .map(|e| e.host)
        .collect();
    let facts = crate::pki::verify(&files.ca, &files.cert, &files.key, &dialled)
        .with_context(|| format!("{}: this host's TLS certificates", file.display()))?;
    if let Some(host) = host
        && facts.common_name.as_deref() != Some(host)
    {
        anyhow::bail!(
            "{}: {} is issued to {:?}, but this host is {host:?} in the file: the other hosts \
             know a host by its certificate's common name (issue one with `eyegate pki issue \
             DIR --name {host} ...`)",
            file.display(),
            files.cert.display(),
            facts.common_name.as_deref().unwrap_or("no common name")
        );
    }
    // A link closes when its certificate expires: say so while there is time to renew.
    if facts.days_left < 30 {
        eprintln!(
            "[eyegate] warning: {} (naming {}) expires in {} days: its links close then",
            files.cert.display(),
            facts.names.join(", "),
            facts.days_left
        );
    }
    Ok(files)
}

/// An endpoint on this host only: plain TCP on loopback.
fn is_local(endpoint: &str) -> bool {
    launchfile::Endpoint::parse(endpoint).is_some_and(|e| e.protocol == "tcp" && e.is_loopback())
}

fn router_process(
    checked: &Checked,
    zenoh: &ZenohSection,
    here: bool,
    name: &str,
    args: Vec<String>,
) -> anyhow::Result<Plan> {
    let binary = bin_dir()?.join("router");
    if !binary.is_file() {
        anyhow::bail!(
            "{}: no router binary {} (build the workspace first: cargo build --release)",
            checked.source.path.display(),
            binary.display()
        );
    }
    Ok(Plan {
        name: name.to_owned(),
        binary,
        args,
        restart: launchfile::Restart::Always,
        realtime: zenoh.realtime,
        cpus: cpu_list(checked, zenoh.cpus.as_ref(), here)?,
    })
}

/// The `tls` table's files, absolute (the router runs from anywhere).
fn tls_files(checked: &Checked, tls: &launchfile::TlsSection) -> anyhow::Result<TlsFiles> {
    let path = |entry: &Spanned<String>, key: &str| -> anyhow::Result<PathBuf> {
        let path = checked.relative(entry.get_ref());
        path.canonicalize().map_err(|e| {
            checked
                .source
                .error_at(
                    entry.span().start,
                    Some(key),
                    format!(
                        "{}: {e} (make a lab PKI with `eyegate pki init` and `eyegate pki \
                         issue`, docs/clinic.md)",
                        path.display()
                    ),
                )
                .into()
        })
    };
    Ok(TlsFiles {
        ca: path(&tls.ca, "ca")?,
        cert: path(&tls.cert, "cert")?,
        key: path(&tls.key, "key")?,
    })
}

/// The endpoints of this host's router its own nodes connect to: loopback only (the `tls/`
/// ones are for other hosts, and need a certificate the nodes do not hold).
fn local_endpoints(file: &Path, zenoh: &ZenohSection) -> anyhow::Result<Vec<String>> {
    let local: Vec<String> = zenoh
        .listen
        .iter()
        .filter(|e| is_local(e))
        .cloned()
        .collect();
    anyhow::ensure!(
        !local.is_empty(),
        "{}: the host's router listens on no loopback endpoint (e.g. tcp/127.0.0.1:7447) for \
         its own nodes",
        file.display()
    );
    Ok(local)
}

/// A `cpus` list, sorted; `here` (launching on this host): checked against the CPUs this
/// launcher may use, since the file may be written for a host with more.
fn cpu_list(
    checked: &Checked,
    cpus: Option<&Spanned<Vec<usize>>>,
    here: bool,
) -> Result<Option<Vec<usize>>, LaunchError> {
    let Some(cpus) = cpus else {
        return Ok(None);
    };
    let mut sorted = cpus.get_ref().clone();
    sorted.sort_unstable();
    if !here {
        return Ok(Some(sorted));
    }
    let refuse = |message: String| {
        checked
            .source
            .error_at(cpus.span().start, Some("cpus"), message)
    };
    let allowed = nodekit::sched::allowed_cpus()
        .map_err(|e| refuse(format!("cannot read the CPUs this launcher may use: {e}")))?;
    match cpus.get_ref().iter().find(|c| !allowed.contains(c)) {
        Some(cpu) => Err(refuse(format!(
            "CPU {cpu} is not one this launcher may run on ({allowed:?} here): name CPUs of \
             this host, or leave `cpus` out"
        ))),
        None => Ok(Some(sorted)),
    }
}

fn bin_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the eyegate binary")?;
    Ok(exe.parent().map(Path::to_path_buf).unwrap_or_default())
}

fn resolve_binary(checked: &Checked, node: &NodeSpec) -> Result<PathBuf, LaunchError> {
    let run = node.run.get_ref();
    let candidate = if run.contains('/') {
        checked.relative(run)
    } else {
        bin_dir()
            .map_err(|e| {
                checked
                    .source
                    .error_at(node.run.span().start, Some("run"), e.to_string())
            })?
            .join(run)
    };
    if candidate.is_file() {
        Ok(candidate)
    } else {
        Err(checked.source.error_at(
            node.run.span().start,
            Some("run"),
            format!(
                "node {:?}: no binary {} (build the workspace first: cargo build --release)",
                node.name.get_ref(),
                candidate.display()
            ),
        ))
    }
}

/// Runs `binary --check-args ...` so a bad value is refused before anything starts.
fn check_arguments(
    checked: &Checked,
    node: &NodeSpec,
    binary: &Path,
    args: &[String],
) -> Result<(), LaunchError> {
    let output = Process::new(binary)
        .args(args)
        .arg("--check-args")
        .output()
        .map_err(|e| {
            checked.source.error_at(
                node.run.span().start,
                Some("run"),
                format!("cannot run {}: {e}", binary.display()),
            )
        })?;
    if output.status.success() {
        return Ok(());
    }
    let stderr = String::from_utf8_lossy(&output.stderr);
    let message = stderr
        .lines()
        .find(|l| l.starts_with("error:") || l.starts_with("Error:"))
        .or_else(|| stderr.lines().next())
        .unwrap_or("refused its arguments")
        .trim_start_matches("error: ")
        .trim_start_matches("Error: ")
        .to_owned();
    // Point at the argument the node complained about, if it names one of ours.
    let culprit = node.args.iter().find(|(key, _)| {
        let flag = format!("--{}", key.get_ref().replace('_', "-"));
        // Whole flags only: --loop-s is a prefix of --loop-start-s.
        message.contains(&format!("'{flag}'"))
            || message.contains(&format!("'{flag} "))
            || message.contains(&format!("{flag} "))
    });
    let (offset, key) = match culprit {
        Some((key, value)) => (value.span().start, format!("args.{}", key.get_ref())),
        None => (node.name.span().start, "args".to_owned()),
    };
    Err(checked.source.error_at(
        offset,
        Some(&key),
        format!(
            "node {:?} ({}): {message}",
            node.name.get_ref(),
            node.run.get_ref()
        ),
    ))
}

/// The plans of `host`'s part of the launch file; `here`: for launching them on this machine
/// (not only checking the file).
fn prepare(file: &Path, host: Option<&str>, here: bool) -> anyhow::Result<Prepared> {
    let checked = launchfile::load(file)?;
    let mut zenoh = checked.file.zenoh.clone();
    if let Some(host) = host {
        if let Some(section) = checked.file.hosts.get(host) {
            zenoh = section.clone();
        } else if !checked
            .file
            .nodes
            .iter()
            .any(|n| n.host.as_deref() == Some(host))
        {
            anyhow::bail!(
                "{}: no node and no [hosts.{host}] for host {host:?}",
                file.display()
            );
        }
    }
    // A host that dials another host's `tls/` endpoint runs no router of its own.
    let joins_remote = zenoh.connect.iter().any(|e| !is_local(e));
    if joins_remote && !zenoh.listen.is_empty() {
        anyhow::bail!(
            "{}: host {}: a host that joins another host's router (`connect = [\"tls/...\"]`) \
             runs no router of its own: drop its `listen` ({}); its nodes join the other \
             host's router directly (docs/clinic.md)",
            file.display(),
            host.unwrap_or("(no host)"),
            zenoh.listen.join(", ")
        );
    }
    if !joins_remote && zenoh.listen.is_empty() {
        zenoh.listen.push(launchfile::DEFAULT_LISTEN.to_owned());
    }
    if zenoh.listen.iter().any(|l| l.ends_with(":0")) {
        anyhow::bail!(
            "{}: [zenoh] listen needs fixed ports: this host's nodes connect there",
            file.display()
        );
    }
    let (local, remote_tls) = if joins_remote {
        let remote: Vec<String> = zenoh
            .connect
            .iter()
            .filter(|e| !is_local(e))
            .cloned()
            .collect();
        (remote, Some(host_tls(&checked, host, &zenoh)?))
    } else {
        (local_endpoints(file, &zenoh)?, None)
    };
    let names = Names::new(checked.room.clone());
    let mut plans = Vec::new();
    for node in checked
        .file
        .nodes
        .iter()
        .filter(|n| n.host.as_deref() == host)
    {
        let binary = resolve_binary(&checked, node)?;
        let mut args = vec![
            "--name".to_owned(),
            node.name.get_ref().clone(),
            "--room".to_owned(),
            names.room().to_string(),
        ];
        for endpoint in &local {
            args.extend(["--connect".to_owned(), endpoint.clone()]);
        }
        if let Some(files) = &remote_tls {
            args.extend(tls_args("--bus-tls", files));
        }
        if let Some(calibration) = &checked.file.calibration {
            let path = checked.relative(calibration.get_ref());
            let path = path.canonicalize().map_err(|e| {
                checked.source.error_at(
                    calibration.span().start,
                    Some("calibration"),
                    format!("{}: {e}", path.display()),
                )
            })?;
            args.extend(["--calibration".to_owned(), path.display().to_string()]);
        }
        if let Some(entry) = &checked.file.plan {
            let path = checked.relative(entry.get_ref());
            let path = path.canonicalize().map_err(|e| {
                checked.source.error_at(
                    entry.span().start,
                    Some("plan"),
                    format!("{}: {e}", path.display()),
                )
            })?;
            args.extend(["--plan".to_owned(), path.display().to_string()]);
        }
        // Each node gets its own private key and the room's public trust file, nothing
        // else. Keys may be made at launch (generate_keys): absolute paths are enough.
        if let Some(keys) = key_dir(&checked)? {
            args.extend([
                "--key".to_owned(),
                keys.node(node.name.get_ref()).display().to_string(),
                "--trust".to_owned(),
                keys.trust().display().to_string(),
                // The routers admit only the file's users (crate::access).
                "--bus-auth".to_owned(),
            ]);
            // Operators sign in to the monitor with their passwords once the room has
            // accounts (`eyegate keys account`).
            if node.run.get_ref() == "monitor" && keys.accounts().is_file() {
                args.extend([
                    "--accounts".to_owned(),
                    keys.accounts().display().to_string(),
                ]);
            }
        }
        // The monitor's page runs treatment sessions (`eyegate session FILE`) with this
        // file and this very command.
        if node.run.get_ref() == "monitor"
            && let (Ok(file), Ok(eyegate)) =
                (checked.source.path.canonicalize(), std::env::current_exe())
        {
            args.extend([
                "--session-launch".to_owned(),
                file.display().to_string(),
                "--eyegate".to_owned(),
                eyegate.display().to_string(),
            ]);
        }
        for (_, words) in launchfile::node_arguments(node) {
            args.extend(words);
        }
        check_arguments(&checked, node, &binary, &args)?;
        plans.push(Plan {
            name: node.name.get_ref().clone(),
            binary,
            args,
            restart: node.restart,
            realtime: node.realtime.as_ref().map(|p| *p.get_ref()),
            cpus: cpu_list(&checked, node.cpus.as_ref(), here)?,
        });
    }
    if plans.is_empty() {
        anyhow::bail!("{}: no node to run on this host", file.display());
    }
    refuse_auto_arm_with_real_cameras(&checked)?;
    let router = if joins_remote {
        None
    } else {
        Some(router_plan(&checked, host, &zenoh, here)?)
    };
    if let (Some(keys), Some(entry)) = (key_dir(&checked)?, &checked.file.keys)
        && !checked.file.generate_keys
        && let Err(e) = crate::keys::check(&keys, &checked.file, host)
    {
        return Err(checked
            .source
            .error_at(
                entry.span().start,
                Some("keys"),
                format!(
                    "{e:#} (make keys with `eyegate keys generate {} --launch {}`)",
                    keys.0.display(),
                    checked.source.path.display()
                ),
            )
            .into());
    }
    Ok(Prepared {
        checked,
        zenoh,
        local,
        router,
        remote_tls,
        plans,
    })
}

/// The policy of this host's router (crate::access), if it runs one.
fn policies(
    checked: &Checked,
    host: Option<&str>,
    keys: &crate::keys::KeyDir,
) -> anyhow::Result<Vec<(&'static str, crate::access::RouterPolicy)>> {
    let zenoh = match host.and_then(|h| checked.file.hosts.get(h)) {
        Some(section) => section,
        None => &checked.file.zenoh,
    };
    if zenoh.connect.iter().any(|e| !is_local(e)) {
        return Ok(Vec::new());
    }
    Ok(vec![(
        "router",
        crate::access::router_policy(&checked.file, host, keys)?,
    )])
}

/// A directory only the launcher may read, removed when the launcher ends.
struct PolicyDir(PathBuf);

impl PolicyDir {
    fn create(room: &str) -> anyhow::Result<PolicyDir> {
        use std::os::unix::fs::DirBuilderExt;
        let dir = std::env::temp_dir().join(format!("eyegate-{room}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&dir)
            .with_context(|| format!("{}: the routers' policy", dir.display()))?;
        Ok(PolicyDir(dir))
    }
}

impl Drop for PolicyDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `eyegate access`: each router's policy, as the launcher would start it.
pub fn access(file: &Path, host: Option<&str>, write: Option<&Path>) -> anyhow::Result<()> {
    let checked = launchfile::load(file)?;
    let keys = key_dir(&checked)?.with_context(|| {
        format!(
            "{}: no `keys`: without the room's keys its routers admit anyone",
            file.display()
        )
    })?;
    if checked.file.generate_keys {
        crate::keys::ensure(&keys, &checked.file, &[])?;
    }
    let mut hosts: Vec<Option<String>> = match host {
        Some(host) => vec![Some(host.to_owned())],
        None => checked.file.hosts.keys().cloned().map(Some).collect(),
    };
    if host.is_none() && (hosts.is_empty() || checked.file.nodes.iter().any(|n| n.host.is_none())) {
        hosts.insert(0, None);
    }
    let room = checked.room.to_string();
    for host in &hosts {
        let label = host.as_deref().unwrap_or("(no host)");
        let made = policies(&checked, host.as_deref(), &keys).with_context(|| {
            format!(
                "{label}: the room's keys (make them with `eyegate keys generate {} --launch {}`)",
                keys.0.display(),
                file.display()
            )
        })?;
        if made.is_empty() {
            println!(
                "{label}: runs no router; its processes join another host's router, known there \
                 by {label}'s certificate (see that host's policy)"
            );
        }
        for (name, policy) in made {
            print!("{}", policy.describe(&format!("{label} {name}")));
            if let Some(dir) = write {
                let dir = match host {
                    Some(host) => dir.join(host),
                    None => dir.to_path_buf(),
                };
                std::fs::create_dir_all(&dir).with_context(|| format!("{}", dir.display()))?;
                let args = policy.write(&dir, name, &room)?;
                println!("  written: {}", args.join(" "));
            }
        }
    }
    Ok(())
}

/// The launcher's own key and the room's trust file (its summary verifies what it counts).
fn launcher_identity(
    keys: Option<&crate::keys::KeyDir>,
    room: &messages::Room,
) -> anyhow::Result<transport::Identity> {
    let Some(keys) = keys else {
        return Ok(transport::Identity::default());
    };
    let trust = keys.load_trust()?;
    let secret = messages::SecretKey::load(&keys.node(crate::keys::LAUNCHER))?;
    let signer = messages::Signer::new_run(crate::keys::LAUNCHER, room.clone(), &secret)?;
    Ok(transport::Identity::new(Some(signer), Some(trust)))
}

/// `auto_arm` is for the synthetic rig alone: a launch file that arms itself with a real
/// camera in its room is refused (the arbiter also disarms for good on such a camera).
fn refuse_auto_arm_with_real_cameras(checked: &Checked) -> anyhow::Result<()> {
    let auto_arm = checked.file.nodes.iter().find(|n| {
        n.run.get_ref() == "arbiter" && n.arg("auto_arm") == Some(&toml::Value::Boolean(true))
    });
    let Some(arbiter) = auto_arm else {
        return Ok(());
    };
    let real = checked.file.nodes.iter().find(|n| {
        n.run.get_ref() == "camera" && n.arg("backend").is_some_and(|b| b.as_str() != Some("sim"))
    });
    if let Some(camera) = real {
        return Err(checked
            .source
            .error_at(
                arbiter.name.span().start,
                Some("auto_arm"),
                format!(
                    "auto_arm is for the synthetic rig alone, and camera {} is not (backend {}): \
                     an operator arms with `eyegate command arm`",
                    camera.name.get_ref(),
                    camera
                        .arg("backend")
                        .map(|b| b.to_string())
                        .unwrap_or_default()
                ),
            )
            .into());
    }
    Ok(())
}

/// A Zenoh session as `host`'s processes join another host's router over mutual TLS, for a
/// command run on that host beside its launcher (`eyegate recording fetch`): it reads the
/// room's trust file, and signs nothing.
pub fn remote_host_bus(file: &Path, host: &str) -> anyhow::Result<(Bus, Names)> {
    let prepared = prepare(file, Some(host), false)?;
    let Some(tls) = prepared.remote_tls.clone() else {
        anyhow::bail!(
            "{}: host {host} runs the room's router and joins no other host: what its \
             recorder wrote is on this host already (the recorder's --dir)",
            file.display()
        );
    };
    let keys = key_dir(&prepared.checked)?.with_context(|| {
        format!(
            "{}: no `keys` directory: a host joins another over TLS with the room's keys",
            file.display()
        )
    })?;
    let room = prepared.checked.room.clone();
    let trust = keys.load_trust()?;
    let password = crate::access::host_password(&keys, room.as_str())?;
    let names = Names::new(room);
    let bus = Bus::open(
        &BusConfig {
            mode: transport::ZenohMode::Client,
            listen: Vec::new(),
            connect: prepared.local.clone(),
            low_latency: false,
            tls: Some(tls),
            remote_links: true,
            credentials: Some(transport::Credentials {
                user: crate::access::HOST_USER.to_owned(),
                password,
            }),
            policy: None,
            receive_buffer: None,
        },
        names.clone(),
        transport::Identity::new(None, Some(trust)),
    )
    .with_context(|| format!("{}: a Zenoh session of host {host}", file.display()))?;
    Ok((bus, names))
}

/// The launch file's keys directory, as an absolute path.
pub fn key_dir(checked: &Checked) -> anyhow::Result<Option<crate::keys::KeyDir>> {
    let Some(entry) = &checked.file.keys else {
        return Ok(None);
    };
    Ok(Some(crate::keys::KeyDir(std::path::absolute(
        checked.relative(entry.get_ref()),
    )?)))
}

/// Serves the calibration and plan files named by the launch file on their queryables.
fn serve_files(bus: &Bus, checked: &Checked) -> anyhow::Result<Vec<transport::Queryable>> {
    let mut served = Vec::new();
    let files = [
        (
            &checked.file.calibration,
            bus.names().calibration(),
            "calibration",
        ),
        (&checked.file.plan, bus.names().plan(), "plan"),
    ];
    for (entry, key, what) in files {
        let Some(path) = entry else { continue };
        let full = checked.relative(path.get_ref());
        let text = std::fs::read(&full).map_err(|e| {
            checked.source.error_at(
                path.span().start,
                Some(what),
                format!("cannot read {}: {e}", full.display()),
            )
        })?;
        served.push(bus.serve(&key, text)?);
    }
    // The recorder attaches the launch file itself to every recording.
    served.push(bus.serve(
        &bus.names().launch_file(),
        checked.source.text.clone().into_bytes(),
    )?);
    Ok(served)
}

/// One host's part, or without `--host` the whole file: every host it names (their
/// endpoints, certificates and keys) and the nodes without a host, if any. Returns the
/// parts checked.
pub fn check(file: &Path, host: Option<&str>) -> anyhow::Result<Vec<String>> {
    if let Some(host) = host {
        prepare(file, Some(host), false)?;
        return Ok(vec![host.to_owned()]);
    }
    let checked = launchfile::load(file)?;
    let mut hosts: Vec<String> = checked.file.hosts.keys().cloned().collect();
    for node in &checked.file.nodes {
        if let Some(host) = &node.host
            && !hosts.contains(host)
        {
            hosts.push(host.clone());
        }
    }
    let mut parts = Vec::new();
    if hosts.is_empty() || checked.file.nodes.iter().any(|n| n.host.is_none()) {
        prepare(file, None, false)?;
        parts.push("(no host)".to_owned());
    }
    for host in &hosts {
        prepare(file, Some(host), false).with_context(|| format!("host {host}"))?;
        parts.push(host.clone());
    }
    check_links(&checked)?;
    Ok(parts)
}

/// Every host a host dials over TLS is a host of the file listening there: a typo in an
/// address otherwise shows only as a link that never comes up.
fn check_links(checked: &Checked) -> anyhow::Result<()> {
    let listening: Vec<(String, launchfile::Endpoint)> = checked
        .file
        .hosts
        .iter()
        .flat_map(|(name, section)| {
            section
                .listen
                .iter()
                .filter_map(|e| launchfile::Endpoint::parse(e))
                .map(move |e| (name.clone(), e))
        })
        .collect();
    for (name, section) in &checked.file.hosts {
        for endpoint in &section.connect {
            let Some(dialled) = launchfile::Endpoint::parse(endpoint) else {
                continue;
            };
            if dialled.is_loopback() {
                continue;
            }
            match listening.iter().find(|(_, e)| *e == dialled) {
                Some((other, _)) if other == name => anyhow::bail!(
                    "{}: host {name} connects to its own endpoint {endpoint}",
                    checked.source.path.display()
                ),
                Some(_) => {}
                None => anyhow::bail!(
                    "{}: host {name} connects to {endpoint}, where no host of the file listens",
                    checked.source.path.display()
                ),
            }
        }
    }
    Ok(())
}

pub fn run(args: &LaunchArgs) -> anyhow::Result<ExitCode> {
    let prepared = prepare(&args.file, args.host.as_deref(), true)?;
    let keys = key_dir(&prepared.checked)?;
    if let (Some(keys), true) = (&keys, prepared.checked.file.generate_keys) {
        let made = crate::keys::ensure(keys, &prepared.checked.file, &[])?;
        if !made.is_empty() {
            eprintln!(
                "eyegate: generated {} keys and the trust file in {} (generate_keys = true: a \
                 demo's keys)",
                made.len(),
                keys.0.display()
            );
        }
    }
    let identity = launcher_identity(keys.as_ref(), &prepared.checked.room)?;
    let mut prepared = prepared;
    let room_name = prepared.checked.room.to_string();
    // The routers' users and rules, in a directory of the launcher's alone for its run.
    let _policy_dir = match &keys {
        Some(keys) => {
            let dir = PolicyDir::create(&room_name)?;
            for (name, policy) in policies(&prepared.checked, args.host.as_deref(), keys)? {
                let written = policy.write(&dir.0, name, &room_name)?;
                if let Some(router) = &mut prepared.router {
                    router.args.extend(written);
                }
            }
            Some(dir)
        }
        None => None,
    };
    let credentials = match &keys {
        // A host without a router: its processes join another host's as this host's user.
        Some(keys) if prepared.remote_tls.is_some() => {
            let password = crate::access::host_password(keys, &room_name)?;
            if let Some(dir) = &_policy_dir {
                let file = dir.0.join("host.password");
                crate::access::write_private(&file, &password)?;
                for plan in &mut prepared.plans {
                    let at = plan.args.iter().position(|a| a == "--bus-auth");
                    if let Some(at) = at {
                        plan.args.splice(
                            at..=at,
                            [
                                "--bus-user".to_owned(),
                                crate::access::HOST_USER.to_owned(),
                                "--bus-password-file".to_owned(),
                                file.display().to_string(),
                            ],
                        );
                    }
                }
            }
            Some(transport::Credentials {
                user: crate::access::HOST_USER.to_owned(),
                password,
            })
        }
        Some(keys) => Some(transport::Credentials {
            user: crate::keys::LAUNCHER.to_owned(),
            password: messages::SecretKey::load(&keys.node(crate::keys::LAUNCHER))?
                .bus_password(&room_name),
        }),
        None => None,
    };
    let shutdown = Shutdown::install();
    let (log_tx, log_rx) = mpsc::channel::<LogLine>();
    // The router first: the launcher and the nodes are its clients (they retry their
    // connection in the background until it listens).
    let mut routers: Vec<Supervised> = prepared.router.into_iter().map(Supervised::new).collect();
    let mut routers_started = Vec::new();
    for router in &mut routers {
        routers_started.push(router.start(&log_tx).with_context(|| {
            format!(
                "starting the {} ({})",
                router.plan.name,
                router.plan.binary.display()
            )
        })?);
    }
    let room = prepared.checked.room.clone();
    let names = Names::new(room.clone());
    // An observer's link: the launcher hears the whole room for its summary, and the router
    // must drop what it does not read in time rather than wait for it.
    let (low_latency, receive_buffer) = nodekit::Seat::Observer.link(prepared.remote_tls.is_some());
    let bus = Bus::open(
        &BusConfig {
            mode: transport::ZenohMode::Client,
            listen: Vec::new(),
            connect: prepared.local.clone(),
            low_latency,
            tls: prepared.remote_tls.clone(),
            remote_links: prepared.remote_tls.is_some(),
            credentials,
            policy: None,
            receive_buffer,
        },
        names.clone(),
        identity,
    )
    .with_context(|| format!("{}: the launcher's Zenoh session", args.file.display()))?;
    let collector = Arc::new(Mutex::new(Collector::new(args.latency_after)));
    // Counting every message of the room costs the router's host a delivery of each (the
    // previews' images among them): only when a summary or the status line is asked for.
    let _subscriptions = if args.summary.is_some() || args.status {
        summary::collect(&bus, &collector)?
    } else {
        Vec::new()
    };
    let events = bus.publisher(&names.events())?;
    let _served = serve_files(&bus, &prepared.checked)?;
    // On a file of several hosts: the arbiter's host serves its clock, the others measure
    // theirs against it.
    let clock_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let file_hosts = crate::access::hosts(&prepared.checked.file);
    let reference = crate::access::reference_host(&prepared.checked.file);
    let mut _clock_served = None;
    if let (Some(host), Some(reference), true) = (
        args.host.as_deref(),
        reference,
        keys.is_some() && file_hosts.len() > 1,
    ) {
        if host == reference {
            _clock_served = Some(clock::serve(&bus, host)?);
        } else {
            clock::keep_measuring(
                bus.clone(),
                host.to_owned(),
                reference,
                clock_stop.clone(),
                |line| eprintln!("{line}"),
            )?;
        }
    }
    let announce = |kind: EventKind, text: String| {
        // The log line is the record of last resort; a failed put must not stop supervision.
        let _ = events.put(&Event::new(
            crate::keys::LAUNCHER,
            realtime_ns(),
            kind,
            text,
        ));
    };

    let mut terminal = Terminal::new(args.status);
    terminal.log(&format!(
        "[eyegate] room {room}: {} nodes from {} (Zenoh on {})",
        prepared.plans.len(),
        args.file.display(),
        if prepared.remote_tls.is_some() {
            format!("joining {}", prepared.local.join(", "))
        } else {
            prepared.zenoh.listen.join(", ")
        }
    ));
    let _awake = prepared
        .checked
        .file
        .keep_cpus_awake
        .then(|| awake::Awake::start(&mut |line| terminal.log(&line)));
    let mut nodes: Vec<Supervised> = prepared.plans.into_iter().map(Supervised::new).collect();
    let started_at = Instant::now();
    let mut failures = 0usize;
    let handle = |happening: Happening, terminal: &mut Terminal, failures: &mut usize| {
        match happening {
            Happening::Started {
                node,
                pid,
                realtime_refused,
                cpus_refused,
            } => {
                terminal.log(&format!("[eyegate] started {node} (pid {pid})"));
                if realtime_refused {
                    terminal.log(&format!(
                    "[eyegate] warning: {node} runs without SCHED_FIFO (needs root or CAP_SYS_NICE); latency will suffer under load"
                ));
                }
                if let Some(running_on) = cpus_refused {
                    terminal.log(&format!(
                        "[eyegate] warning: {node} runs on CPUs {running_on:?}, not on its `cpus` (a CPU set of this host's cgroup may forbid them)"
                    ));
                }
                announce(EventKind::NodeStarted { pid }, format!("{node} started"));
            }
            Happening::Exited {
                node,
                status,
                will_restart,
            } => {
                *failures += 1;
                let then = if will_restart { "; restarting" } else { "" };
                terminal.log(&format!("[eyegate] node {node} died: {status}{then}"));
                announce(
                    EventKind::NodeExited {
                        status: status.clone(),
                    },
                    format!("{node} {status}"),
                );
                summary::lock(&collector).node_exited(NodeExit {
                    node,
                    status,
                    after_s: started_at.elapsed().as_secs_f64(),
                    restarted: will_restart,
                });
            }
        }
    };
    for started in routers_started {
        handle(started, &mut terminal, &mut failures);
    }
    for node in &mut nodes {
        let happening = node.start(&log_tx).with_context(|| {
            format!(
                "starting {} ({})",
                node.plan.name,
                node.plan.binary.display()
            )
        })?;
        handle(happening, &mut terminal, &mut failures);
    }

    let deadline = args.run_for.map(|d| started_at + d);
    let mut last_status = Instant::now();
    // Redrawn in place on a terminal; into a pipe or file, a line now and then.
    let status_every = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        Duration::from_millis(250)
    } else {
        Duration::from_secs(5)
    };
    while !shutdown.requested() && deadline.is_none_or(|d| Instant::now() < d) {
        while let Ok(LogLine { node, line }) = log_rx.try_recv() {
            terminal.log(&format!("[{node}] {line}"));
        }
        for node in routers.iter_mut().chain(&mut nodes) {
            for happening in node.poll(&log_tx, false) {
                handle(happening, &mut terminal, &mut failures);
            }
        }
        if args.status && last_status.elapsed() >= status_every {
            let status = summary::lock(&collector).status();
            terminal.status(&status);
            last_status = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(10));
    }

    terminal.finish();
    let why = if shutdown.requested() {
        "signal"
    } else {
        "--for elapsed"
    };
    clock_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    terminal.log(&format!("[eyegate] stopping ({why})"));
    let duration_s = started_at.elapsed().as_secs_f64();
    // The router last: the nodes' final messages (the cameras' states on SIGTERM) still
    // reach the launcher through it.
    let mut stopped = supervise::stop_all(&mut nodes, args.grace);
    stopped.extend(supervise::stop_all(&mut routers, args.grace));
    for (node, status) in stopped {
        terminal.log(&format!("[eyegate] {node} stopped: {status}"));
    }
    // After the stop: the cameras' final states (sent on SIGTERM) are in.
    let summary = summary::lock(&collector).summary(room.as_str(), duration_s);
    while let Ok(LogLine { node, line }) = log_rx.try_recv() {
        terminal.log(&format!("[{node}] {line}"));
    }
    let prefix = names.shm_prefix();
    match shm::clean(&prefix) {
        Ok(0) => {}
        Ok(n) => terminal.log(&format!(
            "[eyegate] removed {n} stale shared-memory files of {prefix}*"
        )),
        Err(e) => terminal.log(&format!("[eyegate] warning: shared-memory cleanup: {e:#}")),
    }
    let left = shm::leftovers(&prefix);
    if !left.is_empty() {
        terminal.log(&format!(
            "[eyegate] warning: shared memory left behind: {}",
            left.join(", ")
        ));
    }

    if let Some(path) = &args.summary {
        let json = serde_json::to_string_pretty(&summary)?;
        std::fs::write(path, json + "\n")
            .with_context(|| format!("writing the summary {}", path.display()))?;
        terminal.log(&format!("[eyegate] summary written to {}", path.display()));
    }
    if args.status {
        terminal.log(&status::report(&summary));
    }
    Ok(if failures == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
