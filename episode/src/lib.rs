//! The shared 50 Hz episode format and the small numerical pieces every ustar part needs.
//!
//! - [`atomic`]: write-then-rename, so no output is ever half-written.
//! - [`format`]: the episode CSV described in `docs/data-format.md` (read with
//!   validation, gap splitting and clear errors; write atomically).
//! - [`frames`]: Euler angles, quaternions and body/NED rotations (FRD body, NED world).
//! - [`resample`]: put irregular signals onto one 50 Hz clock (linear, hold, slerp).

pub mod atomic;
pub mod format;
pub mod frames;
pub mod paths;
pub mod rate;
pub mod resample;

pub use format::{is_known_extra, ANGLE_TOLERANCE, KNOWN_EXTRA_COLUMNS};
pub use format::{
    read_episodes, write_episodes, Episode, EpisodeError, ReadOptions, ReadReport, ReadWarning,
    CONTROL_NAMES, DT, REQUIRED_COLUMNS, STATE_NAMES, WIND_NAMES,
};
pub use rate::{check_dt, DtMismatch, DT_MATCH_REL_TOLERANCE};
