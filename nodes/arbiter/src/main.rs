//! `arbiter`: decides, sample by sample, whether the beam may be on (docs/design.md §6).
//! The arguments and the plan make the [`gate::GateLogic`]; `node` runs it on the bus.

mod node;

use anyhow::Context;
use clap::Parser;

use gate::logic;
use messages::NodeName;
use nodekit::{NodeArgs, NodeContext, Shutdown};

use node::HEARTBEAT_NS;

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
    #[arg(long, default_value_t = 1000.0 / 224.0)]
    frame_period_ms: f64,
    /// Gaze (and each camera's watchdog verdict) older than this inhibits, on the arbiter's
    /// own clock (default two frame periods; at most 15 ms).
    #[arg(long, value_parser = parse_deadline)]
    deadline_ms: Option<f64>,
    /// A sample captured longer ago than this is stale however fresh its delivery.
    #[arg(long, default_value_t = 15.0, value_parser = parse_deadline)]
    max_latency_ms: f64,
    /// Samples averaged into a reference.
    #[arg(long, default_value_t = 50)]
    reference_samples: usize,
    /// A reference is taken only when none of its samples' tumour positions lies further
    /// than this from their mean (mm): the eye must hold still.
    #[arg(long, default_value_t = 0.05)]
    reference_spread_mm: f64,
    /// Arm at start and take the reference from the first stable samples. For the synthetic
    /// rig's demo only: in the clinic, operators arm through authenticated commands.
    #[arg(long)]
    auto_arm: bool,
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

/// A required node without a signed heartbeat for this long is missing (they report once
/// a second).
const HEARTBEAT_DEADLINE_NS: i64 = 3_000_000_000;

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
    let frame_period_ns = (cli.frame_period_ms * 1e6) as i64;
    let deadline_ns = cli
        .deadline_ms
        .map(|ms| (ms * 1e6) as i64)
        .unwrap_or((2 * frame_period_ns).min(15_000_000));
    let mut logic = logic::GateLogic::new(logic::Settings {
        gaze_deadline_ns: deadline_ns,
        motion_deadline_ns: deadline_ns,
        max_latency_ns: (cli.max_latency_ms * 1e6) as i64,
        validity_ns: 2 * HEARTBEAT_NS,
        settle_ns: i64::from(plan.settle_ms) * 1_000_000,
        tolerance_mm: plan.tolerance_mm,
        tolerance_deg: plan.tolerance_deg,
        sigmas: logic::SIGMAS,
        min_confidence: logic::MIN_CONFIDENCE,
        reference_samples: cli.reference_samples.max(1),
        reference_spread_mm: cli.reference_spread_mm,
        required_nodes: required,
        frame_drop_limit: logic::FRAME_DROP_LIMIT,
        clock_skew_limit_ns: logic::CLOCK_SKEW_LIMIT_NS,
        calibration_id: context.calibration_id(),
        plan_id: context.plan_id(),
        heartbeat_deadline_ns: HEARTBEAT_DEADLINE_NS,
        allow_uncalibrated_optics: plan.allow_uncalibrated_optics,
    });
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
    node::run(&context, logic, cli.auto_arm, shutdown)
}
