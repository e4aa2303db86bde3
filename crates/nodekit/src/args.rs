use anyhow::Context;
use clap::Args;

use messages::{Names, NodeName, Room};
use transport::{AliveToken, Bus, BusConfig};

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
    /// Zenoh endpoints to listen on (repeatable); port 0 picks a free port.
    #[arg(long = "listen", value_name = "ENDPOINT", default_value = "tcp/127.0.0.1:0")]
    pub listen: Vec<String>,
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

    pub fn bus_config(&self) -> BusConfig {
        BusConfig {
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            low_latency: true,
        }
    }
}

/// An opened node: its name, the room's names, its Zenoh session and liveliness token.
pub struct NodeContext {
    pub name: NodeName,
    pub names: Names,
    pub bus: Bus,
    _alive: AliveToken,
}

impl NodeContext {
    /// Opens the Zenoh session and declares the node alive.
    pub fn open(args: &NodeArgs, default_name: &str) -> anyhow::Result<NodeContext> {
        let name = args.node_name(default_name)?;
        let names = Names::new(args.room()?);
        let bus = Bus::open(&args.bus_config(), names.clone())
            .with_context(|| format!("node {name}: zenoh session"))?;
        let alive = bus
            .declare_alive(&name)
            .with_context(|| format!("node {name}: liveliness token"))?;
        Ok(NodeContext {
            name,
            names,
            bus,
            _alive: alive,
        })
    }

    /// The iceoryx2 node of this process, under the room's shared-memory prefix.
    pub fn ipc_node(&self) -> anyhow::Result<transport::IpcNode> {
        transport::open_ipc_node(self.name.as_str(), Some(&self.names.shm_prefix()))
            .with_context(|| format!("node {}: iceoryx2", self.name))
    }
}
