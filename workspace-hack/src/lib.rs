//! No code: this crate only asks for dependency features (see its `Cargo.toml`), so that
//! every build of the workspace selects the same artifacts.
