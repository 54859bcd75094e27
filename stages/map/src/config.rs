//! The one shape of a configuration error, and the check every stage's
//! `validate` is written with: the key, the value it had and the rule it
//! breaks. A non-finite value never passes.

/// A configuration value that breaks its rule.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{key} = {value} is invalid: {rule}")]
pub struct ConfigError {
    pub key: &'static str,
    pub value: f64,
    /// What the value must be, e.g. "must be positive".
    pub rule: &'static str,
}

/// `Ok` when `value` is finite and `ok` holds, else the error for `key`.
pub fn check(
    key: &'static str,
    value: f64,
    ok: bool,
    rule: &'static str,
) -> Result<(), ConfigError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(ConfigError { key, value, rule })
    }
}

/// `value` must be finite and > 0.
pub fn positive(key: &'static str, value: f64) -> Result<(), ConfigError> {
    check(key, value, value > 0.0, "must be finite and > 0")
}

/// `value` must be finite and >= 0.
pub fn non_negative(key: &'static str, value: f64) -> Result<(), ConfigError> {
    check(key, value, value >= 0.0, "must be finite and >= 0")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_values_never_pass_and_the_error_names_key_value_and_rule() {
        assert!(check("a", 1.0, true, "r").is_ok());
        assert!(check("a", f64::NAN, true, "r").is_err());
        assert!(check("a", f64::INFINITY, true, "r").is_err());
        assert!(positive("b", 0.0).is_err());
        assert!(non_negative("b", 0.0).is_ok());
        let e = positive("sigma_m", -1.0).unwrap_err();
        assert_eq!(e.key, "sigma_m");
        assert_eq!(
            e.to_string(),
            "sigma_m = -1 is invalid: must be finite and > 0"
        );
    }
}
