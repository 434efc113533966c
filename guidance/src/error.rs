//! Why a deployment cannot be planned or evaluated.

/// A deployment that cannot be planned, or a command that cannot be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GuidanceError {
    /// A parameter is out of its range (the configuration's checks should have caught it).
    #[error("{name} = {value} is invalid: {reason}")]
    BadParameter {
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is wrong.
        reason: &'static str,
    },
    /// Deployment II asks for a tension too small to hold the radius's deceleration: Eq. 53
    /// has no real spin rate.
    #[error(
        "at t = {t_s} s the tension command cannot hold the radius command (Eq. 53 has no real root)"
    )]
    NoSpinForTension {
        /// When, s.
        t_s: f64,
    },
    /// A simulator named by the deployment is not in the scenario.
    #[error("simulator {id} of the deployment is not in the scenario")]
    UnknownSimulator {
        /// The simulator id.
        id: u8,
    },
    /// The scenario has no `[deployment]` section.
    #[error("the scenario has no [deployment] section")]
    NoDeployment,
    /// The plan would produce a non-finite value.
    #[error("the plan is not finite at t = {t_s} s ({what})")]
    NotFinite {
        /// When, s.
        t_s: f64,
        /// Which quantity.
        what: &'static str,
    },
}
