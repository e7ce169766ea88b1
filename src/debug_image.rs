//! The node's debug outputs: the image with the ellipse drawn over it and the heatmap inset
//! (`sensor_msgs/Image`, `rgb8`), the ellipse as a `visualization_msgs/ImageMarker` to draw
//! over the camera's own image, and a `visualization_msgs/Marker` of the ellipse in 3-D.

use crate::estimator::CameraModel;
use crate::msgs::{ColorRGBA, GaussianEllipse, Image, ImageMarker, Marker, Point, Pose, Vector3};
use crate::preprocess::ImageView;

/// Number of points of the drawn and marker ellipses.
const ELLIPSE_POINTS: usize = 72;

/// The image (as `rgb8`, header copied) with the 1-σ ellipse (red) and its centre drawn, and
/// the heatmap (`hw × hh`, any scale) as a "hot" colour-mapped inset in the top-left corner,
/// a quarter of the image width wide.
pub fn render(
    view: &ImageView<'_>,
    ellipse: &GaussianEllipse,
    heatmap: &[f32],
    hw: usize,
    hh: usize,
) -> Image {
    let (w, h) = (view.width() as usize, view.height() as usize);
    let mut data = vec![0u8; w * h * 3];
    for y in 0..h {
        let row = &mut data[y * w * 3..(y + 1) * w * 3];
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            let c = view.rgb(x as u32, y as u32);
            px[0] = c[0].round().clamp(0.0, 255.0) as u8;
            px[1] = c[1].round().clamp(0.0, 255.0) as u8;
            px[2] = c[2].round().clamp(0.0, 255.0) as u8;
        }
    }
    // Heatmap inset.
    if hw > 0 && hh > 0 && heatmap.len() == hw * hh {
        let iw = (w / 4).max(1);
        let ih = (iw * hh / hw).clamp(1, h);
        let max = heatmap.iter().copied().fold(0.0f32, f32::max);
        if max > 0.0 {
            for y in 0..ih {
                let sy = y * hh / ih;
                for x in 0..iw {
                    let sx = x * hw / iw;
                    let v = (heatmap[sy * hw + sx] / max).clamp(0.0, 1.0);
                    let px = &mut data[(y * w + x) * 3..(y * w + x) * 3 + 3];
                    px.copy_from_slice(&hot(v));
                }
            }
        }
    }
    // Ellipse outline and centre: each point as the 2×2 pixels around it (pixel centres at
    // integers, so those of ⌊x⌋ and ⌊x⌋ + 1; rounding first drew it half a pixel right and
    // down).
    let mut plot = |x: f64, y: f64, c: [u8; 3]| {
        for dy in 0..2 {
            for dx in 0..2 {
                let (xi, yi) = ((x.floor() as i64) + dx, (y.floor() as i64) + dy);
                if xi >= 0 && yi >= 0 && (xi as usize) < w && (yi as usize) < h {
                    let o = (yi as usize * w + xi as usize) * 3;
                    data[o..o + 3].copy_from_slice(&c);
                }
            }
        }
    };
    let red = [255, 32, 32];
    let steps = (ellipse.semi_major * 8.0).clamp(ELLIPSE_POINTS as f64, 4000.0) as usize;
    for i in 0..steps {
        let (x, y) = ellipse_point(ellipse, i as f64 / steps as f64);
        plot(x, y, red);
    }
    for d in -4..=4 {
        plot(ellipse.mean[0] + d as f64, ellipse.mean[1], [255, 255, 0]);
        plot(ellipse.mean[0], ellipse.mean[1] + d as f64, [255, 255, 0]);
    }
    Image::rgb8(ellipse.header.clone(), w as u32, h as u32, data)
}

/// The "hot" colour map: black → red → yellow → white.
fn hot(v: f32) -> [u8; 3] {
    let r = (v * 3.0).clamp(0.0, 1.0);
    let g = (v * 3.0 - 1.0).clamp(0.0, 1.0);
    let b = (v * 3.0 - 2.0).clamp(0.0, 1.0);
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// The point at fraction `t` of the way round the 1-σ ellipse, px.
fn ellipse_point(e: &GaussianEllipse, t: f64) -> (f64, f64) {
    let a = t * std::f64::consts::TAU;
    let (s, c) = e.angle.sin_cos();
    let (u, v) = (e.semi_major * a.cos(), e.semi_minor * a.sin());
    (e.mean[0] + c * u - s * v, e.mean[1] + s * u + c * v)
}

/// The 1-σ ellipse as a closed `POLYGON` of 72 vertices, with the image's
/// header, for a viewer to draw over the image of the same stamp (Foxglove's Image panel) — the
/// debug image's overlay without sending the image again.
///
/// Viewers put the origin at the top-left *corner* of the top-left pixel (Foxglove's image
/// annotations do), whereas [`GaussianEllipse`] puts it at that pixel's centre, so every
/// coordinate here is the ellipse's + ½ px. Red; yellow when the ellipse is `truncated` (the
/// views the ellipsoid estimator leaves out). `position` is the centre, `scale` the line width
/// (2 px); it stays until the next one replaces it (`ns` `gaussloc`, `id` 0).
pub fn image_marker(ellipse: &GaussianEllipse) -> ImageMarker {
    let corner = |(x, y): (f64, f64)| Point::new(x + 0.5, y + 0.5, 0.0);
    let outline_color = if ellipse.truncated {
        ColorRGBA::new(1.0, 0.85, 0.0, 1.0)
    } else {
        ColorRGBA::new(1.0, 0.2, 0.2, 1.0)
    };
    ImageMarker {
        header: ellipse.header.clone(),
        ns: "gaussloc".into(),
        id: 0,
        r#type: ImageMarker::POLYGON,
        action: ImageMarker::ADD,
        position: corner((ellipse.mean[0], ellipse.mean[1])),
        scale: 2.0,
        outline_color,
        points: (0..ELLIPSE_POINTS)
            .map(|i| corner(ellipse_point(ellipse, i as f64 / ELLIPSE_POINTS as f64)))
            .collect(),
        ..Default::default()
    }
}

/// A `LINE_STRIP` marker of the ellipse back-projected onto the plane `z = depth` (m) of the
/// camera's optical frame (the image's `frame_id`), through `camera` as the ellipsoid estimator
/// reads a `CameraInfo` ([`crate::estimator::camera_from_camera_info`]: `k` and the lens `d`,
/// each outline point undistorted, or `p` of rectified images). `None` for an image of another
/// size than the camera describes ([`CameraModel::check_image_size`]): its intrinsics do not
/// apply, and no marker is better than a wrong one.
pub fn marker(ellipse: &GaussianEllipse, camera: &CameraModel, depth: f64) -> Option<Marker> {
    let size = (ellipse.image_width, ellipse.image_height);
    let stamp = ellipse.header.stamp.to_nanos();
    camera.check_image_size(stamp, size).ok()?;
    let k = camera.k;
    let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    let points = (0..=ELLIPSE_POINTS)
        .map(|i| {
            let (u, v) = ellipse_point(ellipse, i as f64 / ELLIPSE_POINTS as f64);
            let (u, v) = match &camera.lens {
                None => (u, v),
                Some(lens) => {
                    let p = lens.undistort_pixel(&nalgebra::Point2::new(u, v));
                    (p.x, p.y)
                }
            };
            Point {
                x: (u - cx) / fx * depth,
                y: (v - cy) / fy * depth,
                z: depth,
            }
        })
        .collect();
    Some(Marker {
        header: ellipse.header.clone(),
        ns: "gaussloc".into(),
        id: 0,
        r#type: Marker::LINE_STRIP,
        action: Marker::ADD,
        pose: Pose::default(),
        scale: Vector3 {
            x: 0.002 * depth,
            y: 0.0,
            z: 0.0,
        },
        color: ColorRGBA {
            r: 1.0,
            g: 0.2,
            b: 0.2,
            a: 1.0,
        },
        points,
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::camera_from_camera_info;
    use crate::msgs::{CameraInfo, Header};
    use crate::preprocess::PixelFormat;

    #[test]
    fn image_marker_outlines_the_ellipse_in_viewer_pixels() {
        let ellipse = |truncated| GaussianEllipse {
            truncated,
            ..GaussianEllipse::from_gaussian(
                Header::new(crate::msgs::Time::new(7, 8), "camera_optical"),
                [100.0, 60.0],
                [90.0, 30.0, 30.0, 40.0],
                0.9,
                480,
                300,
            )
        };
        let e = ellipse(false);
        let m = image_marker(&e);
        assert_eq!(m.header, e.header);
        assert_eq!(
            (m.r#type, m.action, m.filled),
            (ImageMarker::POLYGON, ImageMarker::ADD, 0)
        );
        assert_eq!((m.position.x, m.position.y), (100.5, 60.5));
        assert_eq!(m.points.len(), ELLIPSE_POINTS);
        // Every vertex lies on the 1-σ contour (p − μ)ᵀ Σ⁻¹ (p − μ) = 1, half a pixel down and
        // right of the ellipse's own coordinates.
        let sigma = nalgebra::Matrix2::new(90.0, 30.0, 30.0, 40.0);
        let inv = sigma.try_inverse().unwrap();
        for p in &m.points {
            let d = nalgebra::Vector2::new(p.x - 0.5 - 100.0, p.y - 0.5 - 60.0);
            assert!(((d.transpose() * inv * d)[0] - 1.0).abs() < 1e-9, "{p:?}");
            assert_eq!(p.z, 0.0);
        }
        // The vertices go once round, evenly: no duplicate closing point (POLYGON closes).
        assert_ne!(m.points[0], m.points[ELLIPSE_POINTS - 1]);
        assert_eq!(m.outline_color, ColorRGBA::new(1.0, 0.2, 0.2, 1.0));
        // A truncated ellipse is drawn in another colour, on the same outline.
        let t = image_marker(&ellipse(true));
        assert_ne!(t.outline_color, m.outline_color);
        assert_eq!(t.points, m.points);
    }

    #[test]
    fn draws_and_projects() {
        let data = vec![50u8; 40 * 30];
        let view = ImageView::new(&data, 40, 30, 40, PixelFormat::Mono8).unwrap();
        let e = GaussianEllipse::from_gaussian(
            Header::default(),
            [20.0, 15.0],
            [100.0, 0.0, 0.0, 64.0],
            1.0,
            40,
            30,
        );
        let img = render(&view, &e, &[0.0, 1.0, 0.5, 0.0], 2, 2);
        assert_eq!(
            (img.width, img.height, img.encoding.as_str()),
            (40, 30, "rgb8")
        );
        assert!(img.is_consistent());
        // The rightmost point of the ellipse (30, 15) is red.
        let o = (15 * 40 + 30) * 3;
        assert_eq!(&img.data[o..o + 3], &[255, 32, 32]);
        // The outline sits where the ellipse is: centred at (20.5, 15.5), its red pixels span
        // 10..=31 and 7..=24, about 20.5 and 15.5 (rounding each point first put it one pixel
        // right and down: helper-35's review).
        let mut half = e.clone();
        half.mean = [20.5, 15.5];
        let img = render(&view, &half, &[0.0, 1.0, 0.5, 0.0], 2, 2);
        let red: Vec<(usize, usize)> = (0..30)
            .flat_map(|y| (0..40).map(move |x| (x, y)))
            .filter(|&(x, y)| img.data[(y * 40 + x) * 3..(y * 40 + x) * 3 + 3] == [255, 32, 32])
            .collect();
        let span = |f: fn(&(usize, usize)) -> usize| {
            (
                red.iter().map(f).min().unwrap(),
                red.iter().map(f).max().unwrap(),
            )
        };
        assert_eq!(span(|p| p.0), (10, 31));
        assert_eq!(span(|p| p.1), (7, 24));
        let info = CameraInfo {
            k: [100.0, 0.0, 20.0, 0.0, 100.0, 15.0, 0.0, 0.0, 1.0],
            ..Default::default()
        };
        let camera =
            |info: &CameraInfo, rectified| camera_from_camera_info(info, rectified).unwrap();
        let m = marker(&e, &camera(&info, false), 10.0).unwrap();
        assert_eq!(m.points.len(), ELLIPSE_POINTS + 1);
        assert!((m.points[0].x - 1.0).abs() < 1e-12 && m.points[0].z == 10.0);
        // Through a lens, each outline point is undistorted before it is back-projected.
        let lensed = CameraInfo {
            distortion_model: "plumb_bob".into(),
            d: vec![-0.22, 0.51, -0.0007, -0.0002, -0.13],
            width: 40,
            height: 30,
            ..info.clone()
        };
        let m = marker(&e, &camera(&lensed, false), 10.0).unwrap();
        let lens = camera(&lensed, false).lens.unwrap();
        let ideal = lens.undistort_pixel(&nalgebra::Point2::new(30.0, 15.0));
        assert!((m.points[0].x - (ideal.x - 20.0) / 100.0 * 10.0).abs() < 1e-12);
        assert!(m.points[0].x > 1.0, "barrel: undistorted outward");
        // Rectified: p's intrinsics, no lens.
        let mut rectified = lensed.clone();
        rectified.p = [
            200.0, 0.0, 20.0, 0.0, 0.0, 200.0, 15.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ];
        let m = marker(&e, &camera(&rectified, true), 10.0).unwrap();
        assert!((m.points[0].x - 0.5).abs() < 1e-12);
        // A CameraInfo of 2× binned images (20×15) for this 40×30 image: no marker; one of
        // 80×60 binned 2× describes it, and its binned intrinsics are the ones above.
        let binned = CameraInfo {
            binning_x: 2,
            binning_y: 2,
            ..lensed.clone()
        };
        assert_eq!(marker(&e, &camera(&binned, false), 10.0), None);
        let sensor = CameraInfo {
            width: 80,
            height: 60,
            k: [200.0, 0.0, 40.5, 0.0, 200.0, 30.5, 0.0, 0.0, 1.0],
            ..binned
        };
        let from_sensor = marker(&e, &camera(&sensor, false), 10.0).unwrap();
        let unbinned = marker(&e, &camera(&lensed, false), 10.0).unwrap();
        for (a, b) in from_sensor.points.iter().zip(&unbinned.points) {
            assert!((a.x - b.x).abs() < 1e-12 && (a.y - b.y).abs() < 1e-12);
        }
        // No usable camera (invalid k, an unsupported lens): the node has none, so no marker
        // rather than a wrong one.
        assert!(camera_from_camera_info(&CameraInfo::default(), false).is_err());
        let fisheye = CameraInfo {
            distortion_model: "equidistant".into(),
            d: vec![0.1, 0.0, 0.0, 0.0],
            ..lensed
        };
        assert!(camera_from_camera_info(&fisheye, false).is_err());
    }
}
