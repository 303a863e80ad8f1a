//! Charts and pictures as PNG files, drawn with plotters. Text uses the
//! DejaVu Sans font shipped in `fonts/` (compiled in), so nothing depends on
//! the fonts a machine has installed.

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

pub use plotters;

/// The font every text element names (plotters' `"sans-serif"` family).
pub const FONT: &str = "sans-serif";

/// Registers the shipped font; call before drawing text (cheap after the first call).
pub fn init_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../fonts/DejaVuSans.ttf");
        if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_err() {
            // The file is compiled in and checked by a test: unreachable in practice.
            eprintln!("plot: the shipped font could not be read; text will be missing");
        }
    });
}

/// A drawing error as an anyhow error (plotters' errors borrow the backend's type).
pub fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

pub type Rgb = [u8; 3];

/// A picture being drawn, in pixels from the top left.
pub type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Draws a `size` picture on white with `draw` and writes it to `out` as a
/// well-compressed PNG (plotters' own encoder compresses little), through a
/// temporary file, so a reader never sees half a picture.
pub fn png_file(
    out: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area) -> Result<()>,
) -> Result<()> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    init_fonts();
    let mut px = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let area = BitMapBackend::with_buffer(&mut px, size).into_drawing_area();
        draw(&area)?;
        area.present().map_err(err)?;
    }
    let mut bytes = Vec::new();
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Best, FilterType::Adaptive)
        .write_image(&px, size.0, size.1, image::ColorType::Rgb8)
        .context("PNG encoding failed")?;
    let tmp = out.with_extension("png.tmp");
    std::fs::write(&tmp, &bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, out).with_context(|| format!("cannot write {}", out.display()))
}

/// Colours for successive lines, told apart also in grey print.
pub const PALETTE: [Rgb; 6] = [
    [31, 90, 200],
    [235, 120, 20],
    [30, 150, 60],
    [200, 40, 40],
    [130, 80, 180],
    [110, 110, 110],
];

/// One line of a chart: points joined in order, an optional band (x, low,
/// high) shaded behind it, optional dots at the points.
pub struct Line {
    pub label: String,
    pub color: Rgb,
    pub points: Vec<(f64, f64)>,
    pub band: Vec<(f64, f64, f64)>,
    pub dots: bool,
    pub width: u32,
}

impl Line {
    pub fn new(label: impl Into<String>, color: Rgb, points: Vec<(f64, f64)>) -> Self {
        Line {
            label: label.into(),
            color,
            points,
            band: Vec::new(),
            dots: false,
            width: 2,
        }
    }
}

/// A line chart with a title, labelled axes with tick numbers, and a legend.
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub lines: Vec<Line>,
    pub size: (u32, u32),
    /// Where the legend goes; `None`: the corner the lines leave clearest.
    pub legend: Option<SeriesLabelPosition>,
}

/// The corner of the plot that `lines` (and their bands) cross least, for
/// the legend: learning curves fill different corners (a solved task's the
/// top, an unsolved one's the bottom), so no fixed corner suits them all.
/// Ties go to the lower right, then the upper left.
pub fn clearest_corner(
    lines: &[Line],
    x_range: (f64, f64),
    y_range: (f64, f64),
) -> SeriesLabelPosition {
    // A legend box's share of the plot, from each corner.
    const W: f64 = 0.5;
    const H: f64 = 0.3;
    let nx = |x: f64| (x - x_range.0) / (x_range.1 - x_range.0).max(1e-12);
    let ny = |y: f64| (y - y_range.0) / (y_range.1 - y_range.0).max(1e-12);
    let corners = [
        (SeriesLabelPosition::LowerRight, (1.0 - W, 1.0), (0.0, H)),
        (SeriesLabelPosition::UpperLeft, (0.0, W), (1.0 - H, 1.0)),
        (
            SeriesLabelPosition::UpperRight,
            (1.0 - W, 1.0),
            (1.0 - H, 1.0),
        ),
        (SeriesLabelPosition::LowerLeft, (0.0, W), (0.0, H)),
    ];
    let mut cover = [0usize; 4];
    // Vertical spans (x, low, high) sampled along each line (a span of no
    // height) and band, so sparse points still count the segments between them.
    let mut spans = Vec::new();
    for l in lines {
        let line: Vec<(f64, f64, f64)> = l.points.iter().map(|&(x, y)| (x, y, y)).collect();
        for track in [&line, &l.band] {
            for w in track.windows(2) {
                for i in 0..=16 {
                    let t = i as f64 / 16.0;
                    let at = |a: f64, b: f64| a + t * (b - a);
                    spans.push((at(w[0].0, w[1].0), at(w[0].1, w[1].1), at(w[0].2, w[1].2)));
                }
            }
        }
    }
    for &(x, lo, hi) in &spans {
        let (x, lo, hi) = (nx(x), ny(lo.min(hi)), ny(lo.max(hi)));
        for (c, (_, (x0, x1), (y0, y1))) in corners.iter().enumerate() {
            if (*x0..=*x1).contains(&x) && lo <= *y1 && hi >= *y0 {
                cover[c] += 1;
            }
        }
    }
    let best = (0..4).min_by_key(|&c| (cover[c], c)).unwrap_or(0);
    corners[best].0.clone()
}

/// Tick numbers as people write them: 250k, 1.5M.
pub fn short_number(v: f64) -> String {
    let a = v.abs();
    let (div, suffix) = if a >= 1e6 {
        (1e6, "M")
    } else if a >= 1e3 {
        (1e3, "k")
    } else {
        (1.0, "")
    };
    let s = format!("{:.2}", v / div);
    let s = s.trim_end_matches('0').trim_end_matches('.');
    format!("{s}{suffix}")
}

fn color(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Draws `chart` into the PNG file `out`.
pub fn draw_chart(chart: &Chart, out: &Path) -> Result<()> {
    png_file(out, chart.size, |root| draw_on(chart, root))
}

fn draw_on(chart: &Chart, root: &Area) -> Result<()> {
    let (x0, x1) = chart.x_range;
    let (y0, y1) = chart.y_range;
    let mut c = ChartBuilder::on(root)
        .caption(&chart.title, (FONT, 18))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1.max(x0 + 1e-9), y0..y1.max(y0 + 1e-9))
        .map_err(err)?;
    c.configure_mesh()
        .x_desc(&chart.x_label)
        .y_desc(&chart.y_label)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .x_label_formatter(&|v| short_number(*v))
        .y_label_formatter(&|v| format!("{v:.2}"))
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()
        .map_err(err)?;
    for l in chart.lines.iter().filter(|l| l.band.len() > 1) {
        let mut outline: Vec<(f64, f64)> = l.band.iter().map(|b| (b.0, b.2)).collect();
        outline.extend(l.band.iter().rev().map(|b| (b.0, b.1)));
        c.draw_series(std::iter::once(Polygon::new(
            outline,
            color(l.color).mix(0.18).filled(),
        )))
        .map_err(err)?;
    }
    for l in &chart.lines {
        let style = color(l.color).stroke_width(l.width);
        c.draw_series(LineSeries::new(l.points.iter().copied(), style))
            .map_err(err)?
            .label(&l.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
        if l.dots {
            c.draw_series(
                l.points
                    .iter()
                    .map(|&p| Circle::new(p, 3, color(l.color).filled())),
            )
            .map_err(err)?;
        }
    }
    c.configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .position(
            chart
                .legend
                .clone()
                .unwrap_or_else(|| clearest_corner(&chart.lines, chart.x_range, chart.y_range)),
        )
        .draw()
        .map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_font_loads_and_numbers_read_short() {
        let bytes: &'static [u8] = include_bytes!("../fonts/DejaVuSans.ttf");
        assert!(plotters::style::register_font("test-font", FontStyle::Normal, bytes).is_ok());
        assert_eq!(short_number(250_000.0), "250k");
        assert_eq!(short_number(1_500_000.0), "1.5M");
        assert_eq!(short_number(0.0), "0");
        assert_eq!(short_number(40.0), "40");
    }

    #[test]
    fn the_legend_goes_where_the_curves_are_not() {
        let rising = Line::new(
            "solved",
            PALETTE[0],
            vec![(0.0, 0.1), (2.0, 1.0), (10.0, 1.0)],
        );
        assert_eq!(
            clearest_corner(&[rising], (0.0, 10.0), (0.0, 1.0)),
            SeriesLabelPosition::LowerRight
        );
        let mut late = Line::new(
            "late",
            PALETTE[1],
            vec![(0.0, 0.05), (8.0, 0.1), (10.0, 0.5)],
        );
        late.band = vec![(0.0, 0.0, 0.1), (8.0, 0.0, 0.2), (10.0, 0.1, 0.9)];
        assert_eq!(
            clearest_corner(&[late], (0.0, 10.0), (0.0, 1.0)),
            SeriesLabelPosition::UpperLeft
        );
    }

    #[test]
    fn a_chart_is_a_png_with_text_drawn() {
        let dir = std::env::temp_dir().join(format!("hs-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("c.png");
        let mut a = Line::new(
            "test",
            PALETTE[0],
            vec![(0.0, 0.1), (5.0, 0.9), (10.0, 1.0)],
        );
        a.band = vec![(0.0, 0.0, 0.2), (5.0, 0.8, 1.0), (10.0, 1.0, 1.0)];
        a.dots = true;
        let chart = Chart {
            title: "t".into(),
            x_label: "env steps".into(),
            y_label: "success".into(),
            x_range: (0.0, 10.0),
            y_range: (0.0, 1.0),
            lines: vec![a],
            size: (400, 300),
            legend: None,
        };
        draw_chart(&chart, &out).unwrap();
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // Deflated well: far below the raw 400 x 300 x 3 bytes.
        assert!(bytes.len() < 40_000, "{} bytes", bytes.len());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
