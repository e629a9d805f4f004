//! The PNG of the paper's step breakdown beside ours, for one drone and for four
//! (`plotters`; the text in the Hack typeface that `epaint_default_fonts` embeds, so it draws
//! the same on a machine without fonts).

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::profiling::{Breakdown, PAPER_ONE_DRONE_MS};

const FONT: &str = "sans-serif";

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("the bundled font does not load")]
    Font,
    #[error("drawing: {0}")]
    Draw(String),
    #[error("{}: {source}", path.display())]
    Image {
        path: std::path::PathBuf,
        source: image::ImageError,
    },
}

fn fonts() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        register_font(FONT, FontStyle::Normal, epaint_default_fonts::HACK_REGULAR).is_ok()
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

/// The segments of a bar, bottom up: name, colour.
const SEGMENTS: [(&str, RGBColor); 5] = [
    ("preprocessing", RGBColor(86, 180, 233)),
    ("inference", RGBColor(230, 159, 0)),
    ("tracking", RGBColor(0, 158, 115)),
    ("guidance", RGBColor(204, 121, 167)),
    ("other: hops, waits, decode+NMS", RGBColor(170, 170, 170)),
];
const UNSPLIT: RGBColor = RGBColor(120, 120, 160);

fn values(b: &Breakdown) -> [f64; 5] {
    [
        b.preprocessing_ms,
        b.inference_ms,
        b.tracking_ms,
        b.guidance_ms,
        b.other_ms,
    ]
}

/// One bar: its label and either segments or a total without a split.
enum Bar {
    Split(String, [f64; 5]),
    Total(String, f64),
    Missing(String),
}

/// Writes the figure to `path`: for one drone, the paper's step (34 ms, no split given) and
/// ours; for several, the paper's four-drone step with its split and ours (`several`: of
/// whichever count was measured, named on its bar).
pub fn write_png(
    one: Option<&Breakdown>,
    several: Option<&Breakdown>,
    path: &Path,
) -> Result<(), PlotError> {
    fonts()?;
    let (w, h) = (1000u32, 560u32);
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root, one, several).map_err(|e| PlotError::Draw(e.to_string()))?;
        root.present().map_err(|e| PlotError::Draw(e.to_string()))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| PlotError::Draw("bitmap buffer of the wrong size".into()))?;
    img.save(path).map_err(|source| PlotError::Image {
        path: path.to_owned(),
        source,
    })
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    one: Option<&Breakdown>,
    several: Option<&Breakdown>,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let (top, rest) = root.split_vertically(40);
    top.draw(&Text::new(
        "One timestep, ms: the paper (GTX 1070, i7-8700K) beside skyweave (mean per stage)",
        (14, 12),
        (FONT, 17),
    ))?;
    let (panels, legend) = rest.split_vertically(rest.dim_in_pixel().1 as i32 - 70);
    let ours = |b: Option<&Breakdown>, n: &str| match b {
        Some(b) => Bar::Split(format!("skyweave, {} drone(s)", b.drones), values(b)),
        None => Bar::Missing(format!("skyweave, {n}: not measured")),
    };
    let one_bars = [
        Bar::Total("paper, 1 drone (no split given)".into(), PAPER_ONE_DRONE_MS),
        ours(one, "1 drone"),
    ];
    let four_bars = [
        Bar::Split("paper, 4 drones".into(), values(&Breakdown::paper_four())),
        ours(several, "several drones"),
    ];
    let ymax = |bars: &[Bar; 2]| {
        bars.iter()
            .map(|b| match b {
                Bar::Split(_, v) => v.iter().sum(),
                Bar::Total(_, t) => *t,
                Bar::Missing(_) => 0.0,
            })
            .fold(10.0f64, f64::max)
            * 1.2
    };
    let cols = panels.split_evenly((1, 2));
    for (area, (title, bars)) in cols
        .iter()
        .zip([("one drone", &one_bars), ("several drones", &four_bars)])
    {
        panel(area, title, bars, ymax(bars))?;
    }
    let area = &legend;
    let mut x = 20i32;
    for (name, colour) in SEGMENTS
        .iter()
        .map(|(n, c)| (*n, *c))
        .chain([("a total without a split", UNSPLIT)])
    {
        area.draw(&Rectangle::new([(x, 20), (x + 14, 34)], colour.filled()))?;
        area.draw(&Text::new(name, (x + 20, 20), (FONT, 13)))?;
        x += 30 + 8 * name.len() as i32;
    }
    Ok(())
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    bars: &[Bar; 2],
    ymax: f64,
) -> DrawResult<DB> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 16))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..2f64, 0f64..ymax)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .y_desc("ms")
        .label_style((FONT, 12))
        .draw()?;
    for (i, bar) in bars.iter().enumerate() {
        let (x0, x1) = (i as f64 + 0.2, i as f64 + 0.8);
        let label_at = (i as f64 * 0.5 + 0.05, ymax * (0.97 - 0.05 * i as f64));
        match bar {
            Bar::Split(label, v) => {
                let mut y = 0.0;
                for (val, (_, colour)) in v.iter().zip(SEGMENTS.iter()) {
                    if *val > 0.0 {
                        chart.draw_series(std::iter::once(Rectangle::new(
                            [(x0, y), (x1, y + val)],
                            colour.filled(),
                        )))?;
                        if *val > ymax * 0.04 {
                            chart.draw_series(std::iter::once(Text::new(
                                format!("{val:.1}"),
                                (x0 + 0.02, y + val * 0.5),
                                (FONT, 12),
                            )))?;
                        }
                    }
                    y += val;
                }
                chart.draw_series(std::iter::once(Text::new(
                    format!("{label}: {y:.1} ms"),
                    label_at,
                    (FONT, 12),
                )))?;
            }
            Bar::Total(label, t) => {
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x0, 0.0), (x1, *t)],
                    UNSPLIT.filled(),
                )))?;
                chart.draw_series(std::iter::once(Text::new(
                    format!("{label}: {t:.1} ms"),
                    label_at,
                    (FONT, 12),
                )))?;
            }
            Bar::Missing(label) => {
                chart.draw_series(std::iter::once(Text::new(
                    label.clone(),
                    label_at,
                    (FONT, 12),
                )))?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figure_is_a_png_of_its_size_with_bars_drawn() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("breakdown.png");
        let ours = Breakdown {
            drones: 4,
            preprocessing_ms: 3.0,
            inference_ms: 60.0,
            tracking_ms: 1.0,
            guidance_ms: 0.2,
            other_ms: 20.0,
            step_ms: 84.0,
        };
        write_png(None, Some(&ours), &path).expect("written");
        let img = image::open(&path).expect("a PNG").to_rgb8();
        assert_eq!(img.dimensions(), (1000, 560));
        // The inference segment's orange is there (our bar and the paper's).
        let orange = img.pixels().filter(|p| p.0 == [230, 159, 0]).count();
        assert!(orange > 1000, "{orange} orange pixels");
    }
}
