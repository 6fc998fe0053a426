//! # afdi: the active fault diagnosis service and command line
//!
//! The HTTP service ([`service`]) and the command line ([`cli`]) over the method in
//! [`afdi_core`]: design, training, assessment and diagnosis. This crate is the only one that
//! knows HTTP, tokio or the file system; it depends on `afdi-core`, never the reverse (the
//! workspace layout is in the README, the method in `docs/method.md`).

pub mod cli;
pub mod service;
