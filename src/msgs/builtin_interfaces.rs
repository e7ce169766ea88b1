//! `builtin_interfaces`: [`Time`] and [`Duration`].

use serde::{Deserialize, Serialize};

use super::ros_message;

const NANOS_PER_SEC: u64 = 1_000_000_000;

/// `builtin_interfaces/msg/Time`: a point in time, seconds and nanoseconds since the epoch of
/// the clock (Unix epoch for system time).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds within the second, `0..1_000_000_000`.
    pub nanosec: u32,
}

ros_message!(
    Time,
    "builtin_interfaces/msg/Time",
    "definitions/builtin_interfaces__Time.msg",
    []
);

impl Time {
    /// Creates a time from seconds and nanoseconds.
    pub const fn new(sec: i32, nanosec: u32) -> Self {
        Self { sec, nanosec }
    }

    /// Converts nanoseconds since the epoch (as in MCAP log times). Times beyond what `sec: i32`
    /// can hold (after 2038-01-19) saturate to `i32::MAX` s + 999 999 999 ns.
    ///
    /// ```
    /// # use gaussloc::msgs::Time;
    /// let t = Time::from_nanos(1_500_000_000);
    /// assert_eq!((t.sec, t.nanosec), (1, 500_000_000));
    /// assert_eq!(t.to_nanos(), 1_500_000_000);
    /// ```
    pub const fn from_nanos(nanos: u64) -> Self {
        let sec = nanos / NANOS_PER_SEC;
        if sec > i32::MAX as u64 {
            return Self::new(i32::MAX, (NANOS_PER_SEC - 1) as u32);
        }
        Self::new(sec as i32, (nanos % NANOS_PER_SEC) as u32)
    }

    /// Nanoseconds since the epoch. Times before the epoch (negative `sec`) saturate to 0.
    pub const fn to_nanos(&self) -> u64 {
        if self.sec < 0 {
            return 0;
        }
        self.sec as u64 * NANOS_PER_SEC + self.nanosec as u64
    }

    /// Nanoseconds since the epoch, or `None` for a time before it (a negative `sec`), which
    /// rclcpp refuses too ("cannot store a negative time point in rclcpp::Time"). The
    /// estimator's and the TF buffer's clocks take this: [`to_nanos`](Self::to_nanos) would
    /// make every such stamp 0, one instant, and pair views and poses that are not.
    ///
    /// ```
    /// # use gaussloc::msgs::Time;
    /// assert_eq!(Time::new(2, 5).checked_nanos(), Some(2_000_000_005));
    /// assert_eq!(Time::new(-1, 500_000_000).checked_nanos(), None);
    /// ```
    pub const fn checked_nanos(&self) -> Option<u64> {
        if self.sec < 0 {
            None
        } else {
            Some(self.to_nanos())
        }
    }

    /// Seconds since the epoch as a float.
    pub fn to_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `sec.nanosec` with nine digits, as `ros2 topic echo` shows a stamp and as every log and
/// report of the node names one. A `nanosec` out of its range (a second or more: a driver's
/// bug) is shown as the two fields, as `2.1500000000` would read as 2.15 s, and so is a time
/// before the epoch, as `nanosec` counts forward from `sec` (`sec -1, nanosec 500 000 000` is
/// −0.5 s, which `-1.500000000` would misread).
///
/// ```
/// # use gaussloc::msgs::Time;
/// assert_eq!(Time::new(12, 5).to_string(), "12.000000005");
/// assert_eq!(Time::new(2, 1_500_000_000).to_string(), "2 s + 1500000000 ns");
/// assert_eq!(Time::new(-1, 500_000_000).to_string(), "-1 s + 500000000 ns");
/// ```
impl std::fmt::Display for Time {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.sec < 0 || u64::from(self.nanosec) >= NANOS_PER_SEC {
            return write!(f, "{} s + {} ns", self.sec, self.nanosec);
        }
        write!(f, "{}.{:09}", self.sec, self.nanosec)
    }
}

/// `builtin_interfaces/msg/Duration`: a signed time span. For negative spans `sec` is negative
/// and `nanosec` still counts forward (`-1.5 s` = `sec -2, nanosec 500 000 000`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct Duration {
    /// Whole seconds (floor).
    pub sec: i32,
    /// Nanoseconds added to `sec`, `0..1_000_000_000`.
    pub nanosec: u32,
}

ros_message!(
    Duration,
    "builtin_interfaces/msg/Duration",
    "definitions/builtin_interfaces__Duration.msg",
    []
);

impl Duration {
    /// The zero duration, which in a `Marker.lifetime` means "forever".
    pub const ZERO: Self = Self::new(0, 0);

    /// Creates a duration from seconds and nanoseconds.
    pub const fn new(sec: i32, nanosec: u32) -> Self {
        Self { sec, nanosec }
    }

    /// Converts signed nanoseconds, saturating at the `i32` seconds range.
    ///
    /// ```
    /// # use gaussloc::msgs::Duration;
    /// let d = Duration::from_nanos(-1_500_000_000);
    /// assert_eq!((d.sec, d.nanosec), (-2, 500_000_000));
    /// assert_eq!(d.to_nanos(), -1_500_000_000);
    /// ```
    pub const fn from_nanos(nanos: i64) -> Self {
        let sec = nanos.div_euclid(NANOS_PER_SEC as i64);
        let nanosec = nanos.rem_euclid(NANOS_PER_SEC as i64) as u32;
        if sec > i32::MAX as i64 {
            Self::new(i32::MAX, (NANOS_PER_SEC - 1) as u32)
        } else if sec < i32::MIN as i64 {
            Self::new(i32::MIN, 0)
        } else {
            Self::new(sec as i32, nanosec)
        }
    }

    /// Signed nanoseconds.
    pub const fn to_nanos(&self) -> i64 {
        self.sec as i64 * NANOS_PER_SEC as i64 + self.nanosec as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_conversions() {
        assert_eq!(Time::from_nanos(0), Time::new(0, 0));
        assert_eq!(Time::from_nanos(u64::MAX), Time::new(i32::MAX, 999_999_999));
        assert_eq!(Time::new(-1, 5).to_nanos(), 0);
        let t = Time::new(1_700_000_000, 123_456_789);
        assert_eq!(Time::from_nanos(t.to_nanos()), t);
        assert!((Time::new(2, 500_000_000).to_secs_f64() - 2.5).abs() < 1e-12);
    }

    #[test]
    fn duration_conversions() {
        for n in [0i64, 1, -1, 999_999_999, -1_000_000_000, 12_345_678_901] {
            assert_eq!(Duration::from_nanos(n).to_nanos(), n);
        }
        assert_eq!(Duration::from_nanos(i64::MAX).sec, i32::MAX);
        assert_eq!(Duration::from_nanos(i64::MIN), Duration::new(i32::MIN, 0));
    }
}
