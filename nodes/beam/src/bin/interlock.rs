//! `interlock`: drives the beam interlock line. The line toggles at `--rate-hz` only while a
//! fresh, authentic ENABLE holds (the dead-man rule of `beamsim`), for an external
//! retriggerable watchdog relay that permits the beam only while the edges continue
//! (README: wiring, and testing on hardware with the kernel's gpio-sim).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;

use beam::interlock::{GpioLine, Heartbeat, Line};
use nodekit::{NodeArgs, Shutdown};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate interlock output: a GPIO heartbeat while the gate holds an ENABLE",
    group(clap::ArgGroup::new("output").required(true).args(["chip", "stand_in"]))
)]
struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// GPIO character device, e.g. /dev/gpiochip0.
    #[arg(long, requires = "line")]
    chip: Option<PathBuf>,
    /// Line offset on the chip.
    #[arg(long)]
    line: Option<u32>,
    /// Toggle rate while enabled (two edges per cycle).
    #[arg(long, default_value_t = 500.0)]
    rate_hz: f64,
    /// Instead of a GPIO line, append each edge (`<monotonic ns> <0|1>`) to this file: the
    /// stand-in for machines without a gpiochip.
    #[arg(long)]
    stand_in: Option<PathBuf>,
}

/// A file that records the edges a line would make.
struct StandIn(std::io::BufWriter<std::fs::File>);

impl Line for StandIn {
    fn set(&mut self, high: bool) -> std::io::Result<()> {
        writeln!(self.0, "{} {}", nodekit::monotonic_ns(), u8::from(high))?;
        self.0.flush()
    }
}

enum Output {
    Gpio(GpioLine),
    StandIn(StandIn),
}

impl Line for Output {
    fn set(&mut self, high: bool) -> std::io::Result<()> {
        match self {
            Output::Gpio(l) => l.set(high),
            Output::StandIn(l) => l.set(high),
        }
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if !(cli.rate_hz > 0.0 && cli.rate_hz <= 2000.0) {
        anyhow::bail!("--rate-hz {} is outside (0, 2000]", cli.rate_hz);
    }
    if cli.node.key.is_none() || cli.node.trust.is_none() {
        anyhow::bail!("interlock needs --key and --trust (the launch file's `keys`)");
    }
    if cli.node.check_args {
        return Ok(());
    }
    let output = match (&cli.chip, cli.line, &cli.stand_in) {
        (Some(chip), Some(line), _) => {
            Output::Gpio(GpioLine::open(chip, line, "eyegate-interlock")?)
        }
        (_, _, Some(path)) => Output::StandIn(StandIn(std::io::BufWriter::new(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .with_context(|| format!("--stand-in {}", path.display()))?,
        ))),
        _ => anyhow::bail!("--chip needs --line"),
    };
    let shutdown = Shutdown::install();
    let context =
        nodekit::NodeContext::open_trusting(&cli.node, "interlock", beam::node::arbiter_only)?;
    let beat = std::cell::RefCell::new(Heartbeat::new(output, cli.rate_hz));
    // Woken every half period of the heartbeat, so that each edge comes on time.
    let half_period = std::time::Duration::from_secs_f64(0.5 / cli.rate_hz);
    let result = beam::node::serve(
        &context,
        &shutdown,
        Some(half_period),
        |beam_on, mono_ns| {
            beat.borrow_mut()
                .tick(beam_on, mono_ns)
                .context("interlock line")
                .map(|_| ())
        },
        || format!(", {} edges", beat.borrow().edges),
    );
    // Leave the line low on the way out; the relay drops without edges anyway.
    let _ = beat.borrow_mut().tick(false, nodekit::monotonic_ns());
    result
}
