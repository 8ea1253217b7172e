//! Point labels that keep clear of each other, of the markers, error bars and
//! lines around them, and of the plot's edges.
//!
//! A [`Labeller`] works in backend pixels: the figure first reserves what must
//! stay visible (markers, bars, lines), then places each label at the first
//! side of its point, stepping outward, where the label overlaps nothing and
//! stays inside the plotting area.

use super::*;

/// A pixel rectangle: left, top, right, bottom (right and bottom exclusive).
#[derive(Clone, Copy, Debug)]
struct Rect {
    l: i32,
    t: i32,
    r: i32,
    b: i32,
}

impl Rect {
    fn overlaps(&self, o: &Rect) -> bool {
        self.l < o.r && o.l < self.r && self.t < o.b && o.t < self.b
    }
    fn inside(&self, o: &Rect) -> bool {
        self.l >= o.l && self.r <= o.r && self.t >= o.t && self.b <= o.b
    }
    fn shifted(self, dx: i32, dy: i32) -> Rect {
        Rect {
            l: self.l + dx,
            t: self.t + dy,
            r: self.r + dx,
            b: self.b + dy,
        }
    }
}

/// Where a label may sit around its point. `N` and `S` clear the point's error
/// bar; the others sit beside the marker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Side {
    E,
    W,
    N,
    S,
    NE,
    SE,
    NW,
    SW,
}

impl Side {
    /// The direction a label moves when its first spot is taken.
    fn outward(self) -> (i32, i32) {
        match self {
            Side::E => (1, 0),
            Side::W => (-1, 0),
            Side::N => (0, -1),
            Side::S => (0, 1),
            Side::NE => (1, -1),
            Side::SE => (1, 1),
            Side::NW => (-1, -1),
            Side::SW => (-1, 1),
        }
    }
}

/// Sides beside the marker first, then above and below: for points whose
/// error bars leave the sides free.
pub(super) const BESIDE: [Side; 8] = [
    Side::E,
    Side::W,
    Side::NE,
    Side::SE,
    Side::NW,
    Side::SW,
    Side::N,
    Side::S,
];

/// Gap between a label and what it labels, in pixels.
const GAP: i32 = 4;
/// How far a label moves outward per try, in pixels, and how many tries.
const STEP: i32 = 8;
const TRIES: i32 = 6;

pub(super) struct Labeller {
    plot: Rect,
    taken: Vec<Rect>,
    size: u32,
}

impl Labeller {
    /// A labeller for `chart`'s plotting area, labels in `size`-point text.
    pub(super) fn new<DB: DrawingBackend>(
        chart: &ChartContext<'_, DB, Cartesian>,
        size: u32,
    ) -> Labeller {
        let (x, y) = chart.plotting_area().get_pixel_range();
        Labeller {
            plot: Rect {
                l: x.start + 2,
                t: y.start + 2,
                r: x.end - 2,
                b: y.end - 2,
            },
            taken: Vec::new(),
            size,
        }
    }

    fn px<DB: DrawingBackend>(
        chart: &ChartContext<'_, DB, Cartesian>,
        p: (f64, f64),
    ) -> (i32, i32) {
        chart.backend_coord(&p)
    }

    /// Keeps labels off a round marker of radius `r` pixels at `p`.
    pub(super) fn marker<DB: DrawingBackend>(
        &mut self,
        chart: &ChartContext<'_, DB, Cartesian>,
        p: (f64, f64),
        r: i32,
    ) {
        let (x, y) = Self::px(chart, p);
        self.taken.push(Rect {
            l: x - r,
            t: y - r,
            r: x + r + 1,
            b: y + r + 1,
        });
    }

    /// Keeps labels off a vertical error bar from `lo` to `hi` at `x`, with
    /// caps `cap` data units either side.
    pub(super) fn bar<DB: DrawingBackend>(
        &mut self,
        chart: &ChartContext<'_, DB, Cartesian>,
        x: f64,
        (lo, hi): (f64, f64),
        cap: f64,
    ) {
        let (l, t) = Self::px(chart, (x - cap, hi));
        let (r, b) = Self::px(chart, (x + cap, lo));
        self.taken.push(Rect {
            l: l - 1,
            t: t - 1,
            r: r + 2,
            b: b + 2,
        });
    }

    /// Draws `text` by the point `p` (a marker of radius `r` pixels, with
    /// `bar` its error bar when it has one) at the first of `sides` where it
    /// overlaps nothing reserved or placed and stays inside the plot, moving
    /// outward step by step; with no such spot, at the spot with the fewest
    /// overlaps inside the plot.
    pub(super) fn place<DB: DrawingBackend>(
        &mut self,
        chart: &mut ChartContext<'_, DB, Cartesian>,
        p: (f64, f64),
        r: i32,
        bar: Option<(f64, f64)>,
        text: &str,
        sides: &[Side],
    ) -> std::result::Result<(), String> {
        let font = ("sans-serif", self.size).into_font();
        let (w, h) = font.box_size(text).map_err(e)?;
        let (w, h) = (w as i32, h as i32);
        // Bitmap text inks a little above its layout box: keep that free too.
        let rise = self.size as i32 / 5;
        let (x, y) = Self::px(chart, p);
        let (top, bottom) = bar.map_or((y - r, y + r), |(lo, hi)| {
            let (_, t) = Self::px(chart, (p.0, hi));
            let (_, b) = Self::px(chart, (p.0, lo));
            ((y - r).min(t), (y + r).max(b))
        });
        let at = |l: i32, t: i32| Rect {
            l,
            t,
            r: l + w,
            b: t + h + rise,
        };
        let first = |side: Side| match side {
            Side::E => at(x + r + GAP, y - (h + rise) / 2),
            Side::W => at(x - r - GAP - w, y - (h + rise) / 2),
            Side::N => at(x - w / 2, top - GAP - h - rise),
            Side::S => at(x - w / 2, bottom + GAP),
            Side::NE => at(x + r, y - r - h - rise),
            Side::SE => at(x + r, y + r),
            Side::NW => at(x - r - w, y - r - h - rise),
            Side::SW => at(x - r - w, y + r),
        };
        let overlaps = |spot: &Rect| self.taken.iter().filter(|o| o.overlaps(spot)).count();
        let mut best: Option<(usize, Rect)> = None;
        'search: for step in 0..TRIES {
            for &side in sides {
                let (dx, dy) = side.outward();
                let spot = first(side).shifted(dx * step * STEP, dy * step * STEP);
                if !spot.inside(&self.plot) {
                    continue;
                }
                let n = overlaps(&spot);
                if best.is_none_or(|(m, _)| n < m) {
                    best = Some((n, spot));
                }
                if n == 0 {
                    break 'search;
                }
            }
        }
        let spot = best.map_or_else(|| self.clamp(first(sides[0])), |(_, s)| s);
        self.taken.push(spot);
        // A light ground keeps gridlines from running through the text.
        let ground = [(spot.l - x - 1, spot.t - y), (spot.r - x + 1, spot.b - y)];
        chart
            .draw_series(std::iter::once(
                EmptyElement::at(p)
                    + Rectangle::new(ground, WHITE.mix(0.85).filled())
                    + Text::new(
                        text.to_string(),
                        (spot.l - x, spot.t + rise - y),
                        ("sans-serif", self.size),
                    ),
            ))
            .map_err(e)?;
        Ok(())
    }

    /// `spot` moved inside the plot.
    fn clamp(&self, spot: Rect) -> Rect {
        let dx = (self.plot.l - spot.l).max(0) + (self.plot.r - spot.r).min(0);
        let dy = (self.plot.t - spot.t).max(0) + (self.plot.b - spot.b).min(0);
        spot.shifted(dx, dy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crowded_labels_overlap_nothing_and_stay_in_the_plot() {
        super::super::font::register_for_tests();
        let (w, h) = SIZE;
        let mut buf = vec![255u8; (w * h * 3) as usize];
        let area = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let mut chart = cartesian(&area, "t", STANDARD, 0.0..1.0, 0.0..1.0).unwrap();
        // Five points within a few pixels of each other, with long bars, one
        // near the right edge and one on the floor.
        let points = [
            (0.40, 0.50, "first label"),
            (0.41, 0.52, "second label"),
            (0.42, 0.47, "third"),
            (0.40, 0.55, "fourth label, long"),
            (0.98, 0.70, "at the edge"),
            (0.02, 0.0, "on the floor"),
        ];
        let mut labels = Labeller::new(&chart, 14);
        for (x, y, _) in points {
            labels.marker(&chart, (x, y), 7);
            labels.bar(&chart, x, (y - 0.1, y + 0.1), 0.005);
        }
        let reserved = labels.taken.len();
        for (x, y, text) in points {
            labels
                .place(
                    &mut chart,
                    (x, y),
                    7,
                    Some((y - 0.1, y + 0.1)),
                    text,
                    &BESIDE,
                )
                .unwrap();
        }
        let placed = &labels.taken[reserved..];
        for (i, a) in placed.iter().enumerate() {
            assert!(a.inside(&labels.plot), "label {i} leaves the plot: {a:?}");
            for (j, b) in labels.taken.iter().enumerate() {
                if j != reserved + i {
                    assert!(!a.overlaps(b), "label {i} overlaps item {j}: {a:?} {b:?}");
                }
            }
        }
    }
}
