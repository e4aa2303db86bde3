//! Typed Zenoh topics: one session per process, configured from the launch file.
//!
//! Defaults are the safe ones for a clinic: listening only where told (loopback unless the
//! launch file names the clinic's addresses), multicast scouting and gossip off (every link
//! is one the launch file or the command line names), and the low-latency transport for
//! small messages. On one host the launcher is the router and every node its client.

use std::marker::PhantomData;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use messages::{
    Accepted, Freshness, InputError, Message, Names, NodeName, Signer, Topic, Trust, encode,
};

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh config {key} = {value}")]
    Config {
        key: String,
        value: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("opening the zenoh session (listen {listen:?}, connect {connect:?})")]
    Open {
        listen: Vec<String>,
        connect: Vec<String>,
        #[source]
        source: zenoh::Error,
    },
    #[error("{what} on {key}")]
    Declare {
        what: &'static str,
        key: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("put on {key}")]
    Put {
        key: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("query {key}")]
    Query {
        key: String,
        #[source]
        source: zenoh::Error,
    },
    #[error("query {key}: no answer within {timeout:?}")]
    NoAnswer { key: String, timeout: Duration },
    #[error("query {key}: error reply: {reply}")]
    ErrorReply { key: String, reply: String },
    #[error("the router's policy {file}: {detail}")]
    Policy { file: String, detail: String },
    #[error("put on {key}: this process has no signing key (every message is signed)")]
    Unsigned { key: String },
}

/// Who this process is on the bus: its signing key (absent for a process that only
/// listens) and the room's trust file (absent for one that never subscribes).
#[derive(Clone, Default)]
pub struct Identity {
    pub signer: Option<Arc<Signer>>,
    pub trust: Option<Arc<Trust>>,
}

impl Identity {
    pub fn new(signer: Option<Signer>, trust: Option<Trust>) -> Identity {
        Identity {
            signer: signer.map(Arc::new),
            trust: trust.map(Arc::new),
        }
    }
}

fn realtime_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// Zenoh's role for this process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ZenohMode {
    /// Routes for its clients: the launcher of each host.
    Router,
    /// Talks directly to the peers and routers it links to (listens for or connects to),
    /// and learns of no others: a fixed topology. (A peer mesh found by gossip deadlocked
    /// in Zenoh 1.10.2.)
    Peer,
    /// Talks only through the router it connects to: every node. Clients never gossip, so
    /// the graph's links do not churn when nodes come and go.
    Client,
}

impl ZenohMode {
    fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Router => "router",
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// How this process joins the Zenoh network.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BusConfig {
    pub mode: ZenohMode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`; `tcp/127.0.0.1:0` picks a port.
    pub listen: Vec<String>,
    /// Endpoints of peers or routers to connect to.
    pub connect: Vec<String>,
    /// Zenoh's low-latency transport (no fragmentation: small messages only, never frames).
    /// A link is low-latency only if both ends offer it. It writes each message through to
    /// the link's socket, so one stuck link stalls the process's every delivery: a router
    /// that dials other hosts offers it on none (docs/clinic.md).
    pub low_latency: bool,
    /// Mutual TLS for `tls/` endpoints: the links between hosts.
    pub tls: Option<TlsFiles>,
    /// Links to other hosts (a router that other hosts' processes join, or such a process):
    /// a silent link is closed within a second on both ends, and a closed one is dialled
    /// again only after the other end has closed it too. (A link is low-latency only if
    /// both ends offer it; a process of another host offers none, so the router queues and
    /// drops what a cut or stalled link cannot take and never blocks on it.)
    pub remote_links: bool,
    /// This process's user on the router it joins (Zenoh's user/password authentication):
    /// a launched router admits only the users of its policy.
    pub credentials: Option<Credentials>,
    /// A router's access policy (docs/clinic.md): who may join it, and what each may do.
    pub policy: Option<RouterPolicy>,
    /// The TCP receive buffer of this process's links, bytes (the kernel caps it at
    /// `net.core.rmem_max`): a process that hears the whole room keeps what arrives while it
    /// waits for a CPU ([`OBSERVER_RECEIVE_BUFFER`]).
    pub receive_buffer: Option<u32>,
}

/// A user and password of Zenoh's user/password authentication.
#[derive(Clone, PartialEq, Eq)]
pub struct Credentials {
    pub user: String,
    pub password: String,
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Credentials({}, <password>)", self.user)
    }
}

/// A router's access policy, as the launcher writes it: the users file (one `user:password`
/// a line, mode 600) and the rules (a JSON object of Zenoh's `access_control`,
/// `low_pass_filter` and `downsampling` sections).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RouterPolicy {
    pub users: std::path::PathBuf,
    pub rules: std::path::PathBuf,
}

/// The certificates of a host's mutual-TLS links (PEM files): the clinic's CA is the only
/// root trusted, and this host's certificate serves both as server and as client.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    pub ca: std::path::PathBuf,
    pub cert: std::path::PathBuf,
    pub key: std::path::PathBuf,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            mode: ZenohMode::Peer,
            listen: vec!["tcp/127.0.0.1:0".to_owned()],
            connect: Vec::new(),
            low_latency: true,
            tls: None,
            remote_links: false,
            credentials: None,
            policy: None,
            receive_buffer: None,
        }
    }
}

/// The TCP receive buffer of a process that hears the whole room (recorder, monitor,
/// launcher): about a second and a half of the demo's room (bus messages and previews,
/// ~2.5 MB/s), so that the kernel's fair server holding its threads for 50 ms, or a slow
/// moment, costs nothing; only after that does the router drop for it (a queued link) or
/// wait on it (the recorder's low-latency link).
pub const OBSERVER_RECEIVE_BUFFER: u32 = 4 << 20;

/// How long a link between hosts may stay silent before it is closed.
const GATEWAY_LEASE_MS: u64 = 1000;

/// How long a router waits for room in a full link's queue for a message it may not drop
/// before it closes that link.
const BLOCKED_LINK_CLOSE_MS: u64 = 100;

fn json_string(text: &str) -> String {
    serde_json::to_string(text).unwrap_or_else(|_| "\"\"".into())
}

impl BusConfig {
    fn to_zenoh(&self) -> Result<zenoh::Config, BusError> {
        let mut config = zenoh::Config::default();
        let json = |v: &Vec<String>| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|source| BusError::Config {
                    key: key.to_owned(),
                    value,
                    source,
                })
        };
        set("mode", format!("\"{}\"", self.mode.as_str()))?;
        // Explicit endpoints only: a Zenoh process listens on all interfaces by default.
        set("listen/endpoints", json(&self.listen))?;
        set("connect/endpoints", json(&self.connect))?;
        // Open returns once connected or after this time; links are retried in the background.
        set("connect/timeout_ms", "3000".into())?;
        set("connect/exit_on_failure", "false".into())?;
        set("scouting/multicast/enabled", "false".into())?;
        // Every process's links are the ones it is told: a router learns no other host's
        // addresses, a peer no other peers (clients never gossip).
        set("scouting/gossip/enabled", "false".into())?;
        if self.low_latency {
            set("transport/unicast/lowlatency", "true".into())?;
            set("transport/unicast/qos/enabled", "false".into())?;
        }
        if self.remote_links {
            // Both ends of a cut link must close it before it is dialled again: an end that
            // still holds the old link takes the new one as its own and then drops both,
            // with the other end's subscriptions, when the old one's lease runs out.
            set("transport/link/tx/lease", GATEWAY_LEASE_MS.to_string())?;
            set("transport/link/tx/keep_alive", "4".into())?;
            set(
                "connect/retry",
                format!(
                    "{{ period_init_ms: {}, period_max_ms: {}, period_increase_factor: 2 }}",
                    2 * GATEWAY_LEASE_MS,
                    4 * GATEWAY_LEASE_MS
                ),
            )?;
        }
        if self.mode == ZenohMode::Router {
            // A queued link that cannot take a message now (a cut or stalled link to another
            // host) drops it at once rather than holding up the router's other deliveries
            // for a millisecond each.
            set(
                "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                "0".into(),
            )?;
            // A message that may not be dropped (a declaration, a query, a reply) waits for
            // room in a full queue, and Zenoh 1.10.2 waits holding the routing tables: the
            // whole room stalls meanwhile (5 s by default). A link that cannot take a batch
            // in this time is closed instead and dialled again.
            set(
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                (BLOCKED_LINK_CLOSE_MS * 1000).to_string(),
            )?;
        }
        if let Some(bytes) = self.receive_buffer {
            set("transport/link/tcp/so_rcvbuf", bytes.to_string())?;
        }
        if let Some(tls) = &self.tls {
            let path = |p: &std::path::Path| json_string(&p.display().to_string());
            set("transport/link/tls/root_ca_certificate", path(&tls.ca))?;
            set("transport/link/tls/listen_certificate", path(&tls.cert))?;
            set("transport/link/tls/listen_private_key", path(&tls.key))?;
            set("transport/link/tls/connect_certificate", path(&tls.cert))?;
            set("transport/link/tls/connect_private_key", path(&tls.key))?;
            // Both ends show a certificate of the clinic's CA; a client names the host it
            // dials, and a link ends when either certificate expires.
            set("transport/link/tls/enable_mtls", "true".into())?;
            set("transport/link/tls/verify_name_on_connect", "true".into())?;
            set("transport/link/tls/close_link_on_expiration", "true".into())?;
        }
        if let Some(credentials) = &self.credentials {
            set("transport/auth/usrpwd/user", json_string(&credentials.user))?;
            set(
                "transport/auth/usrpwd/password",
                json_string(&credentials.password),
            )?;
        }
        if let Some(policy) = &self.policy {
            set(
                "transport/auth/usrpwd/dictionary_file",
                json_string(&policy.users.display().to_string()),
            )?;
            let text = std::fs::read_to_string(&policy.rules).map_err(|e| BusError::Policy {
                file: policy.rules.display().to_string(),
                detail: e.to_string(),
            })?;
            let rules: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text)
                .map_err(|e| BusError::Policy {
                    file: policy.rules.display().to_string(),
                    detail: e.to_string(),
                })?;
            for (key, value) in rules {
                set(&key, value.to_string())?;
            }
        }
        Ok(config)
    }
}

/// This process's Zenoh session, the names of its room and its identity: every message it
/// publishes is sealed with its key, every message it subscribes to is verified against the
/// room's trust file, fresh and in order (messages' `signed`). A clone shares the session.
#[derive(Clone)]
pub struct Bus {
    session: zenoh::Session,
    names: Names,
    identity: Identity,
}

impl Bus {
    pub fn open(config: &BusConfig, names: Names, identity: Identity) -> Result<Bus, BusError> {
        // A link's troubles are Zenoh's to tell: shown when asked for, as on a host being
        // debugged; never by default, for a node's output is its own.
        if std::env::var_os("RUST_LOG").is_some() {
            crate::zenoh_log();
        }
        let session = zenoh::open(config.to_zenoh()?)
            .wait()
            .map_err(|e| BusError::Open {
                listen: config.listen.clone(),
                connect: config.connect.clone(),
                source: e,
            })?;
        Ok(Bus {
            session,
            names,
            identity,
        })
    }

    pub fn names(&self) -> &Names {
        &self.names
    }

    pub fn identity(&self) -> &Identity {
        &self.identity
    }

    pub fn trust(&self) -> Option<&Arc<Trust>> {
        self.identity.trust.as_ref()
    }

    /// An express publisher: small results go out at once, never batched.
    pub fn publisher<M: Message>(&self, topic: &Topic<M>) -> Result<Publisher<M>, BusError> {
        self.declare(
            topic.key(),
            true,
            CongestionControl::Drop,
            Priority::RealTime,
        )
    }

    /// An express publisher whose messages are sealed by `signer` rather than this
    /// process's key: the monitor sends a signed-in operator's commands as that operator.
    pub fn publisher_as<M: Message>(
        &self,
        topic: &Topic<M>,
        signer: Arc<Signer>,
    ) -> Result<Publisher<M>, BusError> {
        let mut publisher = self.publisher(topic)?;
        publisher.signer = Some(signer);
        Ok(publisher)
    }

    /// A publisher for what is not on the gating path (previews): low priority, batched,
    /// dropped rather than queued when the link is busy.
    pub fn background_publisher<M: Message>(
        &self,
        topic: &Topic<M>,
    ) -> Result<Publisher<M>, BusError> {
        self.declare(
            topic.key(),
            false,
            CongestionControl::Drop,
            Priority::DataLow,
        )
    }

    /// A publisher of raw payloads on any key: for the player, which replays recorded bytes.
    pub fn raw_publisher(&self, key: &str) -> Result<Publisher<RawPayload>, BusError> {
        // The player replays recordings: a replayed message is never worth dropping.
        self.declare(key, true, CongestionControl::Block, Priority::Data)
    }

    /// A publisher of raw payloads dropped rather than queued when a link is busy, as the
    /// gating path's are: for tools that flood a link.
    pub fn raw_dropping_publisher(&self, key: &str) -> Result<Publisher<RawPayload>, BusError> {
        self.declare(key, true, CongestionControl::Drop, Priority::Data)
    }

    /// [`Bus::raw_publisher`] sealing with `signer`: the player replays each recorded
    /// message signed as its producer.
    pub fn raw_publisher_as(
        &self,
        key: &str,
        signer: Arc<Signer>,
    ) -> Result<Publisher<RawPayload>, BusError> {
        let mut publisher = self.raw_publisher(key)?;
        publisher.signer = Some(signer);
        Ok(publisher)
    }

    fn declare<M>(
        &self,
        key: &str,
        express: bool,
        congestion: CongestionControl,
        priority: Priority,
    ) -> Result<Publisher<M>, BusError> {
        let publisher = self
            .session
            .declare_publisher(key.to_owned())
            .express(express)
            .congestion_control(congestion)
            .priority(priority)
            .wait()
            .map_err(|e| BusError::Declare {
                what: "publisher",
                key: key.to_owned(),
                source: e,
            })?;
        Ok(Publisher {
            publisher,
            key: key.to_owned(),
            signer: self.identity.signer.clone(),
            seq: Mutex::new(0),
            message: PhantomData,
        })
    }

    /// Calls `on_message` from Zenoh's thread for every sample on `topic` (a key expression,
    /// wildcards allowed) with the sample's key and the message, or why it was refused
    /// (undecodable, unsigned, signed by someone not allowed to publish there, replayed,
    /// out of bounds). `on_message` must not block: hand the message to the node's loop.
    pub fn subscribe<M, F>(&self, topic: &Topic<M>, on_message: F) -> Result<Subscription, BusError>
    where
        M: Message + Send + 'static,
        F: Fn(&str, Result<M, InputError>) + Send + Sync + 'static,
    {
        self.subscribe_accepted(topic, move |key, m| on_message(key, m.map(|a| a.message)))
    }

    /// [`Bus::subscribe`] with the producer and its run id of each accepted message.
    pub fn subscribe_accepted<M, F>(
        &self,
        topic: &Topic<M>,
        on_message: F,
    ) -> Result<Subscription, BusError>
    where
        M: Message + Send + 'static,
        F: Fn(&str, Result<Accepted<M>, InputError>) + Send + Sync + 'static,
    {
        let trust = self.identity.trust.clone();
        // One mark per producer and key for this subscription; the callback is Zenoh's.
        let freshness = Mutex::new(Freshness::new());
        let subscriber = self
            .session
            .declare_subscriber(topic.key().to_owned())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let key = sample.key_expr().as_str();
                let result = match &trust {
                    Some(trust) => match freshness.lock() {
                        Ok(mut freshness) => {
                            trust.accept::<M>(&mut freshness, key, &bytes, realtime_ns())
                        }
                        Err(_) => Err(InputError::Unsealed("poisoned freshness")),
                    },
                    None => Err(InputError::NoTrust),
                };
                on_message(key, result);
            })
            .wait()
            .map_err(|e| BusError::Declare {
                what: "subscriber",
                key: topic.key().to_owned(),
                source: e,
            })?;
        Ok(Subscription {
            _subscriber: subscriber,
        })
    }

    /// Raw samples on any key expression (recorder, summary): key and payload bytes.
    pub fn subscribe_raw<F>(&self, key_expr: &str, on_sample: F) -> Result<Subscription, BusError>
    where
        F: Fn(&str, &[u8]) + Send + Sync + 'static,
    {
        let subscriber = self
            .session
            .declare_subscriber(key_expr.to_owned())
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                on_sample(sample.key_expr().as_str(), &bytes);
            })
            .wait()
            .map_err(|e| BusError::Declare {
                what: "subscriber",
                key: key_expr.to_owned(),
                source: e,
            })?;
        Ok(Subscription {
            _subscriber: subscriber,
        })
    }

    /// Declares that `node` is alive for as long as the token is held.
    pub fn declare_alive(&self, node: &NodeName) -> Result<AliveToken, BusError> {
        let key = self.names.alive(node);
        let token = self
            .session
            .liveliness()
            .declare_token(key.clone())
            .wait()
            .map_err(|e| BusError::Declare {
                what: "liveliness token",
                key,
                source: e,
            })?;
        Ok(AliveToken { _token: token })
    }

    /// Calls `on_change(node, alive)` for every node of the room that appears or vanishes,
    /// starting with those alive now. A killed peer vanishes at once (its link closes); a hung
    /// peer stays "alive" until its lease expires, so this is never a safety timer.
    pub fn watch_alive<F>(&self, on_change: F) -> Result<Subscription, BusError>
    where
        F: Fn(NodeName, bool) + Send + Sync + 'static,
    {
        let key = self.names.alive_all();
        let names = self.names.clone();
        let subscriber = self
            .session
            .liveliness()
            .declare_subscriber(key.clone())
            .history(true)
            .callback(move |sample| {
                if let Some(node) = names.node_of_alive_key(sample.key_expr().as_str()) {
                    on_change(node, sample.kind() == SampleKind::Put);
                }
            })
            .wait()
            .map_err(|e| BusError::Declare {
                what: "liveliness subscriber",
                key,
                source: e,
            })?;
        Ok(Subscription {
            _subscriber: subscriber,
        })
    }

    /// Answers every query on `key` with `body` (the calibration or plan file's text).
    pub fn serve(&self, key: &str, body: Vec<u8>) -> Result<Queryable, BusError> {
        self.serve_with(key, move || body.clone())
    }

    /// Answers every query on `key` with what `answer` makes at that moment (a clock's
    /// reading).
    pub fn serve_with<F>(&self, key: &str, answer: F) -> Result<Queryable, BusError>
    where
        F: Fn() -> Vec<u8> + Send + Sync + 'static,
    {
        self.queryable(key, move |query| {
            let reply_key = query.key_expr().clone();
            // A failed reply only means the asker went away.
            let _ = query.reply(reply_key, answer()).wait();
        })
    }

    fn queryable<F>(&self, key: &str, on_query: F) -> Result<Queryable, BusError>
    where
        F: Fn(zenoh::query::Query) + Send + Sync + 'static,
    {
        let queryable = self
            .session
            .declare_queryable(key.to_owned())
            .callback(on_query)
            .wait()
            .map_err(|e| BusError::Declare {
                what: "queryable",
                key: key.to_owned(),
                source: e,
            })?;
        Ok(Queryable {
            _queryable: queryable,
        })
    }

    /// Queues every query on `key` (a key expression) for a thread of the caller's to
    /// answer, so that slow answers (a file read) never hold up Zenoh's threads; past
    /// `capacity` waiting, a query is refused at once as busy.
    pub fn serve_queue(
        &self,
        key: &str,
        capacity: usize,
    ) -> Result<(Queryable, std::sync::mpsc::Receiver<Request>), BusError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(capacity);
        let queryable = self.queryable(key, move |query| {
            if let Err(std::sync::mpsc::TrySendError::Full(request)) =
                tx.try_send(Request { query })
            {
                request.refuse("busy: too many questions waiting");
            }
        })?;
        Ok((queryable, rx))
    }

    /// Asks for `key` and returns the first answer's bytes.
    pub fn fetch(&self, key: &str, timeout: Duration) -> Result<Vec<u8>, BusError> {
        let replies = self
            .session
            .get(key.to_owned())
            .timeout(timeout)
            .wait()
            .map_err(|source| BusError::Query {
                key: key.to_owned(),
                source,
            })?;
        // The first reply decides.
        let Ok(reply) = replies.recv() else {
            return Err(BusError::NoAnswer {
                key: key.to_owned(),
                timeout,
            });
        };
        match reply.result() {
            Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
            Err(error) => Err(BusError::ErrorReply {
                key: key.to_owned(),
                reply: String::from_utf8_lossy(&error.payload().to_bytes()).into_owned(),
            }),
        }
    }
}

/// The payload type of [`Bus::raw_publisher`]: bytes already encoded (use `put_bytes`).
pub enum RawPayload {}

/// Publishes one message type on one key, each message sealed with this process's key and
/// the next sequence number of this publisher.
pub struct Publisher<M> {
    publisher: zenoh::pubsub::Publisher<'static>,
    key: String,
    signer: Option<Arc<Signer>>,
    /// The last sequence number put; held across the put, so that messages leave in the
    /// order of their numbers when several threads share the publisher (the watchdog's
    /// cameras): a consumer refuses one older than the newest it has.
    seq: Mutex<u64>,
    message: PhantomData<fn(M)>,
}

impl<M: Message> Publisher<M> {
    pub fn put(&self, message: &M) -> Result<(), BusError> {
        self.put_body(&encode(message))
    }
}

impl<M> Publisher<M> {
    /// Seals and puts a message's wire bytes (the player's recorded ones).
    pub fn put_body(&self, body: &[u8]) -> Result<(), BusError> {
        let Some(signer) = &self.signer else {
            return Err(BusError::Unsigned {
                key: self.key.clone(),
            });
        };
        let mut seq = self.seq.lock().unwrap_or_else(|e| e.into_inner());
        *seq += 1;
        let sealed = signer.seal(&self.key, *seq, realtime_ns(), body);
        self.put_bytes(sealed)
    }

    /// Puts raw bytes: for the player and for tests that inject garbage.
    pub fn put_bytes(&self, bytes: Vec<u8>) -> Result<(), BusError> {
        self.publisher.put(bytes).wait().map_err(|e| BusError::Put {
            key: self.key.clone(),
            source: e,
        })
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    /// Whether anyone on the bus subscribes to this key now, as far as this session has
    /// heard: work done only for a reader (a preview) is skipped without one. A status Zenoh
    /// cannot give counts as a reader.
    pub fn has_subscribers(&self) -> bool {
        self.publisher
            .matching_status()
            .wait()
            .map_or(true, |status| status.matching())
    }
}

/// Keeps a subscription open; dropping it unsubscribes.
pub struct Subscription {
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

/// Keeps a liveliness token declared; dropping it withdraws it.
pub struct AliveToken {
    _token: zenoh::liveliness::LivelinessToken,
}

/// One query waiting for its answer ([`Bus::serve_queue`]).
pub struct Request {
    query: zenoh::query::Query,
}

impl Request {
    /// The key it asked for.
    pub fn key(&self) -> &str {
        self.query.key_expr().as_str()
    }

    pub fn answer(self, bytes: Vec<u8>) {
        let key = self.query.key_expr().clone();
        // A failed reply only means the asker went away.
        let _ = self.query.reply(key, bytes).wait();
    }

    /// Answers with an error the asker reads as text.
    pub fn refuse(self, why: &str) {
        let _ = self.query.reply_err(why.to_owned()).wait();
    }
}

/// Keeps a queryable declared.
pub struct Queryable {
    _queryable: zenoh::query::Queryable<()>,
}
