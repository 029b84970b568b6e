//! `lab`: dexlink's offline research tool (the paper's experiments, datasets, learning).

fn main() {
    eprintln!("lab: the paper's experiments come with issue 4; nothing to run yet");
    std::process::exit(2);
}
