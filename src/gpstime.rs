//! Time scales at the edges of the system.
//!
//! Inside the estimator every time is GPS seconds of week (`t`, `sow`). Captures stamp
//! each read with the host's receive time, `log_time`, in nanoseconds since the Unix
//! epoch (UTC, the host clock being disciplined to GPS by chrony/PPS on the vehicle).
//! NMEA reports UTC time of day and date. This module converts between the three;
//! GPS time runs ahead of UTC by the leap-second count (18 s since 2017-01-01), which
//! is a parameter rather than a table because the receiver and the config, not this
//! crate, know the current value.

use chrono::{NaiveDate, NaiveTime, Timelike};

/// Unix time of the GPS epoch, 1980-01-06 00:00:00 UTC [s].
pub const GPS_EPOCH_UNIX_S: i64 = 315_964_800;
/// Seconds in a GPS week.
pub const SECONDS_PER_WEEK: f64 = 604_800.0;
/// GPS − UTC since 2017-01-01 [s].
pub const LEAP_SECONDS_2017: i32 = 18;

const NS_PER_S: i64 = 1_000_000_000;

/// A GPS time: week number (continuous, not mod 1024) and seconds of week.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsTime {
    pub week: u32,
    pub sow: f64,
}

impl GpsTime {
    /// Nanoseconds since the Unix epoch of this GPS time, on the UTC scale
    /// (`leap_s` = GPS − UTC). Rounded to the nearest nanosecond.
    pub fn to_unix_ns(self, leap_s: i32) -> i64 {
        let whole = self.sow.floor();
        let frac_ns = ((self.sow - whole) * 1e9).round() as i64;
        let s =
            GPS_EPOCH_UNIX_S + i64::from(self.week) * 604_800 + whole as i64 - i64::from(leap_s);
        s * NS_PER_S + frac_ns
    }

    /// The GPS time of a UTC instant given as nanoseconds since the Unix epoch.
    /// Seconds of week are exact to the nanosecond in the integer part and lose
    /// only the f64 rounding of the fraction (< 0.1 ns at any sow).
    pub fn from_unix_ns(unix_ns: i64, leap_s: i32) -> GpsTime {
        // Saturating: a garbage receive time (±292 years) must not overflow.
        let gps_ns = unix_ns
            .saturating_sub(GPS_EPOCH_UNIX_S * NS_PER_S)
            .saturating_add(i64::from(leap_s) * NS_PER_S);
        let week_ns = 604_800 * NS_PER_S;
        let week = gps_ns.div_euclid(week_ns);
        let in_week = gps_ns.rem_euclid(week_ns);
        let sow = (in_week / NS_PER_S) as f64 + (in_week % NS_PER_S) as f64 * 1e-9;
        GpsTime {
            week: week.max(0) as u32,
            sow,
        }
    }

    /// The GPS time of a UTC calendar date and time of day.
    pub fn from_utc(date: NaiveDate, time: NaiveTime, leap_s: i32) -> GpsTime {
        let day_s = date
            .and_hms_opt(0, 0, 0)
            .map(|d| d.and_utc().timestamp())
            .unwrap_or(0);
        let ns = day_s
            .saturating_mul(NS_PER_S)
            .saturating_add(i64::from(time.num_seconds_from_midnight()) * NS_PER_S)
            .saturating_add(i64::from(time.nanosecond().min(999_999_999)));
        GpsTime::from_unix_ns(ns, leap_s)
    }

    /// UTC calendar date and time of day of this GPS time.
    pub fn to_utc(self, leap_s: i32) -> (NaiveDate, NaiveTime) {
        let ns = self.to_unix_ns(leap_s);
        let secs = ns.div_euclid(NS_PER_S);
        let nanos = ns.rem_euclid(NS_PER_S) as u32;
        let dt = chrono::DateTime::from_timestamp(secs, nanos).unwrap_or_default();
        (dt.date_naive(), dt.time())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Independent reference: GPS week 2390 starts on Sunday 2025-10-26 00:00:00 GPS,
    /// i.e. 2025-10-25 23:59:42 UTC (1980-01-06 + 2390 × 7 days, 18 leap seconds).
    #[test]
    fn week_2390_starts_on_the_right_day() {
        let t = GpsTime {
            week: 2390,
            sow: 0.0,
        };
        let (d, tod) = t.to_utc(18);
        assert_eq!(d, NaiveDate::from_ymd_opt(2025, 10, 25).unwrap());
        assert_eq!(tod, NaiveTime::from_hms_opt(23, 59, 42).unwrap());
        assert_eq!(
            t.to_unix_ns(18) / NS_PER_S,
            1_761_436_782,
            "date -u -d '2025-10-25 23:59:42' +%s"
        );
    }

    proptest! {
        #[test]
        fn unix_round_trip(week in 1000u32..4000, sow in 0.0f64..604_799.999) {
            let t = GpsTime { week, sow };
            let back = GpsTime::from_unix_ns(t.to_unix_ns(18), 18);
            prop_assert_eq!(back.week, week);
            prop_assert!((back.sow - sow).abs() < 2e-9);
        }

        #[test]
        fn utc_round_trip(week in 1000u32..4000, sow in 0.0f64..604_799.0) {
            let t = GpsTime { week, sow };
            let (d, tod) = t.to_utc(18);
            let back = GpsTime::from_utc(d, tod, 18);
            prop_assert_eq!(back.week, week);
            prop_assert!((back.sow - sow).abs() < 2e-9);
        }
    }
}
