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
    recordings: PathBuf,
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
        bus: context.bus.clone(),
        events: context.bus.publisher(&context.names.events())?,
        sessions: Mutex::new(Default::default()),
        reviews: review::Reviews::new(recordings),
    });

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
        println!("monitor: http://{address}/ (room {})", app.room);
        let stop = async move {
            while !shutdown.requested() {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        };
        axum::serve(listener, web::router(app))
            .with_graceful_shutdown(stop)
            .await
            .context("monitor: web server")
    })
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
