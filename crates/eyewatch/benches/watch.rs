#![allow(clippy::unwrap_used, clippy::expect_used)] // Tests and benches: a failed setup is a failure.
//! Watchdog speed per frame per camera on rig frames (1280x1024, treatment scenario, sensor
//! noise): `cargo bench --workspace --bench watch`.

use criterion::{Criterion, criterion_group, criterion_main};
use eyewatch::{EyeWatch, Settings};
use rig::{Rig, SensorSettings};

const FRAMES: usize = 24;

fn bench(c: &mut Criterion) {
    let rig = Rig::load("treatment").unwrap();
    let mut renderer = rig.renderer(0, SensorSettings::default(), 9);
    let frames: Vec<Vec<u8>> = (0..FRAMES)
        .map(|i| {
            let mut pixels = vec![0u8; 1280 * 1024];
            let t = 2.0 + i as f64 / 224.0;
            renderer.render(&rig.exposure_states(t, 0.002), i as u64, &mut pixels);
            pixels
        })
        .collect();
    let mut watch = EyeWatch::new(Settings::default(), 1280, 1024);
    let mut id = 0u64;
    c.bench_function("watchdog frame (lids, motion, quality)", |b| {
        b.iter(|| {
            id += 1;
            watch.step(id, &frames[id as usize % FRAMES])
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
