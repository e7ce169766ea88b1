//! `bond`: [`Status`] (`bond/msg/Status`, re-exported as [`super::BondStatus`]), the
//! heartbeat of bondcpp's *bond* between a managed node and Nav2's lifecycle manager, which
//! waits for it after `activate` and resets the stack when it stops.

use serde::{Deserialize, Serialize};

use super::{Header, ros_message};

/// `bond/msg/Status`: one side of a bond says it is alive (or leaving).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Status {
    /// When it was sent.
    pub header: Header,
    /// The bond's id, the same on both sides (Nav2: the managed node's name).
    pub id: String,
    /// This side's unique id (a UUID), which tells the two sides apart.
    pub instance_id: String,
    /// True while alive; false once to say the bond is broken on purpose.
    pub active: bool,
    /// The sender's heartbeat timeout, seconds (for debugging mismatched sides).
    pub heartbeat_timeout: f32,
    /// The sender's heartbeat period, seconds.
    pub heartbeat_period: f32,
}

ros_message!(
    Status,
    "bond/msg/Status",
    "definitions/bond__Status.msg",
    [Header],
    |m| 48 + m.header.frame_id.len() + m.id.len() + m.instance_id.len()
);
