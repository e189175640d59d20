//! Integration tests of circumspect, in one test binary to save link time.

mod dataset;
mod episode;
mod render;
mod scene;
