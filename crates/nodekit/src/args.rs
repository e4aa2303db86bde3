use anyhow::Context;
use clap::Args;

use calibration::Calibration;
use calibration::plan::Plan;
use messages::{Names, NodeName, Room, SecretKey, Signer, Trust};
use transport::{AliveToken, Bus, BusConfig, Identity, ZenohMode};

/// Where a node sits, for its link to the host's router.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Seat {
    /// On the gating path (cameras, detectors, watchdog, solver, arbiter, beam interface):
    /// a low-latency link, each message written through to the router as it is published.
    Gating,
    /// Beside it, hearing the whole room (monitor): a queued link, from which the
    /// router drops what the node does not read in time. On a low-latency link the router
    /// writes to the node in the thread that routes each message, so a node that stopped
    /// reading would stop the router reading the producers behind it, and with them the gate
    /// (crates/transport/tests/bus.rs).
    Observer,
    /// The recorder: it must lose nothing, and a queued link drops (the router's queue holds
    /// two messages, and a burst after a stall overflows it: the recording test beside two
    /// CPU hogs lost a gate, a gaze's features and a verdict that way). A low-latency link,
    /// with a receive buffer of about 1.5 s of the room, so the router waits on it only when
    /// the recorder has fallen that far behind; a recorder hung for longer stops the gating
    /// path, and the gate fails safe.
    Archive,
}

impl Seat {
    /// Its link to the router: whether low-latency (`remote`: a link to another host, queued
    /// whatever the seat), and its TCP receive buffer.
    pub fn link(self, remote: bool) -> (bool, Option<u32>) {
        (
            !remote && self != Seat::Observer,
            (self != Seat::Gating).then_some(transport::OBSERVER_RECEIVE_BUFFER),
        )
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Client,
    Peer,
}

/// Arguments every node takes; the launcher fills them from the launch file.
#[derive(Args, Clone, Debug)]
pub struct NodeArgs {
    /// This node's name in the launch file (used for health and liveliness).
    #[arg(long)]
    pub name: Option<String>,
    /// Treatment room: the namespace of the graph on the Zenoh network.
    #[arg(long, default_value = "room1")]
    pub room: String,
    /// Zenoh endpoints to connect to (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on (repeatable; peer mode only); port 0 picks a free port.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh mode: `client` of the host's launcher (the default), or `peer`.
    #[arg(long = "zenoh-mode", value_enum, default_value_t = Mode::Client)]
    pub zenoh_mode: Mode,
    /// The rig's calibration file (docs/design.md §5); its id is checked against every input.
    #[arg(long, value_name = "FILE")]
    pub calibration: Option<std::path::PathBuf>,
    /// The treatment plan file (docs/design.md §5): tumour position, tolerances, settle time.
    #[arg(long, value_name = "FILE")]
    pub plan: Option<std::path::PathBuf>,
    /// This node's own private key (the launcher hands each node its own, from the launch
    /// file's `keys` directory): every message it publishes is signed with it.
    #[arg(long, value_name = "FILE")]
    pub key: Option<std::path::PathBuf>,
    /// The room's trust file (public keys: who may publish what); every input is verified
    /// against it.
    #[arg(long, value_name = "FILE")]
    pub trust: Option<std::path::PathBuf>,
    /// Join the router as this node's own user (its --name), the password derived from
    /// `--key`: a router the launcher started admits only the launch file's users (the
    /// launcher passes it to its nodes; give it to a node run by hand against one).
    #[arg(long, conflicts_with = "bus_user")]
    pub bus_auth: bool,
    /// Join the router as this user instead, its password read from `--bus-password-file`:
    /// a node of a host without a router joins another host's as that host's user.
    #[arg(long, requires = "bus_password_file")]
    pub bus_user: Option<String>,
    /// The file holding `--bus-user`'s password (mode 600; written by the launcher).
    #[arg(long, value_name = "FILE", requires = "bus_user")]
    pub bus_password_file: Option<std::path::PathBuf>,
    /// The clinic's CA (PEM), for a node of a host without a router of its own: it joins
    /// another host's router over mutual TLS (`--connect tls/...`), trusting only this CA.
    #[arg(long, value_name = "FILE", requires_all = ["bus_tls_cert", "bus_tls_key"])]
    pub bus_tls_ca: Option<std::path::PathBuf>,
    /// This host's certificate (PEM): the other host's router knows the node's host by it.
    #[arg(long, value_name = "FILE", requires_all = ["bus_tls_ca", "bus_tls_key"])]
    pub bus_tls_cert: Option<std::path::PathBuf>,
    /// The certificate's private key (PEM).
    #[arg(long, value_name = "FILE", requires_all = ["bus_tls_ca", "bus_tls_cert"])]
    pub bus_tls_key: Option<std::path::PathBuf>,
    /// Parse and check the arguments, print nothing on success, and exit (used by the
    /// launcher to refuse a bad launch file before starting anything).
    #[arg(long, hide = true)]
    pub check_args: bool,
}

impl NodeArgs {
    pub fn room(&self) -> anyhow::Result<Room> {
        Room::new(&self.room).with_context(|| format!("--room {:?}", self.room))
    }

    pub fn node_name(&self, default: &str) -> anyhow::Result<NodeName> {
        let name = self.name.as_deref().unwrap_or(default);
        NodeName::new(name).with_context(|| format!("--name {name:?}"))
    }

    /// The node's Zenoh configuration; `name` is its user when `--bus-auth` is given.
    pub fn bus_config(
        &self,
        name: &NodeName,
        room: &Room,
        seat: Seat,
    ) -> anyhow::Result<BusConfig> {
        let credentials = if self.bus_auth {
            let key = self
                .key
                .as_ref()
                .with_context(|| format!("node {name}: --bus-auth needs --key"))?;
            let secret = SecretKey::load(key).with_context(|| format!("node {name}: --key"))?;
            Some(transport::Credentials {
                user: name.as_str().to_owned(),
                password: secret.bus_password(room.as_str()),
            })
        } else if let (Some(user), Some(file)) = (&self.bus_user, &self.bus_password_file) {
            let password = crate::read_private(file)?.trim().to_owned();
            anyhow::ensure!(!password.is_empty(), "{}: empty", file.display());
            Some(transport::Credentials {
                user: user.clone(),
                password,
            })
        } else {
            None
        };
        let tls = match (&self.bus_tls_ca, &self.bus_tls_cert, &self.bus_tls_key) {
            (Some(ca), Some(cert), Some(key)) => Some(transport::TlsFiles {
                ca: ca.clone(),
                cert: cert.clone(),
                key: key.clone(),
            }),
            _ => None,
        };
        // Across hosts: a link that queues and drops, closed within a second of silence.
        let remote = tls.is_some();
        let (low_latency, receive_buffer) = seat.link(remote);
        Ok(BusConfig {
            mode: match self.zenoh_mode {
                Mode::Client => ZenohMode::Client,
                Mode::Peer => ZenohMode::Peer,
            },
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            low_latency,
            tls,
            remote_links: remote,
            credentials,
            policy: None,
            receive_buffer,
        })
    }
}

/// An opened node: its name, the room's names, its Zenoh session and liveliness token.
pub struct NodeContext {
    pub name: NodeName,
    /// The calibration named by `--calibration`, if any.
    pub calibration: Option<Calibration>,
    /// The plan named by `--plan`, if any.
    pub plan: Option<Plan>,
    pub names: Names,
    pub bus: Bus,
    _alive: AliveToken,
}

impl NodeContext {
    /// Opens the Zenoh session of a node of the gating path and declares the node alive.
    pub fn open(args: &NodeArgs, default_name: &str) -> anyhow::Result<NodeContext> {
        NodeContext::open_seated(args, default_name, Seat::Gating, |_| true)
    }

    /// [`NodeContext::open`] for a node beside the gating path ([`Seat::Observer`]).
    pub fn open_observer(args: &NodeArgs, default_name: &str) -> anyhow::Result<NodeContext> {
        NodeContext::open_seated(args, default_name, Seat::Observer, |_| true)
    }

    /// [`NodeContext::open`] for the recorder ([`Seat::Archive`]).
    pub fn open_archive(args: &NodeArgs, default_name: &str) -> anyhow::Result<NodeContext> {
        NodeContext::open_seated(args, default_name, Seat::Archive, |_| true)
    }

    /// [`NodeContext::open`], trusting only the producers `keep` says (the beam interface
    /// holds the arbiter's public key alone).
    pub fn open_trusting(
        args: &NodeArgs,
        default_name: &str,
        keep: impl Fn(&messages::Producer) -> bool,
    ) -> anyhow::Result<NodeContext> {
        NodeContext::open_seated(args, default_name, Seat::Gating, keep)
    }

    fn open_seated(
        args: &NodeArgs,
        default_name: &str,
        seat: Seat,
        keep: impl Fn(&messages::Producer) -> bool,
    ) -> anyhow::Result<NodeContext> {
        let name = args.node_name(default_name)?;
        let calibration = match &args.calibration {
            Some(path) => Some(
                Calibration::load(path).with_context(|| format!("node {name}: --calibration"))?,
            ),
            None => None,
        };
        let plan = match &args.plan {
            Some(path) => Some(Plan::load(path).with_context(|| format!("node {name}: --plan"))?),
            None => None,
        };
        let room = args.room()?;
        let identity = identity(args, &name, &room, keep)?;
        let names = Names::new(room);
        let config = args.bus_config(&name, names.room(), seat)?;
        let bus = Bus::open(&config, names.clone(), identity)
            .with_context(|| format!("node {name}: zenoh session"))?;
        let alive = bus
            .declare_alive(&name)
            .with_context(|| format!("node {name}: liveliness token"))?;
        Ok(NodeContext {
            name,
            calibration,
            plan,
            names,
            bus,
            _alive: alive,
        })
    }

    /// The id every input must carry: the calibration file's, or the uncalibrated id 0.
    pub fn calibration_id(&self) -> messages::CalibrationId {
        self.calibration
            .as_ref()
            .map(Calibration::id)
            .unwrap_or_default()
    }

    /// The id of the plan in force: the plan file's, or the id 0 of no plan.
    pub fn plan_id(&self) -> messages::PlanId {
        self.plan.as_ref().map(Plan::id).unwrap_or_default()
    }

    /// The iceoryx2 node of this process, under the room's shared-memory prefix.
    pub fn ipc_node(&self) -> anyhow::Result<transport::IpcNode> {
        transport::open_ipc_node(self.name.as_str(), Some(&self.names.shm_prefix()))
            .with_context(|| format!("node {}: iceoryx2", self.name))
    }
}

/// The node's signing key and the room's trust file: a node runs with both or not at all
/// (every node publishes its health, and what it receives is verified).
fn identity(
    args: &NodeArgs,
    name: &NodeName,
    room: &Room,
    keep: impl Fn(&messages::Producer) -> bool,
) -> anyhow::Result<Identity> {
    let (Some(key), Some(trust)) = (&args.key, &args.trust) else {
        anyhow::bail!(
            "node {name}: needs --key FILE and --trust FILE (the launch file's `keys`: \
             `eyegate keys generate` makes them)"
        );
    };
    let secret = SecretKey::load(key).with_context(|| format!("node {name}: --key"))?;
    let mut trust = Trust::load(trust).with_context(|| format!("node {name}: --trust"))?;
    if trust.room() != room {
        anyhow::bail!(
            "node {name}: the trust file is room {:?}'s, this is room {room:?}",
            trust.room().as_str()
        );
    }
    let signer = Signer::new_run(name.as_str(), room.clone(), &secret)
        .with_context(|| format!("node {name}: a run id"))?;
    match trust.producer(name.as_str()) {
        Some(p) if p.key.to_bytes() == signer.public_key() => {}
        Some(_) => {
            anyhow::bail!("node {name}: --key is not the key the trust file lists for {name}")
        }
        None => anyhow::bail!("node {name}: not in the room's trust file"),
    }
    trust.retain(keep);
    Ok(Identity::new(Some(signer), Some(trust)))
}

#[cfg(test)]
mod tests {
    use super::Seat;
    use transport::OBSERVER_RECEIVE_BUFFER as BUFFER;

    #[test]
    fn each_seat_takes_its_link() {
        assert_eq!(Seat::Gating.link(false), (true, None));
        assert_eq!(Seat::Observer.link(false), (false, Some(BUFFER)));
        assert_eq!(Seat::Archive.link(false), (true, Some(BUFFER)));
        for seat in [Seat::Gating, Seat::Observer, Seat::Archive] {
            assert!(!seat.link(true).0, "{seat:?} across hosts is queued");
        }
    }
}
