//! The ROS 2 managed-node (lifecycle) state machine, as `rcl_lifecycle`'s default one: the same
//! states, transitions, ids and labels, so that `ros2 lifecycle`, launch's `LifecycleNode` and
//! Nav2's lifecycle manager drive the node as they drive an rclcpp `LifecycleNode`.
//!
//! Pure bookkeeping, free of DDS: the node ([`crate::node`]) asks [`StateMachine::start`] for a
//! transition, does the work of the transition state it enters (configuring loads the model,
//! activating subscribes the camera…), and reports the [`Outcome`] to
//! [`StateMachine::finish`]. Each step is an edge of [`GRAPH`], which is also what
//! `~/get_transition_graph` answers.
//!
//! ```
//! use gaussloc::lifecycle::{Outcome, State, StateMachine};
//! let mut m = StateMachine::default();
//! assert_eq!(m.state(), State::Unconfigured);
//! let t = m.start(0, "configure").unwrap(); // by label, as `ros2 lifecycle set`
//! assert_eq!((t.id, m.state()), (1, State::Configuring));
//! m.finish(Outcome::Success);
//! assert_eq!(m.state(), State::Inactive);
//! assert!(m.start(0, "deactivate").is_err()); // not from inactive
//! ```

/// A state: the four primary states and the six transition states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// Created, not configured: no model, no topics.
    Unconfigured,
    /// Configured (model loaded, publishers created), not processing images.
    Inactive,
    /// Processing images.
    Active,
    /// Shut down; the node exits.
    Finalized,
    /// Running the configure step.
    Configuring,
    /// Running the clean-up step.
    CleaningUp,
    /// Running the shut-down step.
    ShuttingDown,
    /// Running the activate step.
    Activating,
    /// Running the deactivate step.
    Deactivating,
    /// Recovering from a step that raised an error.
    ErrorProcessing,
}

impl State {
    /// Every state, in `lifecycle_msgs/msg/State` id order (what `~/get_available_states`
    /// answers).
    pub const ALL: [State; 10] = [
        State::Unconfigured,
        State::Inactive,
        State::Active,
        State::Finalized,
        State::Configuring,
        State::CleaningUp,
        State::ShuttingDown,
        State::Activating,
        State::Deactivating,
        State::ErrorProcessing,
    ];

    /// The `lifecycle_msgs/msg/State` constant.
    pub fn id(self) -> u8 {
        match self {
            State::Unconfigured => 1,
            State::Inactive => 2,
            State::Active => 3,
            State::Finalized => 4,
            State::Configuring => 10,
            State::CleaningUp => 11,
            State::ShuttingDown => 12,
            State::Activating => 13,
            State::Deactivating => 14,
            State::ErrorProcessing => 15,
        }
    }

    /// The label `rcl_lifecycle` gives it.
    pub fn label(self) -> &'static str {
        match self {
            State::Unconfigured => "unconfigured",
            State::Inactive => "inactive",
            State::Active => "active",
            State::Finalized => "finalized",
            State::Configuring => "configuring",
            State::CleaningUp => "cleaningup",
            State::ShuttingDown => "shuttingdown",
            State::Activating => "activating",
            State::Deactivating => "deactivating",
            State::ErrorProcessing => "errorprocessing",
        }
    }

    /// Whether it is a primary state (one the node rests in).
    pub fn is_primary(self) -> bool {
        self.id() < 10
    }

    /// As a message.
    pub fn to_msg(self) -> crate::msgs::State {
        crate::msgs::State {
            id: self.id(),
            label: self.label().into(),
        }
    }
}

/// The states `rcl_lifecycle` registers, as `~/get_available_states` answers: `unknown` (id 0,
/// which no node is ever in) and then [`State::ALL`].
pub fn registered_states() -> Vec<crate::msgs::State> {
    let unknown = crate::msgs::State {
        id: 0,
        label: "unknown".into(),
    };
    std::iter::once(unknown)
        .chain(State::ALL.iter().map(|s| s.to_msg()))
        .collect()
}

/// How a transition state's work ended (rclcpp's `CallbackReturn`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Done: on to the goal state.
    Success,
    /// Not done, nothing broken: back to the state the transition left (for shutting down:
    /// finalized all the same).
    Failure,
    /// Something broke: to error processing.
    Error,
}

/// An edge of the state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Edge {
    /// The `lifecycle_msgs/msg/Transition` constant.
    pub id: u8,
    /// Its label: the primary transitions' names, `transition_success` / `_failure` / `_error`
    /// for the outcomes of a transition state.
    pub label: &'static str,
    /// The state it leaves.
    pub start: State,
    /// The state it enters.
    pub goal: State,
}

impl Edge {
    /// As a `lifecycle_msgs/msg/TransitionDescription`.
    pub fn to_msg(&self) -> crate::msgs::TransitionDescription {
        crate::msgs::TransitionDescription {
            transition: self.transition(),
            start_state: self.start.to_msg(),
            goal_state: self.goal.to_msg(),
        }
    }

    /// Its `lifecycle_msgs/msg/Transition`.
    pub fn transition(&self) -> crate::msgs::Transition {
        crate::msgs::Transition {
            id: self.id,
            label: self.label.into(),
        }
    }
}

const fn edge(id: u8, label: &'static str, start: State, goal: State) -> Edge {
    Edge {
        id,
        label,
        start,
        goal,
    }
}

const SUCCESS: &str = "transition_success";
const FAILURE: &str = "transition_failure";
const ERROR: &str = "transition_error";

/// The transition graph of `rcl_lifecycle`'s default state machine, in its order: each primary
/// transition, then the outcomes of the transition state it enters.
pub const GRAPH: [Edge; 25] = {
    use State::*;
    [
        edge(1, "configure", Unconfigured, Configuring),
        edge(10, SUCCESS, Configuring, Inactive),
        edge(11, FAILURE, Configuring, Unconfigured),
        edge(12, ERROR, Configuring, ErrorProcessing),
        edge(2, "cleanup", Inactive, CleaningUp),
        edge(20, SUCCESS, CleaningUp, Unconfigured),
        edge(21, FAILURE, CleaningUp, Inactive),
        edge(22, ERROR, CleaningUp, ErrorProcessing),
        edge(3, "activate", Inactive, Activating),
        edge(30, SUCCESS, Activating, Active),
        edge(31, FAILURE, Activating, Inactive),
        edge(32, ERROR, Activating, ErrorProcessing),
        edge(4, "deactivate", Active, Deactivating),
        edge(40, SUCCESS, Deactivating, Inactive),
        edge(41, FAILURE, Deactivating, Active),
        edge(42, ERROR, Deactivating, ErrorProcessing),
        edge(5, "shutdown", Unconfigured, ShuttingDown),
        edge(6, "shutdown", Inactive, ShuttingDown),
        edge(7, "shutdown", Active, ShuttingDown),
        edge(50, SUCCESS, ShuttingDown, Finalized),
        edge(51, FAILURE, ShuttingDown, Finalized),
        edge(52, ERROR, ShuttingDown, ErrorProcessing),
        edge(60, SUCCESS, ErrorProcessing, Unconfigured),
        edge(61, FAILURE, ErrorProcessing, Finalized),
        edge(62, ERROR, ErrorProcessing, Finalized),
    ]
};

/// A transition the current state does not offer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "no transition {requested} from the {} state (available: {})",
    state.label(),
    available_labels(*state)
)]
pub struct NotAvailable {
    /// What was asked for: the label, or `id N` when the label was empty.
    pub requested: String,
    /// The state the node is in.
    pub state: State,
}

fn available_labels(state: State) -> String {
    let labels: Vec<_> = available(state).map(|e| e.label).collect();
    if labels.is_empty() {
        "none".into()
    } else {
        labels.join(", ")
    }
}

/// The transitions a client may request from `state` (none from a transition state or from
/// finalized): what `~/get_available_transitions` answers.
pub fn available(state: State) -> impl Iterator<Item = &'static Edge> {
    GRAPH
        .iter()
        .filter(move |e| e.start == state && state.is_primary())
}

/// What one requested transition did ([`StateMachine::change`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Change {
    /// The transition requested.
    pub requested: &'static Edge,
    /// The outcome of its transition state's work.
    pub outcome: Outcome,
    /// Where the machine ended (after error processing, if the work raised an error).
    pub state: State,
}

/// The node's place in the state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateMachine {
    state: State,
}

impl Default for StateMachine {
    /// A new node: unconfigured.
    fn default() -> Self {
        Self {
            state: State::Unconfigured,
        }
    }
}

impl StateMachine {
    /// The current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Takes the requested transition out of the current primary state, into its transition
    /// state. A non-empty `label` takes precedence over `id` (as rclcpp's `~/change_state`:
    /// `ros2 service call` leaves the id 0); with an empty label the id selects.
    pub fn start(&mut self, id: u8, label: &str) -> Result<&'static Edge, NotAvailable> {
        let found = available(self.state).find(|e| {
            if label.is_empty() {
                e.id == id
            } else {
                e.label == label
            }
        });
        match found {
            Some(e) => {
                self.state = e.goal;
                Ok(e)
            }
            None => Err(NotAvailable {
                requested: if label.is_empty() {
                    format!("id {id}")
                } else {
                    label.to_string()
                },
                state: self.state,
            }),
        }
    }

    /// Takes the requested transition all the way: [`start`](Self::start), `work` for the
    /// transition state entered, [`finish`](Self::finish) by its outcome, and, if it raised an
    /// error, `work(State::ErrorProcessing)` and out of that. `step` sees each edge as it is
    /// taken (the node publishes them on `~/transition_event`).
    ///
    /// ```
    /// use gaussloc::lifecycle::{Outcome, State, StateMachine};
    /// let mut m = StateMachine::default();
    /// let mut steps = Vec::new();
    /// let done = m
    ///     .change(1, "", |_| Outcome::Failure, |e| steps.push(e.id))
    ///     .unwrap();
    /// assert_eq!((done.outcome, done.state, steps), (Outcome::Failure, State::Unconfigured, vec![1, 11]));
    /// ```
    pub fn change(
        &mut self,
        id: u8,
        label: &str,
        mut work: impl FnMut(State) -> Outcome,
        mut step: impl FnMut(&Edge),
    ) -> Result<Change, NotAvailable> {
        let requested = self.start(id, label)?;
        step(requested);
        let outcome = work(self.state);
        let mut result = outcome;
        while let Some(edge) = self.finish(result) {
            step(edge);
            if self.state != State::ErrorProcessing {
                break;
            }
            result = work(State::ErrorProcessing);
        }
        Ok(Change {
            requested,
            outcome,
            state: self.state,
        })
    }

    /// Ends the current transition state's work with `outcome`: the edge taken (to the goal,
    /// back, or to error processing, whose own work is then reported with `finish` again).
    /// `None` when the machine is in a primary state (nothing to finish).
    pub fn finish(&mut self, outcome: Outcome) -> Option<&'static Edge> {
        if self.state.is_primary() {
            return None;
        }
        let label = match outcome {
            Outcome::Success => SUCCESS,
            Outcome::Failure => FAILURE,
            Outcome::Error => ERROR,
        };
        let e = GRAPH
            .iter()
            .find(|e| e.start == self.state && e.label == label)?;
        self.state = e.goal;
        Some(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_transition_state_has_three_outcomes_and_every_edge_is_unique() {
        for s in State::ALL.into_iter().filter(|s| !s.is_primary()) {
            let labels: Vec<_> = GRAPH
                .iter()
                .filter(|e| e.start == s)
                .map(|e| e.label)
                .collect();
            assert_eq!(labels, [SUCCESS, FAILURE, ERROR], "{s:?}");
        }
        for (i, a) in GRAPH.iter().enumerate() {
            assert!(
                GRAPH[i + 1..].iter().all(|b| b.id != a.id),
                "id {} twice",
                a.id
            );
        }
        // The outcome ids are the primary transition's times ten (lifecycle_msgs/Transition).
        for e in GRAPH.iter().filter(|e| !e.start.is_primary()) {
            let base = GRAPH
                .iter()
                .find(|p| p.goal == e.start && p.start.is_primary())
                .map_or(6, |p| p.id.min(5));
            assert_eq!(e.id / 10, base, "{e:?}");
        }
    }

    #[test]
    fn available_transitions_per_state() {
        let labels = |s| available(s).map(|e| (e.id, e.label)).collect::<Vec<_>>();
        assert_eq!(
            labels(State::Unconfigured),
            [(1, "configure"), (5, "shutdown")]
        );
        assert_eq!(
            labels(State::Inactive),
            [(2, "cleanup"), (3, "activate"), (6, "shutdown")]
        );
        assert_eq!(labels(State::Active), [(4, "deactivate"), (7, "shutdown")]);
        assert!(labels(State::Finalized).is_empty());
        assert!(labels(State::Configuring).is_empty());
    }

    #[test]
    fn a_full_cycle_and_back() {
        let mut m = StateMachine::default();
        let steps = [
            ("configure", State::Configuring, State::Inactive),
            ("activate", State::Activating, State::Active),
            ("deactivate", State::Deactivating, State::Inactive),
            ("cleanup", State::CleaningUp, State::Unconfigured),
            ("configure", State::Configuring, State::Inactive),
            ("activate", State::Activating, State::Active),
            ("shutdown", State::ShuttingDown, State::Finalized),
        ];
        for (label, during, after) in steps {
            let before = m.state();
            let e = m.start(0, label).unwrap();
            assert_eq!((e.start, e.goal, m.state()), (before, during, during));
            let done = m.finish(Outcome::Success).unwrap();
            assert_eq!((done.label, m.state()), (SUCCESS, after), "{label}");
        }
        assert!(m.start(0, "configure").is_err(), "finalized is final");
        assert_eq!(m.finish(Outcome::Success), None);
    }

    #[test]
    fn by_id_when_no_label_and_the_label_wins() {
        let mut m = StateMachine::default();
        assert_eq!(m.start(1, "").unwrap().label, "configure");
        m.finish(Outcome::Success);
        // The shutdown from inactive is id 6; asked by label, the id is ignored.
        assert_eq!(m.start(0, "shutdown").unwrap().id, 6);
        let mut m = StateMachine::default();
        let err = m.start(3, "").unwrap_err();
        assert_eq!(
            err.to_string(),
            "no transition id 3 from the unconfigured state (available: configure, shutdown)"
        );
        assert_eq!(
            m.state(),
            State::Unconfigured,
            "a refused request changes nothing"
        );
    }

    #[test]
    fn failures_go_back_and_errors_recover_through_error_processing() {
        let mut m = StateMachine::default();
        m.start(0, "configure").unwrap();
        assert_eq!(m.finish(Outcome::Failure).unwrap().id, 11);
        assert_eq!(m.state(), State::Unconfigured);
        m.start(0, "configure").unwrap();
        m.finish(Outcome::Success);
        m.start(0, "activate").unwrap();
        assert_eq!(m.finish(Outcome::Error).unwrap().id, 32);
        assert_eq!(m.state(), State::ErrorProcessing);
        assert_eq!(m.finish(Outcome::Success).unwrap().id, 60);
        assert_eq!(m.state(), State::Unconfigured);
        // A failed shutdown still finalizes.
        m.start(0, "shutdown").unwrap();
        assert_eq!(m.finish(Outcome::Failure).unwrap().goal, State::Finalized);
    }

    #[test]
    fn change_runs_the_work_of_each_state_it_enters() {
        let mut m = StateMachine::default();
        let (mut worked, mut steps) = (Vec::new(), Vec::new());
        // Configure raises an error; error processing recovers to unconfigured.
        let done = m
            .change(
                0,
                "configure",
                |s| {
                    worked.push(s);
                    if s == State::Configuring {
                        Outcome::Error
                    } else {
                        Outcome::Success
                    }
                },
                |e| steps.push(e.id),
            )
            .unwrap();
        assert_eq!(worked, [State::Configuring, State::ErrorProcessing]);
        assert_eq!(steps, [1, 12, 60]);
        assert_eq!(
            (done.outcome, done.state),
            (Outcome::Error, State::Unconfigured)
        );
        // Error processing that fails finalizes.
        let mut m = StateMachine::default();
        let done = m
            .change(
                1,
                "",
                |s| {
                    if s == State::Configuring {
                        Outcome::Error
                    } else {
                        Outcome::Failure
                    }
                },
                |_| {},
            )
            .unwrap();
        assert_eq!(done.state, State::Finalized);
        // A refused request runs no work and takes no step.
        let err = m.change(0, "configure", |_| panic!("no work"), |_| panic!("no step"));
        assert!(err.is_err());
    }

    #[test]
    fn ids_and_labels_are_lifecycle_msgs() {
        let ids: Vec<_> = State::ALL.iter().map(|s| s.id()).collect();
        assert_eq!(ids, [1, 2, 3, 4, 10, 11, 12, 13, 14, 15]);
        assert_eq!(State::ErrorProcessing.label(), "errorprocessing");
        assert_eq!(State::CleaningUp.to_msg().label, "cleaningup");
        let registered: Vec<_> = registered_states().into_iter().map(|s| s.id).collect();
        assert_eq!(registered, [0, 1, 2, 3, 4, 10, 11, 12, 13, 14, 15]);
    }
}
