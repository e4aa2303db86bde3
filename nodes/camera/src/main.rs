//! `camera`: publishes one camera's frames to iceoryx2 shared memory and its state to Zenoh.

use camera::{aravis_backend, node, pacing, sim};

use anyhow::Context;
use clap::Parser;

use messages::CameraId;
use nodekit::{NodeArgs, NodeContext, Shutdown};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate camera node: frames into shared memory at the trigger rate"
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Which camera of the stereo pair.
    #[arg(long)]
    camera: CameraId,
    /// Frame source.
    #[arg(long, value_enum, default_value_t = Backend::Sim)]
    backend: Backend,
    /// Scenario of the synthetic rig: a built-in name (treatment, fixation, saccades, blinks,
    /// pursuit, half_closed, head_shift, torsion, dilation) or a scenario .toml file.
    #[arg(long, default_value = "treatment")]
    scenario: String,
    /// Sensor noise seed of the synthetic rig.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// sim: this camera turned by DEG about its own vertical axis since the rig's
    /// calibration (a bumped camera, which reports the calibration it was calibrated as:
    /// what `eyegate calibrate check` and a session's QA must catch).
    #[arg(
        long,
        value_name = "DEG",
        default_value_t = 0.0,
        allow_hyphen_values = true
    )]
    sim_turned_deg: f64,
    /// Pre-render this many seconds of the scenario from each --loop-start-s and stream them
    /// in a loop (0 = render every frame live, which this machine cannot do at 224 fps).
    #[arg(long, default_value_t = 0.0)]
    loop_s: f64,
    /// Scenario times where the loop's excerpts start, seconds, e.g. 13.8,26.8: the excerpts
    /// play one after another.
    #[arg(long, value_delimiter = ',', default_value = "0", value_parser = parse_start)]
    loop_start_s: Vec<f64>,
    /// Trigger rate, frames per second (1 to 1000).
    #[arg(long, default_value_t = 224.0, value_parser = parse_fps)]
    fps: f64,
    /// Area of interest: 1280x1024 (full frame) or e.g. 640x480+320+272 for up to 1000 fps.
    #[arg(long, default_value = "1280x1024")]
    aoi: transport::Aoi,
    /// Exposure time in microseconds.
    #[arg(long, default_value_t = 2000)]
    exposure_us: u32,
    /// Wait (at most 10 s) until this many nodes subscribe to the frames before the first
    /// one, so that no consumer (the recorder above all) misses the start.
    #[arg(long, default_value_t = 0)]
    wait_subscribers: usize,
    /// aravis: the camera, by serial number, aravis device id (`eyegate cameras list` lists
    /// them) or a GigE Vision camera's IP address.
    #[arg(long, required_if_eq("backend", "aravis"))]
    device: Option<String>,
    /// aravis: what starts an exposure: `free` (the camera's own frame rate, no stereo
    /// synchronisation), a hardware line such as `Line0` (the shared trigger, rising edge),
    /// or `software`.
    #[arg(long, default_value = "free")]
    trigger: String,
    /// aravis: gain in dB (the camera's own when not given).
    #[arg(long)]
    gain_db: Option<f64>,
    /// aravis: the output line that drives this camera's LED (LineSelector), e.g. `Line1`.
    #[arg(long)]
    strobe_line: Option<String>,
    /// aravis: what drives the strobe line (LineSource): `ExposureActive`, or a timer such as
    /// `Timer1Active` with --strobe-duration-us for a shorter pulse.
    #[arg(long, default_value = "ExposureActive", requires = "strobe_line")]
    strobe_source: String,
    /// aravis: the strobe pulse with a timer source (TimerDuration), microseconds.
    #[arg(long, requires = "strobe_line")]
    strobe_duration_us: Option<f64>,
    /// aravis: buffers in the stream's pool.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u32).range(2..=256))]
    buffers: u32,
    /// aravis: no frame for this many seconds and the camera is taken as gone (and looked
    /// for again every second).
    #[arg(long, default_value_t = 1.0)]
    lost_after_s: f64,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum Backend {
    /// The synthetic stereo eye rig (no hardware needed).
    Sim,
    /// A GigE Vision or USB3 Vision camera through aravis (GenICam).
    Aravis,
}

fn parse_start(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(t) if t.is_finite() && t >= 0.0 => Ok(t),
        Ok(t) => Err(format!("{t} is not a scenario time (seconds, 0 or more)")),
        Err(_) => Err(format!("{text:?} is not a number")),
    }
}

fn parse_fps(text: &str) -> Result<f64, String> {
    let fps: f64 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number"))?;
    if (1.0..=1000.0).contains(&fps) {
        Ok(fps)
    } else {
        Err(format!("{fps} is outside 1..=1000 frames per second"))
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.backend == Backend::Aravis {
        if cli.node.check_args {
            return Ok(());
        }
        return aravis(&cli);
    }
    if cli.node.check_args {
        // An unknown scenario is a bad value of the launch file: refuse it before starting.
        let scenario = rig::Scenario::load(&cli.scenario).map_err(|e| {
            anyhow::anyhow!(
                "invalid value '{}' for '--scenario <SCENARIO>': {e}",
                cli.scenario
            )
        })?;
        if cli.loop_s > 0.0
            && let Some(late) = cli
                .loop_start_s
                .iter()
                .find(|&&t| t + cli.loop_s > scenario.duration_s)
        {
            anyhow::bail!(
                "invalid value '{late}' for '--loop-start-s': the excerpt {late}..{:.3} s runs past the end of scenario {:?} ({} s)",
                late + cli.loop_s,
                cli.scenario,
                scenario.duration_s
            );
        }
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, &format!("camera-{}", cli.camera))?;
    let eye = sim::SimEye::new(&sim::SimSettings {
        camera: cli.camera,
        scenario: cli.scenario.clone(),
        seed: cli.seed,
        fps: cli.fps,
        exposure_us: cli.exposure_us,
        loop_s: cli.loop_s,
        loop_start_s: cli.loop_start_s.clone(),
        aoi: cli.aoi,
        turned_deg: cli.sim_turned_deg,
    })
    .with_context(|| format!("camera {}: scenario {:?}", cli.camera, cli.scenario))?;
    if let Some(calibration) = &context.calibration
        && calibration.id() != eye.calibration_id()
    {
        eprintln!(
            "camera {}: warning: --calibration (id {}) is not the rig's true calibration (id {}); the arbiter will refuse these frames",
            cli.camera,
            calibration.id(),
            eye.calibration_id()
        );
    }
    let mut source = pacing::Paced::new(eye, cli.fps, cli.exposure_us);
    node::run(&context, node_settings(&cli), &mut source, shutdown)
}

fn node_settings(cli: &Cli) -> node::Settings {
    node::Settings {
        camera: cli.camera,
        wait_subscribers: cli.wait_subscribers,
    }
}

fn aravis(cli: &Cli) -> anyhow::Result<()> {
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, &format!("camera-{}", cli.camera))?;
    let trigger = match cli.trigger.as_str() {
        "free" => genicam::Trigger::Free,
        "software" => genicam::Trigger::Software,
        line => genicam::Trigger::Line(line.to_owned()),
    };
    let strobe = cli.strobe_line.as_ref().map(|line| genicam::Strobe {
        line: line.clone(),
        source: cli.strobe_source.clone(),
        duration_us: cli.strobe_duration_us,
    });
    let aoi = cli.aoi;
    let mut source = aravis_backend::Camera::new(aravis_backend::Settings {
        camera: cli.camera,
        device: cli.device.clone().unwrap_or_default(),
        aoi,
        config: genicam::Configuration {
            width_px: aoi.width_px,
            height_px: aoi.height_px,
            offset_x_px: aoi.offset_x_px,
            offset_y_px: aoi.offset_y_px,
            fps: cli.fps,
            exposure_us: f64::from(cli.exposure_us),
            gain_db: cli.gain_db,
            trigger,
            strobe,
        },
        buffers: cli.buffers as usize,
        lost_after: std::time::Duration::from_secs_f64(cli.lost_after_s.max(0.05)),
        calibration: context.calibration_id(),
    });
    node::run(&context, node_settings(cli), &mut source, shutdown)
}
