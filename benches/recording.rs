//! Benchmarks of the message layer and recordings:
//! MCAP read (and write) throughput on a ~20 MB recording of 1920×1200 mono8 images, and CDR
//! encode / decode of one such image.
//!
//! ```text
//! cargo bench --bench recording -- --warm-up-time 1 --measurement-time 3
//! ```

use std::{hint::black_box, io::Cursor, path::Path};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gaussloc::{
    msgs::{self, Header, Image, Time},
    qos::QosSpec,
    recording::{Compression, RecordingReader, RecordingWriter, WriterOptions},
};

const WIDTH: u32 = 1920;
const HEIGHT: u32 = 1200;
/// 9 images of 2.3 MB: about 20.7 MB of payload.
const FRAMES: u64 = 9;

/// A synthetic camera frame: a smooth gradient (a bright blob on a dark background) plus a
/// little noise, so zstd has realistic work to do.
fn frame(i: u64) -> Image {
    let mut rng = 0x2545_f491_u32 ^ i as u32;
    let (cx, cy) = (960.0 + 40.0 * i as f32, 600.0);
    let mut data = Vec::with_capacity((WIDTH * HEIGHT) as usize);
    for y in 0..HEIGHT {
        for x in 0..WIDTH {
            rng = rng.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let r2 = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)) / (300.0 * 300.0);
            let v = 200.0 * (-r2).exp() + 10.0 + (rng >> 29) as f32;
            data.push(v.min(255.0) as u8);
        }
    }
    let header = Header::new(Time::from_nanos(1_000_000_000 + i * 100_000_000), "camera");
    Image::mono8(header, WIDTH, HEIGHT, data)
}

fn write_recording(path: &Path, images: &[Image], compression: Compression) -> u64 {
    let options = WriterOptions {
        compression,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create_with_options(path, options).expect("create");
    let topic = w
        .add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
        .expect("topic");
    for img in images {
        let t = img.header.stamp.to_nanos();
        w.write(&topic, t, t, img).expect("write");
    }
    w.finish().expect("finish");
    std::fs::metadata(path).expect("metadata").len()
}

fn read_recording(path: &Path) -> usize {
    RecordingReader::open(path)
        .expect("open")
        .map(|m| m.expect("message").data.len())
        .sum()
}

fn bench_recording(c: &mut Criterion) {
    let images: Vec<Image> = (0..FRAMES).map(frame).collect();
    let payload: u64 = images.iter().map(|i| msgs::encode(i).len() as u64).sum();
    let dir = tempfile::tempdir().expect("tempdir");

    let mut group = c.benchmark_group("mcap");
    group.sample_size(10);
    group.throughput(Throughput::Bytes(payload));
    for (name, compression) in [
        ("zstd3", Compression::Zstd { level: 3 }),
        ("uncompressed", Compression::None),
    ] {
        let path = dir.path().join(format!("{name}.mcap"));
        let size = write_recording(&path, &images, compression);
        eprintln!(
            "mcap/{name}: {FRAMES} images, {:.1} MB payload, {:.1} MB file",
            payload as f64 / 1e6,
            size as f64 / 1e6
        );
        group.bench_function(format!("read_{name}"), |b| {
            b.iter(|| black_box(read_recording(&path)))
        });
        group.bench_function(format!("write_{name}"), |b| {
            b.iter(|| black_box(write_recording(&path, &images, compression)))
        });
    }
    group.finish();

    let img = &images[0];
    let bytes = msgs::encode(img);
    let mut group = c.benchmark_group("cdr_image_1920x1200_mono8");
    group.throughput(Throughput::Bytes(bytes.len() as u64));
    group.bench_function("encode", |b| {
        b.iter(|| black_box(msgs::encode(black_box(img))))
    });
    group.bench_function("decode", |b| {
        b.iter(|| black_box(msgs::decode::<Image>(black_box(&bytes)).expect("decode")))
    });
    group.finish();

    // In-memory read, without file-system effects.
    let mut mem =
        RecordingWriter::new(Cursor::new(Vec::new()), WriterOptions::default()).expect("writer");
    let topic = mem
        .add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
        .expect("topic");
    for img in &images {
        mem.write(&topic, 0, 0, img).expect("write");
    }
    let mem = mem.finish().expect("finish").into_inner();
    let mut group = c.benchmark_group("mcap_in_memory");
    group.sample_size(10);
    group.throughput(Throughput::Bytes(payload));
    group.bench_function("read_zstd3", |b| {
        b.iter(|| {
            RecordingReader::new(Cursor::new(&mem))
                .map(|m| m.expect("message").data.len())
                .sum::<usize>()
        })
    });
    group.finish();
}

criterion_group!(benches, bench_recording);
criterion_main!(benches);
