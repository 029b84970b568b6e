//! Line charts written as PNG with no dependencies: a small rasterizer, a 5×7 pixel font
//! and a stored-deflate PNG encoder. Enough for Fig. 6/7-like plots that any viewer opens.

use std::io::Write;

/// One line of a chart.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub color: [u8; 3],
    pub points: Vec<(f64, f64)>,
    pub dashed: bool,
}

/// A chart: title, axis labels, series.
#[derive(Clone, Debug, Default)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

pub const BLUE: [u8; 3] = [30, 90, 220];
pub const PINK: [u8; 3] = [230, 60, 150];
pub const GREEN: [u8; 3] = [20, 150, 60];
pub const ORANGE: [u8; 3] = [240, 140, 20];
pub const GREY: [u8; 3] = [120, 120, 120];

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Canvas {
        Canvas {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(
        &mut self,
        (x0, y0): (i64, i64),
        (x1, y1): (i64, i64),
        c: [u8; 3],
        thick: bool,
        dashed: bool,
    ) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        let mut k = 0u32;
        loop {
            if !dashed || (k / 6).is_multiple_of(2) {
                self.set(x, y, c);
                if thick {
                    self.set(x + 1, y, c);
                    self.set(x, y + 1, c);
                }
            }
            k += 1;
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3], vertical: bool) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        let (px, py) = if vertical {
                            (x + row as i64, y - (k as i64 * 6 + col as i64))
                        } else {
                            (x + k as i64 * 6 + col as i64, y + row as i64)
                        };
                        self.set(px, py, c);
                    }
                }
            }
        }
    }
}

/// 5×7 glyphs, one byte per row (low five bits), for what the charts print.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 17, 10, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '/' => [0, 1, 2, 4, 8, 16, 0],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '%' => [24, 25, 2, 4, 8, 19, 3],
        _ => [0; 7],
    }
}

fn nice_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-9);
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= 6.0)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    if v.abs() >= 100.0 || v.fract().abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

impl Chart {
    /// Render to PNG bytes.
    pub fn to_png(&self, w: usize, h: usize) -> Vec<u8> {
        let mut c = Canvas::new(w, h);
        let (l, r, t, b) = (70i64, w as i64 - 20, 40i64, h as i64 - 50);
        let pts = self.series.iter().flat_map(|s| s.points.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in pts {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let pad = 0.05 * (y1 - y0).max(1e-6);
        y0 -= pad;
        y1 += pad;
        let sx = |x: f64| l + ((x - x0) / (x1 - x0).max(1e-9) * (r - l) as f64).round() as i64;
        let sy = |y: f64| b - ((y - y0) / (y1 - y0).max(1e-9) * (b - t) as f64).round() as i64;
        for v in nice_ticks(y0, y1) {
            let y = sy(v);
            c.line((l, y), (r, y), [225, 225, 225], false, false);
            let s = fmt_tick(v);
            c.text(l - 8 - 6 * s.len() as i64, y - 3, &s, [0, 0, 0], false);
        }
        for v in nice_ticks(x0, x1) {
            let x = sx(v);
            c.line((x, t), (x, b), [235, 235, 235], false, false);
            let s = fmt_tick(v);
            c.text(x - 3 * s.len() as i64, b + 6, &s, [0, 0, 0], false);
        }
        let k = [0, 0, 0];
        c.line((l, t), (r, t), k, false, false);
        c.line((l, b), (r, b), k, false, false);
        c.line((l, t), (l, b), k, false, false);
        c.line((r, t), (r, b), k, false, false);
        for s in &self.series {
            let mut prev: Option<(i64, i64)> = None;
            for &(x, y) in &s.points {
                if !(x.is_finite() && y.is_finite()) {
                    prev = None;
                    continue;
                }
                let p = (sx(x), sy(y));
                if let Some(q) = prev {
                    c.line(q, p, s.color, true, s.dashed);
                }
                prev = Some(p);
            }
        }
        c.text(l, 12, &self.title, k, false);
        c.text(
            (l + r) / 2 - 3 * self.x_label.len() as i64,
            h as i64 - 22,
            &self.x_label,
            k,
            false,
        );
        c.text(
            12,
            (t + b) / 2 + 3 * self.y_label.len() as i64,
            &self.y_label,
            k,
            true,
        );
        // legend, top right
        let mut ly = t + 8;
        for s in &self.series {
            let lx = r - 10 - 6 * s.name.len() as i64 - 28;
            c.line((lx, ly + 3), (lx + 20, ly + 3), s.color, true, s.dashed);
            c.text(lx + 26, ly, &s.name, k, false);
            ly += 12;
        }
        encode_png(w, h, &c.px)
    }

    pub fn save(&self, path: &std::path::Path) -> std::io::Result<()> {
        std::fs::File::create(path)?.write_all(&self.to_png(900, 420))
    }
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = Vec::with_capacity(4 + data.len());
    body.extend_from_slice(kind);
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
}

/// RGB8 image → PNG (zlib stream of stored deflate blocks: valid, uncompressed).
pub fn encode_png(w: usize, h: usize, rgb: &[u8]) -> Vec<u8> {
    let mut raw = Vec::with_capacity(h * (w * 3 + 1));
    for row in rgb.chunks(w * 3) {
        raw.push(0);
        raw.extend_from_slice(row);
    }
    let mut z = vec![0x78, 0x01];
    let mut blocks = raw.chunks(65535).peekable();
    while let Some(b) = blocks.next() {
        z.push(if blocks.peek().is_none() { 1 } else { 0 });
        z.extend_from_slice(&(b.len() as u16).to_le_bytes());
        z.extend_from_slice(&(!(b.len() as u16)).to_le_bytes());
        z.extend_from_slice(b);
    }
    let (mut a, mut bsum) = (1u32, 0u32);
    for &x in &raw {
        a = (a + x as u32) % 65521;
        bsum = (bsum + a) % 65521;
    }
    z.extend_from_slice(&((bsum << 16) | a).to_be_bytes());
    let mut out = vec![0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&(w as u32).to_be_bytes());
    ihdr.extend_from_slice(&(h as u32).to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(&mut out, b"IDAT", &z);
    chunk(&mut out, b"IEND", &[]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_is_well_formed() {
        let png = encode_png(3, 2, &[255; 18]);
        assert_eq!(&png[..8], &[0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A]);
        // IHDR chunk CRC over "IHDR" + data
        let ihdr = &png[12..12 + 4 + 13];
        let crc = u32::from_be_bytes(png[12 + 17..12 + 21].try_into().unwrap());
        assert_eq!(crc, crc32(ihdr));
        assert_eq!(
            crc32(b"123456789"),
            0xCBF4_3926,
            "standard CRC-32 check value"
        );
    }

    #[test]
    fn chart_draws_its_series() {
        let chart = Chart {
            title: "T".into(),
            x_label: "X".into(),
            y_label: "Y".into(),
            series: vec![Series {
                name: "a".into(),
                color: BLUE,
                points: vec![(0.0, 0.0), (1.0, 1.0)],
                dashed: false,
            }],
        };
        let png = chart.to_png(200, 120);
        assert!(png.len() > 200 * 120 * 3);
        // some blue pixel made it into the (uncompressed) image data
        assert!(png.windows(3).any(|w| w == BLUE));
    }
}
