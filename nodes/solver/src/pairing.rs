//! Stereo pairing by the shared trigger counter (`frame_id`), never by arrival order.

use messages::{CameraId, Features};

/// What pairing yields for one frame id.
#[derive(Debug, PartialEq)]
#[allow(clippy::large_enum_variant)] // Moved straight to the solver; never stored.
pub enum Paired {
    Stereo {
        left: Features,
        right: Features,
    },
    /// The partner of this camera's frame never came (it moved on to a newer frame).
    Alone(Features),
}

#[derive(Default)]
pub struct Pairing {
    pending: [Option<Features>; 2],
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
        if let Some(stale) = self.pending[mine].take() {
            // A second frame from the same camera: the first's partner is not coming.
            self.unpaired += 1;
            out.push(Paired::Alone(stale));
        }
        match self.pending[other].take() {
            Some(partner) if partner.stamp.frame_id == id => {
                let (left, right) = match features.camera {
                    CameraId::Left => (features, partner),
                    CameraId::Right => (partner, features),
                };
                out.push(Paired::Stereo { left, right });
            }
            Some(partner) if partner.stamp.frame_id < id => {
                self.unpaired += 1;
                out.push(Paired::Alone(partner));
                self.pending[mine] = Some(features);
            }
            Some(partner) => {
                // Ours is older than the partner's: ours will never pair.
                self.unpaired += 1;
                self.pending[other] = Some(partner);
                out.push(Paired::Alone(features));
            }
            None => self.pending[mine] = Some(features),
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
        let out = p.push(f(CameraId::Right, 9));
        assert!(matches!(&out[..], [Paired::Alone(r)] if r.stamp.frame_id == 8));
        let out = p.push(f(CameraId::Left, 9));
        assert!(matches!(&out[..], [Paired::Stereo { .. }]));
        assert_eq!(p.unpaired(), 2);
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
