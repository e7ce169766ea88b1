//! `tf2_msgs`: [`TFMessage`], what `/tf` and `/tf_static` carry (tf2_ros's broadcasters and
//! listeners).

use serde::{Deserialize, Serialize};

use super::{TransformStamped, ros_message};

/// `tf2_msgs/msg/TFMessage`: a batch of transforms (one broadcaster's, at one time).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TFMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

ros_message!(
    TFMessage,
    "tf2_msgs/msg/TFMessage",
    "definitions/tf2_msgs__TFMessage.msg",
    [TransformStamped],
    |m| 8 + m
        .transforms
        .iter()
        .map(super::RosMessage::encoded_size_hint)
        .sum::<usize>()
);
