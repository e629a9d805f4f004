//! Figures drawn with `plotters`, written as PNG (its bitmap backend into a buffer, saved
//! with `image`) or SVG (its SVG backend).
//!
//! Text needs a font and this one travels with the binary: the Hack typeface that
//! `epaint_default_fonts` embeds, registered with plotters' `ab_glyph` font backend, so
//! the figures draw the same on a machine with no fonts installed (no fontconfig, no
//! system font packages). In SVG the text is kept as text (`font-family="sans-serif"`,
//! laid out with Hack's metrics).

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

/// Why a figure was not written.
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

/// The family every figure's text uses.
pub const FONT: &str = "sans-serif";

/// A figure: its size in pixels and how it draws itself on any plotters backend.
pub trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawError<DB>>;
}

/// What drawing on backend `DB` fails with.
pub type DrawError<DB> = DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>;

fn fonts() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        register_font(FONT, FontStyle::Normal, epaint_default_fonts::HACK_REGULAR).is_ok()
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

fn draw_err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// Writes `fig` as a PNG at `path`.
pub fn write_png(fig: &impl Figure, path: &Path) -> Result<(), PlotError> {
    fonts()?;
    let (w, h) = fig.size();
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    let img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| PlotError::Draw("bitmap buffer of the wrong size".into()))?;
    img.save(path).map_err(|source| PlotError::Image {
        path: path.to_owned(),
        source,
    })
}

/// Writes `fig` as an SVG at `path`.
pub fn write_svg(fig: &impl Figure, path: &Path) -> Result<(), PlotError> {
    fonts()?;
    let root = SVGBackend::new(path, fig.size()).into_drawing_area();
    fig.draw(&root).map_err(draw_err)?;
    root.present().map_err(draw_err)
}

/// The legend of a chart's labelled series, top right, over a light box.
pub fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> Result<(), DrawError<DB>> {
    chart
        .configure_series_labels()
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(rgb([200, 200, 200]))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
}

/// An RGB colour of `[r, g, b]`.
pub fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Dot;

    impl Figure for Dot {
        fn size(&self) -> (u32, u32) {
            (40, 30)
        }
        fn draw<DB: DrawingBackend>(
            &self,
            root: &DrawingArea<DB, Shift>,
        ) -> Result<(), DrawError<DB>> {
            root.fill(&WHITE)?;
            root.draw(&Rectangle::new([(10, 10), (20, 20)], RED.filled()))?;
            root.draw(&Text::new("x", (25, 5), (FONT, 12)))
        }
    }

    #[test]
    fn a_figure_is_written_as_png_and_as_svg() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("f.png");
        write_png(&Dot, &png).unwrap();
        let img = image::open(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (40, 30));
        assert_eq!(img.get_pixel(15, 15).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(2, 25).0, [255, 255, 255]);
        // The glyph drew something besides white and the red square.
        assert!(
            img.pixels()
                .any(|p| p.0 != [255, 255, 255] && p.0 != [255, 0, 0])
        );
        let svg = dir.path().join("f.svg");
        write_svg(&Dot, &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.starts_with("<svg") && text.contains("<text"), "{text}");
    }

    #[test]
    fn an_unwritable_path_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("missing/f.png");
        let e = write_png(&Dot, &p).unwrap_err().to_string();
        assert!(e.contains("missing/f.png"), "{e}");
        assert!(write_svg(&Dot, &dir.path().join("missing/f.svg")).is_err());
    }
}
