//! Tests of `gaussloc simulate`: determinism, geometric consistency of the renderer, data-set
//! files and MCAP recordings. Images are kept small (scale 0.1: 192×120) for debug builds.

mod common;

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::process::Command;

use gaussloc::camera::{Camera, Pose};
use gaussloc::geometry::project_ellipsoid;
use gaussloc::msgs::{CameraInfo, GaussianEllipse, Image, PoseStamped};
use gaussloc::recording::RecordingReader;
use gaussloc::sim::dataset::{
    CameraJson, DatasetOptions, DatasetRow, dataset_frame, sim_camera, write_dataset,
};
use gaussloc::sim::randomize::projected_bounds;
use gaussloc::sim::recording::{RecordingOptions, plan, write_recording};
use gaussloc::sim::render::{Encoding, RenderedFrame, render};
use gaussloc::sim::scene::Target;
use gaussloc::sim::trajectory::Scenario;
use nalgebra::{Point2, Point3, UnitQuaternion, Vector3};

fn with_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .expect("thread pool")
        .install(f)
}

fn small_dataset(count: usize, seed: u64) -> DatasetOptions {
    DatasetOptions {
        count,
        seed,
        scale: 0.1,
        truncated_fraction: 0.3,
        earth_fraction: 0.5,
        ..DatasetOptions::default()
    }
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for sub in ["", "images"] {
        for e in fs::read_dir(dir.join(sub)).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_file() {
                let name = format!("{sub}/{}", e.file_name().to_string_lossy());
                out.insert(name, fs::read(e.path()).unwrap());
            }
        }
    }
    out
}

#[test]
fn dataset_is_deterministic_and_thread_count_independent() {
    let opts = small_dataset(6, 11);
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    with_threads(1, || write_dataset(a.path(), &opts, &|_, _| {})).unwrap();
    with_threads(3, || write_dataset(b.path(), &opts, &|_, _| {})).unwrap();
    let fa = files(a.path());
    let fb = files(b.path());
    // The images, the three pose lists, camera.json and the options they were rendered with.
    assert_eq!(fa.len(), 6 + 5, "{:?}", fa.keys().collect::<Vec<_>>());
    assert!(fa.contains_key("/simulate_options.txt"), "{:?}", fa.keys());
    assert_eq!(fa, fb);
    // Another seed gives other images.
    let c = tempfile::tempdir().unwrap();
    write_dataset(c.path(), &small_dataset(6, 12), &|_, _| {}).unwrap();
    assert_ne!(
        fa["images/img000001.png"],
        files(c.path())["images/img000001.png"]
    );
}

#[test]
fn rendering_is_thread_count_independent_rgb_and_distorted() {
    for distortion in [false, true] {
        let camera = sim_camera(0.1, distortion).unwrap();
        let target = Target::tango();
        let opts = small_dataset(1, 5);
        let (scene, _) = dataset_frame(&target, &camera, &opts, 3).unwrap();
        let one = with_threads(1, || render(&target, &camera, &scene, Encoding::Rgb8)).unwrap();
        let four = with_threads(4, || render(&target, &camera, &scene, Encoding::Rgb8)).unwrap();
        assert_eq!(one, four);
        assert_eq!(one.data.len(), 192 * 120 * 3);
    }
}

/// Checks a rendered frame against the geometry of its pose.
fn check_frame(target: &Target, camera: &Camera, pose: &Pose, frame: &RenderedFrame, what: &str) {
    let bbox = frame
        .silhouette_bbox()
        .unwrap_or_else(|| panic!("{what}: empty silhouette"));
    let pb = projected_bounds(target, camera, pose).expect("target in front");
    let (w, h) = (camera.width as f64, camera.height as f64);
    // Silhouette ⊂ projected 3-D box + 1 px (anti-aliasing), clipped to the image.
    let clip = |v: f64, hi: f64| v.clamp(0.0, hi);
    assert!(
        bbox[0] as f64 >= clip(pb[0] - 1.0, w - 1.0),
        "{what}: {bbox:?} vs {pb:?}"
    );
    assert!(
        bbox[1] as f64 >= clip(pb[1] - 1.0, h - 1.0),
        "{what}: {bbox:?} vs {pb:?}"
    );
    assert!(
        bbox[2] as f64 <= clip(pb[2] + 1.0, w - 1.0),
        "{what}: {bbox:?} vs {pb:?}"
    );
    assert!(
        bbox[3] as f64 <= clip(pb[3] + 1.0, h - 1.0),
        "{what}: {bbox:?} vs {pb:?}"
    );
    // The projected ellipsoid's centre lies on the silhouette.
    let g = project_ellipsoid(&Target::ellipsoid(), camera, pose).unwrap();
    let (x, y) = (g.mean.x.round(), g.mean.y.round());
    if (0.0..w).contains(&x) && (0.0..h).contains(&y) {
        let cov = frame.coverage[y as usize * camera.width as usize + x as usize];
        assert!(
            cov > 0,
            "{what}: no coverage at the ellipse centre ({x}, {y})"
        );
    } else {
        panic!("{what}: ellipse centre ({x}, {y}) outside the image");
    }
}

#[test]
fn rendered_target_lies_where_its_pose_says() {
    let camera = sim_camera(0.1, false).unwrap();
    let target = Target::tango();
    let opts = small_dataset(1, 21);
    let mut truncated_seen = 0;
    for k in 1..=12 {
        let (scene, truncated) = dataset_frame(&target, &camera, &opts, k).unwrap();
        let frame = render(&target, &camera, &scene, Encoding::Mono8).unwrap();
        check_frame(&target, &camera, &scene.pose, &frame, &format!("frame {k}"));
        // Drawn in view ⇒ not touching the border; drawn truncated ⇒ cut by it.
        assert_eq!(frame.touches_border(), truncated, "frame {k}");
        truncated_seen += usize::from(truncated);
    }
    assert!(truncated_seen > 0);
}

#[test]
fn close_up_pose_silhouette_matches_the_body_box() {
    // A face-on view of the -z face (bottom) at 6 m: the silhouette is the body box seen
    // face-on (0.80 × 0.75 m), the antennas sticking out beyond it in x.
    let camera = sim_camera(0.1, false).unwrap();
    let target = Target::tango();
    let pose = Pose::new(
        nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        Vector3::new(0.0, 0.0, 6.0),
    )
    .unwrap();
    let opts = small_dataset(1, 1);
    let (mut scene, _) = dataset_frame(&target, &camera, &opts, 1).unwrap();
    scene.pose = pose;
    let frame = render(&target, &camera, &scene, Encoding::Mono8).unwrap();
    check_frame(&target, &camera, &pose, &frame, "face-on");
    let b = frame.silhouette_bbox().unwrap();
    let f = camera.k[(0, 0)];
    let half_w = 0.5427 * f / (6.0 - 0.094); // antennas reach x ±0.5427
    let half_h = 0.375 * f / (6.0 - 0.16);
    let c = camera.project(&pose, &Point3::origin()).unwrap();
    assert!((b[0] as f64 - (c.x - half_w)).abs() <= 1.5, "{b:?}");
    assert!((b[2] as f64 - (c.x + half_w)).abs() <= 1.5, "{b:?}");
    // Top (y) edge: the body's +y edge maps up or down depending on the flip; either way ±half_h
    // (the antenna on −y reaches further, so check only the +y side here).
    let lo = (c.y - half_h).min(c.y + half_h);
    let hi = (c.y - half_h).max(c.y + half_h);
    assert!(b[1] as f64 <= lo + 1.5 && b[3] as f64 >= hi - 1.5, "{b:?}");
}

#[test]
fn dataset_rows_round_trip_to_the_rendered_pose_and_camera_json_parses() {
    let opts = small_dataset(10, 7);
    let dir = tempfile::tempdir().unwrap();
    let summary = write_dataset(dir.path(), &opts, &|_, _| {}).unwrap();
    assert_eq!(summary.counts, [8, 1, 1]);
    let camera = sim_camera(opts.scale, false).unwrap();
    let target = Target::tango();
    let mut all = Vec::new();
    for name in ["train.json", "validation.json", "test.json"] {
        let text = fs::read_to_string(dir.path().join(name)).unwrap();
        let rows: Vec<DatasetRow> = serde_json::from_str(&text).unwrap();
        // The keys SPEED+ tools read.
        let raw: serde_json::Value = serde_json::from_str(&text).unwrap();
        for r in raw.as_array().unwrap() {
            for key in [
                "filename",
                "q_vbs2tango_true",
                "r_Vo2To_vbs_true",
                "silhouette_bbox",
                "out_of_frame",
            ] {
                assert!(r.get(key).is_some(), "{name}: missing {key}");
            }
        }
        all.extend(rows);
    }
    assert_eq!(all.len(), 10);
    for (i, row) in all.iter().enumerate() {
        let k = i as u64 + 1;
        assert_eq!(row.filename, format!("img{k:06}.png"));
        assert!(dir.path().join("images").join(&row.filename).is_file());
        let (scene, _) = dataset_frame(&target, &camera, &opts, k).unwrap();
        let back = Pose::from_speed(row.q_vbs2tango_true, row.r_vo2to_vbs_true).unwrap();
        assert!((back.rotation.matrix() - scene.pose.rotation.matrix()).norm() < 1e-12);
        assert!((back.translation - scene.pose.translation).norm() < 1e-12);
        // SPEED's convention: X_cam = dcm(q)ᵀ X_body + r.
        let dcm = gaussloc::camera::speed_dcm(row.q_vbs2tango_true).unwrap();
        let x = Vector3::new(0.3, -0.2, 0.1);
        let cam = dcm.transpose() * x + Vector3::from(row.r_vo2to_vbs_true);
        assert!((cam - scene.pose.transform_point(&Point3::from(x)).coords).norm() < 1e-12);
        let frame = render(&target, &camera, &scene, opts.encoding).unwrap();
        assert_eq!(row.silhouette_bbox, frame.silhouette_bbox());
        assert_eq!(row.out_of_frame, frame.touches_border());
    }
    let cj: CameraJson =
        serde_json::from_str(&fs::read_to_string(dir.path().join("camera.json")).unwrap()).unwrap();
    assert_eq!((cj.Nu, cj.Nv), (192, 120));
    assert_eq!(cj.distCoeffs, [0.0; 5]);
    let cam2 = cj.to_camera().unwrap();
    assert!((cam2.k - camera.k).abs().max() < 1e-12);
    assert!(cam2.distortion.is_none());
    assert!((cj.fx / cj.ppx - camera.k[(0, 0)]).abs() < 1e-9);
}

#[test]
fn distortion_flag_writes_speed_plus_coefficients() {
    let opts = DatasetOptions {
        distortion: true,
        ..small_dataset(1, 2)
    };
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &opts, &|_, _| {}).unwrap();
    let cj: CameraJson =
        serde_json::from_str(&fs::read_to_string(dir.path().join("camera.json")).unwrap()).unwrap();
    // serde_json's default float parser may be off by one ulp.
    let expect = Camera::speed_plus().distortion.unwrap().to_opencv();
    for (a, b) in cj.distCoeffs.iter().zip(expect) {
        assert!((a - b).abs() <= 1e-15 * b.abs(), "{a} vs {b}");
    }
}

fn small_recording(scenario: Scenario, frames: usize) -> RecordingOptions {
    RecordingOptions {
        scenario,
        seed: 4,
        frames,
        rate: 5.0,
        scale: 0.1,
        encoding: Encoding::Mono8,
        distortion: false,
        only_first: None,
        rosbag2_version: gaussloc::recording::Rosbag2Version::V9,
    }
}

#[test]
fn recording_is_byte_identical_across_runs_and_thread_counts() {
    // Same file name (rosbag2's metadata names the file), different directories.
    let (da, db) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let opts = small_recording(Scenario::Tumbling, 3);
    let (a, b) = (da.path().join("r.mcap"), db.path().join("r.mcap"));
    with_threads(1, || write_recording(&a, &opts, &|_, _| {})).unwrap();
    with_threads(3, || write_recording(&b, &opts, &|_, _| {})).unwrap();
    assert_eq!(fs::read(&a).unwrap(), fs::read(&b).unwrap());
}

#[test]
fn recording_ground_truth_is_the_projected_ellipsoid() {
    for scenario in [Scenario::Approach, Scenario::Flyaround] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let opts = small_recording(scenario, 4);
        let summary = write_recording(&path, &opts, &|_, _| {}).unwrap();
        assert_eq!(summary.frames, 4);
        let plan = plan(&opts).unwrap();
        let mut counts = BTreeMap::<String, usize>::new();
        let mut stamps = BTreeMap::<String, Vec<u64>>::new();
        for m in RecordingReader::open(&path).unwrap() {
            let m = m.unwrap();
            *counts.entry(m.topic.clone()).or_default() += 1;
            let k = stamps.entry(m.topic.clone()).or_default().len();
            let pose = plan.scenes[k].pose;
            let stamp_ns = match m.topic.as_str() {
                "/camera/image_raw" => {
                    let img: Image = m.decode().unwrap();
                    assert_eq!(img.header.frame_id, "camera_optical_frame");
                    assert_eq!(
                        (img.width, img.height, img.encoding.as_str()),
                        (192, 120, "mono8")
                    );
                    img.header.stamp.to_nanos()
                }
                "/camera/camera_info" => {
                    let info: CameraInfo = m.decode().unwrap();
                    let k = plan.camera.k;
                    assert_eq!(info.k[0], k[(0, 0)]);
                    assert_eq!(info.k[5], k[(1, 2)]);
                    assert_eq!(info.d, vec![0.0; 5]);
                    assert_eq!(info.distortion_model, "plumb_bob");
                    assert_eq!(info.p[3], 0.0);
                    info.header.stamp.to_nanos()
                }
                "/camera/pose" => {
                    let p: PoseStamped = m.decode().unwrap();
                    assert_eq!(p.header.frame_id, "target");
                    let c = pose.camera_center();
                    let pos = &p.pose.position;
                    assert!((Vector3::new(pos.x, pos.y, pos.z) - c.coords).norm() < 1e-9);
                    let o = &p.pose.orientation;
                    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        o.w, o.x, o.y, o.z,
                    ));
                    // Orientation: camera → target; the optical axis in target coordinates.
                    let axis = q * Vector3::z();
                    let expect = pose.rotation.inverse() * Vector3::z();
                    assert!((axis - expect).norm() < 1e-9);
                    p.header.stamp.to_nanos()
                }
                "/gaussloc/ground_truth" => {
                    let gt: GaussianEllipse = m.decode().unwrap();
                    let g = project_ellipsoid(&Target::ellipsoid(), &plan.camera, &pose).unwrap();
                    assert_eq!(gt.mean, [g.mean.x, g.mean.y]);
                    let c = g.covariance;
                    assert_eq!(gt.covariance, [c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]]);
                    let e = g.to_ellipse();
                    assert!((gt.semi_major - e.semi_major).abs() < 1e-9);
                    assert!((gt.semi_minor - e.semi_minor).abs() < 1e-9);
                    assert_eq!(gt.confidence, 1.0);
                    assert_eq!((gt.image_width, gt.image_height), (192, 120));
                    assert_eq!(gt.header.frame_id, "camera_optical_frame");
                    let b = g.bbox();
                    let out = b[0] < -0.5 || b[1] < -0.5 || b[2] > 191.5 || b[3] > 119.5;
                    assert_eq!(gt.truncated, out);
                    gt.header.stamp.to_nanos()
                }
                other => panic!("unexpected topic {other}"),
            };
            assert_eq!(stamp_ns, m.log_time);
            stamps.get_mut(&m.topic).unwrap().push(stamp_ns);
        }
        assert_eq!(counts.len(), 4, "{counts:?}");
        assert!(counts.values().all(|&n| n == 4), "{counts:?}");
        // Same stamps on all topics, 1/rate apart, from 2026-01-01.
        let s = &stamps["/camera/image_raw"];
        assert!(stamps.values().all(|v| v == s));
        assert_eq!(s[0], 1_767_225_600_000_000_000);
        assert_eq!(s[1] - s[0], 200_000_000);
    }
}

#[test]
fn recorded_images_show_the_target_where_the_ground_truth_is() {
    let opts = small_recording(Scenario::Tumbling, 2);
    let plan = plan(&opts).unwrap();
    let target = Target::tango();
    for scene in &plan.scenes {
        let frame = render(&target, &plan.camera, scene, Encoding::Mono8).unwrap();
        check_frame(&target, &plan.camera, &scene.pose, &frame, "tumbling");
    }
}

#[test]
fn cli_dataset_and_bad_arguments() {
    let exe = env!("CARGO_BIN_EXE_gaussloc");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let st = Command::new(exe)
        .args([
            "simulate", "dataset", "--count", "3", "--scale", "0.1", "--seed", "9",
        ])
        .args(["--split", "0.34,0.33,0.33", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    for f in ["train.json", "validation.json", "test.json", "camera.json"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    for bad in [
        vec!["--scale=-1"],
        vec!["--scale", "NaN"],
        vec!["--scale", "1000"],
        vec!["--max-range", "1"],
        vec!["--split", "1,2"],
        vec!["--truncated-fraction", "2"],
        vec!["--min-range", "0"],
    ] {
        let st = Command::new(exe)
            .args(["simulate", "dataset", "--count", "1", "--out"])
            .arg(dir.path().join("bad"))
            .args(&bad)
            .output()
            .unwrap();
        assert_eq!(
            st.status.code(),
            Some(1),
            "{bad:?}: {}",
            String::from_utf8_lossy(&st.stderr)
        );
        assert!(String::from_utf8_lossy(&st.stderr).contains("error"));
    }
    for bad in [
        vec!["--frames", "0"],
        vec!["--rate", "0"],
        vec!["--rate", "inf"],
    ] {
        let st = Command::new(exe)
            .args([
                "simulate",
                "recording",
                "--scenario",
                "approach",
                "--scale",
                "0.1",
                "--out",
            ])
            .arg(dir.path().join("bad.mcap"))
            .args(&bad)
            .output()
            .unwrap();
        assert_eq!(
            st.status.code(),
            Some(1),
            "{bad:?}: {}",
            String::from_utf8_lossy(&st.stderr)
        );
    }
}

#[test]
fn ellipse_centre_projection_is_consistent_with_camera_project() {
    // The ground truth ellipse centre is near the projected body origin (perspective shifts it
    // slightly): a sanity check on the conventions shared with `project_ellipsoid`.
    let camera = sim_camera(0.25, false).unwrap();
    let pose = Pose::from_speed([0.9, 0.2, -0.3, 0.1], [0.3, -0.2, 8.0]).unwrap();
    let g = project_ellipsoid(&Target::ellipsoid(), &camera, &pose).unwrap();
    let c = camera.project(&pose, &Point3::origin()).unwrap();
    assert!((Point2::new(g.mean.x, g.mean.y) - c).norm() < 1.0);
}

/// SHA-256 (FIPS 180-4), for checking the committed recordings without a new dependency.
fn sha256_hex(data: &[u8]) -> String {
    const K: [u32; 64] = [
        0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
        0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
        0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
        0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
        0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
        0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
        0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
        0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
        0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
        0xc67178f2,
    ];
    let mut h: [u32; 8] = [
        0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab,
        0x5be0cd19,
    ];
    let mut msg = data.to_vec();
    let bits = (data.len() as u64).wrapping_mul(8);
    msg.push(0x80);
    while msg.len() % 64 != 56 {
        msg.push(0);
    }
    msg.extend_from_slice(&bits.to_be_bytes());
    let mut w = [0u32; 64];
    for block in msg.chunks_exact(64) {
        for (i, c) in block.chunks_exact(4).enumerate() {
            w[i] = u32::from_be_bytes([c[0], c[1], c[2], c[3]]);
        }
        for i in 16..64 {
            let s0 = w[i - 15].rotate_right(7) ^ w[i - 15].rotate_right(18) ^ (w[i - 15] >> 3);
            let s1 = w[i - 2].rotate_right(17) ^ w[i - 2].rotate_right(19) ^ (w[i - 2] >> 10);
            w[i] = w[i - 16]
                .wrapping_add(s0)
                .wrapping_add(w[i - 7])
                .wrapping_add(s1);
        }
        let mut v = h;
        for i in 0..64 {
            let s1 = v[4].rotate_right(6) ^ v[4].rotate_right(11) ^ v[4].rotate_right(25);
            let ch = (v[4] & v[5]) ^ (!v[4] & v[6]);
            let t1 = v[7]
                .wrapping_add(s1)
                .wrapping_add(ch)
                .wrapping_add(K[i])
                .wrapping_add(w[i]);
            let s0 = v[0].rotate_right(2) ^ v[0].rotate_right(13) ^ v[0].rotate_right(22);
            let maj = (v[0] & v[1]) ^ (v[0] & v[2]) ^ (v[1] & v[2]);
            let t2 = s0.wrapping_add(maj);
            v = [
                t1.wrapping_add(t2),
                v[0],
                v[1],
                v[2],
                v[3].wrapping_add(t1),
                v[4],
                v[5],
                v[6],
            ];
        }
        for (a, b) in h.iter_mut().zip(v) {
            *a = a.wrapping_add(b);
        }
    }
    h.iter().map(|x| format!("{x:08x}")).collect()
}

/// `HASH  NAME` lines of a sha256sum file.
fn read_sums(path: &Path) -> BTreeMap<String, String> {
    fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter_map(|l| l.split_once("  "))
        .map(|(h, n)| (n.trim().to_string(), h.to_string()))
        .collect()
}

#[test]
fn sha256_known_answers() {
    assert_eq!(
        sha256_hex(b""),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
    assert_eq!(
        sha256_hex(b"abc"),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
    let pattern: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
    assert_eq!(
        sha256_hex(&pattern),
        "59425e4412e296fc74736673ce067027f384203f59c0d2c3e6be7b13347b3ffc"
    );
}

/// The committed recordings are the files `recordings/SHA256SUMS` names (cheap: hashing only).
#[test]
fn committed_recordings_match_their_checksums() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings");
    let sums = read_sums(&dir.join("SHA256SUMS"));
    assert_eq!(sums.len(), 3, "{sums:?}");
    for (name, hash) in &sums {
        let data = fs::read(dir.join(name)).unwrap();
        assert!(data.len() <= 8_000_000, "{name}: {} bytes", data.len());
        assert_eq!(&sha256_hex(&data), hash, "{name}");
    }
}

/// Regenerates the first 3 frames of `recordings/tumbling.mcap`'s command (see
/// recordings/README.md) and compares with the golden hash in `recordings/GOLDEN.sha256`
/// (the full recordings take too long in a debug build).
#[test]
fn first_frames_of_the_tumbling_recording_match_the_golden() {
    if ros2_client::COMPILED_ROS_DISTRO != ros2_client::RosDistro::Jazzy {
        // The rosbag2 metadata names the distribution built for: the bytes are Jazzy's.
        eprintln!("skipped: the golden recordings are a Jazzy build's");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tumbling_first3.mcap");
    let opts = RecordingOptions {
        scenario: Scenario::Tumbling,
        seed: 2,
        frames: 90,
        rate: 2.0,
        scale: 0.25,
        encoding: Encoding::Mono8,
        distortion: false,
        only_first: Some(3),
        rosbag2_version: gaussloc::recording::Rosbag2Version::V9,
    };
    write_recording(&path, &opts, &|_, _| {}).unwrap();
    let golden = read_sums(&Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/GOLDEN.sha256"));
    assert_eq!(
        sha256_hex(&fs::read(&path).unwrap()),
        golden["tumbling_first3.mcap"]
    );
    // The first 0 frames are refused, as --frames 0 is, and nothing is written.
    let none = dir.path().join("none.mcap");
    let zero = RecordingOptions {
        only_first: Some(0),
        ..opts
    };
    let e = write_recording(&none, &zero, &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("--only-first 0"), "{e}");
    assert!(!none.exists());
}

#[test]
fn distorted_rendering_follows_the_lens_model() {
    // With --distortion the target appears where `Camera::project` (which distorts) puts it,
    // not where the pinhole would: place the body near a corner, where SPEED+'s lens moves
    // points by several pixels (at scale 0.25).
    let camera = sim_camera(0.25, true).unwrap();
    let pinhole = sim_camera(0.25, false).unwrap();
    let target = Target::tango();
    let n = pinhole.pixel_to_normalized(&Point2::new(30.0, 22.0));
    let pose = Pose::new(
        nalgebra::Rotation3::identity(),
        Vector3::new(n.x, n.y, 1.0) * 25.0,
    )
    .unwrap();
    let opts = small_dataset(1, 3);
    let (mut scene, _) = dataset_frame(&target, &camera, &opts, 1).unwrap();
    scene.pose = pose;
    let frame = render(&target, &camera, &scene, Encoding::Mono8).unwrap();
    let d = camera.project(&pose, &Point3::origin()).unwrap();
    let p = pinhole.project(&pose, &Point3::origin()).unwrap();
    assert!((d - p).norm() > 2.0, "distortion shift {}", (d - p).norm());
    let cov = |q: Point2<f64>| frame.coverage[q.y.round() as usize * 480 + q.x.round() as usize];
    assert!(cov(d) > 0, "no coverage at the distorted centre {d}");
    // The silhouette's centre is near the distorted projection.
    let b = frame.silhouette_bbox().unwrap();
    let c = Point2::new((b[0] + b[2]) as f64 / 2.0, (b[1] + b[3]) as f64 / 2.0);
    assert!(
        (c - d).norm() < (c - p).norm(),
        "bbox centre {c} vs distorted {d} / pinhole {p}"
    );
}

#[test]
fn rgb_recording_has_rgb_images() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rgb.mcap");
    let opts = RecordingOptions {
        encoding: Encoding::Rgb8,
        distortion: true,
        ..small_recording(Scenario::Approach, 2)
    };
    write_recording(&path, &opts, &|_, _| {}).unwrap();
    let mut images = 0;
    for m in RecordingReader::open(&path).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "/camera/image_raw" => {
                let img: Image = m.decode().unwrap();
                assert_eq!((img.encoding.as_str(), img.step), ("rgb8", 192 * 3));
                assert_eq!(img.data.len(), 192 * 120 * 3);
                images += 1;
            }
            "/camera/camera_info" => {
                let info: CameraInfo = m.decode().unwrap();
                assert_eq!(
                    info.d,
                    Camera::speed_plus()
                        .distortion
                        .unwrap()
                        .to_opencv()
                        .to_vec()
                );
            }
            _ => {}
        }
    }
    assert_eq!(images, 2);
}

#[test]
fn resume_keeps_written_images_and_gives_the_same_rows() {
    let opts = small_dataset(6, 13);
    let a = tempfile::tempdir().unwrap();
    write_dataset(a.path(), &opts, &|_, _| {}).unwrap();
    let b = tempfile::tempdir().unwrap();
    fs::create_dir_all(b.path().join("images")).unwrap();
    // An "interrupted" run: images 1, 2 and 5 written (1 replaced by image 2, a PNG of the
    // same size, to show it is kept), no JSON yet; image 3 a stray file and image 4 a PNG of
    // another size, which are not this run's images and are rendered again.
    for k in [2, 5] {
        let name = format!("images/img{k:06}.png");
        fs::copy(a.path().join(&name), b.path().join(&name)).unwrap();
    }
    let marker = fs::read(a.path().join("images/img000002.png")).unwrap();
    fs::write(b.path().join("images/img000001.png"), &marker).unwrap();
    fs::write(b.path().join("images/img000003.png"), b"garbage").unwrap();
    let size = image::image_dimensions(a.path().join("images/img000004.png")).unwrap();
    image::RgbImage::new(size.0, size.1) // the right size, another encoding
        .save(b.path().join("images/img000004.png"))
        .unwrap();
    image::GrayImage::new(8, 5) // another size
        .save(b.path().join("images/img000006.png"))
        .unwrap();
    let resumed = DatasetOptions {
        resume: true,
        ..opts.clone()
    };
    // Without the options file nothing says what the images are: they are all rendered again
    // (image 1 is then the true one).
    let c = tempfile::tempdir().unwrap();
    fs::create_dir_all(c.path().join("images")).unwrap();
    fs::write(c.path().join("images/img000001.png"), &marker).unwrap();
    write_dataset(c.path(), &resumed, &|_, _| {}).unwrap();
    assert_eq!(files(c.path()), files(a.path()));
    // The interrupted run wrote its options file before its first image.
    let options_file = gaussloc::sim::dataset::OPTIONS_FILE;
    fs::copy(a.path().join(options_file), b.path().join(options_file)).unwrap();
    write_dataset(b.path(), &resumed, &|_, _| {}).unwrap();
    let (fa, mut fb) = (files(a.path()), files(b.path()));
    assert_eq!(fb["images/img000001.png"], marker);
    fb.insert(
        "images/img000001.png".into(),
        fa["images/img000001.png"].clone(),
    );
    assert_eq!(fa, fb);
    // Resuming with other options (here the seed) is refused, naming both, and changes nothing:
    // the kept images would be another run's scenes.
    let other = DatasetOptions {
        seed: 14,
        ..resumed.clone()
    };
    let e = write_dataset(b.path(), &other, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("seed 13") && e.contains("seed 14") && e.contains("--resume"),
        "{e}"
    );
    assert_eq!(
        files(b.path()),
        files(a.path())
            .into_iter()
            .map(|(k, v)| {
                let v = if k == "images/img000001.png" {
                    marker.clone()
                } else {
                    v
                };
                (k, v)
            })
            .collect()
    );
    // Without --resume the folder is written anew with the new options.
    let fresh = DatasetOptions {
        resume: false,
        ..other
    };
    // It first removes the earlier run's images it will write anew: interrupted, it leaves
    // only its own, which a `--resume` under its options may keep. (At its first progress
    // report, on one thread, exactly one image is there.)
    let seen = std::sync::Mutex::new(Vec::new());
    with_threads(1, || {
        write_dataset(b.path(), &fresh, &|done, _| {
            if done == 1 {
                let n = fs::read_dir(b.path().join("images")).unwrap().count();
                seen.lock().unwrap().push(n);
            }
        })
    })
    .unwrap();
    assert_eq!(*seen.lock().unwrap(), [1]);
    let options = fs::read_to_string(b.path().join(gaussloc::sim::dataset::OPTIONS_FILE)).unwrap();
    assert!(options.contains("seed 14"), "{options}");
}

/// `--split` fractions whose sum overflows are refused (each fraction rounded to 0 before).
#[test]
fn an_overflowing_split_is_refused() {
    assert!(gaussloc::sim::dataset::split_counts(3, [1e308, 1e308, 0.0]).is_err());
    assert_eq!(
        gaussloc::sim::dataset::split_counts(10, [8.0, 1.0, 1.0]).unwrap(),
        [8, 1, 1]
    );
    // Fractions whose products with the count overflow (1e308 × 10), though their sum does not.
    assert_eq!(
        gaussloc::sim::dataset::split_counts(10, [1e308, 5e307, 0.0]).unwrap(),
        [7, 3, 0]
    );
}

/// A run stopped part-way (here a file it cannot replace) leaves no pose lists or camera of
/// the earlier run over images of its own: the folder does not look like a whole data set.
#[test]
fn a_run_that_fails_part_way_leaves_no_earlier_pose_lists() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &small_dataset(4, 3), &|_, _| {}).unwrap();
    let blocked = dir.path().join("images/img000003.png");
    fs::remove_file(&blocked).unwrap();
    fs::create_dir(&blocked).unwrap();
    let e = write_dataset(dir.path(), &small_dataset(4, 5), &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("img000003.png"), "{e}");
    for name in ["train.json", "validation.json", "test.json", "camera.json"] {
        assert!(!dir.path().join(name).exists(), "{name} left behind");
    }
}

/// Counts and frame numbers that cannot be served are refused, naming the option: zero, more
/// than the scenes drawn up front can hold, stamps past 2038, a scale too small for an image.
#[test]
fn unservable_sizes_are_refused_naming_the_option() {
    let dir = tempfile::tempdir().unwrap();
    for count in [0, gaussloc::sim::dataset::MAX_COUNT + 1] {
        let e = write_dataset(dir.path(), &small_dataset(count, 1), &|_, _| {}).unwrap_err();
        assert!(e.to_string().contains("--count"), "{e}");
    }
    let path = dir.path().join("r.mcap");
    for (frames, rate, says) in [
        (usize::MAX, 2.0, "at most"),
        (gaussloc::sim::trajectory::MAX_FRAMES + 1, 1000.0, "at most"),
        (400_000, 0.001, "2038"),
        (90, 0.0, "rate 0 Hz"),
    ] {
        let opts = RecordingOptions {
            frames,
            rate,
            ..small_recording(Scenario::Tumbling, 2)
        };
        let e = write_recording(&path, &opts, &|_, _| {}).unwrap_err();
        let e = e.to_string();
        assert!(e.contains(says), "{frames} frames at {rate} Hz: {e}");
    }
    assert!(!path.exists());
    let e = sim_camera(1e-4, false).unwrap_err();
    assert!(e.to_string().contains("scale"), "{e}");
}

#[test]
fn coverage_only_pass_equals_the_render_coverage() {
    for distortion in [false, true] {
        let camera = sim_camera(0.1, distortion).unwrap();
        let target = Target::tango();
        let opts = small_dataset(1, 17);
        for k in 1..=4 {
            let (scene, _) = dataset_frame(&target, &camera, &opts, k).unwrap();
            let frame = render(&target, &camera, &scene, Encoding::Mono8).unwrap();
            let cov = gaussloc::sim::render::render_coverage(&target, &camera, &scene).unwrap();
            assert_eq!(frame.coverage, cov, "frame {k}");
        }
    }
}

#[test]
fn readme_commands_match_the_golden_test() {
    // The golden test above regenerates the start of the README's tumbling command: keep them in
    // step.
    let readme =
        fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/README.md"))
            .unwrap();
    let line = readme
        .lines()
        .find(|l| l.contains("--scenario tumbling") && l.contains("--out tumbling.mcap"))
        .expect("tumbling command in recordings/README.md");
    let args: Vec<&str> = line.split_whitespace().collect();
    let value = |flag: &str| {
        let i = args.iter().position(|a| *a == flag).expect(flag);
        args[i + 1]
    };
    assert_eq!(value("--seed"), "2");
    assert_eq!(value("--frames"), "90");
    assert_eq!(value("--rate"), "2");
    assert_eq!(value("--scale"), "0.25");
    assert!(!line.contains("--encoding") && !line.contains("--distortion"));
}

#[test]
fn cli_recording_smoke() {
    let dir = tempfile::tempdir().unwrap();
    // A 2-frame fly-around into `out`, with `extra` options.
    let record = |out: &Path, extra: &[&str]| {
        let st = Command::new(env!("CARGO_BIN_EXE_gaussloc"))
            .args(["simulate", "recording", "--scenario", "flyaround"])
            .args(["--frames", "2", "--scale", "0.1", "--rate", "10"])
            .args(extra)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
    };
    let out = dir.path().join("t.mcap");
    record(&out, &[]);
    let n = RecordingReader::open(&out).unwrap().count();
    assert_eq!(n, 8);
    // Bag format 8 (for Humble): the QoS policies as numbers, the messages unchanged.
    let out8 = dir.path().join("t8.mcap");
    record(&out8, &["--rosbag2-version", "8"]);
    let data = |p: &Path| -> Vec<Vec<u8>> {
        (RecordingReader::open(p).unwrap())
            .map(|m| m.unwrap().data)
            .collect()
    };
    assert_eq!(data(&out8), data(&out));
    let qos = &common::channel_qos(&fs::read(&out8).unwrap())["/camera/image_raw"];
    assert!(qos.contains("  reliability: 2\n"), "{qos}");
}

/// A run whose options no pose can satisfy (here an empty range) fails before it touches the
/// folder: an earlier data set there is left whole, its images, pose lists and options file.
/// (The images it would write anew were removed first.)
#[test]
fn a_run_with_impossible_options_leaves_the_folder_as_it_was() {
    let opts = small_dataset(4, 21);
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &opts, &|_, _| {}).unwrap();
    let before = files(dir.path());
    let mut empty_range = opts.clone();
    empty_range.placement.min_range = 50.0;
    empty_range.placement.max_range = 30.0;
    let e = write_dataset(dir.path(), &empty_range, &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("range"), "{e}");
    assert_eq!(files(dir.path()), before);
    // A JPEG under a kept image's name is no image the run writes: --resume renders it again.
    let jpeg = dir.path().join("images/img000002.png");
    let size = image::image_dimensions(&jpeg).unwrap();
    image::DynamicImage::ImageLuma8(image::GrayImage::new(size.0, size.1))
        .save_with_format(&jpeg, image::ImageFormat::Jpeg)
        .unwrap();
    let resumed = DatasetOptions {
        resume: true,
        ..opts
    };
    write_dataset(dir.path(), &resumed, &|_, _| {}).unwrap();
    assert_eq!(files(dir.path()), before);
}
