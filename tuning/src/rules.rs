//! Tuning rules: from the ultimate point (Ku, Tu) to PID gains.
//!
//! | rule | `Rule` | kp | Ti | Td |
//! |---|---|---|---|---|
//! | Ziegler-Nichols PID | `zn` | 0.6 Ku | Tu / 2 | Tu / 8 |
//! | Ziegler-Nichols PI | `zn-pi` | 0.45 Ku | Tu / 1.2 | 0 |
//! | Tyreus-Luyben PID | `tl` | Ku / 2.2 | 2.2 Tu | Tu / 6.3 |
//! | conservative PI (Tyreus-Luyben's PI) | `pi` | Ku / 3.2 | 2.2 Tu | 0 |
//!
//! with `ki = kp / Ti` and `kd = kp Td` (parallel form, the form of the testbed's loops).
//! Ziegler-Nichols aims at a quarter-decay response (fast, 25-50 % overshoot on a set-point
//! step); Tyreus-Luyben trades speed for damping and a gain margin near 2.2; the
//! conservative PI keeps a gain margin of 3.2 and no derivative.

use serde::Serialize;
use std::fmt;
use std::str::FromStr;

/// A tuning rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    /// Ziegler-Nichols, PID.
    ZieglerNichols,
    /// Ziegler-Nichols, PI.
    ZieglerNicholsPi,
    /// Tyreus-Luyben, PID.
    TyreusLuyben,
    /// A conservative PI (Tyreus-Luyben's PI settings).
    ConservativePi,
}

/// Parallel-form gains: `u = kp e + ki * integral(e) + kd * de/dt`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain, kp / Ti.
    pub ki: f64,
    /// Derivative gain, kp Td.
    pub kd: f64,
}

/// A rule name that is not one of the known ones.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown tuning rule `{0}` (known: zn, zn-pi, tl, pi)")]
pub struct UnknownRule(pub String);

/// Why gains could not be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RuleError {
    /// Ku or Tu is not a positive finite number.
    #[error("the ultimate point must be positive and finite (Ku {ku}, Tu {tu_s} s)")]
    BadUltimatePoint {
        /// Ultimate gain.
        ku: f64,
        /// Ultimate period, s.
        tu_s: f64,
    },
}

impl Rule {
    /// Every rule, in the order of the table above.
    pub const ALL: [Rule; 4] = [
        Rule::ZieglerNichols,
        Rule::ZieglerNicholsPi,
        Rule::TyreusLuyben,
        Rule::ConservativePi,
    ];

    /// The short name the rule parses from.
    pub fn name(self) -> &'static str {
        match self {
            Rule::ZieglerNichols => "zn",
            Rule::ZieglerNicholsPi => "zn-pi",
            Rule::TyreusLuyben => "tl",
            Rule::ConservativePi => "pi",
        }
    }

    /// (kp / Ku, Ti / Tu, Td / Tu); Ti infinite means no integral.
    fn factors(self) -> (f64, f64, f64) {
        match self {
            Rule::ZieglerNichols => (0.6, 0.5, 0.125),
            Rule::ZieglerNicholsPi => (0.45, 1.0 / 1.2, 0.0),
            Rule::TyreusLuyben => (1.0 / 2.2, 2.2, 1.0 / 6.3),
            Rule::ConservativePi => (1.0 / 3.2, 2.2, 0.0),
        }
    }

    /// The rule's gains for the ultimate gain `ku` and period `tu_s`.
    pub fn gains(self, ku: f64, tu_s: f64) -> Result<PidGains, RuleError> {
        if !(ku.is_finite() && ku > 0.0 && tu_s.is_finite() && tu_s > 0.0) {
            return Err(RuleError::BadUltimatePoint { ku, tu_s });
        }
        let (kp_f, ti_f, td_f) = self.factors();
        let kp = kp_f * ku;
        Ok(PidGains {
            kp,
            ki: kp / (ti_f * tu_s),
            kd: kp * td_f * tu_s,
        })
    }
}

impl fmt::Display for Rule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Rule {
    type Err = UnknownRule;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "zn" | "zn-pid" | "ziegler-nichols" => Ok(Rule::ZieglerNichols),
            "zn-pi" => Ok(Rule::ZieglerNicholsPi),
            "tl" | "tyreus-luyben" => Ok(Rule::TyreusLuyben),
            "pi" | "conservative-pi" => Ok(Rule::ConservativePi),
            other => Err(UnknownRule(other.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_parse_and_round_trip() {
        for rule in Rule::ALL {
            assert_eq!(rule.name().parse::<Rule>(), Ok(rule));
        }
        assert_eq!("ZN".parse::<Rule>(), Ok(Rule::ZieglerNichols));
        assert!("pid".parse::<Rule>().is_err());
    }

    #[test]
    fn the_tables_numbers() {
        let g = Rule::ZieglerNichols.gains(10.0, 2.0).expect("gains");
        assert!((g.kp - 6.0).abs() < 1e-12 && (g.ki - 6.0).abs() < 1e-12);
        assert!((g.kd - 1.5).abs() < 1e-12);
        let g = Rule::TyreusLuyben.gains(2.2, 1.0).expect("gains");
        assert!((g.kp - 1.0).abs() < 1e-12 && (g.ki - 1.0 / 2.2).abs() < 1e-12);
        assert!((g.kd - 1.0 / 6.3).abs() < 1e-12);
        let g = Rule::ConservativePi.gains(3.2, 2.2).expect("gains");
        assert!((g.kp - 1.0).abs() < 1e-12 && (g.ki - 1.0 / 4.84).abs() < 1e-12);
        assert_eq!(g.kd, 0.0);
        let g = Rule::ZieglerNicholsPi.gains(1.0, 1.2).expect("gains");
        assert!((g.kp - 0.45).abs() < 1e-12 && (g.ki - 0.45).abs() < 1e-12);
        assert!(Rule::TyreusLuyben.gains(0.0, 1.0).is_err());
        assert!(Rule::TyreusLuyben.gains(1.0, f64::NAN).is_err());
    }
}
