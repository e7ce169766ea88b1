//! Where the pipeline's time goes, from its own per-stage clocks (`FrameResult::timings`), with
//! bare ONNX Runtime inference — the pipeline's own session on the same tensor — interleaved
//! frame by frame, before and after the pipeline in turn (so both see the same weights, cache
//! and machine state). Complements `benches/pipeline.rs`, whose
//! stage benches run each stage in isolation.
//!
//! ```text
//! cargo bench --bench pipeline_stages                       # bundled model
//! GAUSSLOC_BENCH_MODEL=path/to/model.onnx cargo bench --bench pipeline_stages
//! ```
//!
//! Two 1920×1200 mono8 frames: a large blob reaching the image border (the network's Gaussian
//! reaches the grid border, so the truncation-aware extraction runs) and a small centred one
//! (plain E-DSNT), each with the default options, with the opt-in adaptive moments
//! (`adaptive_sigmas: 2`) and with the opt-in test-time flip averaging (`flip_average`, whose
//! inference column holds both network runs). One intra-op thread; medians of 60 frames after
//! 5 warm-up.
//!
//! Two overhead figures: `whole / bare − 1` from the two medians, and the median of the
//! pipeline's own per-frame work (its time minus its own inference call) over the bare median,
//! which pairs each frame's stages with the inference of the same frame and so leaves out the
//! jitter between two separately timed inference calls.
//!
//! Each frame is run twice over: as a **fresh message** — the image copied into a new buffer
//! just before (untimed), as the node's CDR deserialisation and the replay's MCAP decode hand
//! the pipeline freshly written bytes — and from a **stale buffer**, the same allocation every
//! frame, which the previous inference has evicted from the caches (the pessimistic case).

use std::time::Instant;

mod common;

use common::blob_frame;
use gaussloc::inference::{InferenceOptions, Model};
use gaussloc::pipeline::{Pipeline, PipelineOptions, RECOMMENDED_ADAPTIVE_SIGMAS};

const FRAMES: usize = 60;
const WARM_UP: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let options = InferenceOptions {
        threads: 1,
        ..Default::default()
    };
    let load = || {
        Model::load(common::model_path("models/gaussloc.onnx"), &options)
            .expect("load the benchmark model (is ONNX Runtime installed? scripts/setup_python.sh)")
    };
    println!(
        "model {}, 1 intra-op thread, {FRAMES} frames of 1920×1200 mono8",
        common::model_path("models/gaussloc.onnx").display()
    );
    println!(
        "| frame | whole pipeline | pre-process | inference | E-DSNT (+ untruncate) | confidence + message | bare ORT, interleaved | overhead | own stages / bare |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let frames = [
        (
            "large blob at the border",
            blob_frame(1100.0, 500.0, 300.0, 180.0),
        ),
        ("small centred blob", blob_frame(960.0, 600.0, 60.0, 40.0)),
    ];
    // The defaults, then each opt-in option.
    let configurations = [
        ("", PipelineOptions::default()),
        (
            ", adaptive_sigmas 2",
            PipelineOptions {
                adaptive_sigmas: RECOMMENDED_ADAPTIVE_SIGMAS,
                ..Default::default()
            },
        ),
        (
            ", flip_average",
            PipelineOptions {
                flip_average: true,
                ..Default::default()
            },
        ),
    ];
    let frames = &frames;
    let runs = configurations.iter().flat_map(|e| {
        [true, false]
            .into_iter()
            .flat_map(move |fresh| frames.iter().map(move |f| (e, fresh, f)))
    });
    for ((label, pipeline_options), fresh, (name, img)) in runs {
        let kind = if fresh {
            "fresh message"
        } else {
            "stale buffer"
        };
        let mut pipeline = Pipeline::new(load(), *pipeline_options);
        pipeline.process_image(img).unwrap();
        let input = pipeline.input_tensor().to_vec();
        let mut out = Vec::new();
        let mut rows: [Vec<f64>; 7] = Default::default();
        for k in 0..(WARM_UP + FRAMES) {
            // Bare inference runs the pipeline's own session (same weights, same caches), and the
            // order alternates, so neither side always runs just after the other.
            let mut bare = |pipeline: &mut Pipeline| {
                let t = Instant::now();
                pipeline.model_mut().run(&input, &mut out).unwrap();
                t.elapsed().as_secs_f64() * 1e3
            };
            let b0 = if k % 2 == 1 { bare(&mut pipeline) } else { 0.0 };
            let copy = fresh.then(|| img.clone());
            let frame = copy.as_ref().unwrap_or(img);
            let t = Instant::now();
            let f = pipeline.process_image(frame).unwrap();
            let total = t.elapsed().as_secs_f64() * 1e3;
            let b = if k % 2 == 0 { bare(&mut pipeline) } else { b0 };
            if k < WARM_UP {
                continue;
            }
            let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
            for (row, v) in rows.iter_mut().zip([
                total,
                ms(f.timings.preprocess),
                ms(f.timings.inference),
                ms(f.timings.edsnt),
                ms(f.timings.postprocess),
                b,
                // The pipeline's own work this frame: everything but its inference call, which
                // is the bare call on the same session and tensor. Paired per frame, so the
                // run-to-run jitter of inference (±1 ms here) does not enter it.
                total - ms(f.timings.inference),
            ]) {
                row.push(v);
            }
        }
        let m: Vec<f64> = rows.into_iter().map(median).collect();
        println!(
            "| {name}, {kind}{label} | {:.2} ms | {:.2} ms | {:.2} ms | {:.2} ms | {:.2} ms | {:.2} ms | {:+.1} % | {:.1} % |",
            m[0],
            m[1],
            m[2],
            m[3],
            m[4],
            m[5],
            100.0 * (m[0] / m[5] - 1.0),
            100.0 * m[6] / m[5]
        );
    }
}
