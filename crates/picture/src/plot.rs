//! Line plots — `cgfm soak`'s memory over time, `cgfm bench pipeline`'s latency — laid
//! out by plotters (axes, ticks, tick labels, axis descriptions, legend) and drawn on this
//! crate's [`Canvas`] through [`CanvasBackend`], whose text is the canvas's bitmap font:
//! no font file and no font library, and the one PNG encoder.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
    text_anchor::{HPos, VPos},
};

use crate::{Canvas, GLYPH_HEIGHT_PX, PngError, text_width_px, write_png};

const WIDTH: u32 = 960;
const HEIGHT: u32 = 540;
/// Font pixels per bitmap-font pixel for a plotters font size (plotters' default label
/// size is about 12–15 px; the 3 × 5 font at scale 2 is 10 px high).
fn font_scale(size: f64) -> u32 {
    ((size / 7.0).round() as u32).clamp(1, 4)
}

const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Why a plot could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("plotting: {0}")]
    Draw(String),
    #[error(transparent)]
    Png(#[from] PngError),
}

/// Never fails: drawing on memory.
#[derive(Debug, thiserror::Error)]
#[error("canvas backend")]
pub struct CanvasError;

/// plotters' drawing backend on a [`Canvas`]: pixels, lines and text (in the canvas's
/// bitmap font, anchored as plotters asks).
pub struct CanvasBackend<'a> {
    canvas: &'a mut Canvas,
}

impl<'a> CanvasBackend<'a> {
    pub fn new(canvas: &'a mut Canvas) -> Self {
        Self { canvas }
    }
}

fn rgb(c: BackendColor) -> [u8; 3] {
    [c.rgb.0, c.rgb.1, c.rgb.2]
}

impl DrawingBackend for CanvasBackend<'_> {
    type ErrorType = CanvasError;

    fn get_size(&self) -> (u32, u32) {
        (self.canvas.width, self.canvas.height)
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<CanvasError>> {
        Ok(())
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<CanvasError>> {
        Ok(())
    }

    fn draw_pixel(
        &mut self,
        (x, y): BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<CanvasError>> {
        if color.alpha > 0.0 {
            self.canvas.put(i64::from(x), i64::from(y), rgb(color));
        }
        Ok(())
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<CanvasError>> {
        let c = rgb(style.color());
        let width = style.stroke_width().max(1);
        for k in 0..width {
            // Thick lines as parallel strokes below the first.
            let dy = f64::from(k);
            self.canvas.line(
                [f64::from(from.0), f64::from(from.1) + dy],
                [f64::from(to.0), f64::from(to.1) + dy],
                c,
            );
        }
        Ok(())
    }

    fn draw_text<T: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &T,
        (x, y): BackendCoord,
    ) -> Result<(), DrawingErrorKind<CanvasError>> {
        let scale = font_scale(style.size());
        let (w, h) = (
            text_width_px(text, scale) as i32,
            (GLYPH_HEIGHT_PX * scale) as i32,
        );
        let anchor = style.anchor();
        let dx = match anchor.h_pos {
            HPos::Left => 0,
            HPos::Center => -w / 2,
            HPos::Right => -w,
        };
        let dy = match anchor.v_pos {
            VPos::Top => 0,
            VPos::Center => -h / 2,
            VPos::Bottom => -h,
        };
        // The text on its own canvas, then each of its pixels placed as plotters' own
        // text drawing places them (anchor, then rotation: the y axis's description).
        let mut glyphs = Canvas::new(w.max(1) as u32, h.max(1) as u32, [0, 0, 0]);
        glyphs.text(0, 0, text, [255, 255, 255], scale);
        let colour = rgb(style.color());
        let transform = style.transform();
        for gy in 0..h {
            for gx in 0..w {
                let i = 3 * (gy * w + gx) as usize;
                if glyphs.rgb[i] == 255 {
                    let (tx, ty) = transform.transform(gx + dx, gy + dy);
                    self.canvas
                        .put(i64::from(x + tx), i64::from(y + ty), colour);
                }
            }
        }
        Ok(())
    }

    fn estimate_text_size<T: BackendTextStyle>(
        &self,
        text: &str,
        style: &T,
    ) -> Result<(u32, u32), DrawingErrorKind<CanvasError>> {
        let scale = font_scale(style.size());
        // A glyph's width of room after the text (legend boxes are sized by this).
        Ok((
            text_width_px(text, scale) + 2 * scale,
            GLYPH_HEIGHT_PX * scale,
        ))
    }
}

/// A line plot: one line per series, x and y from 0.
pub struct LinePlot<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: Vec<(&'a str, &'a [(f64, f64)])>,
}

impl LinePlot<'_> {
    /// Draws the plot on a new 960 × 540 canvas.
    pub fn draw(&self) -> Result<Canvas, PlotError> {
        let mut canvas = Canvas::new(WIDTH, HEIGHT, [255, 255, 255]);
        let root = CanvasBackend::new(&mut canvas).into_drawing_area();
        self.draw_on(&root)
            .map_err(|e| PlotError::Draw(e.to_string()))?;
        drop(root);
        Ok(canvas)
    }

    /// Draws the plot and writes it as a PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        write_png(path, &self.draw()?)?;
        Ok(())
    }

    fn draw_on(
        &self,
        root: &DrawingArea<CanvasBackend<'_>, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<CanvasError>> {
        let points = self.series.iter().flat_map(|(_, s)| s.iter());
        let (mut x_max, mut y_max) = (0.0f64, 0.0f64);
        for &(x, y) in points {
            if x.is_finite() && y.is_finite() {
                x_max = x_max.max(x);
                y_max = y_max.max(y);
            }
        }
        let x_max = if x_max > 0.0 { x_max } else { 1.0 };
        // Headroom for the legend in the upper left corner.
        let headroom = 1.1 + 0.05 * self.series.len() as f64;
        let y_max = if y_max > 0.0 { y_max * headroom } else { 1.0 };
        let mut chart = ChartBuilder::on(root)
            .caption(self.title, ("sans-serif", 16))
            .margin(20)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..x_max, 0.0..y_max)?;
        chart
            .configure_mesh()
            .x_desc(self.x_label)
            .y_desc(self.y_label)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 14))
            .light_line_style(RGBColor(240, 240, 240))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()?;
        for (i, (name, series)) in self.series.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    series
                        .iter()
                        .copied()
                        .filter(|(x, y)| x.is_finite() && y.is_finite()),
                    Color::stroke_width(&colour, 2),
                ))?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], Color::stroke_width(&colour, 2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn coloured(canvas: &Canvas, c: RGBColor) -> usize {
        canvas
            .rgb
            .chunks(3)
            .filter(|p| p == &[c.0, c.1, c.2])
            .count()
    }

    #[test]
    fn draws_each_series_in_its_colour_with_axes_and_labels() {
        let rising: Vec<(f64, f64)> = (0..20)
            .map(|i| (f64::from(i), f64::from(i) * 3.0))
            .collect();
        let flat: Vec<(f64, f64)> = (0..20).map(|i| (f64::from(i), 10.0)).collect();
        let plot = LinePlot {
            title: "rss over minutes",
            x_label: "minutes",
            y_label: "MiB",
            series: vec![("mapping", &rising), ("field", &flat)],
        };
        let canvas = plot.draw().expect("draws");
        assert_eq!((canvas.width, canvas.height), (WIDTH, HEIGHT));
        assert!(
            coloured(&canvas, COLOURS[0]) > 200,
            "the first series is drawn"
        );
        assert!(
            coloured(&canvas, COLOURS[1]) > 200,
            "the second series is drawn"
        );
        let black = coloured(&canvas, BLACK);
        assert!(black > 500, "axes, ticks and text ({black} black pixels)");
        // The rising series ends high on the right, the flat one stays low.
        let row_of_colour = |c: RGBColor| {
            (0..HEIGHT)
                .find(|&y| {
                    (0..WIDTH).any(|x| {
                        let i = 3 * (y * WIDTH + x) as usize;
                        canvas.rgb[i..i + 3] == [c.0, c.1, c.2]
                    })
                })
                .expect("drawn")
        };
        assert!(row_of_colour(COLOURS[0]) < row_of_colour(COLOURS[1]));
    }

    #[test]
    fn empty_and_non_finite_series_still_give_a_picture() {
        let odd = [(f64::NAN, 1.0), (1.0, f64::INFINITY)];
        let plot = LinePlot {
            title: "nothing yet",
            x_label: "s",
            y_label: "ms",
            series: vec![("none", &[]), ("odd", &odd)],
        };
        let canvas = plot.draw().expect("draws");
        assert!(coloured(&canvas, BLACK) > 100, "the axes are there");
    }
}
