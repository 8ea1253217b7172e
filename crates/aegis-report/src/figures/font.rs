//! The embedded font, adjusted for plotters' bitmap text.
//!
//! plotters 0.3.7 draws each glyph of bitmap text (its `ab_glyph` backend,
//! `FontDataInternal::draw`) with the glyph's ink box at the pen position: it
//! drops the box's left edge (`px_bounds().min.x`), which is the glyph's left
//! side bearing. Every glyph then sits its bearing too far left, so the gaps
//! between letters vary with the letters (`cooki e_box`, `D r andom`). SVG text
//! is laid out by the viewer and is not affected.
//!
//! The ink box comes from the outline's points (ttf-parser ignores the `glyf`
//! header's box), so [`pin_origin`] gives every simple glyph whose ink starts
//! right of the origin one more contour: a single on-curve point at (0, 0). That
//! contour inks nothing (it is a zero-length line), but the box then starts at
//! x = 0 and plotters' placement becomes the true one. Composite glyphs take
//! the point from their components. Glyphs that ink left of the origin (a few,
//! such as `j`) stay as they are, one or two pixels right of their place.

use super::layout::FONT;

/// Reads a big-endian `u16` at `at`.
fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_be_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

/// Reads a big-endian `u32` at `at`.
fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_be_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// The `(offset, length)` of the table `tag` in the font `b`.
fn table(b: &[u8], tag: &[u8; 4]) -> Option<(usize, usize)> {
    let n = u16_at(b, 4)? as usize;
    (0..n).find_map(|i| {
        let rec = 12 + 16 * i;
        (b.get(rec..rec + 4)? == tag)
            .then(|| Some((u32_at(b, rec + 8)? as usize, u32_at(b, rec + 12)? as usize)))?
    })
}

/// One simple glyph with a single-point contour at the origin put first; the
/// glyph's hinting instructions, which number its points, are dropped.
fn with_origin(g: &[u8]) -> Option<Vec<u8>> {
    let contours = u16_at(g, 0)? as usize;
    let ends = 10;
    let instructions = u16_at(g, ends + 2 * contours)? as usize;
    let points = ends + 2 * contours + 2 + instructions;
    g.get(points..)?;
    let mut out = Vec::with_capacity(g.len() + 3);
    out.extend_from_slice(&(contours as u16 + 1).to_be_bytes());
    // The header's box, widened to the origin (ttf-parser recomputes it anyway).
    for k in [2, 4, 6, 8] {
        let v = u16_at(g, k)? as i16;
        let v = if k < 6 { v.min(0) } else { v.max(0) };
        out.extend_from_slice(&v.to_be_bytes());
    }
    out.extend_from_slice(&0u16.to_be_bytes());
    for c in 0..contours {
        let end = u16_at(g, ends + 2 * c)?.checked_add(1)?;
        out.extend_from_slice(&end.to_be_bytes());
    }
    out.extend_from_slice(&0u16.to_be_bytes());
    // The new point's flag: on the curve, x and y the same as the start (0, 0),
    // so it adds no coordinate bytes and the old first point's deltas still
    // count from (0, 0).
    out.push(0x31);
    out.extend_from_slice(&g[points..]);
    Some(out)
}

/// The font `b` with every simple glyph that inks right of the origin pinned
/// to it (see the module's notes), as a long-`loca` font with the same other
/// tables; `None` when `b` is not a `glyf` font this can read.
pub(super) fn pin_origin(b: &[u8]) -> Option<Vec<u8>> {
    let (head, _) = table(b, b"head")?;
    let (maxp, _) = table(b, b"maxp")?;
    let (loca, _) = table(b, b"loca")?;
    let (glyf, glyf_len) = table(b, b"glyf")?;
    let glyphs = u16_at(b, maxp + 4)? as usize;
    let long = u16_at(b, head + 50)? == 1;
    let offset = |i: usize| -> Option<usize> {
        if long {
            Some(u32_at(b, loca + 4 * i)? as usize)
        } else {
            Some(2 * u16_at(b, loca + 2 * i)? as usize)
        }
    };
    let mut new_glyf = Vec::with_capacity(glyf_len + 4 * glyphs);
    let mut new_loca = Vec::with_capacity(4 * (glyphs + 1));
    for i in 0..glyphs {
        let (start, end) = (offset(i)?, offset(i + 1)?);
        let g = b.get(glyf + start..glyf + end)?;
        new_loca.extend_from_slice(&(new_glyf.len() as u32).to_be_bytes());
        let simple = g.len() >= 10 && (u16_at(g, 0)? as i16) > 0;
        if simple && (u16_at(g, 2)? as i16) > 0 {
            new_glyf.extend(with_origin(g)?);
        } else {
            new_glyf.extend_from_slice(g);
        }
        while new_glyf.len() % 4 != 0 {
            new_glyf.push(0);
        }
    }
    new_loca.extend_from_slice(&(new_glyf.len() as u32).to_be_bytes());
    // Rebuild the file: same table directory, tables laid out anew, 4-aligned.
    let n = u16_at(b, 4)? as usize;
    let mut out = b.get(..12 + 16 * n)?.to_vec();
    for i in 0..n {
        let rec = 12 + 16 * i;
        let tag: [u8; 4] = b.get(rec..rec + 4)?.try_into().ok()?;
        let (off, len) = (u32_at(b, rec + 8)? as usize, u32_at(b, rec + 12)? as usize);
        let mut data = match &tag {
            b"glyf" => new_glyf.clone(),
            b"loca" => new_loca.clone(),
            _ => b.get(off..off + len)?.to_vec(),
        };
        if &tag == b"head" {
            // Long `loca` offsets from now on; the file checksum is left stale.
            data.get_mut(50..52)?.copy_from_slice(&1u16.to_be_bytes());
        }
        let at = out.len() as u32;
        let sum = data
            .chunks(4)
            .map(|c| {
                let mut w = [0u8; 4];
                w[..c.len()].copy_from_slice(c);
                u32::from_be_bytes(w)
            })
            .fold(0u32, u32::wrapping_add);
        out[rec + 4..rec + 8].copy_from_slice(&sum.to_be_bytes());
        out[rec + 8..rec + 12].copy_from_slice(&at.to_be_bytes());
        out[rec + 12..rec + 16].copy_from_slice(&(data.len() as u32).to_be_bytes());
        out.extend_from_slice(&data);
        while out.len() % 4 != 0 {
            out.push(0);
        }
    }
    Some(out)
}

/// The font the figures register: the embedded DejaVu Sans with
/// [`pin_origin`] applied, made once per process (the unchanged font should
/// that ever fail; a test checks it does not).
pub(super) fn figure_font() -> &'static [u8] {
    static PINNED: std::sync::OnceLock<&'static [u8]> = std::sync::OnceLock::new();
    PINNED.get_or_init(|| pin_origin(FONT).map_or(FONT, |b| Box::leak(b.into_boxed_slice())))
}

/// Registers the figure font as `sans-serif`, for tests that draw text.
#[cfg(test)]
pub(super) fn register_for_tests() {
    plotters::style::register_font(
        "sans-serif",
        plotters::style::FontStyle::Normal,
        figure_font(),
    )
    .ok()
    .expect("the figure font loads");
}

#[cfg(test)]
mod tests {
    use plotters::prelude::*;
    use plotters::style::{register_font, FontStyle};

    use super::*;

    /// The leftmost inked column of `text` drawn at x = 10 in the family `family`.
    fn first_ink(family: &str, text: &str) -> usize {
        let (w, h) = (120usize, 60usize);
        let mut buf = vec![255u8; w * h * 3];
        {
            let area =
                BitMapBackend::with_buffer(&mut buf, (w as u32, h as u32)).into_drawing_area();
            area.draw(&Text::new(text, (10, 10), (family, 40))).unwrap();
        }
        (0..w)
            .find(|&x| (0..h).any(|y| buf[(y * w + x) * 3] < 128))
            .expect("some ink")
    }

    #[test]
    fn pinned_glyphs_keep_their_left_bearing() {
        let pinned = figure_font();
        assert_ne!(pinned.as_ptr(), FONT.as_ptr(), "the font was adjusted");
        register_font("test-raw", FontStyle::Normal, FONT)
            .ok()
            .unwrap();
        register_font("test-pinned", FontStyle::Normal, pinned)
            .ok()
            .unwrap();
        // DejaVu Sans's `i` has a left bearing of about 3 px at 40 px; plotters
        // drops it for the raw font and keeps it for the pinned one.
        let (raw, kept) = (first_ink("test-raw", "i"), first_ink("test-pinned", "i"));
        assert!(raw <= 11, "raw `i` inks from x = {raw}");
        assert!(
            kept >= raw + 2,
            "pinned `i` inks from x = {kept}, raw from {raw}"
        );
        // Advances are unchanged, so text measures the same (SVG layout too).
        for text in ["cookie_box", "D random", "α = 0.15"] {
            let size = |f: &str| (f, 15).into_font().box_size(text).unwrap();
            assert_eq!(size("test-raw"), size("test-pinned"), "{text}");
        }
    }
}
