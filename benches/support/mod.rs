//! What the benches that start real `afdi serve` processes share: starting and stopping a
//! server ([`server`]), its API calls and CPU time, and the raw-TCP `/diagnose` load generator
//! ([`load`]). Each bench uses part of it (`mod support;`), hence the `dead_code` allowance.
#![allow(dead_code)]

pub mod load;
pub mod server;
