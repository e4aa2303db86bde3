//! The detector's loop: the newest frame of its camera from shared memory, the pupil, glints
//! and torsion out on the bus, a preview now and then off the real-time thread.

use std::time::Duration;

use anyhow::Context;

use messages::{CameraId, FrameStamp, HealthState};
use nodekit::{HealthReporter, NodeContext, Shutdown, realtime_ns};
use pupil::{Detector, Image, Settings};
use transport::{Aoi, FrameSubscriber, FrameWait};

use crate::pace::Pace;

/// What the arguments say.
pub struct Config {
    pub camera: CameraId,
    pub aoi: Aoi,
    /// Previews per second (0: none) and full-frame pixels per preview pixel.
    pub preview_hz: f64,
    pub preview_scale: usize,
}

pub fn run(context: &NodeContext, config: &Config, shutdown: Shutdown) -> anyhow::Result<()> {
    let (camera, aoi) = (config.camera, config.aoi);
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
        config.preview_hz,
        config.preview_scale,
    );
    let mut detector = Detector::new(
        Settings::default(),
        context.calibration.as_ref(),
        camera.index(),
    );
    // The arbiter's reference epoch (signed by it alone) re-takes the torsion reference;
    // every sample says which epoch it is measured against.
    let announced = nodekit::ReferenceWatch::open(context)?;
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
                if detection.is_none() {
                    bad_frames += 1;
                }
                let origin = pupil::Origin {
                    camera,
                    stamp,
                    calibration_id: header.calibration(),
                    reference_epoch: epoch,
                };
                let features = pupil::features(&origin, detection, produced_ns, processing_ns);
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
        let state = HealthState::degraded_if(bad_frames > 0);
        let stride = pace.stride();
        health.maybe_report(realtime_ns(), state, || {
            format!(
                "{skipped} frames skipped, {bad_frames} bad frames, processing 1 frame in {stride}"
            )
        })?;
    }
    Ok(())
}
