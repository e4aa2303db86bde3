#![allow(clippy::unwrap_used, clippy::expect_used)] // Benches: a failed setup is a failure.
//! How the recorder's frames should be stored: raw pixels in chunks compressed by zstd
//! (levels 1 and 3), lz4 or nothing, or each image a PNG (lossless) in zstd or plain chunks,
//! on what it writes most, eye crops of rig frames (512x448, sensor noise) with a whole frame
//! every 45 crops. `cargo bench -p recording --bench compression` prints each one's MB/s of
//! input (the PNG encoding included) and its ratio; the recorder's defaults follow from them
//! (BENCHMARKS.md).

use std::io::Cursor;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use mcap::records::MessageHeader;
use recording::ImageCodec;
use rig::{Rig, SensorSettings};

const FRAMES: usize = 90;

/// The 288x288 crop `--crop-px pupil` takes around this camera's pupil (semi-major 58 px,
/// centre near 673, 563 in these frames).
const PUPIL_CROP: [usize; 4] = [529, 419, 288, 288];

/// The rig's frames: 512x448 eye crops, the pupil's crops, and the last whole frame.
fn frames() -> (Vec<Vec<u8>>, Vec<Vec<u8>>, Vec<u8>) {
    let rig = Rig::load("treatment").unwrap();
    let mut renderer = rig.renderer(0, SensorSettings::default(), 9);
    let mut full = vec![0u8; 1280 * 1024];
    let cut = |full: &[u8], [x, y, w, h]: [usize; 4]| -> Vec<u8> {
        (y..y + h)
            .flat_map(|row| &full[row * 1280 + x..row * 1280 + x + w])
            .copied()
            .collect()
    };
    let (crops, pupil_crops) = (0..FRAMES)
        .map(|i| {
            let t = 2.0 + i as f64 / 224.0;
            renderer.render(&rig.exposure_states(t, 0.002), i as u64, &mut full);
            (cut(&full, [384, 288, 512, 448]), cut(&full, PUPIL_CROP))
        })
        .unzip();
    (crops, pupil_crops, full)
}

fn write(
    compression: Option<mcap::Compression>,
    level: u32,
    codec: ImageCodec,
    crops: &[Vec<u8>],
    full: &[u8],
) -> usize {
    let image = |pixels: &[u8], width: u32, height: u32| match codec {
        // The raw rows alone, as the chunk compressors see them.
        ImageCodec::Raw => pixels.to_vec(),
        ImageCodec::Png => codec.encode(0, "left", width, height, pixels),
    };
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
            writer
                .write_to_known_channel(&header, &image(crop, 512, 448))
                .unwrap();
            if i % 45 == 0 {
                writer
                    .write_to_known_channel(&header, &image(full, 1280, 1024))
                    .unwrap();
            }
        }
        writer.finish().unwrap();
    }
    out.into_inner().len()
}

/// The order-0 entropy of the crops' residuals after PNG's average predictor, as a share
/// of their bytes: about what a lossless coder of each residual alone can reach, with the
/// sensor's noise the most of it.
fn residual_entropy(crops: &[Vec<u8>], width: usize) -> f64 {
    let mut counts = [0u64; 256];
    for crop in crops {
        for (i, &v) in crop.iter().enumerate() {
            let left = if i % width > 0 { crop[i - 1] } else { 0 };
            let up = if i >= width { crop[i - width] } else { 0 };
            let predicted = ((u16::from(left) + u16::from(up)) / 2) as u8;
            counts[usize::from(v.wrapping_sub(predicted))] += 1;
        }
    }
    let n: u64 = counts.iter().sum();
    let bits: f64 = counts
        .iter()
        .filter(|c| **c > 0)
        .map(|&c| {
            let p = c as f64 / n as f64;
            -p * p.log2()
        })
        .sum();
    bits / 8.0
}

fn bench(c: &mut Criterion) {
    let (crops, pupil_crops, full) = frames();
    println!(
        "the crops' residuals after the average predictor: order-0 entropy {:.1} % of their \
         bytes (512x448), {:.1} % (the pupil's 288x288)",
        100.0 * residual_entropy(&crops, 512),
        100.0 * residual_entropy(&pupil_crops, PUPIL_CROP[2])
    );
    let [.., w, h] = PUPIL_CROP;
    let png: usize = pupil_crops
        .iter()
        .map(|c| {
            ImageCodec::Png
                .encode(0, "left", w as u32, h as u32, c)
                .len()
        })
        .sum();
    println!(
        "the pupil's 288x288 crops as PNG: {:.1} % of their bytes",
        100.0 * png as f64 / (pupil_crops.len() * w * h) as f64
    );
    let input: usize = crops.iter().map(Vec::len).sum::<usize>() + full.len() * FRAMES.div_ceil(45);
    let zstd = Some(mcap::Compression::Zstd);
    let variants = [
        ("zstd level 1", zstd, 1, ImageCodec::Raw),
        ("zstd level 3", zstd, 3, ImageCodec::Raw),
        ("lz4", Some(mcap::Compression::Lz4), 0, ImageCodec::Raw),
        ("none", None, 0, ImageCodec::Raw),
        ("png, zstd level 1", zstd, 1, ImageCodec::Png),
        ("png, none", None, 0, ImageCodec::Png),
    ];
    for (name, compression, level, codec) in variants {
        // One timed pass for the printed figures; criterion measures the same below.
        let started = Instant::now();
        let size = write(compression, level, codec, &crops, &full);
        let seconds = started.elapsed().as_secs_f64();
        println!(
            "{name:>17}: {:.0} MB/s of input, {:.1} % of its size",
            input as f64 / 1e6 / seconds,
            100.0 * size as f64 / input as f64
        );
        c.bench_function(&format!("recorder chunks, {name}"), |b| {
            b.iter(|| write(compression, level, codec, &crops, &full))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
