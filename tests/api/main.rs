//! Integration tests of the HTTP service over real HTTP (each test binds its own server on
//! 127.0.0.1:0 with a temporary data directory).

mod active;
mod auth;
mod cases;
mod cli_parity;
mod crash;
mod errors;
mod flow;
mod helpers;
mod jobs;
mod limits;
mod meta;
mod ood;
mod openapi;
mod paths;
mod persistence;
mod postgres;
mod sharding;
mod shutdown;
mod store_v1;
mod tests_per_diagnosis;
