//! A top-down view of the tabletop for people: single frames and animated GIFs.
//!
//! Frames are drawn with `plotters` into an RGB buffer, then mapped onto a
//! fixed palette so a GIF needs no colour quantisation and every frame shows
//! the same colours. A lifted bowl is drawn larger the higher it is, the target
//! bowl has a gold ring, and the gripper's colour says which policy controls
//! it.

use plotters::prelude::*;

use crate::env::WorldError;
use crate::suite::{Kind, Pose, Referent, CABINET_BODY_OFFSET, DRAWER_REACH, TABLE_HALF};
use crate::tabletop::{Privileged, PLATE_RADIUS};

/// Pixels per metre.
pub const SCALE: f64 = 200.0;
/// Border around the table, pixels.
const MARGIN: i32 = 10;
/// Frame width, pixels.
pub const WIDTH: u32 = (2.0 * TABLE_HALF[0] * SCALE) as u32 + 2 * MARGIN as u32;
/// Frame height, pixels (including the progress bar).
pub const HEIGHT: u32 = (2.0 * TABLE_HALF[1] * SCALE) as u32 + 2 * MARGIN as u32 + 6;

/// Height of the key [`with_key`] adds below each frame, pixels.
pub const KEY_HEIGHT: u32 = 52;

/// Who controls the gripper in a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Controller {
    /// The primary (weak) policy, or the expert.
    Primary,
    /// The backup (strong) policy, after a handoff.
    Backup,
}

const FLOOR: RGBColor = RGBColor(58, 58, 64);
const TABLE: RGBColor = RGBColor(206, 172, 126);
const PLATE: RGBColor = RGBColor(246, 246, 240);
const RAMEKIN: RGBColor = RGBColor(226, 214, 190);
const COOKIE_BOX: RGBColor = RGBColor(196, 62, 48);
const STOVE: RGBColor = RGBColor(44, 44, 48);
const BURNER: RGBColor = RGBColor(150, 36, 30);
const CABINET: RGBColor = RGBColor(118, 78, 40);
const DRAWER: RGBColor = RGBColor(160, 112, 62);
const BOWL: RGBColor = RGBColor(18, 18, 18);
const TARGET_RING: RGBColor = RGBColor(255, 210, 0);
const PRIMARY: RGBColor = RGBColor(40, 112, 224);
const BACKUP: RGBColor = RGBColor(242, 140, 28);
const OUTLINE: RGBColor = RGBColor(90, 70, 50);
const PROGRESS: RGBColor = RGBColor(120, 200, 120);

const PALETTE: [RGBColor; 16] = [
    FLOOR,
    TABLE,
    PLATE,
    RAMEKIN,
    COOKIE_BOX,
    STOVE,
    BURNER,
    CABINET,
    DRAWER,
    BOWL,
    TARGET_RING,
    PRIMARY,
    BACKUP,
    OUTLINE,
    PROGRESS,
    WHITE,
];

/// One RGB frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB bytes.
    pub rgb: Vec<u8>,
}

fn px(x: f64, y: f64) -> (i32, i32) {
    (
        MARGIN + ((x + TABLE_HALF[0]) * SCALE).round() as i32,
        // Table +y points up the image.
        MARGIN + ((TABLE_HALF[1] - y) * SCALE).round() as i32,
    )
}

fn rotated_rect(cx: f64, cy: f64, yaw: f64, hx: f64, hy: f64) -> Vec<(i32, i32)> {
    let (c, s) = (yaw.cos(), yaw.sin());
    [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        .iter()
        .map(|(dx, dy)| px(cx + c * dx - s * dy, cy + s * dx + c * dy))
        .collect()
}

fn err(e: impl std::fmt::Display) -> WorldError {
    WorldError::Backend(format!("rendering: {e}"))
}

/// Draws the scene of `state`; `horizon` scales the progress bar.
pub fn frame(
    state: &Privileged,
    controller: Controller,
    horizon: usize,
) -> Result<Frame, WorldError> {
    let mut rgb = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&FLOOR).map_err(err)?;
        let (x0, y0) = px(-TABLE_HALF[0], TABLE_HALF[1]);
        let (x1, y1) = px(TABLE_HALF[0], -TABLE_HALF[1]);
        root.draw(&Rectangle::new([(x0, y0), (x1, y1)], TABLE.filled()))
            .map_err(err)?;
        let r = |m: f64| (m * SCALE).round() as i32;
        for o in &state.layout.objects {
            let Pose { x, y, yaw, .. } = o.pose;
            match o.kind {
                Kind::Referent(Referent::Ramekin) => {
                    root.draw(&Circle::new(px(x, y), r(0.04), RAMEKIN.filled()))
                        .map_err(err)?;
                    root.draw(&Circle::new(px(x, y), r(0.04), OUTLINE))
                        .map_err(err)?;
                }
                Kind::Referent(Referent::CookieBox) => {
                    root.draw(&Polygon::new(
                        rotated_rect(x, y, yaw, 0.05, 0.05),
                        COOKIE_BOX.filled(),
                    ))
                    .map_err(err)?;
                }
                Kind::Referent(Referent::Stove) => {
                    root.draw(&Polygon::new(
                        rotated_rect(x, y, yaw, 0.07, 0.07),
                        STOVE.filled(),
                    ))
                    .map_err(err)?;
                    root.draw(&Circle::new(px(x, y), r(0.045), BURNER))
                        .map_err(err)?;
                }
                Kind::Referent(Referent::WoodenCabinet) => {
                    let (c, s) = (yaw.cos(), yaw.sin());
                    let at = |d: f64| (x + d * c, y + d * s);
                    let (dx, dy) = at(DRAWER_REACH);
                    root.draw(&Polygon::new(
                        rotated_rect(dx, dy, yaw, 0.075, 0.075),
                        DRAWER.filled(),
                    ))
                    .map_err(err)?;
                    let (bx, by) = at(CABINET_BODY_OFFSET);
                    root.draw(&Polygon::new(
                        rotated_rect(bx, by, yaw, 0.075, 0.075),
                        CABINET.filled(),
                    ))
                    .map_err(err)?;
                }
                _ => {}
            }
        }
        let [px_, py_, _] = state.plate;
        root.draw(&Circle::new(
            px(px_ as f64, py_ as f64),
            r(PLATE_RADIUS as f64),
            PLATE.filled(),
        ))
        .map_err(err)?;
        root.draw(&Circle::new(
            px(px_ as f64, py_ as f64),
            r(PLATE_RADIUS as f64),
            OUTLINE,
        ))
        .map_err(err)?;
        // Lower objects first, so a lifted bowl covers what it passes over.
        let mut bowls = [(state.other, false), (state.target, true)];
        bowls.sort_by(|a, b| a.0 .0[2].total_cmp(&b.0 .0[2]));
        for ((c, _), target) in bowls {
            let lift = 1.0 + 1.5 * (c[2] as f64).max(0.0);
            let radius = r(crate::suite::BOWL_RADIUS * lift);
            let centre = px(c[0] as f64, c[1] as f64);
            root.draw(&Circle::new(centre, radius, BOWL.filled()))
                .map_err(err)?;
            if target {
                root.draw(&Circle::new(
                    centre,
                    radius,
                    ShapeStyle::from(&TARGET_RING).stroke_width(2),
                ))
                .map_err(err)?;
            }
        }
        // The gripper: two finger pads and a cross at the grip point.
        let colour = match controller {
            Controller::Primary => PRIMARY,
            Controller::Backup => BACKUP,
        };
        let [ex, ey, _] = state.ee;
        let half = state.finger_width as f64 / 2.0 + 0.005;
        for side in [-1.0, 1.0] {
            root.draw(&Polygon::new(
                rotated_rect(ex as f64 + side * half, ey as f64, 0.0, 0.006, 0.02),
                colour.filled(),
            ))
            .map_err(err)?;
        }
        let (cx, cy) = px(ex as f64, ey as f64);
        root.draw(&PathElement::new(
            vec![(cx - 4, cy), (cx + 4, cy)],
            colour.stroke_width(2),
        ))
        .map_err(err)?;
        root.draw(&PathElement::new(
            vec![(cx, cy - 4), (cx, cy + 4)],
            colour.stroke_width(2),
        ))
        .map_err(err)?;
        let done = (state.step as f64 / horizon.max(1) as f64).min(1.0);
        let bar_y = HEIGHT as i32 - 6;
        root.draw(&Rectangle::new(
            [(0, bar_y), ((done * WIDTH as f64) as i32, HEIGHT as i32)],
            PROGRESS.filled(),
        ))
        .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(Frame {
        width: WIDTH,
        height: HEIGHT,
        rgb,
    })
}

/// The frames with a key below each: what the gold ring, the two gripper
/// colours and the green bar mean, so that a GIF explains itself. `font` is a
/// TrueType font's bytes (the binary passes the report's figure font; this
/// crate embeds none); it is registered with plotters as `aegis-key`.
pub fn with_key(frames: &[Frame], font: &'static [u8]) -> Result<Vec<Frame>, WorldError> {
    plotters::style::register_font("aegis-key", plotters::style::FontStyle::Normal, font)
        .map_err(|_| err("the key's font does not load"))?;
    let mut key = vec![0u8; (WIDTH * KEY_HEIGHT * 3) as usize];
    {
        let area = BitMapBackend::with_buffer(&mut key, (WIDTH, KEY_HEIGHT)).into_drawing_area();
        area.fill(&FLOOR).map_err(err)?;
        let text = ("aegis-key", 10).into_font().color(&WHITE);
        let rows = [
            "target bowl (drawn larger when lifted)",
            "gripper under the primary (weak) policy",
            "gripper under the backup (strong) policy",
            "time elapsed in the episode",
        ];
        for (i, label) in rows.iter().enumerate() {
            let y = 2 + 12 * i as i32;
            let (cx, cy) = (MARGIN + 4, y + 6);
            match i {
                0 => {
                    area.draw(&Circle::new((cx, cy), 5, BOWL.filled()))
                        .map_err(err)?;
                    area.draw(&Circle::new(
                        (cx, cy),
                        5,
                        ShapeStyle::from(&TARGET_RING).stroke_width(2),
                    ))
                    .map_err(err)?;
                }
                1 | 2 => {
                    let c = if i == 1 { PRIMARY } else { BACKUP };
                    for dx in [-3, 3] {
                        area.draw(&Rectangle::new(
                            [(cx + dx - 1, cy - 4), (cx + dx + 1, cy + 4)],
                            c.filled(),
                        ))
                        .map_err(err)?;
                    }
                }
                _ => {
                    area.draw(&Rectangle::new(
                        [(cx - 5, cy - 2), (cx + 5, cy + 2)],
                        PROGRESS.filled(),
                    ))
                    .map_err(err)?;
                }
            }
            area.draw(&Text::new(*label, (MARGIN + 14, y), text.clone()))
                .map_err(err)?;
        }
        area.present().map_err(err)?;
    }
    frames
        .iter()
        .map(|f| {
            if f.width != WIDTH {
                return Err(WorldError::Config(format!(
                    "a key fits frames {WIDTH} px wide, not {}",
                    f.width
                )));
            }
            let mut rgb = f.rgb.clone();
            rgb.extend_from_slice(&key);
            Ok(Frame {
                width: f.width,
                height: f.height + KEY_HEIGHT,
                rgb,
            })
        })
        .collect()
}

fn nearest(rgb: [u8; 3]) -> u8 {
    let d = |c: &RGBColor| {
        let e = [
            c.0 as i32 - rgb[0] as i32,
            c.1 as i32 - rgb[1] as i32,
            c.2 as i32 - rgb[2] as i32,
        ];
        e.iter().map(|v| v * v).sum::<i32>()
    };
    (0..PALETTE.len())
        .min_by_key(|&i| d(&PALETTE[i]))
        .expect("palette is not empty") as u8
}

/// Encodes frames as a looping GIF, `delay_cs` hundredths of a second apart.
pub fn gif(frames: &[Frame], delay_cs: u16) -> Result<Vec<u8>, WorldError> {
    let first = frames
        .first()
        .ok_or_else(|| WorldError::Config("a GIF needs at least one frame".into()))?;
    let palette: Vec<u8> = PALETTE.iter().flat_map(|c| [c.0, c.1, c.2]).collect();
    let mut out = Vec::new();
    {
        let mut enc =
            gif::Encoder::new(&mut out, first.width as u16, first.height as u16, &palette)
                .map_err(err)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(err)?;
        let mut cache = std::collections::HashMap::new();
        for f in frames {
            if (f.width, f.height) != (first.width, first.height) {
                return Err(WorldError::Config(format!(
                    "GIF frames must share one size: {}×{} then {}×{}",
                    first.width, first.height, f.width, f.height
                )));
            }
            let indices: Vec<u8> = f
                .rgb
                .chunks_exact(3)
                .map(|p| {
                    let key = [p[0], p[1], p[2]];
                    *cache.entry(key).or_insert_with(|| nearest(key))
                })
                .collect();
            let mut frame =
                gif::Frame::from_indexed_pixels(f.width as u16, f.height as u16, indices, None);
            frame.delay = delay_cs;
            enc.write_frame(&frame).map_err(err)?;
        }
    }
    Ok(out)
}
