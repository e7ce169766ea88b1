//! Per-stage latency of the localisation pipeline and its overhead over bare ONNX Runtime
//! inference of the same model on the same input.
//!
//! ```text
//! cargo bench --bench pipeline -- --warm-up-time 1 --measurement-time 3
//! GAUSSLOC_BENCH_MODEL=models/gaussloc.onnx cargo bench --bench pipeline
//! ```
//!
//! The model defaults to the test fixture (`tests/fixtures/models/gray_letterbox.onnx`, a 64×48
//! box filter: near-zero network cost, so the figures isolate the pipeline's own work); set
//! `GAUSSLOC_BENCH_MODEL` for a real network. Images are 1920×1200 (SPEED+ size) mono8 and rgb8;
//! decode is measured on PNG and JPEG encodings of the mono8 frame. ONNX Runtime runs with one
//! intra-op thread (`GAUSSLOC_BENCH_THREADS` to change).

use std::hint::black_box;

mod common;

use common::{FIXTURE_MODEL, H, W, frame, rgb};
use criterion::{Criterion, criterion_group, criterion_main};
use gaussloc::edsnt::Edsnt;
use gaussloc::inference::{InferenceOptions, Model};
use gaussloc::msgs::{CompressedImage, Image};
use gaussloc::pipeline::{Pipeline, PipelineOptions};
use gaussloc::preprocess::{Decoder, ImageView, Preprocessor};

fn threads() -> usize {
    std::env::var("GAUSSLOC_BENCH_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1)
}

fn load() -> Model {
    Model::load(
        common::model_path(FIXTURE_MODEL),
        &InferenceOptions {
            threads: threads(),
            ..Default::default()
        },
    )
    .expect("load the benchmark model (is ONNX Runtime installed? scripts/setup_python.sh)")
}

fn compressed(img: &Image, png: bool) -> CompressedImage {
    use image::ImageEncoder;
    let mut data = Vec::new();
    if png {
        image::codecs::png::PngEncoder::new(&mut data)
            .write_image(&img.data, W, H, image::ExtendedColorType::L8)
            .unwrap();
    } else {
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, 90)
            .encode(&img.data, W, H, image::ExtendedColorType::L8)
            .unwrap();
    }
    CompressedImage {
        header: img.header.clone(),
        format: if png { "png" } else { "jpeg" }.into(),
        data,
    }
}

fn bench(c: &mut Criterion) {
    let img = frame();
    let img_rgb = rgb(&img);
    let png = compressed(&img, true);
    let jpeg = compressed(&img, false);
    let mut model = load();
    let spec = model.spec().clone();
    eprintln!(
        "model {} ({}×{}, {:?}, {}), {} intra-op thread(s)",
        common::model_path(FIXTURE_MODEL).display(),
        spec.width,
        spec.height,
        spec.color,
        spec.resize,
        threads()
    );
    let mut g = c.benchmark_group("pipeline");

    let mut dec = Decoder::new();
    g.bench_function("decode_png_1920x1200", |b| {
        b.iter(|| dec.decode(black_box(&png)).map(|v| v.width()).unwrap())
    });
    g.bench_function("decode_jpeg_1920x1200", |b| {
        b.iter(|| dec.decode(black_box(&jpeg)).map(|v| v.width()).unwrap())
    });

    let mut pre = Preprocessor::new(&spec, None);
    let mut input = Vec::new();
    g.bench_function("preprocess_mono8", |b| {
        b.iter(|| {
            pre.run(&ImageView::from_image(black_box(&img)).unwrap(), &mut input)
                .unwrap()
        })
    });
    g.bench_function("preprocess_rgb8", |b| {
        b.iter(|| {
            pre.run(
                &ImageView::from_image(black_box(&img_rgb)).unwrap(),
                &mut input,
            )
            .unwrap()
        })
    });
    pre.run(&ImageView::from_image(&img).unwrap(), &mut input)
        .unwrap();

    let mut out = Vec::new();
    g.bench_function("inference_bare_ort", |b| {
        b.iter(|| model.run(black_box(&input), &mut out).unwrap())
    });
    model.run(&input, &mut out).unwrap();

    let mut edsnt = Edsnt::new(spec.width as usize, spec.height as usize);
    let mut heat = Vec::new();
    g.bench_function("edsnt_softmax", |b| {
        b.iter(|| {
            Edsnt::softmax_into(black_box(&out), &mut heat).unwrap();
            edsnt.extract(&heat).unwrap()
        })
    });

    let mut p = Pipeline::new(load(), PipelineOptions::default());
    g.bench_function("pipeline_mono8", |b| {
        b.iter(|| p.process_image(black_box(&img)).unwrap())
    });
    g.bench_function("pipeline_png", |b| {
        b.iter(|| p.process_compressed(black_box(&png)).unwrap())
    });
    let mut p = Pipeline::new(
        load(),
        PipelineOptions {
            confidence: false,
            ..Default::default()
        },
    );
    g.bench_function("pipeline_mono8_no_confidence", |b| {
        b.iter(|| p.process_image(black_box(&img)).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
