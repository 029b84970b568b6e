//! Empty: Cargo resolves `[build-dependencies]` only for a package with a build script, and
//! this crate's are what unify the build scripts' and proc macros' dependencies.
fn main() {}
