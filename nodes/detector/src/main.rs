//! `detector`: turns one camera's frames into pupil and glint features.

mod skeleton;

use std::time::Duration;

use anyhow::Context;
use clap::Parser;

use messages::{CameraId, Features, FrameStamp, HealthState};
use nodekit::{HealthReporter, NodeArgs, NodeContext, Shutdown, realtime_ns};
use transport::{Aoi, FrameSubscriber, FrameWait};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate detector node: pupil and glints of one camera's frames"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Which camera's frames to process.
    #[arg(long)]
    camera: CameraId,
    /// The camera's area of interest (must match the camera node's `--aoi`).
    #[arg(long, default_value = "1280x1024")]
    aoi: Aoi,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let camera = cli.camera;
    let context = NodeContext::open(&cli.node, &format!("detector-{camera}"))?;
    let mut frames = FrameSubscriber::open(
        context.ipc_node()?,
        &context.names,
        camera,
        cli.aoi.geometry(),
    )
    .with_context(|| format!("detector {camera}: frame channel"))?;
    let topic = context.names.features(camera);
    let publisher = context
        .bus
        .publisher(&topic)
        .with_context(|| format!("detector {camera}: {}", topic.key()))?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let mut detector = skeleton::Detector::new(cli.aoi.geometry());
    let mut last_cleanup_ns = realtime_ns();

    while !shutdown.requested() {
        let now = realtime_ns();
        if now - last_cleanup_ns > 1_000_000_000 {
            frames.cleanup_dead_peers();
            last_cleanup_ns = now;
        }
        match frames.wait_newest(Duration::from_millis(20))? {
            FrameWait::Timeout => {}
            FrameWait::Frame { frame, skipped } => {
                health.skipped_frames += skipped;
                let started = realtime_ns();
                let header = *frame.header();
                let mut found = detector.step(frame.pixels());
                found.shift([f64::from(header.offset_x_px), f64::from(header.offset_y_px)]);
                drop(frame);
                let produced_ns = realtime_ns();
                let features = Features {
                    camera,
                    stamp: FrameStamp {
                        frame_id: header.frame_id,
                        capture_ns: header.capture_ns,
                        frame_published_ns: header.published_ns,
                    },
                    produced_ns,
                    processing_ns: (produced_ns - started).clamp(0, u32::MAX as i64) as u32,
                    calibration_id: header.calibration(),
                    pupil: found.pupil,
                    glints: found.glints,
                    glints_missing: found.glints_missing,
                    torsion: found.torsion,
                };
                publisher.put(&features)?;
                health.handled(produced_ns - header.capture_ns);
            }
        }
        let skipped = health.skipped_frames;
        health.maybe_report(realtime_ns(), HealthState::Ok, || {
            format!("{skipped} frames skipped")
        })?;
    }
    Ok(())
}
