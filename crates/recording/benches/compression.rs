#![allow(clippy::unwrap_used, clippy::expect_used)] // Benches: a failed setup is a failure.
//! How the recorder's chunks should be compressed: zstd (levels 1 and 3), lz4 and none, on
//! what it writes most, eye crops of rig frames (512x448, sensor noise) with a whole frame
//! every 45 crops. `cargo bench -p recording --bench compression` prints each one's MB/s of
//! input and its ratio; the recorder's default follows from them (BENCHMARKS.md).

use std::io::Cursor;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use mcap::records::MessageHeader;
use rig::{Rig, SensorSettings};

const FRAMES: usize = 90;

fn frames() -> (Vec<Vec<u8>>, Vec<u8>) {
    let rig = Rig::load("treatment").unwrap();
    let mut renderer = rig.renderer(0, SensorSettings::default(), 9);
    let mut full = vec![0u8; 1280 * 1024];
    let crops = (0..FRAMES)
        .map(|i| {
            let t = 2.0 + i as f64 / 224.0;
            renderer.render(&rig.exposure_states(t, 0.002), i as u64, &mut full);
            let mut crop = Vec::with_capacity(512 * 448);
            for row in 288..288 + 448 {
                crop.extend_from_slice(&full[row * 1280 + 384..row * 1280 + 384 + 512]);
            }
            crop
        })
        .collect();
    (crops, full)
}

fn write(
    compression: Option<mcap::Compression>,
    level: u32,
    crops: &[Vec<u8>],
    full: &[u8],
) -> usize {
    let mut out = Cursor::new(Vec::with_capacity(64 << 20));
    {
        let mut writer = mcap::WriteOptions::new()
            .compression(compression)
            .compression_level(level)
            .chunk_size(Some(4 << 20))
            .create(&mut out)
            .unwrap();
        let schema = writer.add_schema("raw", "none", b"").unwrap();
        let channel = writer
            .add_channel(schema, "frames", "none", &Default::default())
            .unwrap();
        for (i, crop) in crops.iter().enumerate() {
            let header = MessageHeader {
                channel_id: channel,
                sequence: i as u32,
                log_time: i as u64,
                publish_time: i as u64,
            };
            writer.write_to_known_channel(&header, crop).unwrap();
            if i % 45 == 0 {
                writer.write_to_known_channel(&header, full).unwrap();
            }
        }
        writer.finish().unwrap();
    }
    out.into_inner().len()
}

fn bench(c: &mut Criterion) {
    let (crops, full) = frames();
    let input: usize = crops.iter().map(Vec::len).sum::<usize>() + full.len() * FRAMES.div_ceil(45);
    let variants = [
        ("zstd level 1", Some(mcap::Compression::Zstd), 1),
        ("zstd level 3", Some(mcap::Compression::Zstd), 3),
        ("lz4", Some(mcap::Compression::Lz4), 0),
        ("none", None, 0),
    ];
    for (name, compression, level) in variants {
        // One timed pass for the printed figures; criterion measures the same below.
        let started = Instant::now();
        let size = write(compression, level, &crops, &full);
        let seconds = started.elapsed().as_secs_f64();
        println!(
            "{name:>13}: {:.0} MB/s of input, {:.1} % of its size",
            input as f64 / 1e6 / seconds,
            100.0 * size as f64 / input as f64
        );
        c.bench_function(&format!("recorder chunks, {name}"), |b| {
            b.iter(|| write(compression, level, &crops, &full))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
