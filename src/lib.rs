//! ustar: replay, score and shadow learned fixed-wing dynamics models.
//!
//! Data flow: episodes (`ustar_episode`, from CSV or `ulog_import`) → [`model`]
//! (checkpoint loading and the forward pass) → [`replay`] (one-step and recursive runs
//! against Persistence) → [`metrics`] → [`report`] (CSV, JSON, Markdown, HTML). [`shadow`]
//! runs the same model live beside a vehicle over MAVLink.

pub mod batch;
pub mod conformal;
pub mod diagnose;
pub mod identify;
pub mod metrics;
pub mod model;
pub mod replay;
pub mod report;
pub mod shadow;
