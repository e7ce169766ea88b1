//! `lifecycle_msgs`: the messages and services of a ROS 2 managed (lifecycle) node — [`State`],
//! [`Transition`], [`TransitionDescription`], [`TransitionEvent`] (`~/transition_event`), and the
//! halves of `ChangeState`, `GetState`, `GetAvailableStates` and `GetAvailableTransitions` (also
//! the type of `GetTransitionGraph`), which `ros2 lifecycle` and Nav2's lifecycle manager call.
//!
//! The state machine itself is [`crate::lifecycle`]. Service types are not recorded in MCAP
//! files, so they carry no [`super::RosMessage`] definition; their CDR layout is a message's. A
//! service with an empty request (`GetState`) still sends one byte: ROS 2 gives every empty
//! structure the member `uint8 structure_needs_at_least_one_member`.

use serde::{Deserialize, Serialize};

use super::ros_message;

/// `lifecycle_msgs/msg/State`: a state of the lifecycle state machine, by id and label.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct State {
    /// One of the `PRIMARY_STATE_*` / `TRANSITION_STATE_*` constants.
    pub id: u8,
    /// Its name (`"unconfigured"`, `"inactive"`, …).
    pub label: String,
}

ros_message!(
    State,
    "lifecycle_msgs/msg/State",
    "definitions/lifecycle_msgs__State.msg",
    [],
    |m| 12 + m.label.len()
);

/// `lifecycle_msgs/msg/Transition`: a transition, by id and label.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Transition {
    /// One of the `TRANSITION_*` constants.
    pub id: u8,
    /// Its name (`"configure"`, `"shutdown"`, `"transition_success"`, …).
    pub label: String,
}

ros_message!(
    Transition,
    "lifecycle_msgs/msg/Transition",
    "definitions/lifecycle_msgs__Transition.msg",
    [],
    |m| 12 + m.label.len()
);

/// `lifecycle_msgs/msg/TransitionDescription`: an edge of the state machine.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TransitionDescription {
    /// The transition.
    pub transition: Transition,
    /// The state it leaves.
    pub start_state: State,
    /// The state it enters.
    pub goal_state: State,
}

ros_message!(
    TransitionDescription,
    "lifecycle_msgs/msg/TransitionDescription",
    "definitions/lifecycle_msgs__TransitionDescription.msg",
    [Transition, State],
    |m| 40 + m.transition.label.len() + m.start_state.label.len() + m.goal_state.label.len()
);

/// `lifecycle_msgs/msg/TransitionEvent`: published on `~/transition_event` at each step of a
/// transition (into the transition state, then out of it).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TransitionEvent {
    /// Wall-clock time of the step, nanoseconds since the Unix epoch.
    pub timestamp: u64,
    /// The transition taken.
    pub transition: Transition,
    /// The state left.
    pub start_state: State,
    /// The state entered.
    pub goal_state: State,
}

ros_message!(
    TransitionEvent,
    "lifecycle_msgs/msg/TransitionEvent",
    "definitions/lifecycle_msgs__TransitionEvent.msg",
    [Transition, State],
    |m| 48 + m.transition.label.len() + m.start_state.label.len() + m.goal_state.label.len()
);

/// `lifecycle_msgs/srv/ChangeState` request: the transition to take, by id or by label (a
/// non-empty label takes precedence, as in rclcpp, since `ros2 service call` leaves the id 0).
///
/// ```
/// use gaussloc::msgs::{decode, try_encode, ChangeStateRequest, Transition};
/// let req = ChangeStateRequest { transition: Transition { id: 1, label: "configure".into() } };
/// let bytes = try_encode(&req).unwrap();
/// // id, 3 bytes of padding, then the string (length with its NUL, bytes, NUL).
/// assert_eq!(&bytes[4..12], &[1, 0, 0, 0, 10, 0, 0, 0]);
/// assert_eq!(decode::<ChangeStateRequest>(&bytes).unwrap(), req);
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ChangeStateRequest {
    /// The transition requested.
    pub transition: Transition,
}

/// `lifecycle_msgs/srv/ChangeState` response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ChangeStateResponse {
    /// Whether the transition was taken and its callback succeeded.
    pub success: bool,
}

/// The request of a service without arguments (`GetState`, `GetAvailableStates`,
/// `GetAvailableTransitions`, `GetTransitionGraph`): one placeholder byte on the wire.
///
/// ```
/// use gaussloc::msgs::{try_encode, EmptyRequest};
/// assert_eq!(try_encode(&EmptyRequest::default()).unwrap(), [0, 1, 0, 0, 0]);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct EmptyRequest {
    /// Always 0 (the ROS 2 placeholder member of an empty structure).
    pub structure_needs_at_least_one_member: u8,
}

/// `lifecycle_msgs/srv/GetState` response.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GetStateResponse {
    /// The node's current state.
    pub current_state: State,
}

/// `lifecycle_msgs/srv/GetAvailableStates` response.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GetAvailableStatesResponse {
    /// Every state of the machine, primary and transition states.
    pub available_states: Vec<State>,
}

/// `lifecycle_msgs/srv/GetAvailableTransitions` response; also the response of
/// `GetTransitionGraph` (same layout, same field name).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GetAvailableTransitionsResponse {
    /// The transitions.
    pub available_transitions: Vec<TransitionDescription>,
}
