#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! postcard encode + decode per message type (`cargo bench -p messages`).

#[path = "../tests/samples/mod.rs"]
mod samples;

use criterion::{Criterion, criterion_group, criterion_main};
use messages::{Message, decode, encode};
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
}

criterion_group!(benches, codec);
criterion_main!(benches);
