//! `std_srvs`: [`SetBoolRequest`] and [`SetBoolResponse`], the two halves of
//! `std_srvs/srv/SetBool` (the node's `~/enable` service, as in peer perception nodes), and
//! [`TriggerRequest`] and [`TriggerResponse`], those of `std_srvs/srv/Trigger` (its
//! `~/reset_ellipsoid`).
//!
//! Service types are not recorded in MCAP files, so they carry no [`super::RosMessage`]
//! definition; their CDR layout is the same as a message's.

use serde::{Deserialize, Serialize};

/// `std_srvs/srv/SetBool` request.
///
/// ```
/// use gaussloc::msgs::{decode, try_encode, SetBoolRequest, SetBoolResponse};
/// assert_eq!(try_encode(&SetBoolRequest { data: true }).unwrap(), [0, 1, 0, 0, 1]);
/// // bool, 3 bytes of padding, then the string (length with its NUL, bytes, NUL).
/// let reply = SetBoolResponse { success: true, message: "ok".into() };
/// let bytes = try_encode(&reply).unwrap();
/// assert_eq!(bytes, [0, 1, 0, 0, 1, 0, 0, 0, 3, 0, 0, 0, b'o', b'k', 0]);
/// assert_eq!(decode::<SetBoolResponse>(&bytes).unwrap(), reply);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SetBoolRequest {
    /// The value to set (for `~/enable`: process images or pause).
    pub data: bool,
}

/// `std_srvs/srv/SetBool` response.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SetBoolResponse {
    /// Whether the request was carried out.
    pub success: bool,
    /// What happened (or why not).
    pub message: String,
}

/// `std_srvs/srv/Trigger` request: no field, so, as every ROS 2 empty message, one `uint8`
/// placeholder (rosidl adds `structure_needs_at_least_one_member`).
///
/// ```
/// use gaussloc::msgs::{decode, try_encode, TriggerRequest, TriggerResponse};
/// assert_eq!(try_encode(&TriggerRequest::default()).unwrap(), [0, 1, 0, 0, 0]);
/// let reply = TriggerResponse { success: false, message: "no".into() };
/// let bytes = try_encode(&reply).unwrap();
/// assert_eq!(bytes, [0, 1, 0, 0, 0, 0, 0, 0, 3, 0, 0, 0, b'n', b'o', 0]);
/// assert_eq!(decode::<TriggerResponse>(&bytes).unwrap(), reply);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TriggerRequest {
    /// rosidl's placeholder member of an empty structure (always 0).
    pub structure_needs_at_least_one_member: u8,
}

/// `std_srvs/srv/Trigger` response.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TriggerResponse {
    /// Whether the request was carried out.
    pub success: bool,
    /// What happened (or why not).
    pub message: String,
}
