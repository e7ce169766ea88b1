//! Scoring predicted ellipses against ground truth: the paper's Tables I–II.
//!
//! Ellipses come keyed by what identifies their frame — the image `filename` in a labels-format
//! JSON (`gaussloc labels`' output, or predictions in the same layout), or the header stamp of a
//! `gaussloc_msgs/GaussianEllipse` in an MCAP recording (`/gaussloc/ground_truth` of a simulated
//! recording, `/gaussloc/ellipse` of a replay's output). Predictions are matched to the truth by
//! key; unmatched frames are counted, not scored.

use std::collections::BTreeMap;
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

/// Reads ellipses from a labels-format JSON array (`filename` + `ellipse` per row), or from the
/// `GaussianEllipse` messages on `topic` of an MCAP file (chosen by the `.mcap` extension).
pub fn read_ellipses(path: &Path, topic: &str) -> Result<Vec<KeyedEllipse>, EvaluationError> {
    let shown = path.display().to_string();
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
    {
        let mut out = Vec::new();
        for message in RecordingReader::open(path)? {
            let message = message?;
            if message.topic != topic {
                continue;
            }
            let m: GaussianEllipse = message.decode()?;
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
        if out.is_empty() {
            return Err(EvaluationError::Invalid {
                path: shown,
                reason: format!("no message on topic {topic}"),
            });
        }
        return Ok(out);
    }
    let text = std::fs::read_to_string(path).map_err(|source| EvaluationError::Io {
        path: shown.clone(),
        source,
    })?;
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(&text).map_err(|e| EvaluationError::Invalid {
            path: shown.clone(),
            reason: format!("expected a JSON array: {e}"),
        })?;
    rows.into_iter()
        .enumerate()
        .map(|(i, v)| {
            let row: JsonRow = serde_json::from_value(v).map_err(|e| EvaluationError::Invalid {
                path: shown.clone(),
                reason: format!("row {i}: {e}"),
            })?;
            Ok(KeyedEllipse {
                key: row.filename,
                ellipse: row.ellipse,
                image_size: None,
                confidence: None,
            })
        })
        .collect()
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
    let predicted: BTreeMap<&str, &KeyedEllipse> =
        pred.iter().map(|p| (p.key.as_str(), p)).collect();
    let mut scores = Scores::default();
    for t in truth {
        let Some(p) = predicted.get(t.key.as_str()) else {
            scores.missing.push(t.key.clone());
            continue;
        };
        let Some((w, h)) = t.image_size.or(p.image_size).or(default_size) else {
            scores
                .failed
                .push((t.key.clone(), MetricError::EmptyTruth(0, 0)));
            continue;
        };
        match evaluate_pair(&p.ellipse, &t.ellipse, ImageGrid::new(w, h)) {
            Ok(m) => {
                scores.pairs.insert(t.key.clone(), m);
            }
            Err(e) => scores.failed.push((t.key.clone(), e)),
        }
    }
    let truth_keys: std::collections::BTreeSet<&str> =
        truth.iter().map(|t| t.key.as_str()).collect();
    scores.unmatched = pred
        .iter()
        .filter(|p| !truth_keys.contains(p.key.as_str()))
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
    }
}
