//! The watchdog's loop: a thread per camera runs `eyewatch` on every newest frame and reports
//! a camera silent for two frame periods as stalled; the main thread reports health.

use std::time::{Duration, Instant};

use anyhow::Context;

use eyewatch::{EyeWatch, Settings};
use messages::{CalibrationId, CameraId, FrameStamp, HealthState, Motion};
use nodekit::{HealthReporter, NodeContext, Shutdown, realtime_ns};
use transport::{Aoi, FrameGeometry, FrameSubscriber, FrameWait, Publisher};

pub fn run(
    context: &NodeContext,
    frame_period_ms: f64,
    aoi: Aoi,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let publisher = context.bus.publisher(&context.names.motion())?;
    let stall_after = Duration::from_secs_f64(2.0 * frame_period_ms / 1000.0);
    let geometry = aoi.geometry();
    // One thread per camera: the two streams are independent and must not delay each other.

    std::thread::scope(|scope| {
        let workers: Vec<_> = CameraId::BOTH
            .into_iter()
            .map(|camera| {
                let publisher = &publisher;
                scope.spawn(move || {
                    let settings = Settings::for_camera(
                        context.calibration.as_ref(),
                        camera.index(),
                        frame_period_ms / 1000.0,
                    );
                    watch(
                        context,
                        camera,
                        publisher,
                        geometry,
                        settings,
                        stall_after,
                        shutdown,
                    )
                })
            })
            .collect();
        let mut health = HealthReporter::new(&context.bus, &context.name)?;
        while !shutdown.requested() && workers.iter().all(|w| !w.is_finished()) {
            std::thread::sleep(Duration::from_millis(50));
            health.maybe_report(realtime_ns(), HealthState::Ok, String::new)?;
        }
        for worker in workers {
            match worker.join() {
                Ok(result) => result?,
                Err(_) => anyhow::bail!("watchdog: a camera thread panicked"),
            }
        }
        Ok(())
    })
}

fn watch(
    context: &NodeContext,
    camera: CameraId,
    publisher: &Publisher<Motion>,
    geometry: FrameGeometry,
    settings: Settings,
    stall_after: Duration,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let mut frames = FrameSubscriber::open(context.ipc_node()?, &context.names, camera, geometry)
        .with_context(|| format!("watchdog {camera}: frame channel"))?;
    let mut eye = EyeWatch::new(
        settings,
        geometry.width_px as usize,
        geometry.height_px as usize,
    );
    let mut last: Option<(FrameStamp, CalibrationId)> = None;
    let mut stalled = false;
    // Two periods from when the last frame arrived (or the last stall report), by this
    // process's clock: the time spent on that frame counts against the deadline.
    let mut deadline = Instant::now() + stall_after;
    while !shutdown.requested() {
        let left = deadline.saturating_duration_since(Instant::now());
        match frames.wait_newest(left)? {
            FrameWait::Frame { frame, .. } => {
                deadline = Instant::now() + stall_after;
                let header = *frame.header();
                let verdict = eye.step(header.frame_id, frame.pixels());
                drop(frame);
                let stamp = FrameStamp {
                    frame_id: header.frame_id,
                    capture_ns: header.capture_ns,
                    frame_published_ns: header.published_ns,
                };
                if stalled {
                    eprintln!(
                        "watchdog: camera {camera} streams again (frame {})",
                        header.frame_id
                    );
                }
                stalled = false;
                last = Some((stamp, header.calibration()));
                publisher.put(&verdict.motion(
                    camera,
                    stamp,
                    header.calibration(),
                    realtime_ns(),
                ))?;
            }
            FrameWait::Interrupted => {}
            FrameWait::Timeout => {
                // Reported once per stall and again each stall period while it lasts.
                deadline = Instant::now() + stall_after;
                if let Some((stamp, calibration)) = last {
                    let produced_ns = realtime_ns();
                    publisher.put(&eyewatch::stalled(camera, stamp, calibration, produced_ns))?;
                    if !stalled {
                        eprintln!(
                            "watchdog: camera {camera} stalled: no frame for {:.1} ms since frame {} (limit {stall_after:?})",
                            (produced_ns - stamp.frame_published_ns) as f64 / 1e6,
                            stamp.frame_id
                        );
                    }
                    stalled = true;
                }
            }
        }
    }
    Ok(())
}
