//! Launch files (docs/design.md §9): the room, the Zenoh endpoints and the nodes of each host.
//! Unknown keys and bad values are refused with the file, the line and the key.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use messages::{NodeName, Room};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    pub room: Spanned<String>,
    /// Calibration file, relative to the launch file.
    pub calibration: Option<Spanned<String>>,
    /// Treatment plan file, relative to the launch file.
    pub plan: Option<Spanned<String>>,
    /// Directory of the authentication keys (`operator.key`, `gate.key`), relative to the
    /// launch file.
    pub keys: Option<Spanned<String>>,
    /// Create missing keys at launch (the synthetic demo; in the clinic keys are made once
    /// with `eyegate keys generate` and handed out).
    #[serde(default)]
    pub generate_keys: bool,
    /// Keep this host's CPUs from sleeping while the graph runs (a latency request of 0: where
    /// the kernel has an idle driver, idle CPUs poll): a CPU the gating path wakes is then
    /// already running.
    /// For a host that runs the gate; it costs the CPUs' idle time (and their power).
    #[serde(default)]
    pub keep_cpus_awake: bool,
    /// Admit `eyegate recording play` into the room (its user may publish every recorded
    /// key, the gate's among them): a review or demo room, never a treatment room.
    #[serde(default)]
    pub playback: bool,
    #[serde(default)]
    pub zenoh: ZenohSection,
    /// Per-host Zenoh endpoints, overriding `[zenoh]` on that host.
    #[serde(default)]
    pub hosts: BTreeMap<String, ZenohSection>,
    #[serde(rename = "node", default)]
    pub nodes: Vec<NodeSpec>,
}

#[derive(Debug, Default, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSection {
    /// Where the host's router (a process the launcher starts first) listens; this host's
    /// nodes and the launcher connect here as clients.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Other hosts' launchers or routers to join.
    #[serde(default)]
    pub connect: Vec<String>,
    /// SCHED_FIFO priority (1..=99) of the router: every message of the host
    /// passes through it, so it belongs to the gating path.
    pub realtime: Option<u8>,
    /// The CPUs the router may run on (all of the launcher's when absent).
    pub cpus: Option<Spanned<Vec<usize>>>,
    /// The certificates of this host's `tls/` links (mutual TLS; docs/clinic.md).
    pub tls: Option<TlsSection>,
}

/// PEM files, relative to the launch file: the clinic's CA (the only root trusted), this
/// host's certificate and its private key (mode 600).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsSection {
    pub ca: Spanned<String>,
    pub cert: Spanned<String>,
    pub key: Spanned<String>,
}

/// A Zenoh endpoint's parts: `tls/10.0.0.1:7448` or `tcp/[::1]:7447`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub protocol: String,
    pub host: String,
    pub port: u16,
}

impl Endpoint {
    pub fn parse(text: &str) -> Option<Endpoint> {
        // Zenoh appends metadata after '?' and configuration after '#'.
        let bare = text.split(['?', '#']).next()?;
        let (protocol, address) = bare.split_once('/')?;
        let (host, port) = address.rsplit_once(':')?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        (!protocol.is_empty() && !host.is_empty()).then_some(())?;
        Some(Endpoint {
            protocol: protocol.to_owned(),
            host: host.to_owned(),
            port: port.parse().ok()?,
        })
    }

    pub fn is_loopback(&self) -> bool {
        self.host == "localhost"
            || self
                .host
                .parse::<std::net::IpAddr>()
                .is_ok_and(|ip| ip.is_loopback())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    Never,
    OnFailure,
    Always,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    pub name: Spanned<String>,
    /// The node binary: camera, detector, solver, watchdog, arbiter, beamsim, ...
    pub run: Spanned<String>,
    #[serde(default)]
    pub args: BTreeMap<Spanned<String>, Spanned<toml::Value>>,
    #[serde(default = "never")]
    pub restart: Restart,
    /// SCHED_FIFO priority (1..=99) for the gating path.
    pub realtime: Option<Spanned<u8>>,
    /// The CPUs this node may run on (all of the launcher's when absent): nodes that hand
    /// each message to one another on one CPU wake each other without an interrupt to the
    /// other CPU (docs/launch.md).
    pub cpus: Option<Spanned<Vec<usize>>>,
    /// The host that runs this node; none = every host without `--host`.
    pub host: Option<String>,
}

impl NodeSpec {
    /// The value of the node's argument `key`, if it has one.
    pub fn arg(&self, key: &str) -> Option<&toml::Value> {
        self.args
            .iter()
            .find(|(k, _)| k.get_ref() == key)
            .map(|(_, v)| v.get_ref())
    }
}

fn never() -> Restart {
    Restart::Never
}

/// A refusal that names the file, the line and (when known) the key.
#[derive(Debug)]
pub struct LaunchError {
    pub file: PathBuf,
    pub line: usize,
    pub key: Option<String>,
    pub message: String,
}

impl fmt::Display for LaunchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}: ", self.file.display(), self.line)?;
        if let Some(key) = &self.key {
            write!(f, "key `{key}`: ")?;
        }
        f.write_str(&self.message)
    }
}

impl std::error::Error for LaunchError {}

/// Source text of a launch file, for turning byte offsets into lines and keys.
pub struct Source {
    pub path: PathBuf,
    pub text: String,
}

impl Source {
    pub fn read(path: &Path) -> Result<Source, LaunchError> {
        let text = std::fs::read_to_string(path).map_err(|e| LaunchError {
            file: path.to_owned(),
            line: 0,
            key: None,
            message: format!("cannot read: {e}"),
        })?;
        Ok(Source {
            path: path.to_owned(),
            text,
        })
    }

    pub fn line_of(&self, offset: usize) -> usize {
        self.text[..offset.min(self.text.len())]
            .matches('\n')
            .count()
            + 1
    }

    /// The key whose value starts at `offset`: the name before the nearest `=` on its line.
    fn key_at(&self, offset: usize) -> Option<String> {
        let offset = offset.min(self.text.len());
        let line_start = self.text[..offset].rfind('\n').map_or(0, |i| i + 1);
        let before = &self.text[line_start..offset];
        let eq = before.rfind('=')?;
        let name: String = before[..eq]
            .trim_end()
            .chars()
            .rev()
            .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == '-' || *c == '"')
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        let name = name.trim_matches('"').to_owned();
        (!name.is_empty()).then_some(name)
    }

    pub fn error_at(
        &self,
        offset: usize,
        key: Option<&str>,
        message: impl Into<String>,
    ) -> LaunchError {
        LaunchError {
            file: self.path.clone(),
            line: self.line_of(offset),
            key: key.map(str::to_owned).or_else(|| self.key_at(offset)),
            message: message.into(),
        }
    }

    pub fn parse(&self) -> Result<LaunchFile, LaunchError> {
        toml::from_str::<LaunchFile>(&self.text).map_err(|e| {
            let offset = e.span().map_or(0, |s| s.start);
            let message = e.message().trim().replace('\n', " ");
            // For an unknown field the span covers the key itself.
            let key = e
                .span()
                .filter(|_| message.starts_with("unknown field"))
                .map(|s| self.text[s].trim_matches('"').to_owned());
            self.error_at(offset, key.as_deref(), message)
        })
    }
}

/// A launch file checked for everything that does not need the node binaries.
pub struct Checked {
    pub file: LaunchFile,
    pub room: Room,
    pub source: Source,
}

impl Checked {
    /// A path the launch file names, relative to the launch file's folder.
    pub fn relative(&self, path: impl AsRef<Path>) -> PathBuf {
        self.source
            .path
            .parent()
            .unwrap_or(Path::new("."))
            .join(path)
    }
}

pub fn load(path: &Path) -> Result<Checked, LaunchError> {
    let source = Source::read(path)?;
    let file = source.parse()?;
    let room = Room::new(file.room.get_ref())
        .map_err(|e| source.error_at(file.room.span().start, Some("room"), e.to_string()))?;
    let mut seen = BTreeMap::new();
    for node in &file.nodes {
        let name = node.name.get_ref();
        NodeName::new(name)
            .map_err(|e| source.error_at(node.name.span().start, Some("name"), e.to_string()))?;
        if let Some(first) = seen.insert(name.clone(), node.name.span().start) {
            return Err(source.error_at(
                node.name.span().start,
                Some("name"),
                format!(
                    "node {name:?} is already defined on line {}",
                    source.line_of(first)
                ),
            ));
        }
        if let Some(priority) = &node.realtime
            && !(1..=99).contains(priority.get_ref())
        {
            return Err(source.error_at(
                priority.span().start,
                Some("realtime"),
                format!(
                    "SCHED_FIFO priority {} is outside 1..=99",
                    priority.get_ref()
                ),
            ));
        }
        if let Some(cpus) = &node.cpus {
            check_cpus(&source, cpus)?;
        }
        for (key, value) in &node.args {
            if let toml::Value::Table(_) | toml::Value::Datetime(_) = value.get_ref() {
                return Err(source.error_at(
                    value.span().start,
                    Some(key.get_ref()),
                    "node arguments are strings, numbers, booleans or arrays of them",
                ));
            }
        }
    }
    for section in std::iter::once(&file.zenoh).chain(file.hosts.values()) {
        if let Some(cpus) = &section.cpus {
            check_cpus(&source, cpus)?;
        }
        for endpoint in section.listen.iter().chain(&section.connect) {
            check_endpoint(&source, endpoint, section.tls.is_some())?;
        }
    }
    Ok(Checked { file, room, source })
}

/// Only loopback may be plain TCP: a link to another host is mutual TLS, so it needs the
/// host's certificates.
fn check_endpoint(source: &Source, endpoint: &str, has_tls: bool) -> Result<(), LaunchError> {
    let refuse = |message: String| {
        Err(LaunchError {
            file: source.path.clone(),
            line: source.text.find(endpoint).map_or(0, |o| source.line_of(o)),
            key: Some("zenoh".into()),
            message,
        })
    };
    let Some(parsed) = Endpoint::parse(endpoint) else {
        return refuse(format!(
            "endpoint {endpoint:?} is not of the form proto/address:port"
        ));
    };
    match parsed.protocol.as_str() {
        "tcp" if parsed.is_loopback() => Ok(()),
        "tcp" => refuse(format!(
            "endpoint {endpoint:?} would carry the room in the clear to another host: a link \
             between hosts is tls/{}:{} with the host's certificates (docs/clinic.md)",
            parsed.host, parsed.port
        )),
        "tls" if has_tls => Ok(()),
        "tls" => refuse(format!(
            "endpoint {endpoint:?} needs this host's certificates: a `tls = {{ ca, cert, key }}` \
             in the same section (docs/clinic.md)"
        )),
        other => refuse(format!(
            "endpoint {endpoint:?}: protocol {other:?} is not built in (tcp on loopback, tls \
             between hosts)"
        )),
    }
}

/// A CPU list names at least one CPU, each once, each one a CPU set can hold; whether this
/// host has them is checked when it launches.
fn check_cpus(source: &Source, cpus: &Spanned<Vec<usize>>) -> Result<(), LaunchError> {
    let list = cpus.get_ref();
    let refuse = |message: String| Err(source.error_at(cpus.span().start, Some("cpus"), message));
    if list.is_empty() {
        return refuse("an empty CPU list: name at least one CPU, or leave `cpus` out".into());
    }
    if let Some(cpu) = list.iter().find(|&&c| c >= libc::CPU_SETSIZE as usize) {
        return refuse(format!(
            "CPU {cpu} is beyond the {} a CPU set holds",
            libc::CPU_SETSIZE
        ));
    }
    let mut sorted = list.clone();
    sorted.sort_unstable();
    if let Some(pair) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return refuse(format!("CPU {} is listed twice", pair[0]));
    }
    Ok(())
}

/// Command-line arguments for a node from its `args` table: `key = v` becomes `--key v`.
pub fn node_arguments(node: &NodeSpec) -> Vec<(String, Vec<String>)> {
    node.args
        .iter()
        .map(|(key, value)| {
            let flag = format!("--{}", key.get_ref().replace('_', "-"));
            let words = match value.get_ref() {
                toml::Value::Boolean(true) => vec![flag],
                toml::Value::Boolean(false) => vec![],
                toml::Value::Array(items) => {
                    let joined = items.iter().map(scalar).collect::<Vec<_>>().join(",");
                    vec![flag, joined]
                }
                other => vec![flag, scalar(other)],
            };
            (key.get_ref().clone(), words)
        })
        .collect()
}

fn scalar(value: &toml::Value) -> String {
    match value {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Where a host's router listens when the launch file does not say.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// The room, this host's router endpoints and the keys directory of a launch file, for a
/// console that joins the room (`eyegate command`).
pub fn room_endpoints_keys(
    file: &Path,
) -> anyhow::Result<(messages::Room, Vec<String>, Option<std::path::PathBuf>)> {
    let checked = load(file)?;
    // A tool joins the host's router on loopback (the `tls/` endpoints are for other hosts).
    let mut listen: Vec<String> = checked
        .file
        .zenoh
        .listen
        .iter()
        .filter(|e| Endpoint::parse(e).is_some_and(|e| e.protocol == "tcp" && e.is_loopback()))
        .cloned()
        .collect();
    if listen.is_empty() {
        listen.push(DEFAULT_LISTEN.to_owned());
    }
    let keys = checked
        .file
        .keys
        .as_ref()
        .map(|k| checked.relative(k.get_ref()));
    Ok((checked.room, listen, keys))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(text: &str) -> Result<Checked, LaunchError> {
        let dir = std::env::temp_dir().join(format!("eyegate-launchfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // One file per call: tests run in parallel, and texts can be anagrams of each other.
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = dir.join(format!("{n}.toml"));
        std::fs::write(&path, text).unwrap();
        load(&path)
    }

    const GOOD: &str = r#"room = "room1"
[zenoh]
listen = ["tcp/127.0.0.1:7447"]
[[node]]
name = "camera-left"
run = "camera"
args = { camera = "left", fps = 224 }
restart = "on-failure"
realtime = 50
"#;

    #[test]
    fn a_good_file_loads() {
        let checked = check(GOOD).unwrap();
        assert_eq!(checked.room.as_str(), "room1");
        let node = &checked.file.nodes[0];
        assert_eq!(node.restart, Restart::OnFailure);
        let args = node_arguments(node);
        assert_eq!(args[0].1, vec!["--camera", "left"]);
        assert_eq!(args[1].1, vec!["--fps", "224"]);
    }

    #[test]
    fn an_unknown_key_names_file_line_and_key() {
        let text = GOOD.replace("restart = \"on-failure\"", "restrat = \"on-failure\"");
        let e = check(&text).err().unwrap();
        assert_eq!(e.line, 8);
        assert_eq!(e.key.as_deref(), Some("restrat"));
        let shown = e.to_string();
        assert!(
            shown.contains(".toml:8: key `restrat`: unknown field"),
            "{shown}"
        );
        assert!(!shown.contains('\n'));
    }

    #[test]
    fn a_bad_value_names_its_key() {
        let text = GOOD.replace("restart = \"on-failure\"", "restart = \"sometimes\"");
        let e = check(&text).err().unwrap();
        assert_eq!((e.line, e.key.as_deref()), (8, Some("restart")));
        let text = GOOD.replace("realtime = 50", "realtime = 500");
        let e = check(&text).err().unwrap();
        assert_eq!((e.line, e.key.as_deref()), (9, Some("realtime")));
        let text = GOOD.replace("room = \"room1\"", "room = \"Room 1\"");
        let e = check(&text).err().unwrap();
        assert_eq!((e.line, e.key.as_deref()), (1, Some("room")));
    }

    #[test]
    fn a_cpu_list_names_cpus_once_each() {
        let with =
            |cpus: &str| GOOD.replace("realtime = 50", &format!("realtime = 50\ncpus = {cpus}"));
        let node = check(&with("[1, 0]")).unwrap().file.nodes.remove(0);
        assert_eq!(node.cpus.map(Spanned::into_inner), Some(vec![1, 0]));
        for (bad, says) in [
            ("[]", "an empty CPU list"),
            ("[1, 1]", "CPU 1 is listed twice"),
            ("[4096]", "CPU 4096 is beyond"),
        ] {
            let e = check(&with(bad)).err().unwrap();
            assert_eq!((e.line, e.key.as_deref()), (10, Some("cpus")), "{bad}");
            assert!(e.message.contains(says), "{bad}: {e}");
        }
        let router = GOOD.replace("listen = [", "cpus = []\nlisten = [");
        let e = check(&router).err().unwrap();
        assert_eq!((e.line, e.key.as_deref()), (3, Some("cpus")));
    }

    #[test]
    fn duplicate_node_names_are_refused() {
        let text = format!("{GOOD}[[node]]\nname = \"camera-left\"\nrun = \"camera\"\n");
        let e = check(&text).err().unwrap();
        assert_eq!(e.line, 11);
        assert!(e.message.contains("already defined on line 5"), "{e}");
    }

    #[test]
    fn only_loopback_may_be_plain_tcp_and_tls_needs_certificates() {
        let with = |listen: &str| GOOD.replace("[\"tcp/127.0.0.1:7447\"]", listen);
        for good in [
            r#"["tcp/127.0.0.1:7447", "tcp/[::1]:7448", "tcp/localhost:7449"]"#,
            "[\"tcp/127.0.0.1:7447\"]\nconnect = [\"tcp/127.0.0.2:7447\"]",
        ] {
            check(&with(good)).unwrap();
        }
        for (bad, says) in [
            (
                r#"["tcp/10.0.0.1:7447"]"#,
                "would carry the room in the clear",
            ),
            (
                r#"["tcp/0.0.0.0:7447"]"#,
                "tls/0.0.0.0:7447 with the host's certificates",
            ),
            (r#"["tls/10.0.0.1:7448"]"#, "needs this host's certificates"),
            (
                r#"["udp/127.0.0.1:7447"]"#,
                "protocol \"udp\" is not built in",
            ),
            (r#"["tcp/127.0.0.1"]"#, "not of the form proto/address:port"),
            ("[]\nconnect = [\"tcp/192.168.1.5:7447\"]", "in the clear"),
        ] {
            let e = check(&with(bad)).err().unwrap();
            assert_eq!(e.key.as_deref(), Some("zenoh"), "{bad}");
            assert!(e.message.contains(says), "{bad}: {e}");
        }
        let tls = with(r#"["tcp/127.0.0.1:7447", "tls/10.0.0.1:7448"]"#).replace(
            "[[node]]",
            "tls = { ca = \"ca.pem\", cert = \"h.pem\", key = \"h.key\" }\n[[node]]",
        );
        let checked = check(&tls).unwrap();
        let section = checked.file.zenoh.tls.unwrap();
        assert_eq!(section.cert.get_ref(), "h.pem");
    }

    #[test]
    fn endpoints_parse_into_protocol_host_and_port() {
        let e = Endpoint::parse("tls/10.77.1.1:7448").unwrap();
        assert_eq!(
            (e.protocol.as_str(), e.host.as_str(), e.port),
            ("tls", "10.77.1.1", 7448)
        );
        assert!(!e.is_loopback());
        let e = Endpoint::parse("tcp/[::1]:7447#iface=lo").unwrap();
        assert_eq!((e.host.as_str(), e.port), ("::1", 7447));
        assert!(e.is_loopback());
        for bad in ["tcp/:7447", "127.0.0.1:7447", "tcp/127.0.0.1:port", "/1:2"] {
            assert_eq!(Endpoint::parse(bad), None, "{bad}");
        }
    }
}
