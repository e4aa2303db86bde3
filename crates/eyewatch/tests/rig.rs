#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! The watchdog against the rig's ground truth: blinks, saccades, half-closed lids and
//! steady fixation, frame by frame at 224 fps with the rig's sensor noise.

use eyewatch::{EyeWatch, Settings, Verdict};
use messages::{EyeState, MotionFlags};
use rig::{FrameTruth, Phase, Rig, SensorSettings};

const FPS: f64 = 224.0;

/// Both cameras' verdicts on consecutive frames from `from_s` to `to_s`, rendered on two
/// threads.
fn watch(rig: &Rig, from_s: f64, to_s: f64) -> Vec<(FrameTruth, [Verdict; 2])> {
    watch_seeded(rig, from_s, to_s, 3)
}

fn watch_seeded(rig: &Rig, from_s: f64, to_s: f64, seed: u64) -> Vec<(FrameTruth, [Verdict; 2])> {
    let n = ((to_s - from_s) * FPS).round() as u64;
    let run = |camera: usize| {
        let mut renderer = rig.renderer(camera, SensorSettings::default(), seed);
        let mut w = EyeWatch::new(Settings::default(), 1280, 1024);
        let mut pixels = vec![0u8; 1280 * 1024];
        (0..n)
            .map(|i| {
                let t = from_s + i as f64 / FPS;
                renderer.render(&rig.exposure_states(t, 0.002), i, &mut pixels);
                w.step(i, &pixels)
            })
            .collect::<Vec<_>>()
    };
    let (left, right) = std::thread::scope(|s| {
        let l = s.spawn(|| run(0));
        let r = s.spawn(|| run(1));
        (l.join().unwrap(), r.join().unwrap())
    });
    (0..n as usize)
        .map(|i| {
            let t = from_s + i as f64 / FPS;
            (rig.truth(i as u64, t), [left[i], right[i]])
        })
        .collect()
}

fn blinking(v: &Verdict) -> bool {
    v.flags.contains(MotionFlags::BLINK)
}

#[test]
fn every_blink_is_seen_within_a_frame_of_its_onset() {
    let rig = Rig::load("blinks").unwrap();
    for at in [1.0, 4.0, 7.0] {
        let frames = watch(&rig, at - 0.2, at + 0.5);
        let onset = frames
            .iter()
            .position(|(t, _)| t.phase == Phase::Closing)
            .expect("the blink starts");
        for cam in 0..2 {
            let seen = frames
                .iter()
                .position(|(_, v)| blinking(&v[cam]))
                .unwrap_or_else(|| panic!("blink at {at} s not seen by camera {cam}"));
            eprintln!("blink at {at} s, camera {cam}: onset frame {onset}, seen at {seen}");
            assert!(
                seen >= onset && seen <= onset + 1,
                "onset {onset}, seen {seen}"
            );
            // A blink all the while the lids cover the eye, "closed" at some point, and open
            // again soon after the lids are back.
            for (t, v) in &frames {
                if t.phase == Phase::Closed {
                    assert!(blinking(&v[cam]), "t {:.4}: {:?}", t.t_s, v[cam]);
                }
            }
            assert!(
                frames
                    .iter()
                    .any(|(_, v)| v[cam].eye_state == EyeState::Closed)
            );
            let reopened = frames
                .iter()
                .rposition(|(t, _)| t.phase != Phase::Open)
                .unwrap();
            for (t, v) in &frames[(reopened + 20).min(frames.len())..] {
                assert_eq!(
                    v[cam].eye_state,
                    EyeState::Open,
                    "t {:.4}: {:?}",
                    t.t_s,
                    v[cam]
                );
            }
        }
    }
}

#[test]
fn saccades_of_two_degrees_and_more_are_seen_within_two_frames() {
    let rig = Rig::load("saccades").unwrap();
    for at in [1.0, 3.0, 5.0, 8.0] {
        let frames = watch(&rig, at - 0.1, at + 0.1);
        let onset = frames
            .iter()
            .position(|(t, _)| t.phase == Phase::Saccade)
            .expect("the saccade starts");
        for cam in 0..2 {
            let seen = frames
                .iter()
                .position(|(_, v)| v[cam].flags.contains(MotionFlags::SACCADE))
                .unwrap_or_else(|| panic!("saccade at {at} s not seen by camera {cam}"));
            let before: Vec<f32> = frames[..onset]
                .iter()
                .map(|(_, v)| v[cam].angular_speed_deg_s)
                .collect();
            eprintln!(
                "saccade at {at} s, camera {cam}: onset frame {onset}, seen at {seen}; speeds before {:.1?}",
                &before[before.len().saturating_sub(4)..]
            );
            assert!(
                seen >= onset && seen <= onset + 2,
                "onset {onset}, seen {seen}"
            );
            assert_unbroken(&frames, cam);
        }
    }
}

/// The saccade flag is one unbroken run: it does not drop out while the eye still moves.
fn assert_unbroken(frames: &[(FrameTruth, [Verdict; 2])], cam: usize) {
    let flagged: Vec<usize> = frames
        .iter()
        .enumerate()
        .filter(|(_, (_, v))| v[cam].flags.contains(MotionFlags::SACCADE))
        .map(|(i, _)| i)
        .collect();
    assert!(!flagged.is_empty(), "camera {cam}: no saccade flagged");
    assert_eq!(
        flagged.last().unwrap() - flagged[0] + 1,
        flagged.len(),
        "camera {cam}: flagged frames {flagged:?}"
    );
}

/// The demo's loop (launch/sim.toml): frames of its first excerpt (13.8 s), then its second
/// (26.8 s), the camera's noise seed 1. The saccade there has a vertical part: the upper lid
/// moves with the eye for a frame, which stops the motion measurement for two frames; the
/// saccade must stay flagged through them.
#[test]
fn a_saccade_stays_flagged_while_the_lid_moves_with_the_eye() {
    let rig = Rig::load("treatment").unwrap();
    let times: Vec<(u64, f64)> = (0..20)
        .map(|i| (i, 13.8 + i as f64 / FPS))
        .chain((0..67).map(|i| (i, 26.8 + i as f64 / FPS)))
        .collect();
    for cam in 0..2 {
        let mut renderer = rig.renderer(cam, SensorSettings::default(), 1);
        let mut w = EyeWatch::new(Settings::default(), 1280, 1024);
        let mut pixels = vec![0u8; 1280 * 1024];
        let verdicts: Vec<Verdict> = times
            .iter()
            .enumerate()
            .map(|(id, &(noise, t))| {
                renderer.render(&rig.exposure_states(t, 0.002), noise, &mut pixels);
                w.step(id as u64, &pixels)
            })
            .collect();
        let frames: Vec<_> = times
            .iter()
            .zip(&verdicts)
            .map(|(&(i, t), v)| (rig.truth(i, t), [*v, *v]))
            .skip(20)
            .collect();
        assert_unbroken(&frames, cam);
    }
}

#[test]
fn half_closed_lids_are_occlusion_not_blinks() {
    // The lids close to 0.45 from 2 s on; the reference opening is taken before.
    let rig = Rig::load("half_closed").unwrap();
    let frames = watch(&rig, 1.5, 3.0);
    for (t, v) in frames.iter().filter(|(t, _)| t.t_s > 2.3) {
        for v in v {
            assert!(
                v.flags.contains(MotionFlags::LID_OCCLUSION),
                "t {:.4}: {v:?}",
                t.t_s
            );
            assert!(!blinking(v), "t {:.4}: {v:?}", t.t_s);
            assert!(v.lid_aperture < 0.8);
        }
    }
}

#[test]
fn steady_fixation_has_no_events() {
    let rig = Rig::load("fixation").unwrap();
    let frames = watch(&rig, 0.0, 5.0);
    let (mut max_speed, mut max_lid) = (0f32, 0f32);
    for (t, v) in &frames[8..] {
        for (cam, v) in v.iter().enumerate() {
            max_speed = max_speed.max(v.angular_speed_deg_s);
            max_lid = max_lid.max(v.lid_speed_px.abs());
            assert!(
                !v.flags.contains(MotionFlags::SACCADE) && !blinking(v),
                "t {:.4} camera {cam}: {v:?}",
                t.t_s
            );
        }
    }
    eprintln!(
        "fixation: {} frames, largest speed {max_speed:.1} °/s, largest lid speed {max_lid:.2} px/frame",
        frames.len()
    );
}

#[test]
fn blur_exposure_and_dropped_frames_are_flagged() {
    let rig = Rig::load("fixation").unwrap();
    let mut renderer = rig.renderer(0, SensorSettings::default(), 3);
    let mut w = EyeWatch::new(Settings::default(), 1280, 1024);
    let mut pixels = vec![0u8; 1280 * 1024];
    let mut id = 0;
    for i in 0..12 {
        renderer.render(
            &rig.exposure_states(1.0 + i as f64 / FPS, 0.002),
            i,
            &mut pixels,
        );
        let v = w.step(id, &pixels);
        id += 1;
        assert!(v.flags.is_empty(), "frame {i}: {v:?}");
    }
    // Defocus: a 7x7 box blur.
    let mut blurred = pixels.clone();
    for y in 3..1021 {
        for x in 3..1277 {
            let mut sum = 0u32;
            for dy in 0..7 {
                for dx in 0..7 {
                    sum += u32::from(pixels[(y + dy - 3) * 1280 + x + dx - 3]);
                }
            }
            blurred[y * 1280 + x] = (sum / 49) as u8;
        }
    }
    let v = w.step(id, &blurred);
    id += 1;
    assert!(v.flags.contains(MotionFlags::BLUR), "{v:?}");
    let dim: Vec<u8> = pixels.iter().map(|&p| p / 3).collect();
    let v = w.step(id, &dim);
    id += 1;
    assert!(v.flags.contains(MotionFlags::UNDEREXPOSED), "{v:?}");
    let bright: Vec<u8> = pixels.iter().map(|&p| p.saturating_mul(2)).collect();
    let v = w.step(id, &bright);
    id += 1;
    assert!(v.flags.contains(MotionFlags::OVEREXPOSED), "{v:?}");
    // Three frame ids missing.
    let v = w.step(id + 3, &pixels);
    assert_eq!(v.frames_dropped, 3);
    assert!(v.flags.contains(MotionFlags::FRAMES_DROPPED), "{v:?}");
}

#[test]
fn a_verdict_names_the_window_it_read_and_it_holds_the_eye() {
    let rig = Rig::load("fixation").unwrap();
    let mut renderer = rig.renderer(0, SensorSettings::default(), 3);
    let mut w = EyeWatch::new(Settings::default(), 1280, 1024);
    // A grey frame has no eye: it is searched whole, and the window is empty.
    let v = w.step(0, &vec![128u8; 1280 * 1024]);
    assert_eq!(v.watched_px, [0; 4], "{v:?}");
    let mut pixels = vec![0u8; 1280 * 1024];
    let truth = rig.truth(1, 1.0);
    renderer.render(&rig.exposure_states(1.0, 0.002), 1, &mut pixels);
    let [x, y, width, height] = w.step(1, &pixels).watched_px;
    assert_eq!([width, height], [512, 448]);
    let pupil = truth.cameras[0].pupil_centre_image_px;
    assert!(
        (f64::from(x) + 64.0..f64::from(x + width) - 64.0).contains(&pupil[0])
            && (f64::from(y) + 64.0..f64::from(y + height) - 64.0).contains(&pupil[1]),
        "pupil {pupil:?} well inside {:?}",
        [x, y, width, height]
    );
    // Fixed from then on: the watchdog's crop does not follow the eye.
    renderer.render(&rig.exposure_states(1.1, 0.002), 2, &mut pixels);
    assert_eq!(w.step(2, &pixels).watched_px, [x, y, width, height]);
}

/// One camera's verdicts on consecutive frames from `from_s` to `to_s`.
fn watch_one(rig: &Rig, camera: usize, from_s: f64, to_s: f64) -> Vec<Verdict> {
    let n = ((to_s - from_s) * FPS).round() as u64;
    let mut renderer = rig.renderer(camera, SensorSettings::default(), 3);
    let mut w = EyeWatch::new(Settings::default(), 1280, 1024);
    let mut pixels = vec![0u8; 1280 * 1024];
    (0..n)
        .map(|i| {
            let t = from_s + i as f64 / FPS;
            renderer.render(&rig.exposure_states(t, 0.002), i, &mut pixels);
            w.step(i, &pixels)
        })
        .collect()
}

/// The full minute on the left camera (the right one is covered by the 5 s test above; both
/// for the whole minute would double the suite's longest test to ~9 min here). Two halves on
/// two threads, the second starting 8 frames early so that its warm-up is frames the first
/// half already watched.
#[test]
fn sixty_seconds_of_fixation_have_no_events() {
    let rig = Rig::load("fixation").unwrap();
    let warm_up = 8;
    let half = 30.0;
    let (first, second) = std::thread::scope(|s| {
        let a = s.spawn(|| watch_one(&rig, 0, 0.0, half));
        let b = s.spawn(|| watch_one(&rig, 0, half - warm_up as f64 / FPS, 60.0));
        (a.join().unwrap(), b.join().unwrap())
    });
    let watched: Vec<&Verdict> = first[warm_up..].iter().chain(&second[warm_up..]).collect();
    let (mut max_speed, mut max_lid, mut events) = (0f32, 0f32, 0);
    for v in &watched {
        max_speed = max_speed.max(v.angular_speed_deg_s);
        max_lid = max_lid.max(v.lid_speed_px.abs());
        events += usize::from(v.flags.contains(MotionFlags::SACCADE) || blinking(v));
    }
    eprintln!(
        "60 s fixation, left camera: {} frames watched, {events} events, largest speed {max_speed:.1} °/s, largest lid speed {max_lid:.2} px/frame",
        watched.len() + warm_up
    );
    assert_eq!(watched.len() + warm_up, 60 * 224);
    assert_eq!(events, 0);
}
