//! The lab's figures (Fig. 6/7 style) with `plotters`: each chart written as SVG and PNG,
//! the axes labelled with the quantity and its unit as the paper writes them, an optional
//! band (the ±2 mm of the penetration figures), the legend in its own row under the plot so
//! it never covers the data, and a line broken where a series has no value (NaN: a finger
//! not grasping).
//!
//! Text needs a TrueType font; [`font`] finds one on the system (DejaVu, Liberation or
//! FreeSans; Debian: `apt-get install fonts-dejavu-core`) and says so when there is none.

use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// One line of a chart.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub color: [u8; 3],
    pub points: Vec<(f64, f64)>,
    pub dashed: bool,
}

/// A chart: title, axis labels, series, and a shaded band `[lo, hi]` on the y axis.
#[derive(Clone, Debug, Default)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub band: Option<(f64, f64)>,
}

pub const BLUE: [u8; 3] = [30, 90, 220];
pub const PINK: [u8; 3] = [230, 60, 150];
pub const GREEN: [u8; 3] = [20, 150, 60];
pub const ORANGE: [u8; 3] = [240, 140, 20];
pub const GREY: [u8; 3] = [120, 120, 120];

const FONT_FILES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

/// Register a system TrueType font as plotters' `sans-serif` (once); the file it used, or
/// an error naming the files it looked for.
pub fn font() -> Result<PathBuf, String> {
    static FONT: std::sync::OnceLock<Result<PathBuf, String>> = std::sync::OnceLock::new();
    FONT.get_or_init(|| {
        for f in FONT_FILES {
            if let Ok(bytes) = std::fs::read(f) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(PathBuf::from(f));
                }
            }
        }
        Err(format!(
            "plots need a TrueType font and none was found (looked for {}); on Debian: apt-get install fonts-dejavu-core",
            FONT_FILES.join(", ")
        ))
    })
    .clone()
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// The finite runs of a series (a NaN breaks the line).
fn runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![];
    let mut cur = vec![];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            cur.push((x, y));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

impl Chart {
    /// The data's extent (and the band's), padded by 5 %.
    fn ranges(&self) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for s in &self.series {
            for &(x, y) in &s.points {
                if x.is_finite() && y.is_finite() {
                    (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
                }
            }
        }
        if let Some((lo, hi)) = self.band {
            (y0, y1) = (y0.min(lo), y1.max(hi));
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let pad = |a: f64, b: f64| {
            let d = if b > a { 0.05 * (b - a) } else { 1.0 };
            (a - d)..(b + d)
        };
        (x0..x1.max(x0 + 1e-9), pad(y0, y1))
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(e)?;
        let legend_rows = self.series.len().div_ceil(3) as u32;
        let (h, _) = (root.dim_in_pixel().1, ());
        let (plot, legend) = root.split_vertically(h - 14 - 22 * legend_rows);
        let (xr, yr) = self.ranges();
        let mut chart = ChartBuilder::on(&plot)
            .caption(&self.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(xr.clone(), yr)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        if let Some((lo, hi)) = self.band {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(xr.start, lo), (xr.end, hi)],
                    RGBColor(120, 120, 120).mix(0.15).filled(),
                )))
                .map_err(e)?;
        }
        for s in &self.series {
            let style = ShapeStyle::from(&rgb(s.color)).stroke_width(2);
            for run in runs(&s.points) {
                if s.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(run, 6, 4, style))
                        .map_err(e)?;
                } else {
                    chart.draw_series(LineSeries::new(run, style)).map_err(e)?;
                }
            }
        }
        // the legend: its own rows under the plot, three entries a row
        let (w, _) = legend.dim_in_pixel();
        let col = (w as i32 - 100) / 3;
        for (k, s) in self.series.iter().enumerate() {
            let (x, y) = (80 + col * (k as i32 % 3), 8 + 22 * (k as i32 / 3));
            let style = ShapeStyle::from(&rgb(s.color)).stroke_width(2);
            let line = vec![(x, y + 8), (x + 28, y + 8)];
            if s.dashed {
                legend
                    .draw(&PathElement::new(vec![(x, y + 8), (x + 10, y + 8)], style))
                    .map_err(e)?;
                legend
                    .draw(&PathElement::new(
                        vec![(x + 16, y + 8), (x + 28, y + 8)],
                        style,
                    ))
                    .map_err(e)?;
            } else {
                legend.draw(&PathElement::new(line, style)).map_err(e)?;
            }
            legend
                .draw(&Text::new(s.name.clone(), (x + 36, y), ("sans-serif", 15)))
                .map_err(e)?;
        }
        root.present().map_err(e)
    }

    /// Write `<base>.svg` and `<base>.png` (900 x 520 px); the two files written.
    pub fn save(&self, base: &Path) -> Result<[PathBuf; 2], String> {
        save_both(base, |a| self.draw(a), |a| self.draw(a))
    }
}

/// A boxplot chart: one box per named set of values (quartiles, whiskers to the extremes
/// within 1.5 IQR, plotters' `Boxplot`); a set with no values is named but has no box.
#[derive(Clone, Debug, Default)]
pub struct BoxChart {
    pub title: String,
    pub y_label: String,
    pub boxes: Vec<(String, Vec<f64>)>,
}

impl BoxChart {
    fn draw<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        root.fill(&WHITE).map_err(e)?;
        let all: Vec<f64> = self
            .boxes
            .iter()
            .flat_map(|b| b.1.iter().copied())
            .collect();
        let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
        let pad = if hi > lo { 0.08 * (hi - lo) } else { 1.0 };
        let n = self.boxes.len().max(1) as f32;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(-0.5f32..n - 0.5, (lo - pad) as f32..(hi + pad) as f32)
            .map_err(e)?;
        let names: Vec<String> = self.boxes.iter().map(|b| b.0.clone()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(self.boxes.len().max(1))
            .x_label_formatter(&|x| {
                let k = x.round();
                if (x - k).abs() < 1e-3 && k >= 0.0 {
                    names.get(k as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc(&self.y_label)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        let colors = [BLUE, ORANGE, GREEN, PINK, GREY];
        for (k, (_, v)) in self.boxes.iter().enumerate() {
            if v.is_empty() {
                continue;
            }
            let q = plotters::data::Quartiles::new(v);
            chart
                .draw_series(std::iter::once(
                    Boxplot::new_vertical(k as f32, &q)
                        .width(60)
                        .style(ShapeStyle::from(&rgb(colors[k % colors.len()])).stroke_width(2)),
                ))
                .map_err(e)?;
        }
        root.present().map_err(e)
    }

    /// Write `<base>.svg` and `<base>.png` (900 x 520 px); the two files written.
    pub fn save(&self, base: &Path) -> Result<[PathBuf; 2], String> {
        save_both(base, |a| self.draw(a), |a| self.draw(a))
    }
}

type Area<'a, DB> = DrawingArea<DB, plotters::coord::Shift>;

/// Draw a figure as `<base>.svg` and as `<base>.png` (900 x 520 px).
fn save_both(
    base: &Path,
    svg_draw: impl FnOnce(Area<'_, SVGBackend<'_>>) -> Result<(), String>,
    png_draw: impl FnOnce(Area<'_, BitMapBackend<'_>>) -> Result<(), String>,
) -> Result<[PathBuf; 2], String> {
    font()?;
    let (w, h) = (900, 520);
    let svg = base.with_extension("svg");
    svg_draw(SVGBackend::new(&svg, (w, h)).into_drawing_area())
        .map_err(|e| format!("{}: {e}", svg.display()))?;
    let png = base.with_extension("png");
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    png_draw(BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area())
        .map_err(|e| format!("{}: {e}", png.display()))?;
    let file = std::fs::File::create(&png).map_err(|e| format!("{}: {e}", png.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Best);
    enc.set_filter(png::FilterType::Paeth);
    enc.write_header()
        .and_then(|mut wr| wr.write_image_data(&rgb))
        .map_err(|e| format!("{}: {e}", png.display()))?;
    Ok([svg, png])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chart() -> Chart {
        Chart {
            title: "pivoting penetration, thumb".into(),
            x_label: "t [s]".into(),
            y_label: "P [mm]".into(),
            series: vec![
                Series {
                    name: "P(x_o)".into(),
                    color: BLUE,
                    points: (0..200)
                        .map(|k| (k as f64 * 0.01, (k as f64 * 0.1).sin() * 5.0))
                        .collect(),
                    dashed: false,
                },
                Series {
                    name: "P(x_g) baseline".into(),
                    color: ORANGE,
                    points: vec![(0.0, 1.0), (0.5, f64::NAN), (1.0, -1.0), (2.0, 0.5)],
                    dashed: true,
                },
            ],
            band: Some((-2.0, 2.0)),
        }
    }

    #[test]
    fn a_boxplot_draws_a_box_per_set_with_its_names_and_skips_an_empty_one() {
        let dir = tempfile::tempdir().unwrap();
        let c = BoxChart {
            title: "Average penetration".into(),
            y_label: "P [mm]".into(),
            boxes: vec![
                ("C1".into(), vec![3.0, 4.0, 5.0, 9.0]),
                ("C2".into(), Vec::new()),
                ("C3".into(), vec![-0.5, 0.0, 0.5]),
            ],
        };
        let [svg, png] = c.save(&dir.path().join("box")).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        for s in ["C1", "C2", "C3", "P [mm]", "Average penetration"] {
            assert!(text.contains(s), "{s} missing from the SVG");
        }
        // a box is a rectangle; the empty set has none: two boxes
        assert_eq!(text.matches("<rect").count() - 1, 2, "{text}");
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    }

    #[test]
    fn a_chart_is_written_as_svg_and_png_with_its_text_as_written() {
        if let Err(e) = font() {
            panic!("{e}");
        }
        let dir = tempfile::tempdir().unwrap();
        let [svg, png] = chart().save(&dir.path().join("fig")).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        // the labels as the paper writes them: lower case kept, units in brackets
        for s in ["P(x_o)", "P(x_g) baseline", "t [s]", "P [mm]"] {
            assert!(text.contains(s), "{s} missing from the SVG");
        }
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        println!("PNG {} bytes, SVG {} bytes", bytes.len(), text.len());
        assert!(
            bytes.len() < 100_000,
            "a compressed PNG: {} bytes",
            bytes.len()
        );
    }

    #[test]
    fn a_nan_breaks_the_line_and_the_band_widens_the_axis() {
        let c = chart();
        assert_eq!(runs(&c.series[1].points).len(), 2);
        let (_, y) = Chart {
            series: vec![Series {
                points: vec![(0.0, 0.0), (1.0, 0.5)],
                ..c.series[0].clone()
            }],
            ..c
        }
        .ranges();
        assert!(y.start < -2.0 && y.end > 2.0, "{y:?}");
    }
}
