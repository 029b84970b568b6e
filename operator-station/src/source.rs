//! Glove sources.
//!
//! ## CSV format (replay)
//! ```text
//! # comment lines start with '#'
//! t_s,th_x,th_y,th_z,in_x,in_y,in_z,mi_x,mi_y,mi_z
//! 0.000,-13.2,0.0,-55.0,...
//! ```
//! One row per glove frame: time in seconds from the start (strictly increasing), then the
//! fingertip positions of thumb, index and middle in the robot hand (palm) frame, mm, after
//! retargeting and calibration. An empty cell marks a finger the glove lost in that frame.

use dexlink_common::{MAX_FINGERS, Vec3};

/// One glove frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GloveFrame {
    pub t_s: f64,
    pub n: usize,
    pub pos: [Vec3; MAX_FINGERS],
    pub valid: [bool; MAX_FINGERS],
}

/// Anything that yields glove frames in time order.
pub trait GloveSource: Send {
    /// The next frame, or `None` at the end of the stream.
    fn next_frame(&mut self) -> Option<GloveFrame>;
}

/// Why a CSV recording was refused.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    #[error("line {line}: {what}")]
    Bad { line: usize, what: String },
    #[error("the recording has no frames")]
    Empty,
}

/// Replay of a CSV recording.
#[derive(Clone, Debug)]
pub struct CsvReplay {
    frames: Vec<GloveFrame>,
    next: usize,
}

/// Positions farther than this from the palm are refused, mm.
pub const MAX_ABS_MM: f64 = 500.0;

impl CsvReplay {
    pub fn parse(text: &str) -> Result<CsvReplay, CsvError> {
        let mut frames: Vec<GloveFrame> = Vec::new();
        let mut header_seen = false;
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let l = raw.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            if !header_seen {
                if !l.starts_with("t_s,") {
                    return Err(CsvError::Bad {
                        line,
                        what: "expected the header t_s,th_x,th_y,th_z,...".into(),
                    });
                }
                header_seen = true;
                continue;
            }
            let cells: Vec<&str> = l.split(',').collect();
            if cells.len() != 10 {
                return Err(CsvError::Bad {
                    line,
                    what: format!("{} cells, expected 10", cells.len()),
                });
            }
            let t_s: f64 = cells[0].trim().parse().map_err(|_| CsvError::Bad {
                line,
                what: "time is not a number".into(),
            })?;
            if !t_s.is_finite() || frames.last().is_some_and(|f| f.t_s >= t_s) {
                return Err(CsvError::Bad {
                    line,
                    what: "times must be finite and strictly increasing".into(),
                });
            }
            let mut f = GloveFrame {
                t_s,
                n: 3,
                pos: [Vec3::zeros(); MAX_FINGERS],
                valid: [false; MAX_FINGERS],
            };
            for k in 0..3 {
                let c = &cells[1 + 3 * k..4 + 3 * k];
                if c.iter().all(|s| s.trim().is_empty()) {
                    continue;
                }
                let mut v = [0.0f64; 3];
                for (j, s) in c.iter().enumerate() {
                    v[j] = s.trim().parse().map_err(|_| CsvError::Bad {
                        line,
                        what: format!("finger {k} axis {j} is not a number"),
                    })?;
                    if !v[j].is_finite() || v[j].abs() > MAX_ABS_MM {
                        return Err(CsvError::Bad {
                            line,
                            what: format!(
                                "finger {k} axis {j} = {} is not a plausible position in mm",
                                v[j]
                            ),
                        });
                    }
                }
                f.pos[k] = Vec3::from(v);
                f.valid[k] = true;
            }
            frames.push(f);
        }
        if frames.is_empty() {
            return Err(CsvError::Empty);
        }
        Ok(CsvReplay { frames, next: 0 })
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    pub fn duration_s(&self) -> f64 {
        self.frames.last().map(|f| f.t_s).unwrap_or(0.0)
    }
}

impl GloveSource for CsvReplay {
    fn next_frame(&mut self) -> Option<GloveFrame> {
        let f = self.frames.get(self.next).copied();
        self.next += 1;
        f
    }
}

/// Write frames as the CSV format above.
pub fn to_csv(frames: &[GloveFrame], comment: &str) -> String {
    let mut s = String::new();
    for l in comment.lines() {
        s.push_str("# ");
        s.push_str(l);
        s.push('\n');
    }
    s.push_str("t_s,th_x,th_y,th_z,in_x,in_y,in_z,mi_x,mi_y,mi_z\n");
    for f in frames {
        s.push_str(&format!("{:.3}", f.t_s));
        for k in 0..3 {
            if f.valid[k] {
                s.push_str(&format!(
                    ",{:.4},{:.4},{:.4}",
                    f.pos[k].x, f.pos[k].y, f.pos[k].z
                ));
            } else {
                s.push_str(",,,");
            }
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let f = GloveFrame {
            t_s: 0.0,
            n: 3,
            pos: [Vec3::new(1.0, 2.0, 3.0); MAX_FINGERS],
            valid: [true; MAX_FINGERS],
        };
        let mut g = f;
        g.t_s = 0.01;
        g.valid[1] = false;
        let text = to_csv(&[f, g], "test");
        let mut r = CsvReplay::parse(&text).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r.next_frame().unwrap().pos[0], Vec3::new(1.0, 2.0, 3.0));
        assert!(!r.next_frame().unwrap().valid[1]);
        assert!(r.next_frame().is_none());
        assert!(matches!(CsvReplay::parse("t_s,a\n"), Err(CsvError::Empty)));
        assert!(CsvReplay::parse("nonsense\n1,2").is_err());
        let bad = text.replace("1.0000,2.0000,3.0000", "1e9,2,3");
        assert!(matches!(CsvReplay::parse(&bad), Err(CsvError::Bad { .. })));
        let nan = text.replacen("1.0000", "NaN", 1);
        assert!(CsvReplay::parse(&nan).is_err());
        let back = format!("{text}0.005,1,1,1,1,1,1,1,1,1\n");
        assert!(CsvReplay::parse(&back).is_err(), "time going backwards");
    }

    #[test]
    fn bundled_recording_parses() {
        let r = CsvReplay::parse(crate::BUNDLED_RECORDING).unwrap();
        assert!(r.len() > 1000, "{} frames", r.len());
        assert!(r.duration_s() > 10.0);
    }
}
