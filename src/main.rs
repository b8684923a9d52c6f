//! `subtrack`: the command-line front end. Argument parsing and dispatch only.
fn main() {}
