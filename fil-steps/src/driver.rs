//! A trained policy as a simulator [`Driver`](fil_sim::Driver), shared by `fil evaluate` (closed-loop
//! drives) and `fil record --policy` (on-policy data aggregation).

use crate::sensors::frame_bytes;
use fil_sim::{CarState, SensorFrame, SimError};
use fil_train::Policy;

/// Drives a policy: takes its sensor's image out of the rendered frame and predicts steering.
pub struct PolicyDriver<'p> {
    /// The policy.
    pub policy: &'p Policy,
    /// The sensor it reads (the policy's own).
    pub sensor: fil_formats::Sensor,
}

impl<'p> PolicyDriver<'p> {
    /// A driver for `policy`, reading its own sensor.
    pub fn new(policy: &'p Policy) -> Self {
        PolicyDriver {
            policy,
            sensor: policy.sensor(),
        }
    }
}

impl fil_sim::Driver for PolicyDriver<'_> {
    fn steer(&mut self, frame: &SensorFrame, _state: &CarState) -> Result<f32, SimError> {
        let raw = frame_bytes(frame, self.sensor)
            .ok_or_else(|| SimError::Aborted(format!("no {} image rendered", self.sensor)))?;
        self.policy
            .predict_one(&raw)
            .map_err(|e| SimError::Aborted(e.to_string()))
    }
}
