//! The node's topics checked against the publishers and subscriptions that DDS discovery
//! reports: a QoS that cannot match ([`QosMismatch`]; or a subscription that requests a
//! deadline or a liveliness stronger than the node's publishers offer) or another message
//! type on the same topic. Either way DDS connects nothing and says nothing — "no images" or "no ellipses"
//! with no error on either side, the most frequent complaint against ROS perception nodes — so
//! the node names the topic, the two settings and the parameter that fixes it, in `/rosout`
//! and `/diagnostics`.
//!
//! The rule is pure ([`problems`]); [`remote_endpoints`] reads the discovery database of the
//! node's DDS participant (RustDDS keeps every endpoint it has discovered, with its QoS).
//!
//! ```
//! use gaussloc::graph::{Direction, Liveliness, Remote, Watched, problems};
//! use gaussloc::qos::{Durability, QosSpec, Reliability};
//!
//! let ours = [Watched::subscription("/camera/image_raw", "sensor_msgs/msg/Image",
//!     QosSpec::reliable(5), Some("image_qos"))];
//! let camera = Remote {
//!     id: "0110.1".into(), direction: Direction::Publisher, topic: "/camera/image_raw".into(),
//!     type_name: "sensor_msgs/msg/Image".into(),
//!     reliability: Reliability::BestEffort, durability: Durability::Volatile,
//!     deadline: None, liveliness: Liveliness::Automatic, liveliness_lease: None,
//! };
//! let found = problems(&ours, &[camera]);
//! assert_eq!(found.len(), 1);
//! assert!(found[0].text.contains("image_qos.reliability"), "{}", found[0].text);
//! ```

use std::collections::BTreeSet;

use crate::qos::{Durability, QosMismatch, QosSpec, Reliability};

/// Which side of a topic an endpoint is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// It publishes (a DDS data writer).
    Publisher,
    /// It subscribes (a DDS data reader).
    Subscription,
}

/// How an endpoint's liveliness is asserted (DDS 2.2.3.11), weakest first: a subscription
/// requesting a kind matches a publisher offering that kind or a stronger one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Liveliness {
    /// By the middleware, for every writer of the participant.
    Automatic,
    /// By the application, for every writer of the participant (ROS's deprecated
    /// `manual_by_node`).
    ManualByParticipant,
    /// By the application, per writer (ROS's `manual_by_topic`).
    ManualByTopic,
}

impl Liveliness {
    /// The name ROS gives it (`ros2 topic info --verbose`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Automatic => "automatic",
            Self::ManualByParticipant => "manual_by_node",
            Self::ManualByTopic => "manual_by_topic",
        }
    }
}

/// One of this node's publishers or subscriptions.
///
/// Besides its [`QosSpec`], each offers and requests ROS's defaults for the other policies
/// that take part in matching: no deadline, automatic liveliness with no lease
/// (`crate::node::qos_profile`). Any subscription's request matches those offers except one
/// that asks for a deadline or a stronger liveliness, which [`problems`] names.
#[derive(Debug, Clone, PartialEq)]
pub struct Watched {
    /// Fully qualified ROS topic name.
    pub topic: String,
    /// ROS message type, `package/msg/Name`.
    pub type_name: String,
    /// Its QoS.
    pub qos: QosSpec,
    /// The parameter prefix that sets its QoS (`image_qos`), or `None` where it is fixed (TF's).
    pub qos_param: Option<&'static str>,
    /// Ours publishes or subscribes.
    pub direction: Direction,
}

impl Watched {
    /// One of our subscriptions.
    pub fn subscription(
        topic: &str,
        type_name: &str,
        qos: QosSpec,
        qos_param: Option<&'static str>,
    ) -> Self {
        Self {
            topic: topic.into(),
            type_name: type_name.into(),
            qos,
            qos_param,
            direction: Direction::Subscription,
        }
    }

    /// One of our publishers.
    pub fn publisher(
        topic: &str,
        type_name: &str,
        qos: QosSpec,
        qos_param: Option<&'static str>,
    ) -> Self {
        Self {
            direction: Direction::Publisher,
            ..Self::subscription(topic, type_name, qos, qos_param)
        }
    }
}

/// An endpoint of another participant, as discovery describes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Remote {
    /// Its DDS endpoint GUID (for telling endpoints apart).
    pub id: String,
    /// It publishes or subscribes.
    pub direction: Direction,
    /// ROS topic name (the DDS topic without its `rt` prefix).
    pub topic: String,
    /// ROS message type, `package/msg/Name`.
    pub type_name: String,
    /// Offered (a publisher) or requested (a subscription) reliability.
    pub reliability: Reliability,
    /// Offered or requested durability.
    pub durability: Durability,
    /// Offered (a publisher: it writes at least this often) or requested (a subscription: it
    /// wants a sample at least this often) deadline; `None`: none (DDS's infinite).
    pub deadline: Option<std::time::Duration>,
    /// Offered or requested liveliness kind.
    pub liveliness: Liveliness,
    /// Offered (a publisher asserts its liveliness at least this often) or requested lease
    /// of that liveliness; `None`: infinite.
    pub liveliness_lease: Option<std::time::Duration>,
}

/// Something that keeps one of our topics from connecting to another endpoint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Our topic.
    pub topic: String,
    /// The other endpoint's id ([`Remote::id`]).
    pub remote: String,
    /// Whether it concerns one of our subscriptions (our inputs).
    pub input: bool,
    /// What is wrong and what fixes it, for `/rosout` and `/diagnostics`.
    pub text: String,
}

/// The problems between our endpoints `ours` and the other participants' `remotes`: for each
/// remote publisher on a topic we subscribe (and each remote subscription on a topic we
/// publish), a different message type or a QoS mismatch, in the order of `ours`.
pub fn problems(ours: &[Watched], remotes: &[Remote]) -> Vec<Problem> {
    let mut found = Vec::new();
    for w in ours {
        let input = w.direction == Direction::Subscription;
        for r in remotes
            .iter()
            .filter(|r| r.topic == w.topic && r.direction != w.direction)
        {
            let text = if r.type_name != w.type_name {
                let (side, verb) = if input {
                    ("a publisher", "publishes")
                } else {
                    ("a subscription", "expects")
                };
                format!(
                    "{side} on {} {verb} {}, but this node's is {}: they do not connect",
                    w.topic, r.type_name, w.type_name
                )
            } else {
                let remote = (r.reliability, r.durability);
                let local = (w.qos.reliability, w.qos.durability);
                let (requested, offered) = if input {
                    (local, remote)
                } else {
                    (remote, local)
                };
                match QosMismatch::between(requested, offered) {
                    Some(m) => mismatch_text(w, r, m),
                    None => match unmet_request(w, r) {
                        Some(text) => text,
                        None => continue,
                    },
                }
            };
            found.push(Problem {
                topic: w.topic.clone(),
                remote: r.id.clone(),
                input,
                text,
            });
        }
    }
    found
}

/// A remote subscription's request for a deadline or a liveliness that our publisher `w`,
/// offering none and automatic with no lease ([`Watched`]), does not meet (DDS 1.4 §2.2.3:
/// offered deadline ≤ requested; offered liveliness kind ≥ requested, lease ≤ requested). Our
/// subscriptions request the weakest of both, which any publisher meets.
fn unmet_request(w: &Watched, r: &Remote) -> Option<String> {
    if w.direction != Direction::Publisher {
        return None;
    }
    // To the microsecond: a DDS duration counts 2⁻³² s, so 0.2 s comes back as 0.199999999.
    let seconds = |d: std::time::Duration| {
        let text = format!("{:.6}", d.as_secs_f64());
        format!("{} s", text.trim_end_matches('0').trim_end_matches('.'))
    };
    let nothing = "it receives nothing from this node";
    let (request, offer, outcome) = if let Some(deadline) = r.deadline {
        (
            format!("a deadline of {}", seconds(deadline)),
            "this node offers no deadline",
            nothing,
        )
    } else if r.liveliness > Liveliness::Automatic || r.liveliness_lease.is_some() {
        let lease = match r.liveliness_lease {
            Some(lease) => format!(" with a lease of {}", seconds(lease)),
            None => String::new(),
        };
        (
            format!("liveliness {}{lease}", r.liveliness.as_str()),
            "this node offers automatic liveliness with no lease",
            // RustDDS (rustdds 0.15's `Liveliness` order) compares only the lease: a kind alone
            // it matches, where Fast DDS and Cyclone DDS match nothing.
            if r.liveliness_lease.is_some() {
                nothing
            } else {
                "under Fast DDS or Cyclone DDS it receives nothing from this node (RustDDS \
                 matches it)"
            },
        )
    } else {
        return None;
    };
    Some(format!(
        "a subscription on {} requests {request}, {offer}: {outcome} (this node's is fixed: \
         change the other side)",
        w.topic
    ))
}

/// What a QoS mismatch between our `w` and their `r` means, and the parameter that fixes it.
fn mismatch_text(w: &Watched, r: &Remote, m: QosMismatch) -> String {
    let policy = m.policy();
    let (theirs, ours) = match m {
        QosMismatch::Reliability => (r.reliability.as_str(), w.qos.reliability.as_str()),
        QosMismatch::Durability => (r.durability.as_str(), w.qos.durability.as_str()),
    };
    let (side, verb, outcome) = match w.direction {
        Direction::Subscription => (
            "a publisher",
            "offers",
            "this node receives nothing from it",
        ),
        Direction::Publisher => (
            "a subscription",
            "requests",
            "it receives nothing from this node",
        ),
    };
    // Ours set to theirs matches: a subscription asking no more than offered, a publisher
    // offering what is asked.
    let (setting, fix) = match w.qos_param {
        Some(p) => (
            format!("this node's {p}.{policy} is {ours}"),
            format!("-p {p}.{policy}:={theirs}, or change the other side"),
        ),
        None => (
            format!("this node's {policy} (fixed) is {ours}"),
            "change the other side".to_string(),
        ),
    };
    format!(
        "{side} on {} {verb} {policy} {theirs}, {setting}: {outcome} ({fix})",
        w.topic
    )
}

/// The ROS name of a DDS topic (`rt/camera/image_raw` → `/camera/image_raw`); `None` for DDS
/// topics that are not ROS topics (services' `rq/`/`rr/`, DDS-only ones).
pub fn ros_topic_name(dds: &str) -> Option<String> {
    dds.strip_prefix("rt/").map(|t| format!("/{t}"))
}

/// The ROS name of a DDS type (`sensor_msgs::msg::dds_::Image_` → `sensor_msgs/msg/Image`);
/// a name of another form is returned as it is.
pub fn ros_type_name(dds: &str) -> String {
    let parts: Vec<&str> = dds.split("::").collect();
    match parts.as_slice() {
        [package, kind, "dds_", name] if name.ends_with('_') => {
            format!("{package}/{kind}/{}", &name[..name.len() - 1])
        }
        _ => dds.to_string(),
    }
}

/// The ROS endpoints of the other participants that `participant` has discovered, with their
/// QoS (a policy a remote endpoint does not announce takes its DDS default: a publisher
/// offers reliable, a subscription requests best effort, both volatile).
pub fn remote_endpoints(participant: &ros2_client::dds::rustdds::DomainParticipant) -> Vec<Remote> {
    use ros2_client::dds::rustdds::{self, policy};
    let reliability = |r: Option<policy::Reliability>, default| match r {
        Some(policy::Reliability::BestEffort) => Reliability::BestEffort,
        Some(policy::Reliability::Reliable { .. }) => Reliability::Reliable,
        None => default,
    };
    let durability = |d: Option<policy::Durability>| match d {
        None | Some(policy::Durability::Volatile) => Durability::Volatile,
        // Transient and persistent offer at least what transient local does.
        Some(_) => Durability::TransientLocal,
    };
    // DDS's infinite duration (what an endpoint that does not announce a policy has) as None.
    let finite = |d: rustdds::Duration| (d != rustdds::Duration::INFINITE).then(|| d.to_std());
    let deadline = |d: Option<policy::Deadline>| d.and_then(|policy::Deadline(d)| finite(d));
    let liveliness = |l: Option<policy::Liveliness>| match l {
        None => (Liveliness::Automatic, None),
        Some(policy::Liveliness::Automatic { lease_duration }) => {
            (Liveliness::Automatic, finite(lease_duration))
        }
        Some(policy::Liveliness::ManualByParticipant { lease_duration }) => {
            (Liveliness::ManualByParticipant, finite(lease_duration))
        }
        Some(policy::Liveliness::ManualByTopic { lease_duration }) => {
            (Liveliness::ManualByTopic, finite(lease_duration))
        }
    };
    let mut out = Vec::new();
    for w in participant.discovered_writers() {
        let t = &w.publication_topic_data;
        if let Some(topic) = ros_topic_name(&t.topic_name) {
            let (liveliness, liveliness_lease) = liveliness(t.liveliness);
            out.push(Remote {
                id: format!("{:?}", t.key),
                direction: Direction::Publisher,
                topic,
                type_name: ros_type_name(&t.type_name),
                reliability: reliability(t.reliability, Reliability::Reliable),
                durability: durability(t.durability),
                deadline: deadline(t.deadline),
                liveliness,
                liveliness_lease,
            });
        }
    }
    for r in participant.discovered_readers() {
        let t = &r.subscription_topic_data;
        if let Some(topic) = ros_topic_name(t.topic_name()) {
            let qos = t.qos();
            let (liveliness, liveliness_lease) = liveliness(qos.liveliness());
            out.push(Remote {
                id: format!("{:?}", t.key()),
                direction: Direction::Subscription,
                topic,
                type_name: ros_type_name(t.type_name()),
                reliability: reliability(qos.reliability(), Reliability::BestEffort),
                durability: durability(qos.durability()),
                deadline: deadline(qos.deadline()),
                liveliness,
                liveliness_lease,
            });
        }
    }
    out
}

/// Our endpoints' problems as discovery evolves: which are current (for `/diagnostics`) and
/// which are new (each logged once).
#[derive(Debug, Default)]
pub struct GraphWatch {
    ours: Vec<Watched>,
    current: Vec<Problem>,
    logged: BTreeSet<(String, String, String)>,
}

impl GraphWatch {
    /// Watches `ours`.
    pub fn new(ours: Vec<Watched>) -> Self {
        Self {
            ours,
            ..Self::default()
        }
    }

    /// Takes a new view of the other endpoints (`inputs`: whether our subscriptions exist, as
    /// a managed node has none while inactive) and returns the problems not reported before.
    pub fn update(&mut self, remotes: &[Remote], inputs: bool) -> Vec<Problem> {
        self.current = problems(&self.ours, remotes)
            .into_iter()
            .filter(|p| inputs || !p.input)
            .collect();
        let key = |p: &Problem| (p.topic.clone(), p.remote.clone(), p.text.clone());
        // Only the current problems are remembered: a camera driver that respawns with an
        // incompatible QoS comes back as another endpoint each time, and over a long mission
        // the set of every one ever seen would only grow. (One that goes and comes back is
        // said again.)
        let now: BTreeSet<_> = self.current.iter().map(key).collect();
        self.logged.retain(|k| now.contains(k));
        self.current
            .iter()
            .filter(|p| self.logged.insert(key(p)))
            .cloned()
            .collect()
    }

    /// The problems as of the last [`GraphWatch::update`].
    pub fn current(&self) -> &[Problem] {
        &self.current
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn remote(direction: Direction, topic: &str, type_name: &str, q: QosSpec) -> Remote {
        Remote {
            id: format!("{topic}:{direction:?}:{}", q.reliability),
            direction,
            topic: topic.into(),
            type_name: type_name.into(),
            reliability: q.reliability,
            durability: q.durability,
            deadline: None,
            liveliness: Liveliness::Automatic,
            liveliness_lease: None,
        }
    }

    const IMAGE: &str = "sensor_msgs/msg/Image";
    const ELLIPSE: &str = "gaussloc_msgs/msg/GaussianEllipse";

    fn ours() -> Vec<Watched> {
        vec![
            Watched::subscription(
                "/camera/image_raw",
                IMAGE,
                QosSpec::reliable(5),
                Some("image_qos"),
            ),
            Watched::publisher(
                "/gaussloc/ellipse",
                ELLIPSE,
                QosSpec::reliable(10),
                Some("ellipse_qos"),
            ),
            Watched::subscription(
                "/tf_static",
                "tf2_msgs/msg/TFMessage",
                QosSpec::reliable(100).with_durability(Durability::TransientLocal),
                None,
            ),
        ]
    }

    #[test]
    fn names_the_topic_the_settings_and_the_fix() {
        let best_effort_camera = remote(
            Direction::Publisher,
            "/camera/image_raw",
            IMAGE,
            QosSpec::sensor_data(),
        );
        let found = problems(&ours(), &[best_effort_camera]);
        assert_eq!(found.len(), 1);
        assert!(found[0].input);
        assert_eq!(
            found[0].text,
            "a publisher on /camera/image_raw offers reliability best_effort, this node's \
             image_qos.reliability is reliable: this node receives nothing from it \
             (-p image_qos.reliability:=best_effort, or change the other side)"
        );
        // A latched subscriber of a volatile output.
        let latched = remote(
            Direction::Subscription,
            "/gaussloc/ellipse",
            ELLIPSE,
            QosSpec::reliable(1).with_durability(Durability::TransientLocal),
        );
        let found = problems(&ours(), &[latched]);
        assert_eq!(found.len(), 1);
        assert!(!found[0].input);
        assert!(
            found[0].text.starts_with(
                "a subscription on /gaussloc/ellipse requests durability transient_local, \
                 this node's ellipse_qos.durability is volatile: it receives nothing from this node"
            ),
            "{}",
            found[0].text
        );
        // A fixed QoS (TF's) has no parameter to suggest.
        let volatile_tf = remote(
            Direction::Publisher,
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            QosSpec::reliable(1),
        );
        let found = problems(&ours(), &[volatile_tf]);
        assert!(
            found[0]
                .text
                .contains("durability (fixed) is transient_local")
                && found[0].text.ends_with("(change the other side)"),
            "{}",
            found[0].text
        );
    }

    /// A subscription asking for a deadline, or for a liveliness stronger than automatic with
    /// no lease, matches none of our publishers (they offer neither): named, with no
    /// parameter to suggest. A publisher offering them matches our subscriptions.
    #[test]
    fn a_requested_deadline_or_liveliness_is_named() {
        let sub = |deadline, liveliness, lease| Remote {
            deadline,
            liveliness,
            liveliness_lease: lease,
            ..remote(
                Direction::Subscription,
                "/gaussloc/ellipse",
                ELLIPSE,
                QosSpec::reliable(10),
            )
        };
        let ms = std::time::Duration::from_millis;
        let filter = sub(Some(ms(200)), Liveliness::Automatic, None);
        let found = problems(&ours(), &[filter]);
        assert_eq!(found.len(), 1);
        assert_eq!(
            found[0].text,
            "a subscription on /gaussloc/ellipse requests a deadline of 0.2 s, this node offers \
             no deadline: it receives nothing from this node (this node's is fixed: change the \
             other side)"
        );
        let manual = sub(None, Liveliness::ManualByTopic, None);
        let found = problems(&ours(), &[manual]);
        assert!(
            found[0]
                .text
                .starts_with("a subscription on /gaussloc/ellipse requests liveliness manual_by_topic, this node offers automatic liveliness with no lease: under Fast DDS or Cyclone DDS it receives nothing"),
            "{}",
            found[0].text
        );
        let leased = sub(
            None,
            Liveliness::Automatic,
            Some(std::time::Duration::from_nanos(1_499_999_999)),
        );
        let found = problems(&ours(), &[leased]);
        assert!(
            found[0]
                .text
                .contains("requests liveliness automatic with a lease of 1.5 s"),
            "{}",
            found[0].text
        );
        // The reliability or durability mismatch, when there is one, is the one named.
        let both = Remote {
            durability: Durability::TransientLocal,
            ..sub(Some(ms(200)), Liveliness::Automatic, None)
        };
        let found = problems(&ours(), &[both]);
        assert_eq!(found.len(), 1);
        assert!(
            found[0].text.contains("durability transient_local"),
            "{}",
            found[0].text
        );
        // A camera offering a deadline and manual liveliness is more than our subscription
        // asks: no problem.
        let camera = Remote {
            deadline: Some(ms(100)),
            liveliness: Liveliness::ManualByTopic,
            liveliness_lease: Some(ms(500)),
            ..remote(
                Direction::Publisher,
                "/camera/image_raw",
                IMAGE,
                QosSpec::reliable(5),
            )
        };
        assert_eq!(problems(&ours(), &[camera]), vec![]);
        assert_eq!(
            problems(&ours(), &[sub(None, Liveliness::Automatic, None)]),
            vec![]
        );
    }

    #[test]
    fn another_type_on_the_topic_is_a_problem() {
        let compressed = remote(
            Direction::Publisher,
            "/camera/image_raw",
            "sensor_msgs/msg/CompressedImage",
            QosSpec::reliable(5),
        );
        let found = problems(&ours(), &[compressed]);
        assert_eq!(found.len(), 1);
        assert!(
            found[0]
                .text
                .contains("publishes sensor_msgs/msg/CompressedImage")
                && found[0]
                    .text
                    .contains("this node's is sensor_msgs/msg/Image"),
            "{}",
            found[0].text
        );
    }

    #[test]
    fn matching_and_unrelated_endpoints_are_no_problem() {
        let remotes = [
            // Reliable publisher for our reliable subscription; best-effort subscriber of our
            // reliable publisher.
            remote(
                Direction::Publisher,
                "/camera/image_raw",
                IMAGE,
                QosSpec::reliable(1),
            ),
            remote(
                Direction::Subscription,
                "/gaussloc/ellipse",
                ELLIPSE,
                QosSpec::sensor_data(),
            ),
            // Same side as ours (another subscriber of the camera, another ellipse publisher):
            // nothing to match.
            remote(
                Direction::Subscription,
                "/camera/image_raw",
                IMAGE,
                QosSpec::sensor_data(),
            ),
            remote(
                Direction::Publisher,
                "/gaussloc/ellipse",
                "other/msg/T",
                QosSpec::sensor_data(),
            ),
            // Another topic.
            remote(
                Direction::Publisher,
                "/cam1/image_raw",
                "x/msg/Y",
                QosSpec::sensor_data(),
            ),
        ];
        assert_eq!(problems(&ours(), &remotes), vec![]);
    }

    #[test]
    fn each_problem_is_new_once_and_current_while_it_lasts() {
        let bad = remote(
            Direction::Publisher,
            "/camera/image_raw",
            IMAGE,
            QosSpec::sensor_data(),
        );
        let mut watch = GraphWatch::new(ours());
        assert_eq!(watch.update(std::slice::from_ref(&bad), true).len(), 1);
        assert!(watch.update(std::slice::from_ref(&bad), true).is_empty());
        assert_eq!(watch.current().len(), 1);
        // Inactive (no subscriptions): input problems do not count.
        assert!(watch.update(std::slice::from_ref(&bad), false).is_empty());
        assert!(watch.current().is_empty());
        // Gone: no longer current, nor remembered (a respawning driver is another endpoint
        // each time: the memory of all would grow without bound); back, it is said again.
        watch.update(&[], true);
        assert!(watch.current().is_empty());
        assert!(watch.logged.is_empty());
        assert_eq!(watch.update(std::slice::from_ref(&bad), true).len(), 1);
        // Another endpoint with the same problem is new.
        let other = Remote {
            id: "another".into(),
            ..bad
        };
        assert_eq!(watch.update(&[other], true).len(), 1);
    }

    #[test]
    fn dds_names_become_ros_names() {
        assert_eq!(
            ros_topic_name("rt/camera/image_raw").as_deref(),
            Some("/camera/image_raw")
        );
        assert_eq!(ros_topic_name("rq/gaussloc/enableRequest"), None);
        assert_eq!(ros_topic_name("DCPSParticipant"), None);
        assert_eq!(ros_type_name("sensor_msgs::msg::dds_::Image_"), IMAGE);
        assert_eq!(
            ros_type_name("rcl_interfaces::srv::dds_::GetParameters_Request_"),
            "rcl_interfaces/srv/GetParameters_Request"
        );
        assert_eq!(ros_type_name("PlainDdsType"), "PlainDdsType");
    }
}
