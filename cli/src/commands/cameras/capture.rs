//! `eyegate cameras capture`: synchronised stereo pairs from a running graph's shared memory
//! into a dated folder that `eyegate calibrate cameras --images` reads (the thesis's "Capture
//! Stereo Images").

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;

use messages::{CameraId, Names, Room};
use transport::{Aoi, FrameSubscriber, FrameWait};

#[derive(Args, Debug)]
pub struct CaptureArgs {
    /// The graph's launch file (for its room); or --room.
    #[arg(long, value_name = "FILE", conflicts_with = "room")]
    pub launch: Option<PathBuf>,
    #[arg(long)]
    pub room: Option<String>,
    /// Stereo pairs to save.
    #[arg(long, default_value_t = 20)]
    pub pairs: u32,
    /// Time between two pairs, seconds (move the checkerboard meanwhile).
    #[arg(long, default_value_t = 1.0)]
    pub every_s: f64,
    /// The cameras' area of interest (as their --aoi).
    #[arg(long, default_value = "1280x1024")]
    pub aoi: Aoi,
    /// Where the dated folder is made.
    #[arg(long, default_value = "captures")]
    pub out: PathBuf,
}

/// A stereo pair: its frame_id, the left and the right pixels.
type Pair = (u64, Vec<u8>, Vec<u8>);

/// Both cameras' newest frames, until they show the same trigger.
fn pair(
    subscribers: &mut [FrameSubscriber; 2],
    held: &mut [Option<(u64, Vec<u8>)>; 2],
    timeout: Duration,
) -> anyhow::Result<Option<Pair>> {
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        for (i, subscriber) in subscribers.iter_mut().enumerate() {
            if let FrameWait::Frame { frame, .. } =
                subscriber.wait_newest(Duration::from_millis(5))?
            {
                held[i] = Some((frame.header().frame_id, frame.pixels().to_vec()));
            }
        }
        if let [Some((l, _)), Some((r, _))] = held
            && l == r
        {
            let (id, left) = held[0].take().unwrap_or_default();
            let (_, right) = held[1].take().unwrap_or_default();
            return Ok(Some((id, left, right)));
        }
    }
    Ok(None)
}

pub fn run(args: &CaptureArgs) -> anyhow::Result<ExitCode> {
    let room = match (&args.launch, &args.room) {
        (Some(file), _) => crate::launchfile::room_endpoints_keys(file)?.0,
        (None, Some(room)) => Room::new(room)?,
        (None, None) => anyhow::bail!("--launch FILE or --room ROOM: which graph's cameras?"),
    };
    anyhow::ensure!(args.pairs > 0, "--pairs must be at least 1");
    let names = Names::new(room.clone());
    let geometry = args.aoi.geometry();
    let mut subscribers = CameraId::BOTH
        .map(|camera| -> anyhow::Result<FrameSubscriber> {
            let node = transport::open_ipc_node(
                &format!("capture-{camera}-{}", std::process::id()),
                Some(&names.shm_prefix()),
            )?;
            FrameSubscriber::open(node, &names, camera, geometry)
                .with_context(|| format!("camera {camera} of room {room}: is the graph running?"))
        })
        .into_iter()
        .collect::<anyhow::Result<Vec<_>>>()?;
    let (Some(right), Some(left)) = (subscribers.pop(), subscribers.pop()) else {
        anyhow::bail!("two cameras");
    };
    let mut subscribers = [left, right];
    let dir = args.out.join(nodekit::utc_stamp(nodekit::realtime_ns()));
    for camera in CameraId::BOTH {
        std::fs::create_dir_all(dir.join(camera.as_str()))
            .with_context(|| format!("creating {}", dir.display()))?;
    }
    println!(
        "capture: {} pairs from room {room}, one every {} s, into {}",
        args.pairs,
        args.every_s,
        dir.display()
    );
    let mut held = [None, None];
    let (w, h) = (geometry.width_px as usize, geometry.height_px as usize);
    for n in 1..=args.pairs {
        let started = Instant::now();
        let Some((frame_id, left, right)) =
            pair(&mut subscribers, &mut held, Duration::from_secs(3))?
        else {
            anyhow::bail!(
                "no stereo pair within 3 s (are both cameras streaming, on the same trigger?); \
                 {} pairs saved in {}",
                n - 1,
                dir.display()
            );
        };
        let name = format!("{n:03}.pgm");
        imaging::write_pgm(&dir.join("left").join(&name), w, h, &left)?;
        imaging::write_pgm(&dir.join("right").join(&name), w, h, &right)?;
        println!("capture: pair {n}/{} (frame {frame_id})", args.pairs);
        if n < args.pairs {
            let wait = Duration::from_secs_f64(args.every_s.max(0.0));
            std::thread::sleep(wait.saturating_sub(started.elapsed()));
        }
    }
    println!(
        "capture: {} pairs in {}; calibrate with: eyegate calibrate cameras --images {}",
        args.pairs,
        dir.display(),
        dir.display()
    );
    Ok(ExitCode::SUCCESS)
}
