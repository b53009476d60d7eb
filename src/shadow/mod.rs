//! Live MAVLink shadow prediction beside a flying vehicle (`ustar shadow`).
//!
//! [`link`] opens the vehicle link (UDP, TCP, serial, or a recorded `.tlog` through the
//! same path) and decodes frames, counting what is corrupt; [`airframe`] turns PWM outputs
//! into the model's controls with the vehicle's own parameters; [`assemble`] builds 50 Hz
//! rows on the vehicle's clock; [`score`] predicts and scores each next row against
//! Persistence; [`session`] runs all of it with the live display, alerts, republishing
//! and the episode CSV recording.

pub mod airframe;
pub mod assemble;
pub mod link;
pub mod score;
pub mod session;

pub use score::{Prediction, Predictor, PredictorStream};
pub use session::{print_summary, run, Config, ShadowError, Summary};
