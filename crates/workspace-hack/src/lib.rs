//! The workspace hack, written by hand in the manner of cargo-hakari: no code, only
//! dependencies. `make test` compiles the crate graph in release mode twice, once for the
//! Rust tests and the CLI (`cargo test --workspace --exclude circumspect-pybind`) and once for
//! the wheel (maturin, `circumspect-pybind`). Cargo unifies features over the packages of one
//! invocation, and the two invocations differ (the tests' dev-dependencies such as criterion,
//! the wheel's numpy and pyo3), so a few shared dependencies came out with different features
//! and every crate above them (rapier, parry, nalgebra, wgpu, ...) was compiled a second time.
//! This crate turns on the union of those features, and every workspace crate but the leaf
//! `circumspect-assignment` depends on it, so both builds resolve the same features and the
//! wheel reuses the tests' compilation in `target/release`. It does not add a dependency to any
//! crate (each one it names is already in the tree of every crate that depends on it), it does
//! not change what any code does (the features are additive: `alloc` beside `std`, complex gemm
//! kernels, syn's trait impls and `visit_mut`), and it does not keep itself up to date: after a
//! dependency change, compare the two builds' features as its Cargo.toml says.
