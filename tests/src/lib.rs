//! # dexlink-system-tests
//!
//! System tests across processes (end to end, network emulation, faults) live in
//! `tests/tests/`. This library holds their shared helpers.
