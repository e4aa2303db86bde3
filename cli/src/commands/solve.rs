//! `eyegate solve`: the solver's method over `eyegate detect` output, one JSON line per frame.

use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::Context;

use calibration::Calibration;
use calibration::plan::Plan;
use gaze::solve::{Settings, Solver};

#[derive(clap::Args, Debug)]
pub struct SolveArgs {
    /// The rig's calibration file.
    #[arg(long)]
    calibration: PathBuf,
    /// The treatment plan (tumour position); default: the demo's tumour.
    #[arg(long)]
    plan: Option<PathBuf>,
    /// `eyegate detect --camera left` output.
    #[arg(long, requires = "right")]
    left: Option<PathBuf>,
    /// `eyegate detect --camera right` output.
    #[arg(long, requires = "left")]
    right: Option<PathBuf>,
}

fn open(path: &Path) -> anyhow::Result<BufReader<std::fs::File>> {
    let file = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    Ok(BufReader::new(file))
}

pub fn run(args: SolveArgs) -> anyhow::Result<()> {
    let calibration = Calibration::load(&args.calibration)?;
    let settings = match &args.plan {
        Some(path) => Settings::for_plan(&Plan::load(path)?),
        None => Settings::default(),
    };
    let mut solver = Solver::new(&calibration, settings);
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let frames = match (&args.left, &args.right) {
        (Some(l), Some(r)) => {
            let (mut a, mut b) = (open(l)?, open(r)?);
            gaze::offline::run_pair(
                &mut solver,
                (&mut a, &l.display().to_string()),
                (&mut b, &r.display().to_string()),
                &mut out,
            )?
        }
        _ => {
            let stdin = std::io::stdin();
            gaze::offline::run_stereo(&mut solver, &mut stdin.lock(), "stdin", &mut out)?
        }
    };
    eprintln!("solved {frames} frames");
    Ok(())
}
