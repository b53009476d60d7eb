//! Live MAVLink shadow prediction beside a flying vehicle (`ustar shadow`).
//!
//! [`link`] opens the vehicle link (UDP, TCP, serial, or a recorded `.tlog` through the
//! same path) and decodes frames, counting what is corrupt; `vehicle` speaks the protocol
//! with the vehicle (heartbeats, stream-rate requests, parameters); [`airframe`] turns PWM
//! outputs into the model's controls with the vehicle's own parameters; `ingest` turns
//! messages into measurements for [`assemble`], which builds 50 Hz rows on the vehicle's
//! clock; [`score`] predicts and scores each next row against Persistence; [`session`]
//! runs the loop, with the console (`display`), republishing (`republish`), the episode
//! CSV recording (`recorder`) and the end-of-session [`Summary`]; [`switched`] runs a
//! switch, one expert per history segment.

pub mod airframe;
mod alerts;
pub mod assemble;
mod display;
mod ingest;
pub mod intervals;
pub mod link;
mod recorder;
mod republish;
pub mod score;
pub mod session;
mod summary;
pub mod switched;
mod vehicle;

pub use display::print_summary;
pub use score::{Prediction, Predictor, PredictorStream};
pub use session::{run, Config, ShadowError, Summary};
