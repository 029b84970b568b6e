//! `operator-station`: the operator side of dexlink.

fn main() {
    eprintln!(
        "operator-station: the glove sources, publisher and monitor come with issue 5; nothing to run yet"
    );
    std::process::exit(2);
}
