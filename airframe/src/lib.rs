//! PX4's control allocation, inverted: from a vehicle's parameters (read from its log, over
//! MAVLink, or from an airframe file) to the map from actuator values to ustar's
//! normalised controls `[elevator, aileron, rudder, throttle]`.
//!
//! One rule, used by the importer (`actuator_servos` / `actuator_motors`) and by the
//! shadow (PWM outputs, normalised to actuator values on top of this crate):
//!
//! - PX4 v1.13+ allocates `servo = pinv(B) τ + trim` for fixed-wing control surfaces, with
//!   `B` the effectiveness matrix whose column k is `CA_SV_CSk_TRQ_R/_P/_Y`, and does not
//!   rescale its rows for fixed-wing (`normalize_rpy` is set only by the multirotor
//!   effectiveness). So the commanded torque is `τ = B (servo - trim)`, for any layout
//!   (ailerons, elevons, V- and A-tails) and any torque values ([`Unmix`]).
//! - Throttle is the mean of the rotors that push forward ([`Allocation::throttle_motors`]).
//! - Signs: PX4 torque is + roll = right wing down, + pitch = nose up, + yaw = nose right;
//!   the episode uses JSBSim c172x's `elevator = -pitch`, `aileron = roll`, `rudder = -yaw`.
//!
//! The file format ([`AirframeFile`], `docs/airframe-format.md`) is shared by
//! `ustar import --airframe` and `ustar shadow --airframe`.

mod allocation;
mod file;
mod outputs;
mod role;

use std::collections::BTreeMap;
use std::path::PathBuf;

pub use allocation::{Allocation, ServoDef, Unmix};
pub use file::{bundled_dir, resolve, AirframeFile};
pub use outputs::{Actuator, OutputChannel, Outputs, PWM_DEFAULTS};
pub use role::SurfaceRole;

/// PX4 parameter values by name (integers held as `f64`).
pub type Params = BTreeMap<String, f64>;

/// Most servo slots PX4 has (`actuator_servos.control[8]`, `CA_SV_CS0..7`).
pub const MAX_SERVOS: usize = 8;
/// Most motor slots PX4 has (`actuator_motors.control[12]`, `CA_ROTOR0..11`).
pub const MAX_MOTORS: usize = 12;
/// Most PWM output channels read (`PWM_MAIN_FUNC1..16`).
pub const MAX_OUTPUTS: usize = 16;

/// Errors of this crate: each names the file (when there is one) and what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum AirframeError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The airframe file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or a value is out of range.
    #[error("{path}: {message}")]
    Format {
        /// The airframe file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The parameters give no usable mapping.
    #[error("{0}")]
    Mapping(String),
}
