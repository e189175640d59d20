//! Python bindings of circumspect (the `circumspect._core` extension module).
