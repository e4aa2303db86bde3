//! The keys of a room (messages' `auth` and `signed`): one Ed25519 key pair per node of the
//! launch file, one for the launcher, one per operator, and the trust file of their public
//! keys with what each may publish.
//!
//! ```text
//! keys/
//!   trust.toml              public: every node, the monitor and the beam interface read it
//!   nodes/<node>.key        private, mode 600: handed to that node alone (--key)
//!   operators/<name>.key    private, mode 600: an operator's console or sign-in secret
//!   accounts.toml           private, mode 600: operators' keys sealed under their
//!                           passwords, for the monitor's sign-in (`eyegate keys account`)
//! ```

use std::path::{Path, PathBuf};

use anyhow::Context;
use messages::{Role, SecretKey, Signer, Trust};

use crate::launchfile::{LaunchFile, NodeSpec};

/// The launcher's name on the bus (its `events`).
pub const LAUNCHER: &str = "eyegate";
/// The operator a demo's keys are made for.
pub const DEFAULT_OPERATOR: &str = "operator";

/// A room's keys directory.
#[derive(Clone, Debug)]
pub struct KeyDir(pub PathBuf);

impl KeyDir {
    pub fn trust(&self) -> PathBuf {
        self.0.join("trust.toml")
    }

    pub fn node(&self, name: &str) -> PathBuf {
        self.0.join("nodes").join(format!("{name}.key"))
    }

    pub fn operator(&self, name: &str) -> PathBuf {
        self.0.join("operators").join(format!("{name}.key"))
    }

    pub fn accounts(&self) -> PathBuf {
        self.0.join("accounts.toml")
    }

    pub fn load_trust(&self) -> anyhow::Result<Trust> {
        Trust::load(&self.trust()).with_context(|| {
            format!(
                "the room's trust file (make it with `eyegate keys generate {} --launch FILE`)",
                self.0.display()
            )
        })
    }

    /// An operator's signer, checked against the trust file.
    pub fn operator_signer(&self, name: &str, trust: &Trust) -> anyhow::Result<Signer> {
        let path = self.operator(name);
        self.operator_signer_of(name, trust, &SecretKey::load(&path)?)
            .with_context(|| path.display().to_string())
    }

    /// The signer of operator `name` with `secret`, which must be the key the trust file
    /// lists for them.
    pub fn operator_signer_of(
        &self,
        name: &str,
        trust: &Trust,
        secret: &SecretKey,
    ) -> anyhow::Result<Signer> {
        let signer = Signer::new_run(name, trust.room().clone(), secret)?;
        anyhow::ensure!(
            trust.is_operator_key(name, &signer.public_key()),
            "not the key of an operator {name:?} in {}",
            self.trust().display()
        );
        Ok(signer)
    }
}

/// What a launcher may publish: its health and events, and, on a file of several hosts, the
/// reference host's clock readings (`clock`) and each host's clock against it.
pub fn launcher_publishes(file: &LaunchFile) -> Vec<String> {
    let mut keys = vec![format!("health/{LAUNCHER}"), "events".to_owned()];
    let hosts = crate::access::hosts(file);
    if hosts.len() > 1 {
        keys.push("clock".to_owned());
        keys.extend(hosts.iter().map(|h| format!("clock/{h}")));
    }
    keys
}

/// The key the recorder seals its index of recordings under.
pub const RECORDINGS_INDEX: &str = "recordings/index";

/// What a node may publish, below `eyegate/<room>/`, by what it runs.
pub fn publishes(node: &NodeSpec) -> Vec<String> {
    let name = node.name.get_ref();
    let camera = node
        .arg("camera")
        .and_then(|v| v.as_str().map(str::to_owned));
    let mut keys = vec![format!("health/{name}"), "events".to_owned()];
    let cameras: Vec<String> = match camera {
        Some(c) => vec![c],
        None => vec!["left".into(), "right".into()],
    };
    match node.run.get_ref().as_str() {
        "camera" | "fake-gv-camera" => keys.extend(cameras.iter().map(|c| format!("camera/{c}"))),
        "detector" => {
            for c in &cameras {
                keys.push(format!("features/{c}"));
                keys.push(format!("preview/{c}"));
            }
        }
        "watchdog" => keys.push("motion".into()),
        "solver" => keys.push("gaze".into()),
        "arbiter" => keys.extend(["gate".into(), "reference".into()]),
        // Its index of closed recordings, sealed (the files' hashes are in it).
        "recorder" => keys.push(RECORDINGS_INDEX.into()),
        _ => {}
    }
    keys
}

fn make_dir(dir: &Path) -> anyhow::Result<()> {
    use std::os::unix::fs::DirBuilderExt;
    if !dir.is_dir() {
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(dir)
            .with_context(|| format!("{}", dir.display()))?;
    }
    Ok(())
}

/// The key at `path`, made if missing (into `made`).
fn key_at(path: &Path, made: &mut Vec<String>) -> anyhow::Result<SecretKey> {
    if path.exists() {
        return Ok(SecretKey::load(path)?);
    }
    made.push(path.display().to_string());
    Ok(SecretKey::generate(path)?)
}

fn public(secret: &SecretKey, room: &messages::Room) -> [u8; 32] {
    Signer::new("-", room.clone(), secret, 0).public_key()
}

/// Makes whichever keys of the launch file's nodes, the launcher and `operators` are
/// missing (the demo's `generate_keys`, and `eyegate keys generate`), and writes the trust
/// file of every key present. Returns the keys made.
pub fn ensure(
    dir: &KeyDir,
    file: &LaunchFile,
    operators: &[String],
) -> anyhow::Result<Vec<String>> {
    let room = messages::Room::new(file.room.get_ref())?;
    make_dir(&dir.0)?;
    make_dir(&dir.0.join("nodes"))?;
    make_dir(&dir.0.join("operators"))?;
    let mut made = Vec::new();
    let mut trust = Trust::new(room.clone());
    let launcher = key_at(&dir.node(LAUNCHER), &mut made)?;
    trust.add(
        LAUNCHER,
        Role::Node,
        public(&launcher, &room),
        launcher_publishes(file),
    );
    for node in &file.nodes {
        let name = node.name.get_ref();
        let secret = key_at(&dir.node(name), &mut made)?;
        trust.add(name, Role::Node, public(&secret, &room), publishes(node));
    }
    let mut names: Vec<String> = operators.to_vec();
    // Every operator key already handed out stays trusted.
    if let Ok(entries) = std::fs::read_dir(dir.0.join("operators")) {
        for entry in entries.flatten() {
            let file_name = entry.file_name().to_string_lossy().into_owned();
            if let Some(name) = file_name.strip_suffix(".key")
                && !names.iter().any(|n| n == name)
            {
                names.push(name.to_owned());
            }
        }
    }
    if names.is_empty() {
        names.push(DEFAULT_OPERATOR.to_owned());
    }
    for name in &names {
        messages::NodeName::new(name).with_context(|| format!("operator {name:?}"))?;
        let secret = key_at(&dir.operator(name), &mut made)?;
        trust.add(
            name,
            Role::Operator,
            public(&secret, &room),
            // Commands, and the steps of the sessions they run (`eyegate session`).
            vec!["command".into(), "events".into()],
        );
    }
    let text = trust.to_toml();
    let path = dir.trust();
    let partial = path.with_extension("toml.partial");
    std::fs::write(&partial, text).with_context(|| format!("{}", partial.display()))?;
    std::fs::rename(&partial, &path).with_context(|| format!("{}", path.display()))?;
    Ok(made)
}

/// The checks of a launch file's keys when they are not made at launch: the trust file is
/// the room's, and each node of this host has its key, the one the trust file lists.
pub fn check(dir: &KeyDir, file: &LaunchFile, host: Option<&str>) -> anyhow::Result<()> {
    let trust = dir.load_trust()?;
    anyhow::ensure!(
        trust.room().as_str() == file.room.get_ref(),
        "{}: the trust file is room {:?}'s, the launch file's is {:?}",
        dir.trust().display(),
        trust.room().as_str(),
        file.room.get_ref()
    );
    let room = trust.room().clone();
    let names = std::iter::once(LAUNCHER.to_owned()).chain(
        file.nodes
            .iter()
            .filter(|n| n.host.as_deref() == host)
            .map(|n| n.name.get_ref().clone()),
    );
    for name in names {
        let secret = SecretKey::load(&dir.node(&name))?;
        let listed = trust
            .producer(&name)
            .with_context(|| format!("node {name} is not in {}", dir.trust().display()))?;
        anyhow::ensure!(
            listed.key.to_bytes() == public(&secret, &room),
            "{}: not the key {} lists for {name}",
            dir.node(&name).display(),
            dir.trust().display()
        );
    }
    Ok(())
}

/// `eyegate keys generate DIR --launch FILE`: refuses to replace existing keys.
pub fn generate(dir: &Path, launch: &Path, operators: &[String]) -> anyhow::Result<()> {
    let checked = crate::launchfile::load(launch)?;
    let keys = KeyDir(dir.to_owned());
    anyhow::ensure!(
        !keys.trust().exists(),
        "{} exists: keys are never overwritten (remove the directory to make new ones)",
        keys.trust().display()
    );
    let made = ensure(&keys, &checked.file, operators)?;
    println!("{}: {} keys and trust.toml", dir.display(), made.len());
    println!(
        "hand each node only its own nodes/<node>.key (the launcher does so on its host), each \
         operator only operators/<name>.key; trust.toml is public (every host gets it)"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_demo_launch_file_gets_a_key_per_node_and_a_trust_file_that_lists_them() {
        let dir = std::env::temp_dir().join(format!("eyegate-keys-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let launch = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/sim.toml");
        let checked = crate::launchfile::load(&launch).unwrap();
        let keys = KeyDir(dir.clone());
        let made = ensure(&keys, &checked.file, &[]).unwrap();
        assert_eq!(made.len(), checked.file.nodes.len() + 2, "{made:?}");
        let trust = keys.load_trust().unwrap();
        let detector = trust.producer("detector-left").unwrap();
        assert_eq!(
            detector.publishes,
            [
                "health/detector-left",
                "events",
                "features/left",
                "preview/left"
            ]
        );
        assert_eq!(
            trust.producer("arbiter").unwrap().publishes[2..],
            ["gate", "reference"]
        );
        assert_eq!(
            trust.producer(DEFAULT_OPERATOR).unwrap().role,
            Role::Operator
        );
        check(&keys, &checked.file, None).unwrap();
        assert!(
            ensure(&keys, &checked.file, &[]).unwrap().is_empty(),
            "nothing remade"
        );
        // A swapped key is found.
        std::fs::remove_file(keys.node("solver")).unwrap();
        std::fs::copy(keys.node("arbiter"), keys.node("solver")).unwrap();
        assert!(check(&keys, &checked.file, None).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
