#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Frames through shared memory between two iceoryx2 nodes.

use std::time::{Duration, Instant};

use messages::{CameraId, FrameHeader, Names, Room};
use transport::{
    FrameError, FrameGeometry, FramePublisher, FrameSubscriber, FrameWait, open_ipc_node,
};

fn names(test: &str) -> Names {
    Names::new(Room::new(&format!("t-{test}-{}", std::process::id())).unwrap())
}

const SMALL: FrameGeometry = FrameGeometry {
    width_px: 64,
    height_px: 32,
};

#[test]
fn a_frame_arrives_with_its_header_and_pixels() {
    let names = names("arrive");
    let pub_node = open_ipc_node("camera", None).unwrap();
    let publisher = FramePublisher::create(&pub_node, &names, CameraId::Left, SMALL).unwrap();
    let sub_node = open_ipc_node("detector", None).unwrap();
    let mut subscriber = FrameSubscriber::open(sub_node, &names, CameraId::Left, SMALL).unwrap();

    let header = FrameHeader {
        frame_id: 7,
        capture_ns: 123,
        ..FrameHeader::default()
    };
    publisher
        .publish(
            header,
            || 456,
            |pixels| {
                for (i, p) in pixels.iter_mut().enumerate() {
                    *p = (i % 251) as u8;
                }
            },
        )
        .unwrap();

    match subscriber.wait_newest(Duration::from_secs(2)).unwrap() {
        FrameWait::Frame { frame, skipped } => {
            assert_eq!(skipped, 0);
            let h = frame.header();
            assert_eq!((h.frame_id, h.capture_ns, h.published_ns), (7, 123, 456));
            assert_eq!((h.width_px, h.height_px, h.stride_bytes), (64, 32, 64));
            assert_eq!(h.camera(), Some(CameraId::Left));
            assert_eq!(frame.pixels().len(), 64 * 32);
            assert!(
                frame
                    .pixels()
                    .iter()
                    .enumerate()
                    .all(|(i, p)| *p == (i % 251) as u8)
            );
        }
        FrameWait::Timeout | FrameWait::Interrupted => panic!("no frame within 2 s"),
    }
}

#[test]
fn a_slow_subscriber_gets_the_newest_frame_and_counts_the_skipped() {
    let names = names("newest");
    let pub_node = open_ipc_node("camera", None).unwrap();
    let publisher = FramePublisher::create(&pub_node, &names, CameraId::Right, SMALL).unwrap();
    let sub_node = open_ipc_node("detector", None).unwrap();
    let mut subscriber = FrameSubscriber::open(sub_node, &names, CameraId::Right, SMALL).unwrap();
    for frame_id in 1..=5 {
        let header = FrameHeader {
            frame_id,
            ..FrameHeader::default()
        };
        publisher.publish(header, || 0, |p| p.fill(0)).unwrap();
    }
    match subscriber.wait_newest(Duration::from_secs(2)).unwrap() {
        FrameWait::Frame { frame, skipped } => {
            assert_eq!(frame.header().frame_id, 5);
            // The buffer holds two: one was skipped in the queue, the rest overflowed.
            assert_eq!(skipped, 1);
        }
        FrameWait::Timeout | FrameWait::Interrupted => panic!("no frame"),
    }
}

#[test]
fn a_wait_without_frames_times_out() {
    let names = names("timeout");
    let pub_node = open_ipc_node("camera", None).unwrap();
    let _publisher = FramePublisher::create(&pub_node, &names, CameraId::Left, SMALL).unwrap();
    let sub_node = open_ipc_node("detector", None).unwrap();
    let mut subscriber = FrameSubscriber::open(sub_node, &names, CameraId::Left, SMALL).unwrap();
    let started = Instant::now();
    assert!(matches!(
        subscriber.wait_newest(Duration::from_millis(50)).unwrap(),
        FrameWait::Timeout
    ));
    assert!(started.elapsed() >= Duration::from_millis(40));
}

#[test]
fn the_notification_of_a_frame_already_taken_does_not_end_a_wait_early() {
    let names = names("stale");
    let pub_node = open_ipc_node("camera", None).unwrap();
    let publisher = FramePublisher::create(&pub_node, &names, CameraId::Left, SMALL).unwrap();
    let sub_node = open_ipc_node("detector", None).unwrap();
    let mut subscriber = FrameSubscriber::open(sub_node, &names, CameraId::Left, SMALL).unwrap();
    for frame_id in 0..2u64 {
        let header = FrameHeader {
            frame_id,
            ..FrameHeader::default()
        };
        publisher.publish(header, || 0, |p| p.fill(1)).unwrap();
    }
    // Both frames are taken before their notifications are read.
    assert!(matches!(
        subscriber.wait_newest(Duration::from_secs(2)).unwrap(),
        FrameWait::Frame { skipped: 1, .. }
    ));
    let started = Instant::now();
    assert!(matches!(
        subscriber.wait_newest(Duration::from_millis(50)).unwrap(),
        FrameWait::Timeout
    ));
    // A watchdog would otherwise call a flowing camera stalled.
    assert!(started.elapsed() >= Duration::from_millis(50));
}

#[test]
fn a_peer_with_another_frame_size_is_refused_clearly() {
    let names = names("size");
    let pub_node = open_ipc_node("camera", None).unwrap();
    let _publisher = FramePublisher::create(&pub_node, &names, CameraId::Left, SMALL).unwrap();
    let sub_node = open_ipc_node("detector", None).unwrap();
    let other = FrameGeometry {
        width_px: 1280,
        height_px: 1024,
    };
    let error = FrameSubscriber::open(sub_node, &names, CameraId::Left, other)
        .err()
        .expect("a subscriber of another size must not open");
    assert!(matches!(error, FrameError::Incompatible { .. }), "{error}");
    assert!(error.to_string().contains("1280x1024"), "{error}");
}

#[test]
fn full_frames_fit() {
    let names = names("full");
    let pub_node = open_ipc_node("camera", None).unwrap();
    let publisher =
        FramePublisher::create(&pub_node, &names, CameraId::Left, FrameGeometry::FULL).unwrap();
    let sub_node = open_ipc_node("detector", None).unwrap();
    let mut subscriber =
        FrameSubscriber::open(sub_node, &names, CameraId::Left, FrameGeometry::FULL).unwrap();
    for frame_id in 0..20u64 {
        let header = FrameHeader {
            frame_id,
            ..FrameHeader::default()
        };
        publisher
            .publish(header, || 0, |p| p.fill(frame_id as u8))
            .unwrap();
        match subscriber.wait_newest(Duration::from_secs(2)).unwrap() {
            FrameWait::Frame { frame, .. } => {
                assert_eq!(frame.header().frame_id, frame_id);
                assert_eq!(frame.pixels()[1280 * 1024 - 1], frame_id as u8);
            }
            FrameWait::Timeout | FrameWait::Interrupted => panic!("no frame"),
        }
    }
}

#[test]
fn areas_of_interest_parse_and_must_fit_the_sensor() {
    use transport::Aoi;
    assert_eq!("1280x1024".parse::<Aoi>(), Ok(Aoi::FULL));
    let aoi: Aoi = "640x480+320+272".parse().unwrap();
    assert_eq!(
        (
            aoi.width_px,
            aoi.height_px,
            aoi.offset_x_px,
            aoi.offset_y_px
        ),
        (640, 480, 320, 272)
    );
    assert!("640x480+700+0".parse::<Aoi>().is_err());
    assert!("640*480".parse::<Aoi>().is_err());
    assert!("8x8".parse::<Aoi>().is_err());
}
