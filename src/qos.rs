//! A small, serde-friendly description of a topic's quality of service.
//!
//! [`QosSpec`] holds the three settings that matter for our topics (reliability, durability and
//! the keep-last depth). The node converts it to ros2-client's `QosProfile`; recordings store it
//! as rosbag2's `offered_qos_profiles` YAML ([`QosSpec::offered_qos_profiles_yaml`]).
//!
//! ```
//! use gaussloc::qos::{Durability, QosSpec, Reliability};
//!
//! let images = QosSpec::sensor_data();
//! assert_eq!(images.reliability, Reliability::BestEffort);
//! assert_eq!(images.depth, 5);
//! let latched = QosSpec::reliable(1).with_durability(Durability::TransientLocal);
//! assert_eq!("transient_local".parse::<Durability>().unwrap(), latched.durability);
//! assert!(latched.offered_qos_profiles_yaml().contains("durability: transient_local"));
//! ```

use std::{fmt, str::FromStr};

use serde::{Deserialize, Serialize};

/// Errors of parsing QoS settings from text.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum QosError {
    /// Not a reliability name.
    #[error("unknown QoS reliability {0:?} (expected \"reliable\" or \"best_effort\")")]
    UnknownReliability(String),
    /// Not a durability name.
    #[error("unknown QoS durability {0:?} (expected \"volatile\" or \"transient_local\")")]
    UnknownDurability(String),
}

/// Whether lost samples are repaired.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    /// Samples may be lost (sensor data).
    BestEffort,
    /// Lost samples are re-sent.
    Reliable,
}

/// Whether late-joining subscribers get samples published before they joined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Durability {
    /// Only samples published after a subscriber joined.
    Volatile,
    /// The publisher keeps the last `depth` samples for late joiners ("latched").
    TransientLocal,
}

/// Normalises a QoS word: lower case, `-` and spaces as `_`.
fn normalise(s: &str) -> String {
    s.trim().to_ascii_lowercase().replace(['-', ' '], "_")
}

impl Reliability {
    /// The rosbag2 / ROS name: `"reliable"` or `"best_effort"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::BestEffort => "best_effort",
            Self::Reliable => "reliable",
        }
    }
}

impl Durability {
    /// The rosbag2 / ROS name: `"volatile"` or `"transient_local"`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Volatile => "volatile",
            Self::TransientLocal => "transient_local",
        }
    }
}

impl FromStr for Reliability {
    type Err = QosError;

    /// Parses `"reliable"` or `"best_effort"` (case-insensitive, `-` allowed for `_`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match normalise(s).as_str() {
            "reliable" => Ok(Self::Reliable),
            "best_effort" => Ok(Self::BestEffort),
            _ => Err(QosError::UnknownReliability(s.to_string())),
        }
    }
}

impl FromStr for Durability {
    type Err = QosError;

    /// Parses `"volatile"` or `"transient_local"` (case-insensitive, `-` allowed for `_`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match normalise(s).as_str() {
            "volatile" => Ok(Self::Volatile),
            "transient_local" => Ok(Self::TransientLocal),
            _ => Err(QosError::UnknownDurability(s.to_string())),
        }
    }
}

impl fmt::Display for Reliability {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Display for Durability {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Quality of service of a topic: reliability, durability and keep-last history depth.
///
/// Deadline, lifespan and liveliness are always the ROS defaults (infinite, automatic).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct QosSpec {
    /// Reliability.
    pub reliability: Reliability,
    /// Durability.
    pub durability: Durability,
    /// Keep-last history depth.
    pub depth: u32,
}

/// How the policies (history, reliability, durability, liveliness) of an
/// `offered_qos_profiles` YAML are written: bag format 9 (Jazzy) changed them from rmw's enum
/// numbers to names, and a reader takes the form the bag's version says
/// (rosbag2_storage/src/rosbag2_storage/qos.cpp).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PolicyEncoding {
    /// `reliability: best_effort` (bag format 9 and later).
    Names,
    /// `reliability: 2` (bag format 8 and earlier; Humble reads only these).
    Numbers,
}

/// rosbag2's YAML for an infinite duration (`RMW_DURATION_INFINITE` = i64::MAX ns).
const INFINITE_DURATION_YAML: [&str; 2] = ["    sec: 9223372036", "    nsec: 854775807"];

impl QosSpec {
    /// ROS's `rmw_qos_profile_sensor_data`: best effort, volatile, depth 5.
    pub const fn sensor_data() -> Self {
        Self {
            reliability: Reliability::BestEffort,
            durability: Durability::Volatile,
            depth: 5,
        }
    }

    /// Reliable, volatile, keep-last `depth` (ROS's default profile has depth 10).
    pub const fn reliable(depth: u32) -> Self {
        Self {
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
            depth,
        }
    }

    /// The same QoS with another durability.
    pub const fn with_durability(mut self, durability: Durability) -> Self {
        self.durability = durability;
        self
    }

    /// The same QoS with another reliability.
    pub const fn with_reliability(mut self, reliability: Reliability) -> Self {
        self.reliability = reliability;
        self
    }

    /// The same QoS with another depth.
    pub const fn with_depth(mut self, depth: u32) -> Self {
        self.depth = depth;
        self
    }

    /// rosbag2's `offered_qos_profiles` channel metadata for a single publisher with this QoS:
    /// a YAML list with one profile, in the string form of bag format 9 and later, infinite
    /// deadline/lifespan/lease as `sec: 9223372036, nsec: 854775807`.
    ///
    /// ```
    /// # use gaussloc::qos::QosSpec;
    /// let yaml = QosSpec::reliable(10).offered_qos_profiles_yaml();
    /// assert!(yaml.starts_with("- history: keep_last\n  depth: 10\n  reliability: reliable\n"));
    /// ```
    pub fn offered_qos_profiles_yaml(&self) -> String {
        self.offered_qos_profiles_yaml_as(PolicyEncoding::Names)
    }

    /// [`QosSpec::offered_qos_profiles_yaml`] with the policies written as `encoding` says:
    /// [`PolicyEncoding::Numbers`] is the form of bag format 8 and earlier, the only one
    /// Humble's rosbag2 reads.
    ///
    /// ```
    /// # use gaussloc::qos::{PolicyEncoding, QosSpec};
    /// let yaml = QosSpec::sensor_data().offered_qos_profiles_yaml_as(PolicyEncoding::Numbers);
    /// assert!(yaml.starts_with("- history: 1\n  depth: 5\n  reliability: 2\n  durability: 2\n"));
    /// ```
    pub fn offered_qos_profiles_yaml_as(&self, encoding: PolicyEncoding) -> String {
        let numbers = encoding == PolicyEncoding::Numbers;
        // rmw's enum values (rmw/types.h): KEEP_LAST 1; RELIABLE 1, BEST_EFFORT 2;
        // TRANSIENT_LOCAL 1, VOLATILE 2; liveliness AUTOMATIC 1.
        let policy = |name: &str, number: u8| {
            if numbers {
                number.to_string()
            } else {
                name.to_string()
            }
        };
        let reliability = match self.reliability {
            Reliability::Reliable => 1,
            Reliability::BestEffort => 2,
        };
        let durability = match self.durability {
            Durability::TransientLocal => 1,
            Durability::Volatile => 2,
        };
        let mut lines = vec![
            format!("- history: {}", policy("keep_last", 1)),
            format!("  depth: {}", self.depth),
            format!(
                "  reliability: {}",
                policy(self.reliability.as_str(), reliability)
            ),
            format!(
                "  durability: {}",
                policy(self.durability.as_str(), durability)
            ),
        ];
        for key in ["deadline", "lifespan"] {
            lines.push(format!("  {key}:"));
            lines.extend(INFINITE_DURATION_YAML.iter().map(|s| s.to_string()));
        }
        lines.push(format!("  liveliness: {}", policy("automatic", 1)));
        lines.push("  liveliness_lease_duration:".to_string());
        lines.extend(INFINITE_DURATION_YAML.iter().map(|s| s.to_string()));
        lines.push("  avoid_ros_namespace_conventions: false".to_string());
        lines.join("\n")
    }

    /// Reads the first profile of an `offered_qos_profiles` YAML list, as written by
    /// [`QosSpec::offered_qos_profiles_yaml`] or rosbag2 (string form, or the integer form of
    /// older bags: reliability 1 = reliable, 2 = best effort; durability 1 = transient local,
    /// 2 = volatile). Returns `None` for an empty list or unrecognised values; a missing depth
    /// reads as 0.
    pub fn from_offered_qos_profiles_yaml(yaml: &str) -> Option<Self> {
        let mut reliability = None;
        let mut durability = None;
        let mut depth = 0;
        let mut profiles = 0;
        for line in yaml.lines() {
            let trimmed = line.trim_start();
            let entry = if let Some(rest) = trimmed.strip_prefix("- ") {
                profiles += 1;
                if profiles > 1 {
                    break;
                }
                rest
            } else if line.starts_with("  ") && !line.starts_with("    ") {
                trimmed
            } else {
                continue;
            };
            let Some((key, value)) = entry.split_once(':') else {
                continue;
            };
            let value = value.trim();
            match key.trim() {
                "depth" => depth = value.parse().ok()?,
                "reliability" => {
                    reliability = Some(match value {
                        "1" => Reliability::Reliable,
                        "2" => Reliability::BestEffort,
                        v => v.parse().ok()?,
                    })
                }
                "durability" => {
                    durability = Some(match value {
                        "1" => Durability::TransientLocal,
                        "2" => Durability::Volatile,
                        v => v.parse().ok()?,
                    })
                }
                _ => {}
            }
        }
        Some(Self {
            reliability: reliability?,
            durability: durability?,
            depth,
        })
    }
}

impl Default for QosSpec {
    /// ROS's default profile: reliable, volatile, depth 10.
    fn default() -> Self {
        Self::reliable(10)
    }
}

/// Why a subscription requesting one QoS receives nothing from a publisher offering another.
///
/// DDS matches a publisher and a subscription only if, for each "requested vs offered" policy,
/// what the subscription requests is no stronger than what the publisher offers (DDS 1.4
/// §2.2.3, the policies marked RxO): reliable > best effort, transient local > volatile. The
/// keep-last depth takes no part. A mismatch is silent on both sides (no error, no data) and
/// the most frequent "no messages" complaint against ROS perception nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum QosMismatch {
    /// A reliable subscription and a best-effort publisher.
    Reliability,
    /// A transient-local subscription and a volatile publisher.
    Durability,
}

impl QosMismatch {
    /// The first policy on which a subscription requesting `requested` and a publisher offering
    /// `offered` fail to match, or `None` when they match.
    ///
    /// ```
    /// use gaussloc::qos::{Durability, QosMismatch, Reliability};
    ///
    /// let best_effort = (Reliability::BestEffort, Durability::Volatile);
    /// let reliable = (Reliability::Reliable, Durability::Volatile);
    /// // A best-effort subscription takes a reliable publisher's samples, not the reverse.
    /// assert_eq!(QosMismatch::between(best_effort, reliable), None);
    /// assert_eq!(QosMismatch::between(reliable, best_effort), Some(QosMismatch::Reliability));
    /// let latched = (Reliability::Reliable, Durability::TransientLocal);
    /// assert_eq!(QosMismatch::between(latched, reliable), Some(QosMismatch::Durability));
    /// ```
    pub fn between(
        requested: (Reliability, Durability),
        offered: (Reliability, Durability),
    ) -> Option<Self> {
        if requested.0 == Reliability::Reliable && offered.0 == Reliability::BestEffort {
            Some(Self::Reliability)
        } else if requested.1 == Durability::TransientLocal && offered.1 == Durability::Volatile {
            Some(Self::Durability)
        } else {
            None
        }
    }

    /// The policy's name as in the node's `<topic>_qos.*` parameters.
    pub const fn policy(self) -> &'static str {
        match self {
            Self::Reliability => "reliability",
            Self::Durability => "durability",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requested_is_at_most_offered() {
        use Durability::{TransientLocal as Tl, Volatile as V};
        use QosMismatch::{Durability as D, Reliability as R};
        use Reliability::{BestEffort as Be, Reliable as Re};
        // (requested, offered, mismatch): all sixteen pairs.
        let table = [
            ((Be, V), (Be, V), None),
            ((Be, V), (Be, Tl), None),
            ((Be, V), (Re, V), None),
            ((Be, V), (Re, Tl), None),
            ((Be, Tl), (Be, V), Some(D)),
            ((Be, Tl), (Be, Tl), None),
            ((Be, Tl), (Re, V), Some(D)),
            ((Be, Tl), (Re, Tl), None),
            ((Re, V), (Be, V), Some(R)),
            ((Re, V), (Be, Tl), Some(R)),
            ((Re, V), (Re, V), None),
            ((Re, V), (Re, Tl), None),
            ((Re, Tl), (Be, V), Some(R)),
            ((Re, Tl), (Be, Tl), Some(R)),
            ((Re, Tl), (Re, V), Some(D)),
            ((Re, Tl), (Re, Tl), None),
        ];
        for (requested, offered, want) in table {
            assert_eq!(
                QosMismatch::between(requested, offered),
                want,
                "{requested:?} requested, {offered:?} offered"
            );
        }
        assert_eq!(QosMismatch::Durability.policy(), "durability");
    }

    #[test]
    fn constructors() {
        assert_eq!(
            QosSpec::sensor_data(),
            QosSpec {
                reliability: Reliability::BestEffort,
                durability: Durability::Volatile,
                depth: 5
            }
        );
        let r = QosSpec::reliable(3);
        assert_eq!(
            (r.reliability, r.durability, r.depth),
            (Reliability::Reliable, Durability::Volatile, 3)
        );
        assert_eq!(QosSpec::default().depth, 10);
    }

    #[test]
    fn parsing() {
        assert_eq!("reliable".parse(), Ok(Reliability::Reliable));
        assert_eq!("best_effort".parse(), Ok(Reliability::BestEffort));
        assert_eq!("Best-Effort".parse(), Ok(Reliability::BestEffort));
        assert_eq!("volatile".parse(), Ok(Durability::Volatile));
        assert_eq!("transient_local".parse(), Ok(Durability::TransientLocal));
        let err = "sometimes".parse::<Reliability>().unwrap_err();
        assert!(err.to_string().contains("sometimes"));
        assert!("durable".parse::<Durability>().is_err());
    }

    #[test]
    fn serde_uses_lower_case_names() {
        let q = QosSpec::sensor_data().with_durability(Durability::TransientLocal);
        let json = serde_json::to_string(&q).unwrap();
        assert_eq!(
            json,
            r#"{"reliability":"best_effort","durability":"transient_local","depth":5}"#
        );
        assert_eq!(serde_json::from_str::<QosSpec>(&json).unwrap(), q);
        assert!(
            serde_json::from_str::<QosSpec>(
                r#"{"reliability":"BestEffort","durability":"volatile","depth":1}"#
            )
            .is_err()
        );
    }

    #[test]
    fn yaml_matches_rosbag2() {
        let expected = "\
- history: keep_last
  depth: 5
  reliability: best_effort
  durability: volatile
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false";
        assert_eq!(QosSpec::sensor_data().offered_qos_profiles_yaml(), expected);
    }

    #[test]
    fn yaml_round_trip() {
        for q in [
            QosSpec::sensor_data(),
            QosSpec::reliable(1).with_durability(Durability::TransientLocal),
            QosSpec::reliable(1000),
        ] {
            assert_eq!(
                QosSpec::from_offered_qos_profiles_yaml(&q.offered_qos_profiles_yaml()),
                Some(q)
            );
        }
        assert_eq!(QosSpec::from_offered_qos_profiles_yaml("[]"), None);
        for q in [
            QosSpec::sensor_data(),
            QosSpec::reliable(1).with_durability(Durability::TransientLocal),
        ] {
            let numbers = q.offered_qos_profiles_yaml_as(PolicyEncoding::Numbers);
            assert_eq!(QosSpec::from_offered_qos_profiles_yaml(&numbers), Some(q));
            assert!(numbers.contains("  liveliness: 1\n"), "{numbers}");
            // Only the four policies differ between the forms.
            let names = q.offered_qos_profiles_yaml();
            let differ = names.lines().zip(numbers.lines()).filter(|(a, b)| a != b);
            assert_eq!(differ.count(), 4);
        }
        let old = "- history: 1\n  depth: 7\n  reliability: 2\n  durability: 1\n";
        assert_eq!(
            QosSpec::from_offered_qos_profiles_yaml(old),
            Some(
                QosSpec::sensor_data()
                    .with_depth(7)
                    .with_durability(Durability::TransientLocal)
            )
        );
    }
}
