//! `fake-gv-camera`: the synthetic rig's view of one camera served as a GigE Vision camera
//! (aravis' fake camera, in process) on a loopback address, so a graph runs on realistic eye
//! images through the real driver path: `camera --backend aravis --device SERIAL`.
//!
//! Each frame shows the rig at the instant of its place on the shared clock's trigger grid
//! (`--fps`), as the sim backend's frames do, so two fake cameras in step show one eye.

use std::time::Duration;

use clap::Parser;

use camera::sim::{SimEye, SimSettings};
use messages::CameraId;
use nodekit::{Shutdown, realtime_ns};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "The synthetic rig's camera served as a GigE Vision camera on a loopback address"
)]
struct Cli {
    /// Which camera of the rig.
    #[arg(long)]
    camera: CameraId,
    /// Address to answer on: its own per camera (two fake cameras on one address clash on
    /// the GigE Vision control port), e.g. 127.0.0.2; it must be an address of `lo`.
    #[arg(long)]
    address: String,
    /// The camera's serial number.
    #[arg(long)]
    serial: String,
    /// Scenario of the synthetic rig.
    #[arg(long, default_value = "treatment")]
    scenario: String,
    /// Seconds of the scenario pre-rendered from each --loop-start-s and served in a loop.
    #[arg(long, default_value_t = 0.3)]
    loop_s: f64,
    #[arg(long, value_delimiter = ',', default_value = "13.5")]
    loop_start_s: Vec<f64>,
    /// The trigger grid the frames are painted for (the camera node's --fps).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Exposure time the rig renders with, microseconds.
    #[arg(long, default_value_t = 2000)]
    exposure_us: u32,
    /// Stream packets dropped on purpose, per thousand.
    #[arg(long, default_value_t = 0.0)]
    lost_per_thousand: f64,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let shutdown = Shutdown::install();
    let eye = SimEye::new(&SimSettings {
        camera: cli.camera,
        scenario: cli.scenario.clone(),
        seed: 1,
        fps: cli.fps,
        exposure_us: cli.exposure_us,
        loop_s: cli.loop_s,
        loop_start_s: cli.loop_start_s.clone(),
        aoi: transport::Aoi::FULL,
        turned_deg: 0.0,
    })?;
    let period_ns = (1e9 / cli.fps).round() as i64;
    let frame_bytes = {
        let g = transport::Aoi::FULL.geometry();
        g.width_px as usize * g.height_px as usize
    };
    let mut eye = eye;
    let fill = Box::new(move |_frame: u64, _w: u32, _h: u32, pixels: &mut [u8]| {
        if pixels.len() == frame_bytes {
            let now = realtime_ns();
            eye.fill((now / period_ns) as u64, now, pixels);
        } else {
            // Another area of interest than the rig's full frame: mid grey.
            pixels.fill(128);
        }
    });
    let fake = genicam::FakeCamera::start(&cli.address, &cli.serial, fill)?;
    fake.set_lost_ratio(cli.lost_per_thousand / 1000.0);
    println!(
        "fake-gv-camera: {} camera of scenario {:?} as GigE Vision camera {} on {}",
        cli.camera, cli.scenario, cli.serial, cli.address
    );
    while !shutdown.requested() {
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(fake);
    Ok(())
}
