//! What the benches that start real `afdi serve` processes share: starting and stopping a
//! server ([`server`]), its API calls and CPU time, and the raw-TCP `/diagnose` load generator
//! ([`load`]). Each bench uses part of it (`mod support;`), hence the `dead_code` allowance.
#![allow(dead_code)]

pub mod load;
pub mod server;

/// The value after the command-line flag `name` (`--runs 2000`), or `default` when it is absent
/// or does not parse.
pub fn arg<T: std::str::FromStr>(name: &str, default: T) -> T {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}
