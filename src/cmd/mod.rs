//! One module per subcommand: flag parsing and validation, then a call into the library.

pub mod import;
pub mod replay;
pub mod shadow;
