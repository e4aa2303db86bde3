//! `detector`: one camera's frames in (iceoryx2), pupil, glints and torsion out (Zenoh).
//! `eyegate detect` runs the same method over image files.

use std::time::Duration;

use anyhow::Context;
use clap::Parser;

mod pace;

use messages::{CameraId, Features, FrameStamp, HealthState, Missing, MissingReason};
use nodekit::{HealthReporter, NodeArgs, NodeContext, Shutdown, realtime_ns};
use pace::Pace;
use pupil::{Detector, Image, Settings};
use transport::{Aoi, FrameSubscriber, FrameWait};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate detector node: pupil, glints and iris torsion of one camera's frames"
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
    /// Previews for the control room on `preview/<cam>` per second (0: none).
    #[arg(long, default_value_t = 10.0)]
    preview_hz: f64,
    /// Full-frame pixels per preview pixel (each side).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=32))]
    preview_scale: u32,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.check_args {
        return Ok(());
    }
    node(&cli, cli.camera)
}

fn node(cli: &Cli, camera: CameraId) -> anyhow::Result<()> {
    let (args, aoi) = (&cli.node, cli.aoi);
    let shutdown = Shutdown::install();
    let context = NodeContext::open(args, &format!("detector-{camera}"))?;
    let geometry = aoi.geometry();
    let mut frames = FrameSubscriber::open(context.ipc_node()?, &context.names, camera, geometry)
        .with_context(|| format!("detector {camera}: frame channel"))?;
    let topic = context.names.features(camera);
    let publisher = context
        .bus
        .publisher(&topic)
        .with_context(|| format!("detector {camera}: {}", topic.key()))?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let (width, height) = (geometry.width_px as usize, geometry.height_px as usize);
    let mut previews = nodekit::preview::Previewer::start(
        context
            .bus
            .background_publisher(&context.names.preview(camera))?,
        camera,
        (width, height, width),
        cli.preview_hz,
        cli.preview_scale as usize,
    );
    let mut detector = Detector::new(
        Settings::default(),
        context.calibration.as_ref(),
        camera.index(),
    );
    // The arbiter's reference epoch (signed by it alone) re-takes the torsion reference;
    // every sample says which epoch it is measured against.
    let announced = nodekit::ReferenceWatch::open(&context)?;
    let mut epoch = 0u64;
    let mut bad_frames = 0u64;
    let mut pace = Pace::new();

    while !shutdown.requested() {
        let wanted = announced.epoch();
        if wanted != epoch {
            detector.set_reference();
            epoch = wanted;
        }
        match frames.wait_newest(Duration::from_millis(20))? {
            FrameWait::Timeout | FrameWait::Interrupted => {}
            FrameWait::Frame { frame, skipped } => {
                health.skipped_frames += skipped;
                let started = realtime_ns();
                let header = *frame.header();
                if !pace.wants(header.frame_id, header.capture_ns) {
                    health.skipped_frames += 1;
                    continue;
                }
                let offset = [f64::from(header.offset_x_px), f64::from(header.offset_y_px)];
                let detection = Image::new(frame.pixels(), width, height)
                    .map(|image| detector.detect(&image, offset));
                let produced_ns = realtime_ns();
                let stamp = FrameStamp {
                    frame_id: header.frame_id,
                    capture_ns: header.capture_ns,
                    frame_published_ns: header.published_ns,
                };

                pace.processed(produced_ns - started);
                let processing_ns = (produced_ns - started).clamp(0, i64::from(u32::MAX)) as u32;
                let (pupil, glints, glints_missing, torsion) = match detection {
                    Some(d) => (d.pupil, d.glints, d.glints_missing, d.torsion),
                    None => {
                        bad_frames += 1;
                        let bad = MissingReason::BadFrame;
                        (
                            Missing::Missing(bad),
                            Vec::new(),
                            Some(bad),
                            Missing::Missing(bad),
                        )
                    }
                };
                let features = Features {
                    camera,
                    stamp,
                    produced_ns,
                    processing_ns,
                    calibration_id: header.calibration(),
                    pupil,
                    glints,
                    glints_missing,
                    torsion,
                    reference_epoch: epoch,
                };
                publisher.put(&features)?;
                // After the result is out, so a preview's copy never delays it.
                if let Some(previews) = previews.as_mut() {
                    previews.offer(
                        stamp,
                        [header.offset_x_px, header.offset_y_px],
                        frame.pixels(),
                        produced_ns,
                    );
                }
                drop(frame);
                health.handled(produced_ns - header.capture_ns);
            }
        }
        let skipped = health.skipped_frames;
        let state = if bad_frames > 0 {
            HealthState::Degraded
        } else {
            HealthState::Ok
        };
        let stride = pace.stride();
        health.maybe_report(realtime_ns(), state, || {
            format!(
                "{skipped} frames skipped, {bad_frames} bad frames, processing 1 frame in {stride}"
            )
        })?;
    }
    Ok(())
}
