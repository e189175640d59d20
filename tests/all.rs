//! Integration tests of circumspect, in one test binary to save link time.

// Tests unwrap on purpose (a failure is the test's result) and compare floats exactly where
// determinism is the property under test.
#![allow(clippy::unwrap_used, clippy::float_cmp)]
// The reference counts are written the plain way on purpose: they are the oracle.
#![allow(clippy::naive_bytecount, clippy::needless_range_loop)]

mod dataset;
mod depth_noise;
mod episode;
mod labels;
mod render;
mod scene;
