//! `recorder`: the audit trail of a treatment (docs/design.md §8). Every bus message of the room, an
//! eye crop of every frame and decimated whole frames from shared memory, into MCAP files
//! under `--dir`, rotated by size or time.
//!
//! It never blocks a publisher: bus messages go from Zenoh's callback into an unbounded queue
//! (they are small and are never dropped); frames go through a bounded queue, and when the
//! disk falls behind it is frames that are dropped, counted per camera, reported in health and
//! written into the file.

mod crop;
mod node;
mod retention;
mod serve;

use std::path::PathBuf;

use clap::Parser;

use nodekit::{NodeArgs, NodeContext, Shutdown};
use recording::{Compressor, ImageCodec};
use transport::Aoi;

use crate::crop::CropSpec;

#[derive(Parser, Debug)]
#[command(
    version,
    about = "eyegate recorder node: every bus message, eye crops and decimated frames, to MCAP"
)]
pub struct Cli {
    #[command(flatten)]
    node: NodeArgs,
    /// Folder of the recordings (created if missing).
    #[arg(long, default_value = "recordings")]
    dir: PathBuf,
    /// The eye crop kept of every frame, centred on the pupil: WIDTHxHEIGHT, or `pupil`
    /// for a square sized from the pupil that holds what the detector reads while it tracks
    /// (the smallest recording; docs/recording.md).
    #[arg(long, default_value = "512x448")]
    crop_px: CropSpec,
    /// Crop the pupil's window alone. By default each crop grows to hold the window the
    /// watchdog last said it read, so that re-processing gives the watchdog the very pixels it
    /// had live; without it, re-processing fills the rest of the watchdog's window from the
    /// newest whole frame and does not compare its verdicts (docs/recording.md).
    #[arg(long)]
    crop_without_watchdog: bool,
    /// How the pixels are stored: png (lossless, `foxglove.CompressedImage`) or raw
    /// (`foxglove.RawImage`, Mono8; chunk compression only).
    #[arg(long, default_value = "png")]
    images: ImageCodec,
    /// Record the bus alone, no frame (an audit trail of every result and command without
    /// the images; the cameras then need not wait for the recorder).
    #[arg(long)]
    no_frames: bool,
    /// Whole frames per second and camera (0: none): what the player and re-processing lay
    /// each crop over, and what a person sees of the rest of the frame.
    #[arg(long, default_value_t = 1.0)]
    full_hz: f64,
    /// Chunk compression: zstd (default: measured in BENCHMARKS.md), lz4 or none.
    #[arg(long, default_value = "zstd")]
    compression: Compressor,
    /// Start a new file after this many MB of payload.
    #[arg(long, default_value_t = 4096)]
    rotate_mb: u64,
    /// Start a new file after this many minutes.
    #[arg(long, default_value_t = 60.0)]
    rotate_min: f64,
    /// Keep the room's recordings in `--dir` within this many GB (the open file included):
    /// past it the oldest closed file is deleted first, never the open one, each deletion
    /// logged and written into the open file (default: keep everything).
    #[arg(long, value_name = "GB")]
    keep_gb: Option<f64>,
    /// Delete the room's closed recordings older than this (by their last write).
    #[arg(long, value_name = "DAYS")]
    keep_days: Option<f64>,
    /// Below this much free space on the disk of `--dir` the recorder reports itself
    /// degraded, before the disk fills (a plan that lists the recorder in `required_nodes`
    /// then has the gate know; the arbiter inhibits on a required node that fails).
    #[arg(long, value_name = "GB", default_value_t = 10.0)]
    min_free_gb: f64,
    /// Frames that may wait for the disk; past this, frames are dropped (and counted). The
    /// kernel holds a writer back for a few hundred ms when dirty pages pile up: 1024 crops
    /// of 512x448 (2.3 s of both cameras at 224 fps) are 235 MB of memory at most.
    #[arg(long, default_value_t = 1024)]
    queue_frames: usize,
    /// Close the open chunk at least this often: what a crash may lose.
    #[arg(long, default_value_t = 1000)]
    flush_ms: u64,
    /// Leave each flush to the kernel (some 30 s to the disk) instead of making it durable
    /// (fdatasync, from a thread of its own, so the writer never waits for the disk; a power
    /// cut then loses at most the last --flush-ms and the sync under way).
    #[arg(long)]
    no_fsync: bool,
    /// The cameras' area of interest (must match the camera nodes' `--aoi`).
    #[arg(long, default_value = "1280x1024")]
    aoi: Aoi,
    /// SCHED_FIFO priority of the threads that take frames from shared memory when the node
    /// runs real-time (below the gating path).
    #[arg(long, default_value_t = 40, value_parser = clap::value_parser!(u8).range(1..=99))]
    frames_priority: u8,
    /// SCHED_FIFO priority of the writer (compression and disk) when the node runs
    /// real-time: below the frame threads, above every normal process, so that a busy host
    /// does not starve the audit trail into dropping frames.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u8).range(1..=99))]
    writer_priority: u8,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if !(cli.full_hz >= 0.0) || !(cli.rotate_min > 0.0) || cli.queue_frames == 0 {
        anyhow::bail!("--full-hz must be >= 0, --rotate-min > 0 and --queue-frames > 0");
    }
    let positive = |v: Option<f64>| v.is_none_or(|v| v > 0.0);
    if !positive(cli.keep_gb) || !positive(cli.keep_days) || !(cli.min_free_gb >= 0.0) {
        anyhow::bail!("--keep-gb and --keep-days must be > 0, --min-free-gb >= 0");
    }
    if cli.node.check_args {
        return Ok(());
    }
    let shutdown = Shutdown::install();
    let context = NodeContext::open_archive(&cli.node, "recorder")?;
    node::run(&context, &cli, shutdown)
}
