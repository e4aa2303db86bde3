//! `eyegate calibrate check`: the calibration against a few stereo frames of the eye, before
//! treatment, so a bumped camera or a moved LED is caught.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::bail;
use clap::Args;

use calibration::Calibration;
use calibrator::check::{self, EyeFeatures, Limits};
use calibrator::image::{Gray, pair_folders};

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// The calibration file to check.
    #[arg(long)]
    pub calibration: PathBuf,
    #[command(flatten)]
    pub folders: super::StereoFolders,
    /// Take live frames from the running graph of this launch file (its room's shared
    /// memory) instead of images.
    #[arg(long, conflicts_with_all = ["images", "left", "right"])]
    pub launch: Option<PathBuf>,
    /// Take the whole frames of a recording (a recorder's .mcap; the recorder keeps a few
    /// a second of each camera) instead of images.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["images", "left", "right", "launch"])]
    pub recording: Option<PathBuf>,
    /// The cameras' area of interest (as the camera nodes' --aoi), for --launch.
    #[arg(long, default_value = "1280x1024")]
    pub aoi: transport::Aoi,
    /// Frames to use: spread evenly over the folder's pairs, or one live pair in ten.
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    /// Largest median epipolar error of pupil centres and glints, px.
    #[arg(long, default_value_t = Limits::default().epipolar_px)]
    pub max_epipolar_px: f64,
    /// Largest median gap between the two cameras' cornea-centre lines, mm.
    #[arg(long, default_value_t = Limits::default().gap_mm)]
    pub max_gap_mm: f64,
}

fn features(d: &pupil::Detection) -> EyeFeatures {
    EyeFeatures::of(&d.pupil, &d.glints)
}

/// Features of both cameras for pairs of images spread over the folders.
fn folder_frames(
    args: &CheckArgs,
    calibration: &Calibration,
) -> anyhow::Result<Vec<[EyeFeatures; 2]>> {
    let (left, right) = args.folders.dirs()?;
    let pairs = pair_folders(&left, &right)?;
    let step = (pairs.len() as f64 / args.frames as f64).max(1.0);
    let chosen: Vec<_> = (0..args.frames.min(pairs.len()))
        .map(|i| &pairs[((i as f64 * step) as usize).min(pairs.len() - 1)])
        .collect();
    let mut detectors = [0, 1]
        .map(|camera| pupil::Detector::new(pupil::Settings::default(), Some(calibration), camera));
    let mut frames = Vec::with_capacity(chosen.len());
    for (i, pair) in chosen.iter().enumerate() {
        super::progress(i, chosen.len(), &pair.name);
        let mut both = [EyeFeatures::default(), EyeFeatures::default()];
        for (camera, path) in [&pair.left, &pair.right].iter().enumerate() {
            let image = Gray::read(path)?;
            let view = pupil::Image::new(&image.pixels, image.width, image.height)
                .ok_or_else(|| anyhow::anyhow!("{}: image too small", path.display()))?;
            // Each frame on its own: the pairs are spread out, nothing to track between them.
            detectors[camera].lose_track();
            both[camera] = features(&detectors[camera].detect(&view, [0.0, 0.0]));
        }
        frames.push(both);
    }
    super::progress(chosen.len(), chosen.len(), "frames detected");
    Ok(frames)
}

/// Features of both cameras for `count` live stereo pairs from the running graph's shared
/// memory (cameras at `aoi`).
pub fn live_frames(
    launch_file: &std::path::Path,
    aoi: transport::Aoi,
    count: usize,
    calibration: &Calibration,
) -> anyhow::Result<Vec<[EyeFeatures; 2]>> {
    use messages::Names;
    use std::collections::HashMap;
    use std::time::{Duration, Instant};
    use transport::{FrameSubscriber, FrameWait};

    let (room, _, _) = crate::launchfile::room_endpoints_keys(launch_file)?;
    let names = Names::new(room);
    let mut subscribers = Vec::new();
    for camera in [messages::CameraId::Left, messages::CameraId::Right] {
        let node = transport::open_ipc_node("eyegate-calibrate-check", Some(&names.shm_prefix()))?;
        subscribers.push(FrameSubscriber::open(node, &names, camera, aoi.geometry())?);
    }
    let mut detectors = [0, 1]
        .map(|camera| pupil::Detector::new(pupil::Settings::default(), Some(calibration), camera));
    // Frames wait here for their partner from the other camera, by frame id.
    let mut waiting: [HashMap<u64, EyeFeatures>; 2] = [HashMap::new(), HashMap::new()];
    let mut frames = Vec::new();
    let mut seen = 0u64;
    let deadline = Instant::now() + Duration::from_secs(20);
    while frames.len() < count {
        if Instant::now() > deadline {
            bail!(
                "only {} stereo pairs in 20 s from room {}: is the graph running with --aoi {:?}?",
                frames.len(),
                names.room(),
                aoi
            );
        }
        for camera in 0..2 {
            let frame = match subscribers[camera].wait_newest(Duration::from_secs(2))? {
                FrameWait::Frame { frame, .. } => frame,
                FrameWait::Timeout => bail!(
                    "no frame from the {} camera for 2 s in room {}: is the graph running?",
                    if camera == 0 { "left" } else { "right" },
                    names.room()
                ),
                FrameWait::Interrupted => bail!("interrupted"),
            };
            let h = *frame.header();
            seen += 1;
            // One pair in ten, so the frames span a little of the eye's movement.
            if h.frame_id % 10 != 0 {
                continue;
            }
            let view = pupil::Image::new(frame.pixels(), h.width_px as usize, h.height_px as usize)
                .ok_or_else(|| anyhow::anyhow!("a frame of {}x{} px", h.width_px, h.height_px))?;
            detectors[camera].lose_track();
            let d = detectors[camera]
                .detect(&view, [f64::from(h.offset_x_px), f64::from(h.offset_y_px)]);
            waiting[camera].insert(h.frame_id, features(&d));
            if let Some(other) = waiting[1 - camera].remove(&h.frame_id) {
                let mine = waiting[camera].remove(&h.frame_id).unwrap_or_default();
                frames.push(if camera == 0 {
                    [mine, other]
                } else {
                    [other, mine]
                });
                super::progress(frames.len(), count, "live stereo pairs");
            }
            // Forget frames whose partner can no longer come.
            waiting[camera].retain(|id, _| id + 100 > h.frame_id);
        }
    }
    eprintln!("({seen} frames seen)");
    Ok(frames)
}

/// Features of both cameras for whole-frame pairs of a recording, spread over it: one pass
/// over the frame headers to find the pairs, one to detect the chosen ones.
fn recorded_frames(
    args: &CheckArgs,
    file: &std::path::Path,
    calibration: &Calibration,
) -> anyhow::Result<Vec<[EyeFeatures; 2]>> {
    use recording::layout::{self, Channels, FrameKind, FrameRecord};
    use recording::{Entry, Recording};
    use std::collections::{BTreeMap, BTreeSet};

    let recording = Recording::open(file)?;
    let channels = Channels::new(recording.names());
    let headers = [0, 1].map(|c| {
        channels.frame_header(messages::CameraId::from_index(c).unwrap_or(messages::CameraId::Left))
    });
    let mut whole: [BTreeSet<u64>; 2] = [BTreeSet::new(), BTreeSet::new()];
    for entry in recording.entries().flatten() {
        if let Entry::Message { channel, data, .. } = entry
            && let Some(camera) = headers.iter().position(|h| *h == channel.topic)
            && let Ok(record) = layout::json_to::<FrameRecord>(&data)
            && record.kind == FrameKind::Full
        {
            whole[camera].insert(record.frame_id);
        }
    }
    let pairs: Vec<u64> = whole[0].intersection(&whole[1]).copied().collect();
    if pairs.is_empty() {
        bail!(
            "{}: no frame of which both cameras' whole frames were recorded",
            file.display()
        );
    }
    let step = (pairs.len() as f64 / args.frames as f64).max(1.0);
    let chosen: BTreeSet<u64> = (0..args.frames.min(pairs.len()))
        .map(|i| pairs[((i as f64 * step) as usize).min(pairs.len() - 1)])
        .collect();
    let mut detectors = [0, 1]
        .map(|camera| pupil::Detector::new(pupil::Settings::default(), Some(calibration), camera));
    let mut found: BTreeMap<u64, [EyeFeatures; 2]> = BTreeMap::new();
    let mut pending: [Option<FrameRecord>; 2] = [None, None];
    let images = [0, 1].map(|c| {
        channels.frame_image(
            messages::CameraId::from_index(c).unwrap_or(messages::CameraId::Left),
            FrameKind::Full,
        )
    });
    let mut done = 0;
    for entry in recording.entries().flatten() {
        let Entry::Message { channel, data, .. } = entry else {
            continue;
        };
        if let Some(camera) = headers.iter().position(|h| *h == channel.topic) {
            pending[camera] = layout::json_to::<FrameRecord>(&data)
                .ok()
                .filter(|r| r.kind == FrameKind::Full && chosen.contains(&r.frame_id));
        } else if let Some(camera) = images.iter().position(|t| *t == channel.topic)
            && let Some(record) = pending[camera].take()
        {
            let image = recording::image::Pixels::decode(&data)?;
            let view = pupil::Image::new(&image.data, image.width as usize, image.height as usize)
                .ok_or_else(|| anyhow::anyhow!("frame {}: image too small", record.frame_id))?;
            detectors[camera].lose_track();
            let offset = [f64::from(record.offset_x_px), f64::from(record.offset_y_px)];
            found.entry(record.frame_id).or_default()[camera] =
                features(&detectors[camera].detect(&view, offset));
            done += 1;
            super::progress(done, 2 * chosen.len(), "whole frames detected");
        }
    }
    Ok(found.into_values().collect())
}

pub fn run(args: &CheckArgs) -> anyhow::Result<ExitCode> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let calibration = Calibration::load(&args.calibration)?;
    let frames = match (&args.launch, &args.recording) {
        (Some(file), _) => live_frames(file, args.aoi, args.frames, &calibration)?,
        (None, Some(file)) => recorded_frames(args, file, &calibration)?,
        (None, None) => folder_frames(args, &calibration)?,
    };
    let limits = Limits {
        epipolar_px: args.max_epipolar_px,
        gap_mm: args.max_gap_mm,
    };
    let report = check::check(&calibration, &frames, limits);
    println!(
        "calibration {} (id {}) against {} stereo frames:",
        args.calibration.display(),
        calibration.id(),
        report.frames
    );
    let line = |what: &str, s: &check::Stat, unit: &str, limit: f64| {
        println!(
            "  {what:<28} {:>4} samples  median {:.3} {unit}  p95 {:.3} {unit}  (limit {limit} {unit})",
            s.count, s.median, s.p95
        );
    };
    line(
        "pupil centre epipolar error",
        &report.pupil_epipolar_px,
        "px",
        limits.epipolar_px,
    );
    line(
        "glint epipolar error",
        &report.glint_epipolar_px,
        "px",
        limits.epipolar_px,
    );
    line(
        "LED planes: centre-line gap",
        &report.line_gap_mm,
        "mm",
        limits.gap_mm,
    );
    if report.fits() {
        println!("FITS: the calibration agrees with the rig");
        Ok(ExitCode::SUCCESS)
    } else {
        for f in &report.failures {
            println!("DOES NOT FIT: {f}");
        }
        Ok(ExitCode::from(1))
    }
}
