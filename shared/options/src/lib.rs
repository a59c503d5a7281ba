//! plumb-options: the one error every option struct's `validate()` returns, and the range
//! checks that build it. The solvers call the same `validate()` that a config loader calls, so
//! each range is stated once, next to the option it bounds.

use std::fmt::Display;

/// An option whose value is outside what it can mean.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key} = {value} is out of range: {allowed}")]
pub struct OptionError {
    /// Dotted key, outermost table first (`pnp.ransac.success_prob`); prefixed by each
    /// enclosing struct's `validate()` ([`OptionError::under`]).
    pub key: String,
    /// The value as it was given.
    pub value: String,
    /// What the key accepts ("in (0, 1)", "1..=64").
    pub allowed: String,
}

impl OptionError {
    pub fn new(key: impl Into<String>, value: impl Display, allowed: impl Into<String>) -> Self {
        Self { key: key.into(), value: value.to_string(), allowed: allowed.into() }
    }

    /// The same error seen from the table `prefix` that holds the option's struct.
    pub fn under(mut self, prefix: &str) -> Self {
        self.key = format!("{prefix}.{}", self.key);
        self
    }
}

/// Result of a `validate()`.
pub type Validated = Result<(), OptionError>;

/// `lo <= value <= hi` and finite.
pub fn in_range<T: Into<f64> + Display + Copy>(key: &str, value: T, lo: f64, hi: f64) -> Validated {
    let v: f64 = value.into();
    if v.is_finite() && v >= lo && v <= hi { Ok(()) } else { Err(OptionError::new(key, value, format!("must be finite, in [{lo}, {hi}]"))) }
}

/// `0 < value <= hi` and finite.
pub fn positive<T: Into<f64> + Display + Copy>(key: &str, value: T, hi: f64) -> Validated {
    let v: f64 = value.into();
    if v.is_finite() && v > 0.0 && v <= hi { Ok(()) } else { Err(OptionError::new(key, value, format!("must be finite, in (0, {hi}]"))) }
}

/// `0 < value < 1`.
pub fn open_unit<T: Into<f64> + Display + Copy>(key: &str, value: T) -> Validated {
    let v: f64 = value.into();
    if v > 0.0 && v < 1.0 { Ok(()) } else { Err(OptionError::new(key, value, "must be in (0, 1), both ends excluded")) }
}

/// `lo <= value <= hi` for a count.
pub fn count(key: &str, value: usize, lo: usize, hi: usize) -> Validated {
    if (lo..=hi).contains(&value) { Ok(()) } else { Err(OptionError::new(key, value, format!("must be {lo}..={hi}"))) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checks_reject_nan_and_name_key_value_and_range() {
        assert!(in_range("a", 0.5, 0.0, 1.0).is_ok());
        let e = in_range("a", f64::NAN, 0.0, 1.0).unwrap_err();
        assert_eq!(e.to_string(), "a = NaN is out of range: must be finite, in [0, 1]");
        assert!(positive("b", 0.0, 10.0).is_err() && positive("b", f64::INFINITY, f64::INFINITY).is_err() && positive("b", 10.0, 10.0).is_ok());
        assert!(open_unit("c", 1.0).is_err() && open_unit("c", 0.0).is_err() && open_unit("c", f64::NAN).is_err() && open_unit("c", 0.5).is_ok());
        assert_eq!(count("d", 0, 1, 64).unwrap_err().under("s").to_string(), "s.d = 0 is out of range: must be 1..=64");
        // f32 values print as written, not widened.
        assert_eq!(in_range("r", 1.5f32, 0.0, 1.0).unwrap_err().value, "1.5");
    }
}
