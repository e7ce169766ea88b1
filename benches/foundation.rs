//! Foundation benchmarks: E-DSNT beside a plain read pass over the same buffer, label
//! generation (poses/s), the metrics of one predicted/true pair, and the ellipse calibration
//! (applied per frame, beside E-DSNT on the bundled model's grid; fitted on 600 pairs).
//!
//! `cargo bench --bench foundation`

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Point3, Rotation3, Vector3};

use gaussloc::calibration::EllipseCalibration;
use gaussloc::camera::{Camera, Pose};
use gaussloc::edsnt::Edsnt;
use gaussloc::geometry::{Ellipse, Ellipsoid, Gaussian2, project_ellipsoid};
use gaussloc::labels::{LabelRecord, render_gaussian, render_gaussian_into};
use gaussloc::metrics::{ImageGrid, evaluate_pair};

/// The baseline: sum every f32 of the heatmap into f64, with the same 8-lane accumulator
/// structure as E-DSNT (the least any exact-in-f64 reduction over the buffer must do).
fn read_pass(data: &[f32]) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = data.chunks_exact(8);
    let tail: f64 = chunks.remainder().iter().map(|&v| v as f64).sum();
    for c in chunks {
        for k in 0..8 {
            acc[k] += c[k] as f64;
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// A second baseline: the loop most code writes, `iter().map(f64::from).sum()` — one dependent
/// chain of additions, latency-bound rather than bandwidth-bound.
fn sequential_sum(data: &[f32]) -> f64 {
    data.iter().map(|&v| v as f64).sum()
}

fn bench_edsnt(c: &mut Criterion) {
    let mut group = c.benchmark_group("edsnt");
    for (w, h) in [(512usize, 320usize), (256, 256)] {
        let g = Gaussian2::from_arrays(
            [w as f64 * 0.45, h as f64 * 0.55],
            [[900.0, 200.0], [200.0, 500.0]],
        )
        .unwrap();
        let heat = render_gaussian(&g, w, h).unwrap().to_f32();
        let mut layer = Edsnt::new(w, h);
        group.throughput(Throughput::Bytes((w * h * 4) as u64));
        let id = format!("{w}x{h}");
        group.bench_with_input(BenchmarkId::new("read_pass", &id), &heat, |b, d| {
            b.iter(|| read_pass(black_box(d)))
        });
        group.bench_with_input(BenchmarkId::new("sequential_sum", &id), &heat, |b, d| {
            b.iter(|| sequential_sum(black_box(d)))
        });
        group.bench_with_input(BenchmarkId::new("edsnt", &id), &heat, |b, d| {
            b.iter(|| layer.extract(black_box(d)).unwrap())
        });
        let logits: Vec<f32> = heat.iter().map(|&p| (p.max(1e-30)).ln()).collect();
        group.bench_with_input(BenchmarkId::new("edsnt_logits", &id), &logits, |b, d| {
            b.iter(|| layer.extract_logits(black_box(d)).unwrap())
        });
    }
    // The bundled model's grid: rendering a Gaussian (the confidence renders one per frame, the
    // truncation-aware extraction one per iteration) and a whole truncation-aware extraction of
    // a Gaussian cut by the right border.
    let (w, h) = (256usize, 160usize);
    let cut = Gaussian2::from_arrays([240.0, 90.0], [[900.0, 150.0], [150.0, 400.0]]).unwrap();
    let mut buffer = Vec::new();
    group.bench_function("render_gaussian_256x160", |b| {
        b.iter(|| render_gaussian_into(black_box(&cut), w, h, &mut buffer).unwrap())
    });
    let heat = render_gaussian(&cut, w, h).unwrap();
    let mut layer = Edsnt::new(w, h);
    let observed = layer.extract(&heat.data).unwrap();
    let renders = layer.untruncate(&observed, 30, 1e-6).unwrap().1;
    eprintln!("untruncate of the cut Gaussian: {renders} renderings");
    group.bench_function("untruncate_256x160", |b| {
        b.iter(|| layer.untruncate(black_box(&observed), 30, 1e-6).unwrap())
    });
    // The distractor-robust adaptive moments (the pipeline's default, s = 2) on the same grid:
    // a target with a fainter, wide blob beside it, against plain E-DSNT of that heatmap.
    let target = Gaussian2::from_arrays([90.0, 70.0], [[60.0, 15.0], [15.0, 40.0]]).unwrap();
    let blob = Gaussian2::from_arrays([180.0, 110.0], [[400.0, 0.0], [0.0, 400.0]]).unwrap();
    let (t, d) = (
        render_gaussian(&target, w, h).unwrap(),
        render_gaussian(&blob, w, h).unwrap(),
    );
    let mixed: Vec<f32> = t
        .data
        .iter()
        .zip(&d.data)
        .map(|(t, d)| (0.8 * t + 0.2 * d) as f32)
        .collect();
    let whole = layer.extract(&mixed).unwrap();
    let passes = layer.adaptive(&mixed, &whole, 2.0, 20).unwrap().1;
    eprintln!("adaptive moments of the distracted heatmap: {passes} passes");
    group.bench_function("edsnt_distracted_256x160", |b| {
        b.iter(|| layer.extract(black_box(&mixed)).unwrap())
    });
    group.bench_function("adaptive_256x160", |b| {
        b.iter(|| layer.adaptive(black_box(&mixed), &whole, 2.0, 20).unwrap())
    });
    // The per-frame JS confidence of a fit against a noisy network-like heatmap (logits given,
    // as the pipeline passes them).
    // Logits of a noisy network-like heatmap: log-density (floored) plus a fixed ripple.
    let noisy_logits = |heat: &[f64], floor: f64| -> Vec<f32> {
        heat.iter()
            .enumerate()
            .map(|(i, &v)| {
                (v.max(1e-30).ln().max(floor) + 0.3 * ((i * 7919 % 101) as f64 / 101.0)) as f32
            })
            .collect()
    };
    // The large target reaching the border (its support box is the whole grid), and a small
    // one (σ ≈ 5 px, the typical far-range case: most of the grid lies outside the box).
    let small = Gaussian2::from_arrays([120.0, 70.0], [[30.0, 6.0], [6.0, 20.0]]).unwrap();
    let cases = [
        (
            "confidence_256x160",
            noisy_logits(&heat.data, f64::NEG_INFINITY),
            Gaussian2::from_arrays([236.0, 92.0], [[850.0, 140.0], [140.0, 420.0]]).unwrap(),
        ),
        (
            "confidence_256x160_small",
            noisy_logits(&render_gaussian(&small, w, h).unwrap().data, -60.0),
            Gaussian2::from_arrays([121.0, 69.5], [[28.0, 5.0], [5.0, 22.0]]).unwrap(),
        ),
    ];
    let mut scratch = Vec::new();
    for (name, logits, fitted) in &cases {
        let mut p = Vec::new();
        let ln_z = Edsnt::softmax_into(logits, &mut p).unwrap();
        group.bench_function(*name, |b| {
            b.iter(|| {
                gaussloc::pipeline::confidence(
                    black_box(&p),
                    gaussloc::pipeline::HeatmapLogs::Logits { logits, ln_z },
                    fitted,
                    w,
                    h,
                    &mut scratch,
                )
            })
        });
    }
    group.finish();
}

fn bench_labels(c: &mut Criterion) {
    let camera = Camera::speed_plus();
    let tango = Ellipsoid::from_dimensions([0.80, 0.75, 0.32]).unwrap();
    let poses: Vec<Pose> = (0..1000)
        .map(|k| {
            let t = k as f64;
            Pose::new(
                Rotation3::from_euler_angles(t * 0.37, t * 0.11, t * 0.73),
                Vector3::new(
                    (t * 0.13).sin(),
                    (t * 0.29).cos() * 0.5,
                    5.0 + (k % 20) as f64,
                ),
            )
            .unwrap()
        })
        .collect();
    let mut group = c.benchmark_group("labels");
    group.throughput(Throughput::Elements(poses.len() as u64));
    group.bench_function("project_ellipsoid_1000_poses", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for p in &poses {
                let g = project_ellipsoid(&tango, &camera, black_box(p)).unwrap();
                let e = g.to_ellipse();
                acc += e.semi_major + g.bbox()[0];
            }
            acc
        })
    });
    group.bench_function("label_record_1000_poses", |b| {
        b.iter(|| {
            for p in &poses {
                black_box(LabelRecord::new(
                    "img",
                    &project_ellipsoid(&tango, &camera, black_box(p)).unwrap(),
                ));
            }
        })
    });
    let _ = Point3::<f64>::origin();
    group.finish();
}

fn bench_metrics(c: &mut Criterion) {
    let grid = ImageGrid::new(1920, 1200);
    let truth = Ellipse {
        center: [960.0, 600.0],
        semi_major: 220.0,
        semi_minor: 140.0,
        angle: 0.3,
    };
    let pred = Ellipse {
        center: [963.0, 597.5],
        semi_major: 214.0,
        semi_minor: 143.0,
        angle: 0.33,
    };
    c.bench_function("metrics/evaluate_pair_1920x1200_a220", |b| {
        b.iter(|| evaluate_pair(black_box(&pred), black_box(&truth), grid).unwrap())
    });
}

fn bench_calibration(c: &mut Criterion) {
    let mut group = c.benchmark_group("calibration");
    // The bundled model's coefficients (models/README.md) and grid.
    let k = EllipseCalibration::new(-0.0768, 1.0388, -0.1604, 1.2161).unwrap();
    let (w, h) = (288usize, 192usize);
    let g = Gaussian2::from_arrays([130.0, 90.0], [[120.0, 40.0], [40.0, 60.0]]).unwrap();
    let heat = render_gaussian(&g, w, h).unwrap().to_f32();
    let mut layer = Edsnt::new(w, h);
    group.bench_function("edsnt_288x192", |b| {
        b.iter(|| layer.extract(black_box(&heat)).unwrap())
    });
    group.bench_function("apply", |b| b.iter(|| k.apply(black_box(&g)).unwrap()));
    // 600 pairs, the validation split's size: varied sizes, shapes and angles.
    let pairs: Vec<(Gaussian2, Gaussian2)> = (0..600)
        .map(|i| {
            let t = i as f64;
            let (a, b, th) = (4.0 + (t * 0.37) % 40.0, 3.0 + (t * 0.71) % 12.0, t * 0.13);
            let r = nalgebra::Rotation2::new(th).into_inner();
            let cov = r * nalgebra::Matrix2::new(a * a, 0.0, 0.0, b * b) * r.transpose();
            let p = Gaussian2::new(nalgebra::Vector2::new(100.0, 80.0), cov).unwrap();
            (p, k.apply(&p).unwrap())
        })
        .collect();
    group.bench_function("fit_600", |b| {
        b.iter(|| EllipseCalibration::fit(black_box(&pairs)).unwrap())
    });
}

criterion_group!(
    benches,
    bench_edsnt,
    bench_labels,
    bench_metrics,
    bench_calibration
);
criterion_main!(benches);
