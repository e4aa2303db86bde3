//! The monitor's loop: the room's every message into the feed, the page served over HTTP
//! until shutdown, health four times a second.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use serde_json::{Value, json};

use nodekit::{NodeContext, Shutdown};

use crate::{feed, review, web};

pub fn run(
    context: &NodeContext,
    http: SocketAddr,
    tls: Option<(PathBuf, PathBuf)>,
    accounts: Option<accounts::Accounts>,
    recordings: PathBuf,
    runs: crate::session::Sessions,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let node = context.name.as_str().to_owned();
    let files = files(context);
    let trust = context.bus.trust().cloned();
    let reporter = nodekit::HealthReporter::new(&context.bus, &context.name)?;
    let feed = Arc::new(feed::Feed::new(
        context.names.clone(),
        trust.clone(),
        Some(reporter),
    ));
    let on_sample = feed.clone();
    let _everything = context
        .bus
        .subscribe_raw(&context.names.everything(), move |key, bytes| {
            on_sample.on_sample(key, bytes)
        })?;
    // Says when the room's gate falls silent here and when it is heard again: a cut link, a
    // stopped arbiter, or a link dropping everything it carries, as Zenoh's did before
    // patches/zenoh-transport (docs/clinic.md), show in the monitor's log.
    let watched = feed.clone();
    std::thread::Builder::new()
        .name("gate-silence".into())
        .spawn(move || {
            let mut silent = false;
            while !shutdown.requested() {
                std::thread::sleep(Duration::from_millis(250));
                let silence = watched.gate_silence();
                if !silent && silence >= SILENCE_LOGGED {
                    eprintln!(
                        "monitor: no gate message for {:.1} s",
                        silence.as_secs_f64()
                    );
                    silent = true;
                } else if silent && silence < SILENCE_LOGGED {
                    eprintln!("monitor: gate messages again");
                    silent = false;
                }
            }
        })?;
    let on_alive = feed.clone();
    let _alive = context
        .bus
        .watch_alive(move |node, alive| on_alive.on_alive(node, alive))?;
    let app = Arc::new(web::App {
        room: context.names.room().clone(),
        node,
        feed,
        files,
        trust,
        accounts: accounts.map(Arc::new),
        bus: context.bus.clone(),
        events: context.bus.publisher(&context.names.events())?,
        sessions: Mutex::new(Default::default()),
        // The recorder's closed recordings, wherever it runs: its index is sealed, so only
        // with the trust file.
        reviews: review::Reviews::new(
            recordings,
            context.bus.trust().map(|_| review::Remote {
                bus: context.bus.clone(),
                names: context.names.clone(),
            }),
        ),
        open_view: http.ip().is_loopback(),
        https: tls.is_some(),
        failures: Mutex::new(Default::default()),
        runs,
    });
    let acceptor = match &tls {
        Some((cert, key)) => Some(tls_acceptor(cert, key)?),
        None => None,
    };

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("monitor-http")
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(http)
            .await
            .with_context(|| format!("monitor: cannot listen on http://{http}"))?;
        let address = listener.local_addr()?;
        let health = app.feed.clone();
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(Duration::from_millis(250)).await;
                if let Err(e) = health.report_health() {
                    eprintln!("monitor: health not published: {e}");
                }
            }
        });
        let scheme = if acceptor.is_some() { "https" } else { "http" };
        println!("monitor: {scheme}://{address}/ (room {})", app.room);
        let stop = async move {
            while !shutdown.requested() {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        };
        let router = web::router(app);
        match acceptor {
            Some(acceptor) => axum::serve(
                TlsListener {
                    tcp: listener,
                    acceptor,
                },
                router,
            )
            .with_graceful_shutdown(stop)
            .await
            .context("monitor: web server"),
            None => axum::serve(listener, router)
                .with_graceful_shutdown(stop)
                .await
                .context("monitor: web server"),
        }
    })
}

/// A gate silent this long is logged.
const SILENCE_LOGGED: Duration = Duration::from_secs(3);

/// The page's TLS: this host's certificate chain and key (the clinic's PKI, or the
/// hospital's), TLS 1.2 and 1.3 of rustls with ring.
fn tls_acceptor(
    cert: &std::path::Path,
    key: &std::path::Path,
) -> anyhow::Result<tokio_rustls::TlsAcceptor> {
    use tokio_rustls::rustls;
    let file =
        std::fs::File::open(cert).with_context(|| format!("--tls-cert {}", cert.display()))?;
    let chain = rustls_pemfile::certs(&mut std::io::BufReader::new(file))
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("--tls-cert {}: not PEM certificates", cert.display()))?;
    anyhow::ensure!(
        !chain.is_empty(),
        "--tls-cert {}: no certificate",
        cert.display()
    );
    let key_text = nodekit::read_private(key).context("--tls-key")?;
    let private = rustls_pemfile::private_key(&mut key_text.as_bytes())
        .with_context(|| format!("--tls-key {}: not a PEM private key", key.display()))?
        .with_context(|| format!("--tls-key {}: no private key", key.display()))?;
    // ring: the provider zenoh's TLS links already build (aws-lc-rs, which adds the
    // post-quantum key exchange, is not part of this build).
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let mut config = rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(chain, private)
        .with_context(|| {
            format!(
                "--tls-key {}: not the key of {}",
                key.display(),
                cert.display()
            )
        })?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}

/// The page's listener over TLS: a handshake that fails or takes longer than 5 s is dropped
/// (and holds up the next client's no longer).
struct TlsListener {
    tcp: tokio::net::TcpListener,
    acceptor: tokio_rustls::TlsAcceptor,
}

impl axum::serve::Listener for TlsListener {
    type Io = tokio_rustls::server::TlsStream<tokio::net::TcpStream>;
    type Addr = std::net::SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            let (stream, address) = match self.tcp.accept().await {
                Ok(accepted) => accepted,
                Err(_) => {
                    // Out of file descriptors, say: a later accept may do.
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            };
            let handshake = self.acceptor.accept(stream);
            if let Ok(Ok(tls)) = tokio::time::timeout(Duration::from_secs(5), handshake).await {
                return (tls, address);
            }
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        self.tcp.local_addr()
    }
}

/// The calibration and plan in force, from the files given or the launcher's queryables.
fn files(context: &NodeContext) -> Value {
    let fetch = |key: String, what: &str| match context.bus.fetch(&key, Duration::from_secs(2)) {
        Ok(bytes) => Some(String::from_utf8_lossy(&bytes).into_owned()),
        Err(e) => {
            eprintln!("monitor: no {what} from the room ({e})");
            None
        }
    };
    let calibration = context.calibration.clone().or_else(|| {
        let text = fetch(context.names.calibration(), "calibration")?;
        calibration::Calibration::parse(&text, "the room's calibration")
            .map_err(|e| eprintln!("monitor: {e}"))
            .ok()
    });
    let plan = context.plan.clone().or_else(|| {
        let text = fetch(context.names.plan(), "plan")?;
        calibration::plan::Plan::parse(&text, "the room's plan")
            .map_err(|e| eprintln!("monitor: {e}"))
            .ok()
    });
    json!({
        "calibration_id": calibration.as_ref().map(|c| c.id().to_string()),
        "geometry": calibration.as_ref().map(feed::geometry_json),
        "plan_id": plan.as_ref().map(|p| p.id().to_string()),
        "plan": plan.as_ref().map(|p| json!({
            "tolerance_mm": p.tolerance_mm,
            "tolerance_deg": p.tolerance_deg,
            "settle_ms": p.settle_ms,
            "required_nodes": p.required_nodes,
        })),
    })
}
