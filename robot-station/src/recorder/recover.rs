//! `robot-station recover IN OUT`: a complete, indexed MCAP from a damaged one (a station
//! killed before it finished its file, a file cut short in a copy), as `mcap recover` does.
//!
//! Reads IN linearly, without needing its footer or summary, and copies every message of
//! every whole chunk (and every message written outside chunks) with its schema and channel
//! into OUT, written with the recorder's options (zstd chunks), then finishes OUT: summary,
//! indexes, footer. It stops at the first record it cannot read (an unfinished chunk, a
//! truncated record) and says where.

use anyhow::Context as _;
use std::io::BufWriter;
use std::path::Path;

/// What a recovery found.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Recovered {
    pub messages: u64,
    pub channels: usize,
    /// Why reading stopped before IN's end, if it did.
    pub stopped: Option<String>,
}

/// Copy what can be read of `input` into a new file `output`.
pub fn recover(input: &Path, output: &Path) -> anyhow::Result<Recovered> {
    let bytes = std::fs::read(input).with_context(|| format!("reading {}", input.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        anyhow::bail!(
            "{} is not an MCAP file (no magic at its start)",
            input.display()
        );
    }
    if input.canonicalize().ok() == output.canonicalize().ok() {
        anyhow::bail!("OUT must be another file than IN");
    }
    let file =
        std::fs::File::create(output).with_context(|| format!("creating {}", output.display()))?;
    let mut w = super::write_options().create(mcap::write::NoSeek::new(BufWriter::new(file)))?;
    let stream =
        mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())?;
    let mut messages = 0u64;
    let mut channels = std::collections::BTreeSet::new();
    let mut stopped = None;
    for m in stream {
        match m {
            Ok(m) => {
                channels.insert(m.channel.id);
                w.write(&m)?;
                messages += 1;
            }
            Err(e) => {
                stopped = Some(e.to_string());
                break;
            }
        }
    }
    w.finish()?;
    Ok(Recovered {
        messages,
        channels: channels.len(),
        stopped,
    })
}
