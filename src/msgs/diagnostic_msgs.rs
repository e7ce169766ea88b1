//! `diagnostic_msgs`: [`DiagnosticArray`], [`DiagnosticStatus`] and [`KeyValue`], the node's
//! health report on `/diagnostics` (what `diagnostic_updater` publishes and `rqt_robot_monitor`,
//! the diagnostic aggregator and Foxglove's *Diagnostics* panel read).

use serde::{Deserialize, Serialize};

use super::{Header, ros_message};

/// `diagnostic_msgs/msg/KeyValue`: one named value of a status, as text.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct KeyValue {
    /// What the value is (shown as the row's label).
    pub key: String,
    /// The value.
    pub value: String,
}

ros_message!(
    KeyValue,
    "diagnostic_msgs/msg/KeyValue",
    "definitions/diagnostic_msgs__KeyValue.msg",
    [],
    |m| 16 + m.key.len() + m.value.len()
);

impl KeyValue {
    /// Creates a key–value pair.
    pub fn new(key: impl Into<String>, value: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            value: value.into(),
        }
    }
}

/// `diagnostic_msgs/msg/DiagnosticStatus`: the state of one component.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`], [`WARN`](DiagnosticStatus::WARN),
    /// [`ERROR`](DiagnosticStatus::ERROR) or [`STALE`](DiagnosticStatus::STALE).
    pub level: u8,
    /// The component, `"node name: task"` by the `diagnostic_updater` convention.
    pub name: String,
    /// A one-line summary of the state.
    pub message: String,
    /// The hardware the component is about (for the node: the camera's frame id).
    pub hardware_id: String,
    /// The details.
    pub values: Vec<KeyValue>,
}

ros_message!(
    DiagnosticStatus,
    "diagnostic_msgs/msg/DiagnosticStatus",
    "definitions/diagnostic_msgs__DiagnosticStatus.msg",
    [KeyValue],
    |m| 32
        + m.name.len()
        + m.message.len()
        + m.hardware_id.len()
        + m.values
            .iter()
            .map(|v| 16 + v.key.len() + v.value.len())
            .sum::<usize>()
);

impl DiagnosticStatus {
    /// The component works.
    pub const OK: u8 = 0;
    /// It works, degraded (or is waiting for input).
    pub const WARN: u8 = 1;
    /// It does not work.
    pub const ERROR: u8 = 2;
    /// No recent report (set by aggregators, not by the node).
    pub const STALE: u8 = 3;

    /// The value of `key`, if the status has it.
    ///
    /// ```
    /// # use gaussloc::msgs::{DiagnosticStatus, KeyValue};
    /// let s = DiagnosticStatus { values: vec![KeyValue::new("frames failed", "0")], ..Default::default() };
    /// assert_eq!(s.value("frames failed"), Some("0"));
    /// assert_eq!(s.value("nope"), None);
    /// ```
    pub fn value(&self, key: &str) -> Option<&str> {
        self.values
            .iter()
            .find(|kv| kv.key == key)
            .map(|kv| kv.value.as_str())
    }
}

/// `diagnostic_msgs/msg/DiagnosticArray`: the statuses of one report.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// When the report was made.
    pub header: Header,
    /// One status per component.
    pub status: Vec<DiagnosticStatus>,
}

ros_message!(
    DiagnosticArray,
    "diagnostic_msgs/msg/DiagnosticArray",
    "definitions/diagnostic_msgs__DiagnosticArray.msg",
    [Header, DiagnosticStatus],
    |m| 32
        + m.header.frame_id.len()
        + m.status
            .iter()
            .map(|s| s.encoded_size_hint())
            .sum::<usize>()
);
