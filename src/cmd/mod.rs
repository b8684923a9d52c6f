//! One module per subcommand: each parses its own arguments and calls a library.

pub mod config;
pub mod demo;
pub mod events;
pub mod lidar;
pub mod mavlink;
pub mod nmpc;
pub mod replay;
pub mod run;
pub mod sensors;
pub mod sim;
