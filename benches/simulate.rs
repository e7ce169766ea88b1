//! Render speed of `gaussloc simulate`: frames per second at 960×600 and 1920×1200
//! (data-set frames: random pose, materials, sun, sensor; one with the Earth behind the
//! target, one with black space), and the PNG encoding of a frame.
//!
//! `cargo bench --bench simulate`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gaussloc::sim::dataset::{DatasetOptions, dataset_frame, sim_camera, write_png};
use gaussloc::sim::render::{Encoding, render};
use gaussloc::sim::scene::Target;

fn bench_render(c: &mut Criterion) {
    let target = Target::tango();
    let mut group = c.benchmark_group("simulate");
    group.sample_size(10);
    group.throughput(Throughput::Elements(1));
    for (scale, label) in [(0.5, "960x600"), (1.0, "1920x1200")] {
        let camera = sim_camera(scale, false).expect("camera");
        for (earth, bg) in [(0.0, "space"), (1.0, "earth")] {
            let opts = DatasetOptions {
                scale,
                seed: 1,
                earth_fraction: earth,
                truncated_fraction: 0.0,
                placement: gaussloc::sim::randomize::PlacementOptions {
                    min_range: 8.0,
                    max_range: 8.0,
                    margin: 1.0,
                },
                ..DatasetOptions::default()
            };
            let (scene, _) = dataset_frame(&target, &camera, &opts, 1).expect("scene");
            group.bench_function(format!("render_{label}_{bg}"), |b| {
                b.iter(|| render(&target, &camera, &scene, Encoding::Mono8).expect("render"))
            });
            if earth > 0.0 {
                let frame = render(&target, &camera, &scene, Encoding::Mono8).expect("render");
                let dir = tempfile::tempdir().expect("tempdir");
                let path = dir.path().join("f.png");
                group.bench_function(format!("png_{label}_{bg}"), |b| {
                    b.iter(|| write_png(&path, &frame).expect("png"))
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
