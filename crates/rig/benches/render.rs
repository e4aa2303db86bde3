#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Full 1280x1024 frames per second per core (`cargo bench -p rig`).

use criterion::{Criterion, criterion_group, criterion_main};
use rig::{Rig, SensorSettings};

fn render(c: &mut Criterion) {
    let rig = Rig::load("treatment").unwrap_or_else(|e| panic!("{e}"));
    let mut renderer = rig.renderer(0, SensorSettings::default(), 1);
    let mut frame = vec![0u8; 1280 * 1024];
    let mut t = 1.0;
    c.bench_function(
        "render 1280x1024 frame, fixation (treatment scenario at 1 s)",
        |b| {
            b.iter(|| {
                t += 1.0 / 224.0;
                let states = rig.exposure_states(1.0 + (t % 0.5), 0.002);
                renderer.render(&states, t.to_bits(), &mut frame);
            })
        },
    );
    c.bench_function(
        "render 1280x1024 frame, mid-saccade with motion blur (27.02 s)",
        |b| {
            b.iter(|| {
                let states = rig.exposure_states(27.02, 0.002);
                renderer.render(&states, 7, &mut frame);
            })
        },
    );
    c.bench_function("ground truth of one frame (both cameras)", |b| {
        b.iter(|| rig.truth(1, 1.0))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = render
}
criterion_main!(benches);
