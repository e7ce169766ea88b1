//! Scoring predicted ellipses against ground truth: the paper's Tables I–II.
//!
//! Ellipses come keyed by what identifies their frame — the image `filename` in a labels-format
//! JSON (`gaussloc labels`' output, or predictions in the same layout), or the header stamp of a
//! `gaussloc_msgs/GaussianEllipse` in an MCAP recording (`/gaussloc/ground_truth` of a simulated
//! recording, `/gaussloc/ellipse` of a replay's output). Predictions are matched to the truth by
//! key; unmatched frames are counted, not scored, and so are keys that come twice (which
//! prediction goes with which truth is then unknown). A row or message that does not decode is
//! skipped and named; the rest is read.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde::Deserialize;

use crate::geometry::Ellipse;
use crate::metrics::{ImageGrid, MetricError, MetricsSummary, PairMetrics, evaluate_pair};
use crate::msgs::GaussianEllipse;
use crate::recording::{RecordingError, RecordingReader};

/// Errors reading ellipses to score.
#[derive(Debug, thiserror::Error)]
pub enum EvaluationError {
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Invalid { path: String, reason: String },
    #[error(transparent)]
    Recording(#[from] RecordingError),
}

/// One ellipse of a frame, with the image size when the source knows it.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyedEllipse {
    /// `filename`, or the stamp as `sec.nanosec` (nanoseconds zero-padded to 9 digits).
    pub key: String,
    pub ellipse: Ellipse,
    pub image_size: Option<(u32, u32)>,
    /// The message's `confidence` (MCAP input; `None` when NaN, i.e. not computed, or JSON).
    pub confidence: Option<f64>,
}

/// The key of a stamped message: `sec.nanosec`.
pub fn stamp_key(sec: i32, nanosec: u32) -> String {
    format!("{sec}.{nanosec:09}")
}

#[derive(Deserialize)]
struct JsonRow {
    filename: String,
    ellipse: Ellipse,
}

/// The ellipses of a file, and what was skipped in it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EllipseFile {
    pub ellipses: Vec<KeyedEllipse>,
    /// Rows or messages that could not be read, each with the file and the row index or the
    /// message's byte offset: left out, the rest read.
    pub skipped: Vec<String>,
    /// A recording's read errors, each naming the file: a damaged chunk (its messages are
    /// missing; the reader went on with the chunks after it), or the file cut short.
    pub read_errors: Vec<String>,
}

/// Reads ellipses from a labels-format JSON array (`filename` + `ellipse` per row), or from the
/// `GaussianEllipse` messages on `topic` of an MCAP file (chosen by the `.mcap` extension). A
/// row or message that does not decode is skipped and named in [`EllipseFile::skipped`], a
/// damaged chunk of a recording in [`EllipseFile::read_errors`]; a file that cannot be read, is
/// no JSON array or no recording, or holds nothing on `topic` (that could be read), is an
/// error.
pub fn read_ellipses(path: &Path, topic: &str) -> Result<EllipseFile, EvaluationError> {
    let shown = path.display().to_string();
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
    {
        let mut file = EllipseFile::default();
        let out = &mut file.ellipses;
        let mut on_topic = 0_usize;
        let mut first_error = None;
        for message in RecordingReader::open(path)? {
            let message = match message {
                Ok(m) => m,
                Err(e) => {
                    file.read_errors.push(format!("{shown}: {e}"));
                    first_error.get_or_insert(e);
                    continue;
                }
            };
            if message.topic != topic {
                continue;
            }
            on_topic += 1;
            let m: GaussianEllipse = match message.decode() {
                Ok(m) => m,
                Err(e) => {
                    file.skipped.push(format!("{shown}: {e}"));
                    continue;
                }
            };
            out.push(KeyedEllipse {
                key: stamp_key(m.header.stamp.sec, m.header.stamp.nanosec),
                ellipse: Ellipse {
                    center: m.mean,
                    semi_major: m.semi_major,
                    semi_minor: m.semi_minor,
                    angle: m.angle,
                },
                image_size: (m.image_width > 0 && m.image_height > 0)
                    .then_some((m.image_width, m.image_height)),
                confidence: m.confidence.is_finite().then_some(m.confidence),
            });
        }
        if on_topic == 0 {
            if let Some(e) = first_error {
                return Err(e.into());
            }
            return Err(EvaluationError::Invalid {
                path: shown,
                reason: format!("no message on topic {topic}"),
            });
        }
        return Ok(file);
    }
    let text = std::fs::read_to_string(path).map_err(|source| EvaluationError::Io {
        path: shown.clone(),
        source,
    })?;
    let rows: Vec<serde_json::Value> = crate::dataset::parse_json(&text)
        .and_then(serde_json::from_value)
        .map_err(|e| EvaluationError::Invalid {
            path: shown.clone(),
            reason: format!("expected a JSON array: {e}"),
        })?;
    let mut file = EllipseFile::default();
    for (i, v) in rows.into_iter().enumerate() {
        match serde_json::from_value::<JsonRow>(v) {
            Ok(row) => file.ellipses.push(KeyedEllipse {
                key: row.filename,
                ellipse: row.ellipse,
                image_size: None,
                confidence: None,
            }),
            Err(e) => file.skipped.push(format!("{shown}: row {i}: {e}")),
        }
    }
    Ok(file)
}

/// The scored pairs of one prediction set.
#[derive(Debug, Clone, Default)]
pub struct Scores {
    /// Per matched frame, in key order.
    pub pairs: BTreeMap<String, PairMetrics>,
    /// Truth frames without a prediction.
    pub missing: Vec<String>,
    /// Predictions without a true ellipse.
    pub unmatched: Vec<String>,
    /// Frames that could not be scored, with the reason (e.g. the truth covers no pixel).
    pub failed: Vec<(String, MetricError)>,
    /// Truth frames without an image size (neither their source, the prediction's nor
    /// `default_size` gives one): not scored.
    pub sizeless: Vec<String>,
    /// Keys carried by two different truths (e.g. two recordings joined end to end, both
    /// starting at the same stamp): which prediction goes with which truth is unknown, so they
    /// are not scored.
    pub ambiguous: Vec<String>,
    /// Keys with more than one prediction and one truth (a replay of a raw and a compressed
    /// topic of the same frames): the last prediction is scored.
    pub repeated: Vec<String>,
}

impl Scores {
    /// Mean ± std over the frames whose key passes `keep`.
    pub fn summary(&self, keep: impl Fn(&str) -> bool) -> MetricsSummary {
        let pairs: Vec<PairMetrics> = self
            .pairs
            .iter()
            .filter(|(k, _)| keep(k))
            .map(|(_, m)| *m)
            .collect();
        MetricsSummary::of(&pairs)
    }
}

/// Scores `pred` against `truth` on a `default_size` image grid (a truth ellipse's own image
/// size, when its source carries one, takes precedence).
pub fn score(
    pred: &[KeyedEllipse],
    truth: &[KeyedEllipse],
    default_size: Option<(u32, u32)>,
) -> Scores {
    let mut predicted: BTreeMap<&str, &KeyedEllipse> = BTreeMap::new();
    let mut repeated: BTreeSet<&str> = BTreeSet::new();
    for p in pred {
        if predicted.insert(p.key.as_str(), p).is_some() {
            repeated.insert(p.key.as_str());
        }
    }
    let mut truths: BTreeMap<&str, &KeyedEllipse> = BTreeMap::new();
    let mut ambiguous: BTreeSet<&str> = BTreeSet::new();
    for t in truth {
        // (The same truth given twice is no ambiguity.)
        if truths.insert(t.key.as_str(), t).is_some_and(|old| old != t) {
            ambiguous.insert(t.key.as_str());
        }
    }
    let mut scores = Scores {
        ambiguous: ambiguous.iter().map(|k| k.to_string()).collect(),
        repeated: (repeated.iter())
            .filter(|k| truths.contains_key(*k) && !ambiguous.contains(*k))
            .map(|k| k.to_string())
            .collect(),
        ..Scores::default()
    };
    let mut scored: BTreeSet<&str> = BTreeSet::new();
    for t in truth {
        if ambiguous.contains(t.key.as_str()) || !scored.insert(t.key.as_str()) {
            continue;
        }
        let Some(p) = predicted.get(t.key.as_str()) else {
            scores.missing.push(t.key.clone());
            continue;
        };
        let Some((w, h)) = t.image_size.or(p.image_size).or(default_size) else {
            scores.sizeless.push(t.key.clone());
            continue;
        };
        match evaluate_pair(&p.ellipse, &t.ellipse, ImageGrid::new(w, h)) {
            Ok(m) => {
                scores.pairs.insert(t.key.clone(), m);
            }
            Err(e) => scores.failed.push((t.key.clone(), e)),
        }
    }
    scores.unmatched = pred
        .iter()
        .filter(|p| !truths.contains_key(p.key.as_str()))
        .map(|p| p.key.clone())
        .collect();
    scores
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ke(key: &str, cx: f64, a: f64) -> KeyedEllipse {
        KeyedEllipse {
            key: key.into(),
            ellipse: Ellipse {
                center: [cx, 50.0],
                semi_major: a,
                semi_minor: 10.0,
                angle: 0.0,
            },
            image_size: None,
            confidence: None,
        }
    }

    #[test]
    fn matches_by_key_and_counts_the_rest() {
        let truth = vec![ke("a", 50.0, 20.0), ke("b", 50.0, 20.0), ke("c", -1e4, 5.0)];
        let pred = vec![ke("a", 50.0, 20.0), ke("c", 50.0, 20.0), ke("z", 1.0, 2.0)];
        let s = score(&pred, &truth, Some((100, 100)));
        assert_eq!(s.pairs.len(), 1);
        assert_eq!(s.pairs["a"].iou, 1.0);
        assert_eq!(s.missing, vec!["b".to_string()]);
        assert_eq!(s.unmatched, vec!["z".to_string()]);
        assert_eq!(s.failed.len(), 1);
        assert_eq!(s.summary(|_| true).iou.count, 1);
        assert_eq!(stamp_key(12, 5), "12.000000005");
        // Without any image size the frame is not scored, and said to lack one.
        let s = score(&pred, &truth, None);
        assert!(s.pairs.is_empty() && s.failed.is_empty());
        assert_eq!(s.sizeless, vec!["a".to_string(), "c".to_string()]);
    }

    #[test]
    fn a_key_seen_twice_is_left_out_not_mispaired() {
        // Two recordings joined end to end: the stamps of the second repeat the first's.
        let truth = vec![
            ke("t0", 50.0, 20.0),
            ke("t1", 50.0, 20.0),
            ke("t0", 30.0, 9.0),
        ];
        let pred = vec![ke("t0", 30.0, 9.0), ke("t1", 50.0, 20.0)];
        let s = score(&pred, &truth, Some((100, 100)));
        assert_eq!(s.ambiguous, vec!["t0".to_string()]);
        assert_eq!(s.pairs.keys().collect::<Vec<_>>(), vec!["t1"]);
        assert!(s.missing.is_empty() && s.unmatched.is_empty() && s.repeated.is_empty());
        // One truth given twice alike is one truth.
        let twice = vec![ke("t1", 50.0, 20.0), ke("t1", 50.0, 20.0)];
        let s = score(&pred, &twice, Some((100, 100)));
        assert!(s.ambiguous.is_empty());
        assert_eq!(s.pairs.len(), 1);
        // Two predictions of one frame (a raw and a compressed topic): the last is scored.
        let pred = vec![ke("t1", 10.0, 20.0), ke("t1", 50.0, 20.0)];
        let s = score(&pred, &truth[..2], Some((100, 100)));
        assert!(s.ambiguous.is_empty());
        assert_eq!(s.repeated, vec!["t1".to_string()]);
        assert_eq!(s.missing, vec!["t0".to_string()]);
        assert_eq!(s.pairs["t1"].iou, 1.0);
    }

    #[test]
    fn a_bad_row_is_skipped_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pred.json");
        let good = r#"{"filename": "a.png", "ellipse": {"center": [1, 2], "semi_major": 3, "semi_minor": 2, "angle": 0}}"#;
        std::fs::write(
            &path,
            format!("[{good}, {{\"filename\": \"b.png\"}}, {good}]"),
        )
        .unwrap();
        let f = read_ellipses(&path, "").unwrap();
        assert_eq!(f.ellipses.len(), 2);
        assert_eq!(f.skipped.len(), 1);
        assert!(
            f.skipped[0].contains("pred.json: row 1: missing field `ellipse`"),
            "{:?}",
            f.skipped
        );
    }
}
