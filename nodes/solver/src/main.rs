//! `solver`: pairs both cameras' features by frame_id and publishes the eye pose, or solves
//! detector output offline (`solver solve`).

use std::io::BufReader;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};

use calibration::Calibration;
use calibration::plan::Plan;
use messages::{CameraId, Features, HealthState};
use nodekit::{HealthReporter, NodeArgs, NodeContext, Shutdown, realtime_ns};
use solver::pairing::Pairing;
use solver::solve::{OpticsSource, Settings, Solver};
use solver::stereo::Vec3;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate gaze solver node: stereo eye pose from both detectors",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Offline>,
    #[command(flatten)]
    node: NodeArgs,
}

#[derive(Subcommand, Debug)]
enum Offline {
    /// Solve `detector detect` output: one JSON line per frame with corneal centre, pupil
    /// centre, optic axis, torsion, tumour, uncertainty and conditioning, or the reason there
    /// is no pose. Input: --left and --right files paired line by line, or standard input
    /// with one `{"left": LINE, "right": LINE}` per frame.
    Solve {
        /// The rig's calibration file.
        #[arg(long)]
        calibration: PathBuf,
        /// The treatment plan (tumour position); default: the demo's tumour.
        #[arg(long)]
        plan: Option<PathBuf>,
        /// `detector detect --camera left` output.
        #[arg(long, requires = "right")]
        left: Option<PathBuf>,
        /// `detector detect --camera right` output.
        #[arg(long, requires = "left")]
        right: Option<PathBuf>,
    },
    /// The sensitivity report of a rig (thesis ch. 5): κ(M2), θ and the amplification
    /// factors, Monte-Carlo σ(‖c‖) and optic-axis error against perturbations of each LED
    /// and camera coordinate, and the optic-axis error (linear and refined) against the
    /// gaze's elevation out of the cameras' baseline plane. Prints the figures and writes the
    /// curves as SVG.
    Sensitivity {
        /// A rig layout of the synthetic rig (default, thesis): its calibration, eye and
        /// fixation light.
        #[arg(long, conflicts_with = "calibration")]
        layout: Option<String>,
        /// A calibration file; the eye where the cameras' axes meet.
        #[arg(long)]
        calibration: Option<PathBuf>,
        /// Where the patient looks (the fixation light), world mm, e.g. 50,80,0; default:
        /// the layout's light, or midway between the cameras with --calibration (in their
        /// baseline plane: the linear method's worst case).
        #[arg(long, value_delimiter = ',')]
        fixation_mm: Option<Vec<f64>>,
        /// Pixel noise of the image points for the elevation curve.
        #[arg(long, default_value_t = 0.05)]
        noise_px: f64,
        /// Monte-Carlo trials per point.
        #[arg(long, default_value_t = 500)]
        trials: usize,
        /// Where to write the curves.
        #[arg(long, default_value = "sensitivity.svg")]
        out: PathBuf,
    },
}

fn settings(plan: Option<&PathBuf>) -> anyhow::Result<Settings> {
    let mut settings = Settings::default();
    if let Some(path) = plan {
        let plan = Plan::load(path)?;
        settings.tumour_eye_mm = Vec3::from(plan.tumour_eye_mm);
        settings.plan_id = plan.id();
    }
    Ok(settings)
}

fn open(path: &PathBuf) -> anyhow::Result<BufReader<std::fs::File>> {
    let file = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    Ok(BufReader::new(file))
}

fn sensitivity(
    layout: Option<String>,
    calibration: Option<PathBuf>,
    fixation_mm: Option<Vec<f64>>,
    noise_px: f64,
    trials: usize,
    out: PathBuf,
) -> anyhow::Result<()> {
    let (calibration, eye, fixation, title) = match (layout, calibration) {
        (Some(name), None) => {
            let layout = rig::Layout::named(&name).with_context(|| {
                format!("--layout {name:?}: the layouts are default and thesis")
            })?;
            (
                layout.calibration(),
                layout.eye_centre.coords,
                layout.fixation.coords,
                format!("eyegate sensitivity: rig layout {name}"),
            )
        }
        (None, Some(path)) => {
            let calibration = Calibration::load(&path)?;
            let eye = calibration
                .axes_meet_mm(0)
                .context("the cameras' axes do not meet in front of them: no eye position")?;
            let midway = (Vec3::from(calibration.cameras.left.centre_mm())
                + Vec3::from(calibration.cameras.right.centre_mm()))
                / 2.0;
            (
                calibration,
                Vec3::from(eye),
                midway,
                format!("eyegate sensitivity: {}", path.display()),
            )
        }
        _ => anyhow::bail!("give --layout NAME or --calibration FILE"),
    };
    let fixation = match fixation_mm.as_deref() {
        None => fixation,
        Some([x, y, z]) => Vec3::new(*x, *y, *z),
        Some(other) => anyhow::bail!("--fixation-mm takes x,y,z in mm, not {other:?}"),
    };
    let setup = solver::sensitivity::Setup {
        eye_mm: eye,
        gaze: fixation - eye,
        pupil_radius_mm: 2.0,
        pixel_noise_px: noise_px,
        trials: trials.max(10),
        seed: 1,
    };
    eprintln!(
        "sensitivity: {} Monte-Carlo trials per point ...",
        setup.trials
    );
    let report = solver::sensitivity::report(&calibration, &setup)?;
    print!("{}", report.text);
    std::fs::write(&out, solver::sensitivity::svg(&report, &title))
        .with_context(|| format!("{}", out.display()))?;
    eprintln!("curves written to {}", out.display());
    Ok(())
}

fn offline(command: Offline) -> anyhow::Result<()> {
    let (calibration, plan, left, right) = match command {
        Offline::Solve {
            calibration,
            plan,
            left,
            right,
        } => (calibration, plan, left, right),
        Offline::Sensitivity {
            layout,
            calibration,
            fixation_mm,
            noise_px,
            trials,
            out,
        } => return sensitivity(layout, calibration, fixation_mm, noise_px, trials, out),
    };
    let calibration = Calibration::load(&calibration)?;
    let mut solver = Solver::new(&calibration, settings(plan.as_ref())?);
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let frames = match (left, right) {
        (Some(l), Some(r)) => {
            let (mut a, mut b) = (open(&l)?, open(&r)?);
            solver::offline::run_pair(
                &mut solver,
                (&mut a, &l.display().to_string()),
                (&mut b, &r.display().to_string()),
                &mut out,
            )?
        }
        _ => {
            let stdin = std::io::stdin();
            solver::offline::run_stereo(&mut solver, &mut stdin.lock(), "stdin", &mut out)?
        }
    };
    eprintln!("solved {frames} frames");
    Ok(())
}

// Inputs move by value through a bounded channel: a few hundred bytes copied beat an
// allocation per sample.
#[allow(clippy::large_enum_variant)]
enum Input {
    Features(Features),
    Garbage(String),
}

/// Longest a sample's work may take (its refined fit is ~0.25 ms here): about one frame
/// period.
const SAMPLE_BUDGET_NS: i64 = 4_000_000;

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if let Some(command) = cli.command {
        return offline(command);
    }
    let settings = settings(cli.node.plan.as_ref())?;
    if cli.node.check_args {
        if cli.node.calibration.is_none() {
            anyhow::bail!("the solver needs --calibration (the launch file's `calibration`)");
        }
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "solver")?;
    let calibration = context
        .calibration
        .as_ref()
        .context("the solver needs --calibration (the launch file's `calibration`)")?;
    let mut solver = Solver::new(calibration, settings);
    let (tx, rx) = mpsc::sync_channel::<Input>(256);
    let mut subscriptions = Vec::new();
    for camera in CameraId::BOTH {
        let tx = tx.clone();
        let topic = context.names.features(camera);
        subscriptions.push(context.bus.subscribe(&topic, move |key, message| {
            let input = match message {
                Ok(features) => Input::Features(features),
                Err(error) => Input::Garbage(format!("{key}: {error}")),
            };
            // Never block Zenoh's thread; a full queue means we are far behind anyway.
            let _ = tx.try_send(input);
        })?);
    }
    // The arbiter's reference epoch: re-based on once both cameras' features carry it.
    let announced = nodekit::ReferenceWatch::open(&context)?;
    let publisher = context.bus.publisher(&context.names.gaze())?;
    let mut health = HealthReporter::new(&context.bus, &context.name)?;
    let mut pairing = Pairing::new();
    let mut garbage = 0u64;
    let mut garbage_log = nodekit::Throttle::new();

    let mut over_budget = 0u64;
    while !shutdown.requested() {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(Input::Features(features)) => {
                solver.announce(announced.epoch());
                for outcome in pairing.push(features) {
                    let started = nodekit::thread_cpu_ns();
                    let mut gaze = solver.gaze(&outcome, realtime_ns());
                    // A sample whose work took too long is published as missing, never
                    // late. Its own CPU time: a preemption is not the sample's cost.
                    if nodekit::thread_cpu_ns() - started > SAMPLE_BUDGET_NS {
                        over_budget += 1;
                        gaze.pose = Err(messages::MissingReason::BadInput);
                        gaze.confidence = 0.0;
                    }
                    publisher.put(&gaze)?;
                    health.handled(gaze.produced_ns - gaze.stamp.capture_ns);
                    let before = solver.optics().1;
                    solver.learn();
                    let (optics, source) = solver.optics();
                    // Said once, when the learnt optics first take over.
                    if matches!(source, OpticsSource::Window(_))
                        && !matches!(before, OpticsSource::Window(_))
                    {
                        eprintln!(
                            "solver: the subject's optics learnt on {source:?} favourable samples: R {:.3} mm, K {:.3} mm (n {:.4} known)",
                            optics.cornea_radius_mm,
                            optics.pupil_to_cornea_mm,
                            optics.refractive_index
                        );
                    }
                }
            }
            Ok(Input::Garbage(what)) => {
                garbage += 1;
                if let Some(n) = garbage_log.occurred() {
                    eprintln!("solver: refused features ({n} so far): {what}");
                }
                // What the features would have said is unknown: say so, so the gate
                // inhibits now rather than on the next sample.
                let now = realtime_ns();
                publisher.put(&messages::Gaze {
                    stamp: messages::FrameStamp {
                        capture_ns: now,
                        ..Default::default()
                    },
                    produced_ns: now,
                    calibration_id: context.calibration_id(),
                    plan_id: context.plan_id(),
                    source: messages::GazeSource::Stereo,
                    pose: Err(messages::MissingReason::BadInput),
                    confidence: 0.0,
                    reference_epoch: 0,
                    optics_calibrated: solver.optics_calibrated(),
                })?;
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        let state = if garbage > 0 {
            HealthState::Degraded
        } else {
            HealthState::Ok
        };
        let unpaired = pairing.unpaired();
        health.maybe_report(realtime_ns(), state, || {
            format!("{unpaired} unpaired, {garbage} refused inputs, {over_budget} over budget")
        })?;
    }
    Ok(())
}
