//! The recording's file: an MCAP that is complete on disk at every moment, so a station
//! killed with `kill -9` (or a power cut after the page cache is written) leaves a file that
//! every reader opens: the official streaming reader reads it to its end without an error,
//! and the indexed readers fall back to reading it linearly.
//!
//! How: the writer's output is held in memory between flushes (at least once a second);
//! a flush writes it at the end of the file's data together with a provisional tail, a
//! `DataEnd` record, a `Footer` that points at no summary and the closing magic, in one
//! positioned write. The next flush writes over that tail. [`TailFile::finish`] writes the
//! real end (the summary the MCAP writer made) and cuts the file there. A chunk is never
//! on disk half written: the MCAP writer builds each one whole in memory first
//! (`disable_seeking`, see [`super::write_options`]).

use std::fs::File;
use std::io::{self, Write};
use std::os::unix::fs::FileExt;

/// DataEnd (op 0x0F, data section CRC 0 = not computed), Footer (op 0x02, no summary, no
/// summary offsets, CRC 0) and the magic: the end of an MCAP without a summary.
const TAIL: [u8; 13 + 29 + 8] = {
    let mut t = [0u8; 50];
    t[0] = 0x0F;
    t[1] = 4; // length 4, the CRC u32 (zero) follows
    t[13] = 0x02;
    t[14] = 20; // length 20: summary start, summary offset start (u64), CRC (u32), all zero
    let magic = *b"\x89MCAP0\r\n";
    let mut i = 0;
    while i < 8 {
        t[42 + i] = magic[i];
        i += 1;
    }
    t
};

/// A file written at `pos` (the end of the real data), every write followed by [`TAIL`].
#[derive(Debug)]
pub struct TailFile {
    file: File,
    pos: u64,
    buf: Vec<u8>,
}

impl TailFile {
    pub fn new(file: File) -> TailFile {
        TailFile {
            file,
            pos: 0,
            buf: Vec::with_capacity(1 << 20),
        }
    }

    /// Write what is buffered, with no tail, and cut the file after it (after the MCAP
    /// writer has written its summary and footer).
    pub fn finish(mut self) -> io::Result<()> {
        self.file.write_all_at(&self.buf, self.pos)?;
        self.pos += self.buf.len() as u64;
        self.buf.clear();
        self.file.set_len(self.pos)?;
        self.file.sync_data()
    }
}

impl Write for TailFile {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        self.buf.extend_from_slice(b);
        Ok(b.len())
    }

    /// Everything buffered and the provisional tail, in one positioned write.
    fn flush(&mut self) -> io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let n = self.buf.len() as u64;
        self.buf.extend_from_slice(&TAIL);
        let r = self.file.write_all_at(&self.buf, self.pos);
        self.buf.truncate(n as usize);
        r?;
        self.pos += n;
        self.buf.clear();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The file as a reader would find it after a kill at any flush: complete, every
    /// message flushed readable; finished: the real summary and nothing after it.
    #[test]
    fn the_file_on_disk_is_a_complete_mcap_after_every_flush() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let tf = TailFile::new(File::create(&path).unwrap());
        let mut w = super::super::write_options()
            .create(mcap::write::NoSeek::new(tf))
            .unwrap();
        let schema = w.add_schema("s", "jsonschema", b"{}").unwrap();
        let ch = w
            .add_channel(schema, "/t", "json", &Default::default())
            .unwrap();
        for k in 0..5u32 {
            for j in 0..100u32 {
                let h = mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: k * 100 + j,
                    log_time: u64::from(k * 100 + j),
                    publish_time: 0,
                };
                w.write_to_known_channel(&h, br#"{"a":1}"#).unwrap();
            }
            w.flush().unwrap();
            // what a `kill -9` now would leave
            let bytes = std::fs::read(&path).unwrap();
            assert!(bytes.ends_with(b"\x89MCAP0\r\n"));
            let n = mcap::MessageStream::new(&bytes)
                .unwrap()
                .collect::<Result<Vec<_>, _>>()
                .expect("no error")
                .len();
            assert_eq!(n as u32, (k + 1) * 100, "every flushed message, no error");
        }
        w.finish().unwrap();
        w.into_inner().into_inner().finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::read::Summary::read(&bytes)
            .unwrap()
            .expect("a summary");
        assert_eq!(summary.stats.unwrap().message_count, 500);
        assert!(!summary.chunk_indexes.is_empty());
        assert_eq!(mcap::MessageStream::new(&bytes).unwrap().count(), 500);
    }
}
