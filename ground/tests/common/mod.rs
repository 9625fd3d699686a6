//! Shared by the ground crate's integration tests (and the process tests' browser test): a small driver for a real headless
//! Chromium ([`chrome`]), a loopback HTTP/1.0 client ([`http`]) and fleet fixtures built from
//! real ground events ([`fixture`]).
//!
//! Each test binary includes this with `mod common;` and uses what it needs.
#![allow(dead_code)]

pub mod chrome;
pub mod fixture;
pub mod http;
