#![allow(clippy::unwrap_used, clippy::expect_used)] // Benches: a failed setup is a failure.
//! What a preview costs the detector: on its real-time thread only the copy of the frame
//! (`Previewer::offer`, 10 times a second), on a thread of normal priority the 4x4 box
//! downsampling and the JPEG (`preview::make`), compared with the detection of the same
//! frame. Also prints the preview's size. `cargo bench --workspace --bench preview`

use criterion::{Criterion, criterion_group, criterion_main};

use messages::{CameraId, FrameStamp};
use pupil::{Detector, Image, Settings};
use rig::{Rig, SensorSettings};

const W: usize = 1280;
const H: usize = 1024;

fn frame() -> (Vec<u8>, calibration::Calibration) {
    let rig = Rig::load("treatment").unwrap();
    let mut renderer = rig.renderer(0, SensorSettings::default(), 9);
    let mut pixels = vec![0u8; W * H];
    renderer.render(&rig.exposure_states(2.0, 0.002), 0, &mut pixels);
    (pixels, rig.layout.calibration())
}

fn bench(c: &mut Criterion) {
    let (pixels, calibration) = frame();
    let stamp = FrameStamp::default();
    let preview =
        nodekit::preview::make(CameraId::Left, stamp, [0, 0], &pixels, (W, H, W), 4).unwrap();
    println!(
        "preview: {}x{} JPEG, {} bytes",
        preview.width_px,
        preview.height_px,
        preview.data.len()
    );
    let mut group = c.benchmark_group("preview");
    let mut copy = Vec::with_capacity(W * H);
    group.bench_function("copy of the frame (real-time thread)", |b| {
        b.iter(|| {
            copy.clear();
            copy.extend_from_slice(std::hint::black_box(&pixels));
        })
    });
    group.bench_function("downsample 4x4 + JPEG (preview thread)", |b| {
        b.iter(|| {
            nodekit::preview::make(CameraId::Left, stamp, [0, 0], &pixels, (W, H, W), 4).unwrap()
        })
    });
    let mut detector = Detector::new(Settings::default(), Some(&calibration), 0);
    let image = Image::new(&pixels, W, H).unwrap();
    detector.detect(&image, [0.0, 0.0]);
    group.bench_function("detection of the same frame, tracking (baseline)", |b| {
        b.iter(|| detector.detect(&image, [0.0, 0.0]))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
