//! One module per subcommand: each parses its own arguments and calls a library.

pub mod config;
pub mod mavlink;
