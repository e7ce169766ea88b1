//! SPEED / SPEED+ files: `camera.json` and the pose lists (`train.json`, …).
//!
//! - SPEED+ `camera.json`: `{"Nu", "Nv", "cameraMatrix": [[..]×3], "distCoeffs": [k1,k2,p1,p2,k3],
//!   "ppx", "ppy", "fx", "fy", "ccx", "ccy"}` (only the first four are read).
//! - Pose lists: a JSON array of `{"filename", "q_vbs2tango_true" (SPEED+) or "q_vbs2tango"
//!   (SPEED): [w, x, y, z], "r_Vo2To_vbs_true": [x, y, z]}`. Rows are parsed one by one so that a
//!   bad row is reported with its index and filename while the others are still used.

use std::path::Path;

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::camera::{Camera, CameraError, Distortion, Pose};

/// Errors reading or writing data-set files.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: invalid JSON: {source}")]
    Json {
        path: String,
        source: serde_json::Error,
    },
    #[error("{path}: {reason}")]
    Invalid { path: String, reason: String },
    #[error("{path}: {source}")]
    Camera { path: String, source: CameraError },
}

/// Why one pose row could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("row {index}{}: {reason}", filename.as_ref().map(|f| format!(" ({f})")).unwrap_or_default())]
pub struct RowError {
    /// 0-based index of the row in the file.
    pub index: usize,
    pub filename: Option<String>,
    pub reason: String,
}

/// One pose of a data set.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseRecord {
    pub index: usize,
    pub filename: String,
    /// Scalar-first quaternion as stored (not normalised).
    pub q: [f64; 4],
    /// Translation (m).
    pub r: [f64; 3],
    /// `X_cam = dcm(q)ᵀ X_body + r`, with `q` normalised.
    pub pose: Pose,
}

/// SPEED+ `camera.json` layout.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct CameraJson {
    pub Nu: u32,
    pub Nv: u32,
    pub cameraMatrix: [[f64; 3]; 3],
    #[serde(default)]
    pub distCoeffs: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ppx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ppy: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fy: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ccx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ccy: Option<f64>,
}

impl CameraJson {
    /// The camera this file describes.
    pub fn to_camera(&self) -> Result<Camera, String> {
        let m = self.cameraMatrix;
        let k = Matrix3::new(
            m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
        );
        let distortion = match self.distCoeffs.len() {
            0 => None,
            5 => {
                let d = &self.distCoeffs;
                Some(Distortion::from_opencv([d[0], d[1], d[2], d[3], d[4]]))
            }
            4 => {
                let d = &self.distCoeffs;
                Some(Distortion::from_opencv([d[0], d[1], d[2], d[3], 0.0]))
            }
            n => {
                return Err(format!(
                    "distCoeffs has {n} values, expected 4 or 5 (k1, k2, p1, p2[, k3])"
                ));
            }
        };
        Camera::new(self.Nu, self.Nv, k, distortion).map_err(|e| e.to_string())
    }

    /// The file for `camera`, with the physical fields filled for a pixel `pitch` (m).
    pub fn from_camera(camera: &Camera, pitch: f64) -> Self {
        let k = camera.k;
        Self {
            Nu: camera.width,
            Nv: camera.height,
            cameraMatrix: [
                [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
                [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
                [k[(2, 0)], k[(2, 1)], k[(2, 2)]],
            ],
            distCoeffs: camera.distortion.unwrap_or_default().to_opencv().to_vec(),
            ppx: Some(pitch),
            ppy: Some(pitch),
            fx: Some(k[(0, 0)] * pitch),
            fy: Some(k[(1, 1)] * pitch),
            ccx: Some(k[(0, 2)]),
            ccy: Some(k[(1, 2)]),
        }
    }
}

fn read_json(path: &Path) -> Result<Value, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse_json(&text).map_err(|source| DatasetError::Json {
        path: path.display().to_string(),
        source,
    })
}

/// Parses a JSON input file (a pose list, labels, predictions, a camera). Python's `json.dump`
/// writes a NaN or infinite value as a bare `NaN` / `Infinity`, which is no JSON: one such
/// value (or a number beyond f64's range, `1e400`) made the whole file unreadable, every good
/// row lost. Such a file is read by JSON5's grammar instead (the `json5` crate), where those
/// values become `null`: their rows are then refused on their own, by index and name, as
/// any row with a non-number. A file that is neither gives serde_json's error.
///
/// ```
/// use gaussloc::dataset::parse_json;
/// let v = parse_json(r#"[{"q": [NaN, 0, 0, 1]}, {"q": [1e400, -Infinity, 0, 1]}]"#).unwrap();
/// assert!(v[0]["q"][0].is_null() && v[1]["q"][0].is_null() && v[1]["q"][1].is_null());
/// assert_eq!(v[0]["q"][3], 1);
/// assert!(parse_json("[1, 2").is_err());
/// ```
pub fn parse_json(text: &str) -> Result<Value, serde_json::Error> {
    serde_json::from_str(text).or_else(|e| json5::from_str(text).map_err(|_| e))
}

/// Reads a SPEED+ `camera.json`.
pub fn read_camera(path: &Path) -> Result<Camera, DatasetError> {
    let value = read_json(path)?;
    let cj: CameraJson = serde_json::from_value(value).map_err(|source| DatasetError::Json {
        path: path.display().to_string(),
        source,
    })?;
    cj.to_camera().map_err(|reason| DatasetError::Invalid {
        path: path.display().to_string(),
        reason,
    })
}

/// Writes a SPEED+ `camera.json` (pretty-printed).
pub fn write_camera(path: &Path, camera: &Camera, pitch: f64) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(&CameraJson::from_camera(camera, pitch)).map_err(
        |source| DatasetError::Json {
            path: path.display().to_string(),
            source,
        },
    )?;
    crate::atomic_file::write(path, (text + "\n").as_bytes()).map_err(|source| DatasetError::Io {
        path: path.display().to_string(),
        source,
    })
}

fn number_array<const N: usize>(row: &Value, key: &str) -> Result<[f64; N], String> {
    let arr = row.get(key).ok_or_else(|| format!("missing key {key:?}"))?;
    let arr = arr
        .as_array()
        .ok_or_else(|| format!("{key:?} is not an array"))?;
    if arr.len() != N {
        return Err(format!("{key:?} has {} values, expected {N}", arr.len()));
    }
    let mut out = [0.0; N];
    for (o, v) in out.iter_mut().zip(arr) {
        *o = v
            .as_f64()
            .ok_or_else(|| format!("{key:?} holds a non-number: {v}"))?;
    }
    Ok(out)
}

/// Parses one pose row (SPEED+ `q_vbs2tango_true` or SPEED `q_vbs2tango`).
pub fn parse_pose_row(index: usize, row: &Value) -> Result<PoseRecord, RowError> {
    let filename = row
        .get("filename")
        .and_then(Value::as_str)
        .map(str::to_owned);
    let err = |reason: String| RowError {
        index,
        filename: filename.clone(),
        reason,
    };
    let name = filename.clone().ok_or_else(|| {
        err(match row.get("filename") {
            None => "missing key \"filename\"".into(),
            Some(other) => format!("\"filename\" is {other}, not a string"),
        })
    })?;
    let q_key = if row.get("q_vbs2tango_true").is_some() {
        "q_vbs2tango_true"
    } else {
        "q_vbs2tango"
    };
    let q = number_array::<4>(row, q_key).map_err(|r| {
        err(r.replace("\"q_vbs2tango\"", "\"q_vbs2tango_true\" or \"q_vbs2tango\""))
    })?;
    let r = number_array::<3>(row, "r_Vo2To_vbs_true").map_err(err)?;
    let pose = Pose::from_speed(q, r).map_err(|e| err(e.to_string()))?;
    Ok(PoseRecord {
        index,
        filename: name,
        q,
        r,
        pose,
    })
}

/// Reads a pose list; the file must be a JSON array, each row is parsed separately.
pub fn read_pose_rows(path: &Path) -> Result<Vec<Result<PoseRecord, RowError>>, DatasetError> {
    let value = read_json(path)?;
    let rows = value.as_array().ok_or_else(|| DatasetError::Invalid {
        path: path.display().to_string(),
        reason: "expected a JSON array of pose objects".into(),
    })?;
    Ok(rows
        .iter()
        .enumerate()
        .map(|(i, row)| parse_pose_row(i, row))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn speed_plus_camera_json() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera.json");
        write_camera(&path, &Camera::speed_plus(), 5.86e-6).unwrap();
        let cam = read_camera(&path).unwrap();
        assert_eq!(cam, Camera::speed_plus());
    }

    /// A pose list from Python's `json.dump` with one NaN (or an overflowing number): that
    /// row is refused by index and name, the others are read. Before, the whole file was
    /// refused ("expected value at line 1"), every good row with it.
    #[test]
    fn a_nan_in_a_pose_list_costs_only_its_row() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("train.json");
        let good = r#"{"filename": "img2.jpg", "q_vbs2tango_true": [1, 0, 0, 0], "r_Vo2To_vbs_true": [0, 0, 5]}"#;
        std::fs::write(
            &path,
            format!(
                r#"[{{"filename": "img1.jpg", "q_vbs2tango_true": [NaN, 0, 0, 0], "r_Vo2To_vbs_true": [0, 0, 5]}},
                  {good},
                  {{"filename": "img3.jpg", "q_vbs2tango_true": [1, 0, 0, 0], "r_Vo2To_vbs_true": [0, 1e400, 5]}}]"#
            ),
        )
        .unwrap();
        let rows = read_pose_rows(&path).unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[1].as_ref().unwrap().filename, "img2.jpg");
        for (i, name) in [(0, "img1.jpg"), (2, "img3.jpg")] {
            let e = rows[i].as_ref().unwrap_err().to_string();
            assert!(e.contains(&format!("row {i}")) && e.contains(name), "{e}");
        }
        // Not JSON at all: serde_json's error, naming the file.
        std::fs::write(&path, "[{").unwrap();
        let e = read_pose_rows(&path).unwrap_err().to_string();
        assert!(e.contains("train.json"), "{e}");
    }

    #[test]
    fn row_errors_name_the_row() {
        let ok = parse_pose_row(
            0,
            &json!({"filename": "a.jpg", "q_vbs2tango": [1, 0, 0, 0], "r_Vo2To_vbs_true": [0, 0, 5]}),
        );
        assert!(ok.is_ok());
        let e = parse_pose_row(
            3,
            &json!({"filename": "b.jpg", "r_Vo2To_vbs_true": [0, 0, 5]}),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "row 3 (b.jpg): missing key \"q_vbs2tango_true\" or \"q_vbs2tango\""
        );
        let e = parse_pose_row(
            4,
            &json!({"q_vbs2tango_true": [1, 0, 0, 0], "r_Vo2To_vbs_true": [0, 0, 5]}),
        )
        .unwrap_err();
        assert_eq!(e.to_string(), "row 4: missing key \"filename\"");
        let e =
            parse_pose_row(4, &json!({"filename": 5, "r_Vo2To_vbs_true": [0, 0, 5]})).unwrap_err();
        assert_eq!(e.to_string(), "row 4: \"filename\" is 5, not a string");
        let e = parse_pose_row(5, &json!({"filename": "c", "q_vbs2tango_true": [0, 0, 0, 0], "r_Vo2To_vbs_true": [0, 0, 5]}))
            .unwrap_err();
        assert!(e.reason.contains("zero norm"), "{e}");
        let e = parse_pose_row(
            6,
            &json!({"filename": "d", "q_vbs2tango_true": [1, 0, 0], "r_Vo2To_vbs_true": [0, 0, 5]}),
        )
        .unwrap_err();
        assert!(e.reason.contains("has 3 values"), "{e}");
        let e = parse_pose_row(7, &json!({"filename": "e", "q_vbs2tango_true": [1, 0, 0, "x"], "r_Vo2To_vbs_true": [0, 0, 5]}))
            .unwrap_err();
        assert!(e.reason.contains("non-number"), "{e}");
    }
}
