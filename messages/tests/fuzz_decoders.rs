#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Random bytes into every decoder: an error or a value, never a panic.

mod samples;

use messages::*;
use proptest::prelude::*;

fn all_decoders(bytes: &[u8]) {
    let _ = decode::<CameraState>(bytes);
    let _ = decode::<Features>(bytes);
    let _ = decode::<Motion>(bytes);
    let _ = decode::<Gaze>(bytes);
    let _ = decode::<Gate>(bytes);
    let _ = decode::<Health>(bytes);
    let _ = decode::<Event>(bytes);
    let _ = decode::<OperatorCommand>(bytes);
    let _ = decode::<Preview>(bytes);
    let _ = decode::<ReferenceEpoch>(bytes);
    // The envelope, and the whole path of an input through the trust file.
    let _ = open(bytes);
    let trust = Trust::new(Room::new("room1").unwrap());
    let _ = trust.accept::<Gaze>(&mut Freshness::new(), "eyegate/room1/gaze", bytes, 0);
}

fn valid_payloads() -> Vec<Vec<u8>> {
    vec![
        encode(&samples::camera_state()),
        encode(&samples::features()),
        encode(&samples::motion()),
        encode(&samples::gaze()),
        encode(&samples::gate()),
        encode(&samples::health()),
        encode(&samples::event()),
        encode(&samples::command()),
        encode(&samples::preview()),
        encode(&samples::reference()),
        Signer::new(
            "solver",
            Room::new("room1").unwrap(),
            &SecretKey::from_bytes([1; 32]),
            1,
        )
        .seal("eyegate/room1/gaze", 1, 0, &encode(&samples::gaze())),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        all_decoders(&bytes);
    }

    #[test]
    fn random_bytes_after_a_valid_version_never_panic(
        body in proptest::collection::vec(any::<u8>(), 0..512)
    ) {
        let mut bytes = WIRE_VERSION.to_le_bytes().to_vec();
        bytes.extend(body);
        all_decoders(&bytes);
    }

    #[test]
    fn mutated_valid_messages_never_panic(
        which in 0usize..11,
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        cut in any::<usize>(),
    ) {
        let mut bytes = valid_payloads().swap_remove(which);
        for (at, value) in flips {
            let at = at % bytes.len();
            bytes[at] = value;
        }
        let cut = cut % (bytes.len() + 1);
        all_decoders(&bytes[..cut]);
        all_decoders(&bytes);
    }
}
