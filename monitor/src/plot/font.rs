//! The embedded font and the text rasteriser: DejaVu Sans registered once under a private
//! family name, text measured with it, and caller-supplied text drawn glyph by glyph (see
//! [`TextRaster`] for why not with plotters' own text drawing).

use std::sync::OnceLock;

use plotters::style::{register_font, Color as _, FontDesc, FontFamily, FontStyle, RGBColor};

use super::draw::{Area, DrawResult};

/// Private font family name: registering under our own name means we never replace a font
/// some other part of the process registered as `"sans-serif"`.
const FONT_FAMILY: &str = "servo-loop-dejavu-sans";

/// Registers DejaVu Sans (regular + bold) exactly once per process; later calls only read the
/// cached outcome, so concurrent report writers do not race on plotters' font table.
pub(super) fn fonts_registered() -> bool {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    *REGISTERED.get_or_init(|| {
        let regular = register_font(FONT_FAMILY, FontStyle::Normal, dejavu::sans::regular());
        let bold = register_font(FONT_FAMILY, FontStyle::Bold, dejavu::sans::bold());
        regular.is_ok() && bold.is_ok()
    })
}

pub(super) fn font(size: f64, style: FontStyle) -> FontDesc<'static> {
    FontDesc::new(FontFamily::Name(FONT_FAMILY), size, style)
}

/// Pixel size of `text`; falls back to a generous estimate so a measuring failure can only
/// make a layout roomier, never crash it (the same font then fails loudly when drawing).
pub(super) fn text_size(font: &FontDesc<'_>, text: &str) -> (i32, i32) {
    match font.box_size(text) {
        Ok((w, h)) => (i32_from(w), i32_from(h)),
        Err(_) => {
            let size = font.get_size();
            ((text.chars().count() as f64 * size * 0.65) as i32, size as i32)
        }
    }
}

pub(super) fn i32_from(v: u32) -> i32 {
    i32::try_from(v).unwrap_or(i32::MAX)
}

/// Height of one line of `font` in our text rasters: the font's full ascent + descent.
pub(super) fn line_height(font: &FontDesc<'_>) -> i32 {
    font.get_size().ceil() as i32
}

/// Caller-supplied text (titles, axis captions, legend entries) rasterised glyph by glyph.
///
/// Why not plotters' text drawing: it starts every glyph's ink at the pen position, dropping
/// the side bearing. For ordinary letters that is a pixel or so, but combining marks (the
/// report writes estimates as `B̂` and `d̂₊`: base letter + U+0302, for which Unicode has no
/// precomposed form) carry all their offset in the bearing and land one letter too far right.
/// Here each glyph's ink is centred in its advance, and each combining mark is centred over,
/// and lifted clear of, its base letter.
#[derive(Debug, Default)]
pub(super) struct TextRaster {
    /// `(x, y, coverage)`; y = 0 is the top of the line box, x = 0 its left end.
    pub(super) pixels: Vec<(i32, i32, f32)>,
    pub(super) width: i32,
    pub(super) height: i32,
}

/// Unicode combining diacritical mark blocks.
fn is_combining(c: char) -> bool {
    matches!(u32::from(c), 0x0300..=0x036F | 0x1AB0..=0x1AFF | 0x1DC0..=0x1DFF | 0x20D0..=0x20FF | 0xFE20..=0xFE2F)
}

/// Coverage pixels of one glyph as plotters' ab_glyph backend lays it out at pen (0, 0):
/// ink starts at x = 0, the baseline is at y ≈ size / 2.
fn glyph_pixels(font: &FontDesc<'_>, c: char) -> Vec<(i32, i32, f32)> {
    let mut buf = [0u8; 4];
    let mut pixels = Vec::new();
    let drawn = font.draw(c.encode_utf8(&mut buf), (0, 0), |x, y, coverage| {
        if coverage > 0.0 {
            pixels.push((x, y, coverage));
        }
        Ok::<(), ()>(())
    });
    if drawn.is_err() {
        pixels.clear();
    }
    pixels
}

/// `(min_x, max_x, min_y, max_y)` of some pixels.
fn ink_box(pixels: &[(i32, i32, f32)]) -> Option<(i32, i32, i32, i32)> {
    pixels.iter().fold(None, |acc, &(x, y, _)| {
        Some(match acc {
            None => (x, x, y, y),
            Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
        })
    })
}

pub(super) fn rasterize(font: &FontDesc<'_>, text: &str) -> TextRaster {
    let size = font.get_size();
    // DejaVu's ascent is ~0.8 of the size; the baseline sits at size/2 in glyph pixels.
    let shift_down = (size * 0.3).round() as i32;
    let baseline = (size / 2.0) as i32 + shift_down;
    let gap = ((size * 0.08).round() as i32).max(1);
    let width_of = |s: &str| text_size(font, s).0;
    let mut raster = TextRaster { height: line_height(font), ..TextRaster::default() };
    let mut laid = String::new();
    // Centre x and ink top of the last base glyph (raster coordinates), for marks.
    let mut base: Option<(i32, i32)> = None;
    for c in text.chars() {
        let ink = glyph_pixels(font, c);
        let combining = is_combining(c);
        let Some((x0, x1, y0, y1)) = ink_box(&ink) else {
            if !combining {
                laid.push(c);
                base = None;
            }
            continue;
        };
        let (dx, dy) = if combining {
            let Some((centre, base_top)) = base else { continue };
            let mut dy = shift_down;
            let mark_bottom = y1 + dy;
            if mark_bottom < baseline && mark_bottom + gap > base_top {
                dy -= mark_bottom + gap - base_top;
            }
            base = Some((centre, base_top.min(y0 + dy)));
            (centre - (x0 + x1) / 2, dy)
        } else {
            let pen = width_of(&laid);
            laid.push(c);
            let advance = width_of(&laid) - pen;
            let dx = pen + (advance - (x1 - x0 + 1)) / 2 - x0;
            base = Some((dx + (x0 + x1) / 2, y0 + shift_down));
            (dx, shift_down)
        };
        raster.pixels.extend(ink.into_iter().map(|(x, y, v)| (x + dx, y + dy, v)));
    }
    raster.width = width_of(&laid);
    raster
}

/// Where a text raster goes: `origin` is the top-left of its line box, or for `rotated` text
/// (reading bottom to top, for y captions) the bottom-left.
pub(super) fn draw_raster<'a>(
    area: &Area<'a>,
    raster: &TextRaster,
    color: RGBColor,
    origin: (i32, i32),
    rotated: bool,
) -> DrawResult<'a> {
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (i32_from(w), i32_from(h));
    for &(x, y, coverage) in &raster.pixels {
        let (px, py) = if rotated { (origin.0 + y, origin.1 - x) } else { (origin.0 + x, origin.1 + y) };
        if px >= 0 && py >= 0 && px < w && py < h {
            area.draw_pixel((px, py), &color.mix(f64::from(coverage.min(1.0))))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn combining_marks_sit_over_their_letter() {
        assert!(fonts_registered());
        let f = font(14.0, FontStyle::Normal);
        let plain = rasterize(&f, "B");
        let hat = rasterize(&f, "B\u{302}");
        assert_eq!(plain.width, hat.width, "a combining mark has no advance");
        let (x0, x1, y0, _) = ink_box(&hat.pixels).expect("ink");
        let (_, _, plain_top, _) = ink_box(&plain.pixels).expect("ink");
        assert!(x0 >= 0 && x1 < hat.width, "mark inside the letter's box: {x0}..{x1} vs {}", hat.width);
        assert!(y0 < plain_top, "mark above the letter");
    }
}
