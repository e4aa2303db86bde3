//! Stereo pairing by the shared trigger counter (`frame_id`), never by arrival order.

use std::collections::VecDeque;

use messages::{CameraId, Features};

/// What pairing yields for one frame id.
#[derive(Debug, PartialEq)]
#[allow(clippy::large_enum_variant)] // Moved straight to the solver; never stored.
pub enum Paired {
    Stereo {
        left: Features,
        right: Features,
    },
    /// The partner of this camera's frame never came (the other camera moved past it, or
    /// this camera ran more than the window ahead).
    Alone(Features),
}

/// Frames of one camera that may wait for their partner: one detector may run a frame ahead
/// of the other (it was scheduled first); a third frame means the oldest's partner is lost.
const WINDOW: usize = 2;
/// Until the other camera's first features: its detector's first frame is a whole-frame
/// search, slower than tracking, and a pair lost at the start would make the live run's
/// history differ from a re-processing's. Nothing is gated before both cameras report.
const FIRST_WINDOW: usize = 32;

#[derive(Default)]
pub struct Pairing {
    pending: [VecDeque<Features>; 2],
    /// The newest frame each camera delivered: each camera's features come in frame order.
    newest: [Option<u64>; 2],
    unpaired: u64,
}

impl Pairing {
    pub fn new() -> Pairing {
        Pairing::default()
    }

    pub fn unpaired(&self) -> u64 {
        self.unpaired
    }

    /// Takes one camera's features and returns what is decided by its arrival.
    pub fn push(&mut self, features: Features) -> Vec<Paired> {
        let mine = features.camera.index();
        let other = 1 - mine;
        let id = features.stamp.frame_id;
        let mut out = Vec::new();
        // This camera has passed the other's older frames: their partners are not coming.
        while self.pending[other]
            .front()
            .is_some_and(|f| f.stamp.frame_id < id)
        {
            if let Some(stale) = self.pending[other].pop_front() {
                self.unpaired += 1;
                out.push(Paired::Alone(stale));
            }
        }
        self.newest[mine] = Some(id);
        if self.pending[other]
            .front()
            .is_some_and(|f| f.stamp.frame_id == id)
            && let Some(partner) = self.pending[other].pop_front()
        {
            let (left, right) = match features.camera {
                CameraId::Left => (features, partner),
                CameraId::Right => (partner, features),
            };
            out.push(Paired::Stereo { left, right });
        } else if self.newest[other].is_some_and(|n| n >= id) {
            // The other camera is already past this frame: it will never pair.
            self.unpaired += 1;
            out.push(Paired::Alone(features));
        } else {
            self.pending[mine].push_back(features);
            let window = if self.newest[other].is_some() {
                WINDOW
            } else {
                FIRST_WINDOW
            };
            if self.pending[mine].len() > window
                && let Some(stale) = self.pending[mine].pop_front()
            {
                self.unpaired += 1;
                out.push(Paired::Alone(stale));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::{FrameStamp, Missing, MissingReason};

    fn f(camera: CameraId, frame_id: u64) -> Features {
        Features {
            camera,
            stamp: FrameStamp {
                frame_id,
                ..FrameStamp::default()
            },
            produced_ns: 0,
            processing_ns: 0,
            calibration_id: Default::default(),
            pupil: Missing::Missing(MissingReason::NoPupil),
            glints: vec![],
            glints_missing: None,
            torsion: Missing::Missing(MissingReason::NoReference),
            reference_epoch: 0,
        }
    }

    #[test]
    fn pairs_by_frame_id_in_any_arrival_order() {
        let mut p = Pairing::new();
        assert!(p.push(f(CameraId::Right, 7)).is_empty());
        let out = p.push(f(CameraId::Left, 7));
        assert!(matches!(&out[..], [Paired::Stereo { left, right }]
            if left.camera == CameraId::Left && right.stamp.frame_id == 7));
        assert_eq!(p.unpaired(), 0);
    }

    #[test]
    fn a_missing_partner_yields_an_explicit_lone_sample() {
        let mut p = Pairing::new();
        p.push(f(CameraId::Left, 7));
        let out = p.push(f(CameraId::Right, 8));
        assert!(matches!(&out[..], [Paired::Alone(l)] if l.stamp.frame_id == 7));
        assert!(p.push(f(CameraId::Right, 9)).is_empty(), "8 may still pair");
        let out = p.push(f(CameraId::Left, 9));
        assert!(matches!(&out[..], [Paired::Alone(r), Paired::Stereo { .. }]
            if r.stamp.frame_id == 8));
        assert_eq!(p.unpaired(), 2);
    }

    #[test]
    fn one_camera_a_frame_ahead_still_pairs() {
        let mut p = Pairing::new();
        p.push(f(CameraId::Left, 7));
        assert!(p.push(f(CameraId::Left, 8)).is_empty());
        let out = p.push(f(CameraId::Right, 7));
        assert!(matches!(&out[..], [Paired::Stereo { left, .. }] if left.stamp.frame_id == 7));
        let out = p.push(f(CameraId::Right, 8));
        assert!(matches!(&out[..], [Paired::Stereo { left, .. }] if left.stamp.frame_id == 8));
        assert_eq!(p.unpaired(), 0);
    }

    #[test]
    fn a_silent_camera_leaves_the_other_alone_after_the_window() {
        let mut p = Pairing::new();
        p.push(f(CameraId::Right, 0));
        p.push(f(CameraId::Left, 0));
        assert!(p.push(f(CameraId::Left, 1)).is_empty());
        assert!(p.push(f(CameraId::Left, 2)).is_empty());
        let out = p.push(f(CameraId::Left, 3));
        assert!(matches!(&out[..], [Paired::Alone(l)] if l.stamp.frame_id == 1));
        let out = p.push(f(CameraId::Left, 4));
        assert!(matches!(&out[..], [Paired::Alone(l)] if l.stamp.frame_id == 2));
    }

    #[test]
    fn before_the_other_cameras_first_features_the_window_is_longer() {
        let mut p = Pairing::new();
        for id in 1..=FIRST_WINDOW as u64 {
            assert!(p.push(f(CameraId::Right, id)).is_empty());
        }
        // The other detector's first frame (a whole-frame search) came late: it still pairs.
        let out = p.push(f(CameraId::Left, 1));
        assert!(matches!(&out[..], [Paired::Stereo { left, .. }] if left.stamp.frame_id == 1));
        // A camera that never comes leaves the other alone after the longer window.
        let mut p = Pairing::new();
        for id in 1..=FIRST_WINDOW as u64 {
            assert!(p.push(f(CameraId::Left, id)).is_empty());
        }
        let out = p.push(f(CameraId::Left, FIRST_WINDOW as u64 + 1));
        assert!(matches!(&out[..], [Paired::Alone(l)] if l.stamp.frame_id == 1));
    }

    #[test]
    fn a_late_old_frame_never_pairs_with_a_newer_one() {
        let mut p = Pairing::new();
        p.push(f(CameraId::Right, 10));
        let out = p.push(f(CameraId::Left, 9));
        assert!(matches!(&out[..], [Paired::Alone(l)] if l.stamp.frame_id == 9));
        let out = p.push(f(CameraId::Left, 10));
        assert!(matches!(&out[..], [Paired::Stereo { .. }]));
    }
}
