//! Who may do what on the bus: the launch file's identities and their rights, and the
//! access policy each of a host's routers is started with (docs/clinic.md, "Access control").
//!
//! Every router denies by default. On loopback an identity is a Zenoh user: each node
//! (its name), the launcher, each operator's console and, where the file admits it, the
//! player, each with a password derived from its own signing key. Another host's processes
//! join over mutual TLS as one user of their own (`host`) and are known by their host's
//! certificate name (the launch file's host name), with that host's rights. An identity may
//! put what it publishes, subscribe to what it reads, serve and fetch the files it serves
//! and fetches, and hold its own liveliness token; nothing else passes a router, in either
//! direction.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use messages::SecretKey;

use crate::keys::{KeyDir, LAUNCHER};
use crate::launchfile::{Endpoint, LaunchFile, NodeSpec, ZenohSection};

/// Every host the file names, in its `[hosts]` or on a node.
pub fn hosts(file: &LaunchFile) -> BTreeSet<String> {
    let mut hosts: BTreeSet<String> = file.hosts.keys().cloned().collect();
    hosts.extend(file.nodes.iter().filter_map(|n| n.host.clone()));
    hosts
}

/// The host whose clock the others are measured against: the arbiter's.
pub fn reference_host(file: &LaunchFile) -> Option<String> {
    file.nodes
        .iter()
        .find(|n| n.run.get_ref() == "arbiter")
        .and_then(|n| n.host.clone())
}

/// The user another host's processes join a router as (their certificate names the host).
pub const HOST_USER: &str = "host";
/// The reference host's clock readings, a query that crosses hosts.
const CLOCK: &str = "clock";
/// The recorder's closed recordings, the other: served to the control room.
const RECORDINGS: &str = "recordings/**";

/// The user of `eyegate recording play`, admitted where the file sets `playback`.
pub const PLAYER: &str = "player";

/// An operator's console user (operators and nodes share a name space in the trust file,
/// not here: `operator.` keeps them apart).
pub fn operator_user(name: &str) -> String {
    format!("operator.{name}")
}

/// What one identity may do, as keys below `eyegate/<room>/`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Rights {
    pub put: BTreeSet<String>,
    pub subscribe: BTreeSet<String>,
    pub serve: BTreeSet<String>,
    pub fetch: BTreeSet<String>,
    /// Liveliness tokens it declares.
    pub alive: BTreeSet<String>,
    /// Watches every node's liveliness.
    pub watch_alive: bool,
}

fn set<const N: usize>(keys: [&str; N]) -> BTreeSet<String> {
    keys.iter().map(|k| (*k).to_owned()).collect()
}

impl Rights {
    fn extend(&mut self, other: &Rights) {
        self.put.extend(other.put.iter().cloned());
        self.subscribe.extend(other.subscribe.iter().cloned());
        self.serve.extend(other.serve.iter().cloned());
        self.fetch.extend(other.fetch.iter().cloned());
        self.alive.extend(other.alive.iter().cloned());
        self.watch_alive |= other.watch_alive;
    }

    /// What crosses to or from another host on an identity's behalf: its data, its
    /// liveliness, the clock's readings and the closed recordings, never its files (each
    /// host serves its own).
    fn across_hosts(&self) -> Rights {
        let crossing = |keys: &BTreeSet<String>| {
            keys.iter()
                .filter(|k| *k == CLOCK || *k == RECORDINGS)
                .cloned()
                .collect::<BTreeSet<_>>()
        };
        Rights {
            serve: crossing(&self.serve),
            fetch: crossing(&self.fetch),
            ..self.clone()
        }
    }
}

/// A node's rights, by what it runs: what it publishes is the trust file's list.
pub fn node_rights(node: &NodeSpec) -> Rights {
    let mut rights = Rights {
        // The recorder's index is an answer, sealed, never put.
        put: crate::keys::publishes(node)
            .into_iter()
            .filter(|k| k != crate::keys::RECORDINGS_INDEX)
            .collect(),
        alive: set([&format!("alive/{}", node.name.get_ref())]),
        ..Rights::default()
    };
    match node.run.get_ref().as_str() {
        // A strobe command is the camera's to answer.
        "camera" | "fake-gv-camera" => rights.subscribe = set(["command"]),
        // Detectors and the solver tag their results with the arbiter's reference epoch.
        "detector" => rights.subscribe = set(["reference"]),
        "solver" => rights.subscribe = set(["features/*", "reference"]),
        "arbiter" => {
            rights.subscribe = set([
                "gaze", "motion", "camera/*", "health/*", "command", "clock/*",
            ]);
            rights.watch_alive = true;
        }
        "beamsim" | "interlock" => rights.subscribe = set(["gate"]),
        "recorder" => {
            rights.subscribe = set(["**"]);
            rights.fetch = set(["calibration", "plan", "launch"]);
            rights.serve = set([RECORDINGS]);
        }
        // The monitor sends the signed-in operator's commands, signed as the operator.
        "monitor" => {
            rights.put.insert("command".to_owned());
            rights.subscribe = set(["**"]);
            rights.fetch = set(["calibration", "plan", RECORDINGS]);
            rights.watch_alive = true;
        }
        _ => {}
    }
    rights
}

/// The launcher's: its events and health, the files it serves, (for its summary)
/// everything of the room on its own host; the hosts' clocks (the reference host's serves
/// its readings, the others fetch them and publish their offsets).
pub fn launcher_rights() -> Rights {
    Rights {
        put: set([&format!("health/{LAUNCHER}"), "events", "clock/*"]),
        subscribe: set(["**"]),
        serve: set(["calibration", "plan", "launch", "clock"]),
        fetch: set(["clock"]),
        ..Rights::default()
    }
}

/// An operator's console (`eyegate command`, `eyegate session`): its commands and a session's
/// steps (events, signed with the operator's key), the events that answer them, and what a
/// session checks and watches (cameras, the detectors' features, the nodes' health, gaze,
/// the gate).
pub fn operator_rights() -> Rights {
    Rights {
        put: set(["command", "events"]),
        subscribe: set([
            "events",
            "camera/*",
            "features/*",
            "health/*",
            "gaze",
            "gate",
        ]),
        ..Rights::default()
    }
}

/// The player's: every key a recording holds back onto the bus, as its producers.
pub fn player_rights() -> Rights {
    Rights {
        put: set([
            "camera/*",
            "features/*",
            "motion",
            "gaze",
            "gate",
            "reference",
            "health/*",
            "preview/*",
            "events",
        ]),
        ..Rights::default()
    }
}

/// One subject of a router's policy.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Subject {
    /// The policy's id, and what `eyegate access` prints.
    pub id: String,
    pub matches: Match,
    pub rights: Rights,
    /// A process of this host, which may learn where the room's files are served.
    pub local: bool,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Match {
    /// A Zenoh user on a loopback link: a process of the router's own host.
    User(String),
    /// A certificate's name: another host's processes, over mutual TLS.
    Certificate(String),
}

/// A router's users and rules.
#[derive(Clone, Debug)]
pub struct RouterPolicy {
    pub subjects: Vec<Subject>,
    /// `user:password` lines.
    pub users: Vec<(String, String)>,
}

/// The nodes of `host` (`None`: the nodes without a host).
fn nodes_of<'a>(file: &'a LaunchFile, host: Option<&'a str>) -> impl Iterator<Item = &'a NodeSpec> {
    file.nodes.iter().filter(move |n| n.host.as_deref() == host)
}

/// A node of another host than `host` (its key need not be on this one).
fn on_another_host(node: &NodeSpec, host: Option<&str>) -> bool {
    node.host.as_deref() != host
}

/// Everything a host's processes may do, seen from another host.
fn host_rights(file: &LaunchFile, host: &str) -> Rights {
    let mut rights = launcher_rights().across_hosts();
    // The launcher's summary counts its own host's messages, not the other hosts'.
    rights.subscribe.clear();
    for node in nodes_of(file, Some(host)) {
        rights.extend(&node_rights(node).across_hosts());
    }
    rights
}

/// The hosts each host of the file has a TLS link with (either end dialling).
pub fn links(file: &LaunchFile) -> BTreeMap<String, BTreeSet<String>> {
    let listens = |section: &ZenohSection| -> Vec<Endpoint> {
        section
            .listen
            .iter()
            .filter_map(|e| Endpoint::parse(e))
            .filter(|e| !e.is_loopback())
            .collect()
    };
    let mut links: BTreeMap<String, BTreeSet<String>> = file
        .hosts
        .keys()
        .map(|h| (h.clone(), BTreeSet::new()))
        .collect();
    for (name, section) in &file.hosts {
        for dialled in section.connect.iter().filter_map(|e| Endpoint::parse(e)) {
            if dialled.is_loopback() {
                continue;
            }
            if let Some((other, _)) = file
                .hosts
                .iter()
                .find(|(other, s)| *other != name && listens(s).contains(&dialled))
            {
                links.entry(name.clone()).or_default().insert(other.clone());
                links.entry(other.clone()).or_default().insert(name.clone());
            }
        }
    }
    links
}

/// The secret a key file holds, with the file named when it cannot be read.
fn secret(path: &Path) -> anyhow::Result<SecretKey> {
    Ok(SecretKey::load(path)?)
}

/// The password another host's processes join a router with: every host holds the
/// launcher's key. Their certificates, not this password, tell the hosts apart.
pub fn host_password(keys: &KeyDir, room: &str) -> anyhow::Result<String> {
    Ok(secret(&keys.node(LAUNCHER))?.bus_password(&format!("{room}/{HOST_USER}")))
}

pub fn player_password(keys: &KeyDir, room: &str) -> anyhow::Result<String> {
    Ok(secret(&keys.node(LAUNCHER))?.bus_password(&format!("{room}/{PLAYER}")))
}

/// The policy of the router of `host` (the one its nodes join on loopback).
pub fn router_policy(
    file: &LaunchFile,
    host: Option<&str>,
    keys: &KeyDir,
) -> anyhow::Result<RouterPolicy> {
    let room = file.room.get_ref();
    let mut subjects = Vec::new();
    let mut users = Vec::new();
    // Without TLS links a file's hosts can only be this machine (plain TCP is refused off
    // loopback): its router admits every node of the file, those of this host and any run
    // by hand beside it. With them, only this host's own nodes on loopback, and the other
    // hosts' processes by their certificates.
    let linked = host
        .and_then(|h| file.hosts.get(h))
        .map_or(file.zenoh.tls.is_some(), |s| s.tls.is_some());
    for node in file
        .nodes
        .iter()
        .filter(|n| !linked || n.host.as_deref() == host)
    {
        let name = node.name.get_ref();
        let key = keys.node(name);
        if on_another_host(node, host) && !key.is_file() {
            continue;
        }
        subjects.push(Subject {
            id: name.clone(),
            matches: Match::User(name.clone()),
            rights: node_rights(node),
            local: true,
        });
        users.push((name.clone(), secret(&key)?.bus_password(room)));
    }
    subjects.push(Subject {
        id: LAUNCHER.to_owned(),
        matches: Match::User(LAUNCHER.to_owned()),
        rights: launcher_rights(),
        local: true,
    });
    users.push((
        LAUNCHER.to_owned(),
        secret(&keys.node(LAUNCHER))?.bus_password(room),
    ));
    // The operators whose keys this host holds may command from its console.
    for name in operators(keys)? {
        let user = operator_user(&name);
        subjects.push(Subject {
            id: user.clone(),
            matches: Match::User(user.clone()),
            rights: operator_rights(),
            local: true,
        });
        users.push((user, secret(&keys.operator(&name))?.bus_password(room)));
    }
    if file.playback {
        subjects.push(Subject {
            id: PLAYER.to_owned(),
            matches: Match::User(PLAYER.to_owned()),
            rights: player_rights(),
            local: true,
        });
        users.push((PLAYER.to_owned(), player_password(keys, room)?));
    }
    if let Some(host) = host
        && linked
    {
        for other in links(file).get(host).into_iter().flatten() {
            subjects.push(Subject {
                id: other.clone(),
                matches: Match::Certificate(other.clone()),
                rights: host_rights(file, other),
                local: false,
            });
        }
        users.push((HOST_USER.to_owned(), host_password(keys, room)?));
    }
    Ok(RouterPolicy { subjects, users })
}

/// The operators whose keys the keys directory holds.
fn operators(keys: &KeyDir) -> anyhow::Result<Vec<String>> {
    let mut names = Vec::new();
    let dir = keys.0.join("operators");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(names);
    };
    for entry in entries.flatten() {
        let file_name = entry.file_name().to_string_lossy().into_owned();
        if let Some(name) = file_name.strip_suffix(".key") {
            names.push(name.to_owned());
        }
    }
    names.sort();
    Ok(names)
}

/// Largest put of any topic but the previews: twice the largest such message (features,
/// 8 KiB) sealed.
pub const SMALL_PUT_BYTES: usize = 16 * 1024;
/// Largest preview put: a sealed message's bound and its attachment.
pub const PREVIEW_PUT_BYTES: usize = messages::MAX_SEALED_BYTES + 1024;
/// Largest query or reply: the files served (calibration, plan, launch file).
pub const FILE_BYTES: usize = 1024 * 1024;
/// Operator commands a second, per link: a console or page sends a few a minute.
pub const COMMAND_HZ: f64 = 20.0;
/// Previews a second per camera key, per link (the detector's default is 10).
pub const PREVIEW_HZ: f64 = 60.0;

impl RouterPolicy {
    /// Zenoh's `access_control`, `low_pass_filter` and `downsampling` sections.
    pub fn rules(&self, room: &str) -> serde_json::Value {
        use serde_json::json;
        let key = |k: &String| format!("eyegate/{room}/{k}");
        let keys = |set: &BTreeSet<String>| set.iter().map(key).collect::<Vec<_>>();
        let mut rules = Vec::new();
        let mut policies = Vec::new();
        let mut subjects = Vec::new();
        let all = format!("eyegate/{room}/**");
        let alive_all = format!("eyegate/{room}/alive/*");
        for (index, subject) in self.subjects.iter().enumerate() {
            let r = &subject.rights;
            let mut ids = Vec::new();
            let mut rule = |flow: &str, messages: &[&str], key_exprs: Vec<String>| {
                if key_exprs.is_empty() {
                    return;
                }
                let id = format!("s{index}-{}", rules.len());
                rules.push(json!({
                    "id": id,
                    "messages": messages,
                    "flows": [flow],
                    "permission": "allow",
                    "key_exprs": key_exprs,
                }));
                ids.push(id);
            };
            rule("ingress", &["put"], keys(&r.put));
            rule("ingress", &["declare_subscriber"], keys(&r.subscribe));
            rule("egress", &["put"], keys(&r.subscribe));
            rule("ingress", &["declare_queryable", "reply"], keys(&r.serve));
            rule("egress", &["query"], keys(&r.serve));
            rule("ingress", &["query"], keys(&r.fetch));
            rule("egress", &["reply"], keys(&r.fetch));
            rule("ingress", &["liveliness_token"], keys(&r.alive));
            if r.watch_alive {
                rule(
                    "ingress",
                    &["declare_liveliness_subscriber", "liveliness_query"],
                    vec![alive_all.clone()],
                );
                rule(
                    "egress",
                    &["liveliness_token", "reply"],
                    vec![alive_all.clone()],
                );
            }
            // A publisher learns whether anyone reads it; a local process where the files
            // are served (another host may fetch only the clock and the recordings).
            if subject.local {
                rule(
                    "egress",
                    &["declare_subscriber", "declare_queryable"],
                    vec![all.clone()],
                );
            } else {
                rule("egress", &["declare_subscriber"], vec![all.clone()]);
                rule(
                    "egress",
                    &["declare_queryable"],
                    vec![
                        format!("eyegate/{room}/{CLOCK}"),
                        format!("eyegate/{room}/{RECORDINGS}"),
                    ],
                );
            }
            let subject_id = format!("s{index}");
            subjects.push(match &subject.matches {
                // On loopback only: another host's processes hold the launcher's key too,
                // and must not pass for this host's launcher.
                Match::User(user) => json!({
                    "id": subject_id,
                    "usernames": [user],
                    "interfaces": ["lo"],
                }),
                Match::Certificate(name) => {
                    json!({ "id": subject_id, "cert_common_names": [name] })
                }
            });
            policies
                .push(json!({ "id": format!("p{index}"), "rules": ids, "subjects": [subject_id] }));
        }
        let small = [
            "gate",
            "gaze",
            "motion",
            "reference",
            "command",
            "events",
            "features/*",
            "camera/*",
            "health/*",
            "clock/*",
        ];
        json!({
            "access_control": {
                "enabled": true,
                "default_permission": "deny",
                "rules": rules,
                "subjects": subjects,
                "policies": policies,
            },
            "low_pass_filter": [
                {
                    "id": "small",
                    "flows": ["ingress"],
                    "messages": ["put", "delete"],
                    "key_exprs": small.iter().map(|k| format!("eyegate/{room}/{k}")).collect::<Vec<_>>(),
                    "size_limit": SMALL_PUT_BYTES,
                },
                {
                    "id": "previews",
                    "flows": ["ingress"],
                    "messages": ["put", "delete"],
                    "key_exprs": [format!("eyegate/{room}/preview/*")],
                    "size_limit": PREVIEW_PUT_BYTES,
                },
                {
                    "id": "files",
                    "flows": ["ingress"],
                    "messages": ["query", "reply"],
                    "key_exprs": [all],
                    "size_limit": FILE_BYTES,
                },
            ],
            "downsampling": [
                {
                    "id": "operators",
                    "flows": ["ingress"],
                    "messages": ["put"],
                    "rules": [
                        { "key_expr": format!("eyegate/{room}/command"), "freq": COMMAND_HZ },
                        { "key_expr": format!("eyegate/{room}/preview/left"), "freq": PREVIEW_HZ },
                        { "key_expr": format!("eyegate/{room}/preview/right"), "freq": PREVIEW_HZ },
                    ],
                },
            ],
        })
    }

    /// Writes the users file and the rules into `dir` (mode 600) and returns the router's
    /// arguments that name them.
    pub fn write(&self, dir: &Path, name: &str, room: &str) -> anyhow::Result<Vec<String>> {
        let users = dir.join(format!("{name}.users"));
        let text: String = self
            .users
            .iter()
            .map(|(user, password)| format!("{user}:{password}\n"))
            .collect();
        write_private(&users, &text)?;
        let rules = dir.join(format!("{name}.rules.json"));
        write_private(&rules, &serde_json::to_string_pretty(&self.rules(room))?)?;
        let args = vec![
            "--users".to_owned(),
            users.display().to_string(),
            "--rules".to_owned(),
            rules.display().to_string(),
        ];
        Ok(args)
    }

    /// The table `eyegate access` prints.
    pub fn describe(&self, router: &str) -> String {
        let mut out = format!("{router}: everything not listed is denied\n");
        for subject in &self.subjects {
            let who = match &subject.matches {
                Match::User(user) => format!("user {user}, on loopback"),
                Match::Certificate(name) => format!("host {name}'s certificate"),
            };
            out.push_str(&format!("  {} ({who})\n", subject.id));
            let r = &subject.rights;
            let line = |what: &str, set: &BTreeSet<String>, out: &mut String| {
                if !set.is_empty() {
                    let list: Vec<&str> = set.iter().map(String::as_str).collect();
                    out.push_str(&format!("    {what:<10} {}\n", list.join(" ")));
                }
            };
            line("put", &r.put, &mut out);
            line("subscribe", &r.subscribe, &mut out);
            line("serve", &r.serve, &mut out);
            line("fetch", &r.fetch, &mut out);
            line("alive", &r.alive, &mut out);
            if r.watch_alive {
                out.push_str("    watch      alive/*\n");
            }
        }
        out
    }
}

/// A new file only its owner may read (an old one of the same name is replaced).
pub fn write_private(path: &Path, text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let _ = std::fs::remove_file(path);
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    file.write_all(text.as_bytes())
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clinic() -> LaunchFile {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/clinic.toml"),
        )
        .unwrap();
        toml::from_str(&text).unwrap()
    }

    fn node<'a>(file: &'a LaunchFile, name: &str) -> &'a NodeSpec {
        file.nodes
            .iter()
            .find(|n| n.name.get_ref() == name)
            .unwrap()
    }

    #[test]
    fn each_node_may_publish_what_it_signs_and_read_what_it_needs() {
        let file = clinic();
        let arbiter = node_rights(node(&file, "arbiter"));
        assert!(arbiter.put.contains("gate") && arbiter.put.contains("reference"));
        assert!(arbiter.subscribe.contains("gaze") && arbiter.subscribe.contains("command"));
        assert!(arbiter.watch_alive);
        let detector = node_rights(node(&file, "detector-left"));
        assert!(detector.put.contains("features/left") && detector.put.contains("preview/left"));
        assert!(!detector.put.contains("gate"));
        assert_eq!(detector.subscribe, set(["reference"]));
        let beam = node_rights(node(&file, "beamsim"));
        assert_eq!(beam.subscribe, set(["gate"]));
        assert!(!beam.put.contains("gate"));
    }

    #[test]
    fn the_clinics_links_and_what_crosses_them() {
        let file = clinic();
        let links = links(&file);
        assert_eq!(links["treatment"], set(["beam", "control"]));
        assert_eq!(links["beam"], set(["treatment"]));
        let beam = host_rights(&file, "beam");
        assert!(beam.subscribe.contains("gate") && !beam.subscribe.contains("**"));
        assert!(!beam.put.contains("gate") && !beam.put.contains("command"));
        // Of the files, only the clock's readings cross hosts, and the recordings to the
        // control room alone.
        assert_eq!(beam.fetch, set(["clock"]));
        assert_eq!(beam.serve, set(["clock"]));
        let control = host_rights(&file, "control");
        assert!(control.put.contains("command") && control.subscribe.contains("**"));
        assert!(!control.put.contains("gate"));
        assert_eq!(control.fetch, set(["clock", RECORDINGS]));
        let treatment = host_rights(&file, "treatment");
        assert!(treatment.serve.contains(RECORDINGS));
        assert!(!treatment.put.contains(crate::keys::RECORDINGS_INDEX));
    }

    #[test]
    fn rules_deny_by_default_and_name_every_subject() {
        let file = clinic();
        let dir = std::env::temp_dir().join(format!("eyegate-access-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let keys = KeyDir(dir.clone());
        crate::keys::ensure(&keys, &file, &[]).unwrap();
        let policy = router_policy(&file, Some("treatment"), &keys).unwrap();
        let ids: Vec<&str> = policy.subjects.iter().map(|s| s.id.as_str()).collect();
        assert!(ids.contains(&"arbiter") && ids.contains(&"beam") && !ids.contains(&"beamsim"));
        assert!(!ids.contains(&PLAYER), "the clinic admits no player");
        let rules = policy.rules("clinic");
        assert_eq!(rules["access_control"]["default_permission"], "deny");
        assert_eq!(rules["access_control"]["enabled"], true);
        let users: Vec<&str> = policy.users.iter().map(|(u, _)| u.as_str()).collect();
        // One user a local subject, one for all the other hosts' processes.
        assert_eq!(users.len(), policy.subjects.len() - 2 + 1);
        // The other hosts by their certificates, with their rights.
        let beam = policy.subjects.iter().find(|s| s.id == "beam").unwrap();
        assert!(matches!(beam.matches, Match::Certificate(ref n) if n == "beam"));
        assert!(beam.rights.subscribe.contains("gate") && !beam.rights.put.contains("gate"));
        assert!(users.contains(&HOST_USER));
        // Another host's processes cannot pass for this host's users: those match on
        // loopback only.
        let json = serde_json::to_string(&rules["access_control"]["subjects"]).unwrap();
        assert!(json.contains(r#""interfaces":["lo"]"#), "{json}");
        let args = policy.write(&dir, "router", "clinic").unwrap();
        assert!(args.contains(&"--rules".to_owned()));
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join("router.users"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o077, 0);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
