//! `arbiter`: decides, sample by sample, whether the beam may be on (docs/design.md §6).
//! The arguments and the plan make the [`gate::GateLogic`]; `node` runs [`gate::Arbiter`]
//! on the bus.

mod node;

use anyhow::Context;
use clap::Parser;

use gate::{GateLogic, Options};
use messages::NodeName;
use nodekit::{NodeArgs, NodeContext, Shutdown};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate gate arbiter: the fail-safe beam gate",
    long_about = "eyegate gate arbiter: the fail-safe beam gate (docs/design.md §6).\n\n\
        Reads the treatment plan (--plan: tumour, tolerances, settle time, required nodes), \
        its own key (--key: every gate message is signed with it) and the room's trust file \
        (--trust: every input must be signed by a producer allowed to publish it). Publishes \
        `gate` on every gaze sample and at least every 5 ms; inhibits at once on any \
        violated condition and enables only after the plan's settle time."
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Camera frame period in ms; the gaze deadline defaults to two of them.
    #[arg(long, default_value_t = Options::default().frame_period_ms)]
    frame_period_ms: f64,
    /// Gaze (and each camera's watchdog verdict) older than this inhibits, on the arbiter's
    /// own clock (default two frame periods; at most 15 ms).
    #[arg(long, value_parser = parse_deadline)]
    deadline_ms: Option<f64>,
    /// A sample captured longer ago than this is stale however fresh its delivery.
    #[arg(long, default_value_t = Options::default().max_latency_ms, value_parser = parse_deadline)]
    max_latency_ms: f64,
    /// Samples averaged into a reference.
    #[arg(long, default_value_t = Options::default().reference_samples)]
    reference_samples: usize,
    /// A reference is taken only when none of its samples' tumour positions lies further
    /// than this from their mean (mm): the eye must hold still.
    #[arg(long, default_value_t = Options::default().reference_spread_mm)]
    reference_spread_mm: f64,
    /// Arm at start and take the reference from the first stable samples. For the synthetic
    /// rig's demo only: in the clinic, operators arm through authenticated commands.
    #[arg(long)]
    auto_arm: bool,
}

impl Cli {
    fn options(&self) -> Options {
        Options {
            frame_period_ms: self.frame_period_ms,
            deadline_ms: self.deadline_ms,
            max_latency_ms: self.max_latency_ms,
            reference_samples: self.reference_samples,
            reference_spread_mm: self.reference_spread_mm,
            auto_arm: self.auto_arm,
        }
    }
}

fn parse_deadline(text: &str) -> Result<f64, String> {
    let ms: f64 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number"))?;
    if ms > 0.0 && ms <= 15.0 {
        Ok(ms)
    } else {
        Err(format!("{ms} ms is outside (0, 15]"))
    }
}

/// Every producer of the trust file that feeds the gate (cameras, detectors, watchdog,
/// solver) must be a required node: a chain the plan does not watch is no chain.
fn check_required(trust: &messages::Trust, required: &[NodeName]) -> anyhow::Result<()> {
    let feeds = |key: &str| {
        ["camera/", "features/"].iter().any(|p| key.starts_with(p))
            || key == "motion"
            || key == "gaze"
    };
    let mut missing: Vec<&str> = trust
        .producers()
        .filter(|p| p.publishes.iter().any(|k| feeds(k)))
        .map(|p| p.name.as_str())
        .filter(|name| !required.iter().any(|r| r.as_str() == *name))
        .collect();
    missing.sort();
    anyhow::ensure!(
        missing.is_empty(),
        "plan: required_nodes must hold the whole gating chain; missing {missing:?}"
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if cli.node.plan.is_none() {
        anyhow::bail!("the arbiter needs --plan (the launch file's `plan`)");
    }
    if cli.node.key.is_none() || cli.node.trust.is_none() {
        anyhow::bail!("the arbiter needs --key and --trust (the launch file's `keys`)");
    }
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open(&cli.node, "arbiter")?;
    let plan = context.plan.clone().context("--plan")?;
    let required = plan
        .required_nodes
        .iter()
        .map(|n| NodeName::new(n).with_context(|| format!("plan: required node {n:?}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if let Some(trust) = context.bus.trust() {
        check_required(trust, &required)?;
    }
    let options = cli.options();
    let deadline_ns = options.deadline_ns();
    let mut logic = GateLogic::new(options.settings(
        &plan,
        required,
        context.calibration_id(),
        context.plan_id(),
    ));
    eprintln!(
        "arbiter: plan {} (tolerance {} mm, {}°, settle {} ms), calibration {}, gaze deadline {:.2} ms",
        context.plan_id(),
        plan.tolerance_mm,
        plan.tolerance_deg,
        plan.settle_ms,
        context.calibration_id(),
        deadline_ns as f64 / 1e6
    );
    // Restarted by the launcher after a failure: what the arbiter knew died with it (a
    // latch, the operator's arming). It never resumes by itself: latched until a reset.
    let restarts = std::env::var("EYEGATE_RESTARTS")
        .ok()
        .and_then(|n| n.parse::<u32>().ok())
        .unwrap_or(0);
    if restarts > 0 {
        logic.latch_restart(restarts);
    }
    node::run(&context, logic, options.auto_arm, shutdown)
}
