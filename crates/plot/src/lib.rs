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
    let px = frame(size, draw)?;
    let mut bytes = Vec::new();
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Best, FilterType::Adaptive)
        .write_image(&px, size.0, size.1, image::ExtendedColorType::Rgb8)
        .context("PNG encoding failed")?;
    write_through_temp(out, &bytes)
}

/// `bytes` into `out` by way of a temporary file beside it.
fn write_through_temp(out: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = out.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, out).with_context(|| format!("cannot write {}", out.display()))
}

/// Draws a `size` picture on white with `draw`: its RGB pixels, row by row.
pub fn frame(size: (u32, u32), draw: impl FnOnce(&Area) -> Result<()>) -> Result<Vec<u8>> {
    init_fonts();
    let mut px = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let area = BitMapBackend::with_buffer(&mut px, size).into_drawing_area();
        draw(&area)?;
        area.present().map_err(err)?;
    }
    Ok(px)
}

/// Frames of `frame`'s RGB pixels as an animated GIF that loops, each shown
/// for its delay in milliseconds; written through a temporary file.
pub fn gif_file(out: &Path, size: (u32, u32), frames: &[(Vec<u8>, u32)]) -> Result<()> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let mut bytes = Vec::new();
    {
        // Speed 10: the encoder's own default balance of palette quality and time.
        let mut enc = GifEncoder::new_with_speed(&mut bytes, 10);
        enc.set_repeat(Repeat::Infinite)
            .context("GIF encoding failed")?;
        for (px, delay_ms) in frames {
            let rgba: Vec<u8> = px
                .chunks_exact(3)
                .flat_map(|p| [p[0], p[1], p[2], 255])
                .collect();
            let img = image::RgbaImage::from_raw(size.0, size.1, rgba)
                .context("a frame is not of the picture's size")?;
            let delay = image::Delay::from_numer_denom_ms(*delay_ms, 1);
            enc.encode_frame(image::Frame::from_parts(img, 0, 0, delay))
                .context("GIF encoding failed")?;
        }
    }
    write_through_temp(out, &bytes)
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

/// One colour per method in every figure: ours, the reference
/// implementation, and the ablation without HER; other variants of ours
/// (earlier task versions, other settings) take `VARIANTS` in turn.
pub const OURS: Rgb = PALETTE[0];
pub const REFERENCE: Rgb = PALETTE[1];
pub const NO_HER: Rgb = PALETTE[5];
pub const VARIANTS: [Rgb; 3] = [PALETTE[2], PALETTE[3], PALETTE[4]];

/// The method a series' label names, by the words our tools label them with.
pub fn method_colour_of(labels: &[&str]) -> Vec<Rgb> {
    let mut ours_seen = false;
    let mut next = 0;
    labels
        .iter()
        .map(|l| {
            let lower = l.to_lowercase();
            if lower.contains("reference") {
                REFERENCE
            } else if lower.contains("strategy=none") || lower.contains("no her") || lower == "dqn"
            {
                NO_HER
            } else if !ours_seen {
                ours_seen = true;
                OURS
            } else {
                next += 1;
                VARIANTS[(next - 1) % VARIANTS.len()]
            }
        })
        .collect()
}

/// One line of a chart: points joined in order, an optional band (x, low,
/// high) shaded behind it, optional dots at the points. A line with an
/// empty label gets no legend entry (a seed's thin line under its mean).
pub struct Line {
    pub label: String,
    pub color: Rgb,
    pub points: Vec<(f64, f64)>,
    pub band: Vec<(f64, f64, f64)>,
    pub dots: bool,
    pub width: u32,
    /// 1: solid; less: paler, for lines drawn under a bold one.
    pub opacity: f64,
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
            opacity: 1.0,
        }
    }
}

/// A line chart with a title, labelled axes with tick numbers, and a
/// legend under the plot, outside the data.
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub lines: Vec<Line>,
    /// The plot's size; the legend adds its rows below.
    pub size: (u32, u32),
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

/// Pixels per legend row.
const LEGEND_ROW: u32 = 20;

/// The legend's entries (lines with a label, each label once) and its height.
fn legend_of(lines: &[Line]) -> (Vec<&Line>, u32) {
    let mut entries: Vec<&Line> = Vec::new();
    for l in lines.iter().filter(|l| !l.label.is_empty()) {
        if !entries.iter().any(|e| e.label == l.label) {
            entries.push(l);
        }
    }
    let h = if entries.is_empty() {
        0
    } else {
        8 + LEGEND_ROW * entries.len() as u32
    };
    (entries, h)
}

fn draw_legend(entries: &[&Line], area: &Area) -> Result<()> {
    for (i, l) in entries.iter().enumerate() {
        let y = 4 + (i as u32 * LEGEND_ROW + LEGEND_ROW / 2) as i32;
        let style = color(l.color).mix(l.opacity).stroke_width(l.width.max(2));
        area.draw(&PathElement::new(vec![(60, y), (88, y)], style))
            .map_err(err)?;
        area.draw(&Text::new(
            l.label.clone(),
            (96, y - 7),
            (FONT, 13).into_font().color(&BLACK),
        ))
        .map_err(err)?;
    }
    Ok(())
}

/// Draws `chart` into the PNG file `out`.
pub fn draw_chart(chart: &Chart, out: &Path) -> Result<()> {
    let (entries, legend_h) = legend_of(&chart.lines);
    let size = (chart.size.0, chart.size.1 + legend_h);
    png_file(out, size, |root| {
        let (plot, legend) = root.split_vertically(chart.size.1);
        draw_on(chart, &plot)?;
        draw_legend(&entries, &legend)
    })
}

/// Several charts side by side, `columns` a row, under one title, with one
/// legend below them all (each label once): a panel per setting.
pub fn draw_panels(title: &str, charts: &[Chart], columns: usize, out: &Path) -> Result<()> {
    let columns = columns.clamp(1, charts.len().max(1));
    let rows = charts.len().div_ceil(columns).max(1);
    let cell = charts.first().map_or((400, 300), |c| c.size);
    let all: Vec<Line> = charts
        .iter()
        .flat_map(|c| c.lines.iter())
        .map(|l| Line {
            label: l.label.clone(),
            color: l.color,
            points: Vec::new(),
            band: Vec::new(),
            dots: false,
            width: l.width,
            opacity: l.opacity,
        })
        .collect();
    let (entries, legend_h) = legend_of(&all);
    const TITLE_H: u32 = 32;
    let plots_h = cell.1 * rows as u32;
    let size = (cell.0 * columns as u32, TITLE_H + plots_h + legend_h);
    png_file(out, size, |root| {
        let (head, rest) = root.split_vertically(TITLE_H);
        head.titled(title, (FONT, 18)).map_err(err)?;
        let (plots, legend) = rest.split_vertically(plots_h);
        for (chart, area) in charts.iter().zip(plots.split_evenly((rows, columns))) {
            draw_on(chart, &area)?;
        }
        draw_legend(&entries, &legend)
    })
}

fn draw_on(chart: &Chart, root: &Area) -> Result<()> {
    let (x0, x1) = chart.x_range;
    let (y0, y1) = chart.y_range;
    let mut c = ChartBuilder::on(root)
        .caption(&chart.title, (FONT, 16))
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
        let style = color(l.color).mix(l.opacity).stroke_width(l.width);
        // Width 0: dots alone. A wide line goes segment by segment:
        // plotters joins a wide path with mitres, which shoot out as spikes
        // where a noisy curve turns sharply.
        if l.width > 1 {
            c.draw_series(
                l.points
                    .windows(2)
                    .map(|w| PathElement::new(vec![w[0], w[1]], style)),
            )
            .map_err(err)?;
        } else if l.width == 1 {
            c.draw_series(LineSeries::new(l.points.iter().copied(), style))
                .map_err(err)?;
        }
        if l.dots {
            c.draw_series(
                l.points
                    .iter()
                    .map(|&p| Circle::new(p, 3, color(l.color).mix(l.opacity).filled())),
            )
            .map_err(err)?;
        }
    }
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
    fn each_method_keeps_its_colour() {
        let c = method_colour_of(&[
            "hindsight, now",
            "reference HER, FetchPush-v4",
            "hindsight, before",
            "replay.strategy=none",
        ]);
        assert_eq!(c, [OURS, REFERENCE, VARIANTS[0], NO_HER]);
        assert_eq!(
            method_colour_of(&["DQN + HER (future)", "DQN"]),
            [OURS, NO_HER]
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
        };
        draw_chart(&chart, &out).unwrap();
        let bytes = std::fs::read(&out).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // The legend's row is added under the plot.
        let img = image::load_from_memory(&bytes).unwrap();
        assert_eq!((img.width(), img.height()), (400, 300 + 8 + LEGEND_ROW));
        // And an animation of two frames, read back as one.
        let gif = dir.join("a.gif");
        let white = frame((40, 30), |_| Ok(())).unwrap();
        let dot = frame((40, 30), |a| {
            a.draw(&Circle::new((20, 15), 5, BLACK.filled()))
                .map_err(err)
        })
        .unwrap();
        gif_file(&gif, (40, 30), &[(white, 100), (dot, 500)]).unwrap();
        use image::AnimationDecoder;
        let dec = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(
            std::fs::File::open(&gif).unwrap(),
        ))
        .unwrap();
        let frames = dec.into_frames().collect_frames().unwrap();
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[1].delay().numer_denom_ms(), (500, 1));
        let centre = frames[1].buffer().get_pixel(20, 15).0;
        assert!(centre[0] < 60, "the dot is drawn: {centre:?}");
        // Deflated well: far below the raw 400 x 300 x 3 bytes.
        assert!(bytes.len() < 40_000, "{} bytes", bytes.len());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
