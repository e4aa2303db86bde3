#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! postcard encode + decode per message type, and sealing (sign) and accepting (verify,
//! freshness, decode) the gating path's messages (`cargo bench -p messages`).

#[path = "../tests/samples/mod.rs"]
mod samples;

use criterion::{Criterion, criterion_group, criterion_main};
use messages::{Freshness, Message, Role, Room, SecretKey, Signer, Trust, decode, encode};
use std::hint::black_box;

fn round_trip<M: Message>(c: &mut Criterion, message: M) {
    let bytes = encode(&message);
    c.bench_function(
        &format!("encode+decode {} ({} B)", M::NAME, bytes.len()),
        |b| {
            b.iter(|| {
                let bytes = encode(black_box(&message));
                let back: M = decode(black_box(&bytes)).unwrap_or_else(|e| panic!("{e}"));
                black_box(back)
            })
        },
    );
}

fn codec(c: &mut Criterion) {
    round_trip(c, samples::camera_state());
    round_trip(c, samples::features());
    round_trip(c, samples::motion());
    round_trip(c, samples::gaze());
    round_trip(c, samples::gate());
    round_trip(c, samples::health());
    round_trip(c, samples::event());
    round_trip(c, samples::command());
    round_trip(c, samples::preview());
    round_trip(c, samples::reference());
}

/// What a signature costs one message on the gating path: the producer's seal, and the
/// consumer's verification, freshness check and decode.
fn sealed<M: Message>(c: &mut Criterion, message: M, key: &str) {
    let room = Room::new("room1").unwrap();
    let signer = Signer::new("solver", room.clone(), &SecretKey::from_bytes([1; 32]), 7);
    let mut trust = Trust::new(room);
    let topic = key.trim_start_matches("eyegate/room1/").to_owned();
    trust.add("solver", Role::Node, signer.public_key(), vec![topic]);
    let body = encode(&message);
    c.bench_function(&format!("seal {} ({} B)", M::NAME, body.len()), |b| {
        b.iter(|| black_box(signer.seal(key, 1, 0, black_box(&encode(&message)))))
    });
    let mut seq = 0u64;
    let mut freshness = Freshness::new();
    c.bench_function(
        &format!("accept {} (verify + fresh + decode)", M::NAME),
        |b| {
            b.iter_batched(
                || {
                    seq += 1;
                    signer.seal(key, seq, 0, &body)
                },
                |sealed| {
                    let accepted = trust
                        .accept::<M>(&mut freshness, key, black_box(&sealed), 0)
                        .unwrap_or_else(|e| panic!("{e}"));
                    black_box(accepted)
                },
                criterion::BatchSize::SmallInput,
            )
        },
    );
}

fn signatures(c: &mut Criterion) {
    sealed(c, samples::features(), "eyegate/room1/features/left");
    sealed(c, samples::gaze(), "eyegate/room1/gaze");
    sealed(c, samples::gate(), "eyegate/room1/gate");
}

criterion_group!(benches, codec, signatures);
criterion_main!(benches);
