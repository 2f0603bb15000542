//! Bird's-eye-view pictures of a scene in `map`: a [`BevCanvas`] over a world
//! rectangle with drawing primitives (anti-aliased paths by `tiny-skia`, bitmap text by
//! `font8x8`, so there are no font files to ship), and layer functions that draw the
//! messages of a bag on it: the vector map ([`draw_vector_map`]), LiDAR points
//! ([`BevCanvas::draw_points`]), ground-truth boxes ([`draw_ground_truth`]), agents
//! ([`draw_agent_marker`]), the ego's evaluation range ([`draw_eval_range`]), a legend
//! and a title. Detections and predicted trajectories go on top with
//! [`BevCanvas::draw_box_styled`] and [`BevCanvas::draw_trajectory`].
//!
//! `v2xpnp render` (`cli/src/cmd/render.rs`) composes these layers for one instant
//! of a bag, the demo for its output. Owns drawing only: no bag reading, no model.
//! Must not depend on: tch, a transport, the bag format.
//!
//! ```
//! use v2xpnp_render::{palette, BevCanvas};
//!
//! let mut canvas = BevCanvas::new([0.0, 0.0], [20.0, 10.0], 4.0, palette::BACKGROUND)?;
//! assert_eq!((canvas.width(), canvas.height()), (160, 80));
//! canvas.draw_box([0.0, 0.0], 0.3, 4.5, 1.9, palette::VEHICLE, Some("17"));
//! let png = canvas.encode_png()?;
//! assert!(png.starts_with(b"\x89PNG"));
//! # Ok::<(), anyhow::Error>(())
//! ```

use std::path::Path;

use anyhow::{bail, Context as _, Result};
use tiny_skia::{
    FillRule, LineCap, LineJoin, Paint, PathBuilder, Pixmap, PremultipliedColorU8, Stroke,
    StrokeDash, Transform,
};
use v2xpnp_msgs::v2xpnp_msgs::{GroundTruth, GroundTruthObject, Polyline, VectorMap};
use v2xpnp_vocab::AgentType;

/// Largest picture side, pixels (a guard against a typo in the extent or scale).
pub const MAX_SIDE_PX: u32 = 16_384;

/// An sRGB colour with straight (not premultiplied) alpha.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgba {
    /// Red.
    pub r: u8,
    /// Green.
    pub g: u8,
    /// Blue.
    pub b: u8,
    /// Opacity, 255 opaque.
    pub a: u8,
}

impl Rgba {
    /// An opaque colour.
    pub const fn rgb(r: u8, g: u8, b: u8) -> Self {
        Self { r, g, b, a: 255 }
    }

    /// The same colour with opacity `alpha` (0..=1).
    pub fn with_alpha(self, alpha: f32) -> Self {
        Self {
            a: (alpha.clamp(0.0, 1.0) * 255.0).round() as u8,
            ..self
        }
    }

    fn paint(self) -> Paint<'static> {
        let mut paint = Paint::default();
        paint.set_color_rgba8(self.r, self.g, self.b, self.a);
        paint.anti_alias = true;
        paint
    }
}

/// The colours of the pictures: a dark background, the Okabe-Ito palette (readable
/// with the common colour-vision deficiencies) for the agents, and light neutral
/// colours for the map and the boxes.
pub mod palette {
    use super::Rgba;

    /// Background.
    pub const BACKGROUND: Rgba = Rgba::rgb(18, 20, 26);
    /// One colour per agent, in agent order (Okabe-Ito: orange, sky blue, bluish
    /// green, reddish purple, blue, vermillion; yellow is kept for VRU boxes).
    pub const AGENTS: [Rgba; 6] = [
        Rgba::rgb(230, 159, 0),
        Rgba::rgb(86, 180, 233),
        Rgba::rgb(0, 158, 115),
        Rgba::rgb(204, 121, 167),
        Rgba::rgb(0, 114, 178),
        Rgba::rgb(213, 94, 0),
    ];
    /// Text.
    pub const TEXT: Rgba = Rgba::rgb(232, 232, 236);
    /// Secondary text.
    pub const SUBTLE_TEXT: Rgba = Rgba::rgb(170, 172, 180);
    /// Halo behind text.
    pub const HALO: Rgba = Rgba::rgb(0, 0, 0);
    /// Moving (or movable) vehicles: car, van, truck, concrete truck, bus.
    pub const VEHICLE: Rgba = Rgba::rgb(245, 245, 245);
    /// Vulnerable road users: pedestrians, bicycles, scooters, motorcycles.
    pub const VRU: Rgba = Rgba::rgb(240, 228, 66);
    /// Static objects: parked vehicles, barriers.
    pub const STATIC: Rgba = Rgba::rgb(150, 150, 158);
    /// The ego's evaluation range.
    pub const EVAL_RANGE: Rgba = Rgba::rgb(120, 200, 255);
    /// Driving-lane centrelines.
    pub const LANE_CENTER: Rgba = Rgba::rgb(92, 96, 108);
    /// Road boundaries.
    pub const LANE_BOUNDARY: Rgba = Rgba::rgb(165, 168, 180);
    /// Sidewalks.
    pub const SIDEWALK: Rgba = Rgba::rgb(120, 104, 84);
    /// Shoulders.
    pub const SHOULDER: Rgba = Rgba::rgb(110, 110, 96);
    /// Parking lanes.
    pub const PARKING: Rgba = Rgba::rgb(70, 100, 150);
    /// Crosswalks.
    pub const CROSSWALK: Rgba = Rgba::rgb(200, 200, 205);
    /// Legend and title panels.
    pub const PANEL: Rgba = Rgba {
        r: 0,
        g: 0,
        b: 0,
        a: 170,
    };

    /// The colour of the agent at `index` (the palette repeats past its end).
    pub fn agent(index: usize) -> Rgba {
        AGENTS[index % AGENTS.len()]
    }
}

/// How a box is outlined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxStyle {
    /// Outline colour.
    pub color: Rgba,
    /// Outline width, pixels.
    pub width_px: f32,
    /// Dashed outline.
    pub dashed: bool,
    /// Fill, if any.
    pub fill: Option<Rgba>,
    /// A tick from the centre to the middle of the front edge.
    pub heading_tick: bool,
}

impl BoxStyle {
    /// A solid 1.5 px outline with a heading tick.
    pub fn outline(color: Rgba) -> Self {
        Self {
            color,
            width_px: 1.5,
            dashed: false,
            fill: None,
            heading_tick: true,
        }
    }
}

/// A symbol in the legend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LegendSymbol {
    /// A filled dot (point colours).
    Dot,
    /// A CAV triangle.
    Triangle,
    /// An RSU square.
    Square,
    /// A box outline.
    Box,
    /// A dashed box outline.
    DashedBox,
    /// A line.
    Line,
}

/// One row of the legend.
#[derive(Debug, Clone, PartialEq)]
pub struct LegendEntry {
    /// Its symbol.
    pub symbol: LegendSymbol,
    /// The symbol's colour.
    pub color: Rgba,
    /// Its text.
    pub text: String,
}

impl LegendEntry {
    /// An entry.
    pub fn new(symbol: LegendSymbol, color: Rgba, text: impl Into<String>) -> Self {
        Self {
            symbol,
            color,
            text: text.into(),
        }
    }
}

/// A picture of the world rectangle `center ± half_extent` (metres in `map`), x to the
/// right and y up, at `px_per_m` pixels per metre.
#[derive(Debug, Clone)]
pub struct BevCanvas {
    pixmap: Pixmap,
    center_m: [f64; 2],
    half_extent_m: [f64; 2],
    px_per_m: f64,
    top_reserved_px: f32,
}

/// Width of one glyph of [`BevCanvas::draw_text`] at scale 1, pixels (the height too).
pub const GLYPH_PX: u32 = 8;

fn glyph(c: char) -> [u8; 8] {
    let table = &font8x8::legacy::BASIC_LEGACY;
    table
        .get(c as usize)
        .copied()
        .unwrap_or(table[usize::from(b'?')])
}

impl BevCanvas {
    /// A canvas filled with `background`. Fails for a non-positive or non-finite
    /// extent or scale, or a side over [`MAX_SIDE_PX`].
    pub fn new(
        center_m: [f64; 2],
        half_extent_m: [f64; 2],
        px_per_m: f64,
        background: Rgba,
    ) -> Result<Self> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(half_extent_m[0]) && ok(half_extent_m[1]) && ok(px_per_m)) {
            bail!(
                "a canvas needs a positive extent and scale, got half extent {:?} m at {px_per_m} px/m",
                half_extent_m
            );
        }
        if !(center_m[0].is_finite() && center_m[1].is_finite()) {
            bail!("the canvas centre must be finite, got {center_m:?}");
        }
        let side = |h: f64| (2.0 * h * px_per_m).round();
        let (w, h) = (side(half_extent_m[0]), side(half_extent_m[1]));
        if w < 1.0 || h < 1.0 || w > f64::from(MAX_SIDE_PX) || h > f64::from(MAX_SIDE_PX) {
            bail!("a {w} x {h} px picture is outside 1..={MAX_SIDE_PX} px per side");
        }
        let mut pixmap = Pixmap::new(w as u32, h as u32)
            .with_context(|| format!("cannot allocate a {w} x {h} px picture"))?;
        pixmap.fill(tiny_skia::Color::from_rgba8(
            background.r,
            background.g,
            background.b,
            background.a,
        ));
        Ok(Self {
            pixmap,
            center_m,
            half_extent_m,
            px_per_m,
            top_reserved_px: 0.0,
        })
    }

    /// Width, pixels.
    pub fn width(&self) -> u32 {
        self.pixmap.width()
    }

    /// Height, pixels.
    pub fn height(&self) -> u32 {
        self.pixmap.height()
    }

    /// Pixels per metre.
    pub fn px_per_m(&self) -> f64 {
        self.px_per_m
    }

    /// Centre of the view in `map`, metres.
    pub fn center_m(&self) -> [f64; 2] {
        self.center_m
    }

    /// Half extent of the view, metres.
    pub fn half_extent_m(&self) -> [f64; 2] {
        self.half_extent_m
    }

    /// The pixel position (x right, y down, continuous) of a point of `map`.
    pub fn to_px(&self, xy_m: [f64; 2]) -> [f32; 2] {
        let x = (xy_m[0] - self.center_m[0] + self.half_extent_m[0]) * self.px_per_m;
        let y = (self.center_m[1] + self.half_extent_m[1] - xy_m[1]) * self.px_per_m;
        [x as f32, y as f32]
    }

    /// The point of `map` at a pixel position.
    pub fn to_map(&self, xy_px: [f32; 2]) -> [f64; 2] {
        [
            f64::from(xy_px[0]) / self.px_per_m + self.center_m[0] - self.half_extent_m[0],
            self.center_m[1] + self.half_extent_m[1] - f64::from(xy_px[1]) / self.px_per_m,
        ]
    }

    /// Whether a point of `map` lies within the view, with a margin in metres.
    pub fn contains(&self, xy_m: [f64; 2], margin_m: f64) -> bool {
        (xy_m[0] - self.center_m[0]).abs() <= self.half_extent_m[0] + margin_m
            && (xy_m[1] - self.center_m[1]).abs() <= self.half_extent_m[1] + margin_m
    }

    /// The colour of pixel `(x, y)` (straight alpha), `None` outside.
    pub fn pixel(&self, x: u32, y: u32) -> Option<Rgba> {
        let c = self.pixmap.pixel(x, y)?.demultiply();
        Some(Rgba {
            r: c.red(),
            g: c.green(),
            b: c.blue(),
            a: c.alpha(),
        })
    }

    /// The underlying pixmap, for drawing beyond these primitives.
    pub fn pixmap_mut(&mut self) -> &mut Pixmap {
        &mut self.pixmap
    }

    /// The picture as PNG bytes.
    pub fn encode_png(&self) -> Result<Vec<u8>> {
        self.pixmap.encode_png().context("cannot encode the PNG")
    }

    /// Writes the picture as a PNG file.
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let bytes = self.encode_png()?;
        std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
    }

    fn stroke_px(&mut self, path: &tiny_skia::Path, color: Rgba, width_px: f32, dash: Option<f32>) {
        let mut stroke = Stroke {
            width: width_px.max(0.1),
            line_cap: LineCap::Butt,
            line_join: LineJoin::Round,
            ..Stroke::default()
        };
        if let Some(d) = dash {
            stroke.dash = StrokeDash::new(vec![d, d], 0.0);
        }
        self.pixmap
            .stroke_path(path, &color.paint(), &stroke, Transform::identity(), None);
    }

    fn fill_px(&mut self, path: &tiny_skia::Path, color: Rgba) {
        self.pixmap.fill_path(
            path,
            &color.paint(),
            FillRule::Winding,
            Transform::identity(),
            None,
        );
    }

    fn path_px(points_px: &[[f32; 2]], close: bool) -> Option<tiny_skia::Path> {
        let (first, rest) = points_px.split_first()?;
        let mut pb = PathBuilder::new();
        pb.move_to(first[0], first[1]);
        for p in rest {
            pb.line_to(p[0], p[1]);
        }
        if close {
            pb.close();
        }
        pb.finish()
    }

    fn path_m(&self, points_m: &[[f64; 2]], close: bool) -> Option<tiny_skia::Path> {
        let px: Vec<[f32; 2]> = points_m.iter().map(|&p| self.to_px(p)).collect();
        Self::path_px(&px, close)
    }

    /// A polyline through `points_m` (`map`, metres), `width_px` wide; `dashed` gives
    /// dashes of three line widths (at least 4 px).
    pub fn draw_polyline(
        &mut self,
        points_m: &[[f64; 2]],
        color: Rgba,
        width_px: f32,
        dashed: bool,
    ) {
        if let Some(path) = self.path_m(points_m, false) {
            let dash = dashed.then_some((3.0 * width_px).max(4.0));
            self.stroke_px(&path, color, width_px, dash);
        }
    }

    /// A closed polygon in `map`: filled with `fill` and/or outlined with
    /// `stroke = (colour, width px)`.
    pub fn draw_polygon(
        &mut self,
        points_m: &[[f64; 2]],
        fill: Option<Rgba>,
        stroke: Option<(Rgba, f32)>,
    ) {
        if let Some(path) = self.path_m(points_m, true) {
            if let Some(f) = fill {
                self.fill_px(&path, f);
            }
            if let Some((c, w)) = stroke {
                self.stroke_px(&path, c, w, None);
            }
        }
    }

    /// Dots at `xy_m` (`map`, metres). A radius under 1.5 px splats squares of
    /// `max(1, 2 * radius)` pixels straight into the picture (fast for clouds of a
    /// million points; a low alpha makes dense regions brighter); larger radii draw
    /// anti-aliased circles.
    pub fn draw_points(&mut self, xy_m: &[[f32; 2]], color: Rgba, radius_px: f32) {
        if radius_px >= 1.5 {
            let mut pb = PathBuilder::new();
            for p in xy_m {
                let q = self.to_px([f64::from(p[0]), f64::from(p[1])]);
                pb.push_circle(q[0], q[1], radius_px);
            }
            if let Some(path) = pb.finish() {
                self.fill_px(&path, color);
            }
            return;
        }
        let side = (2.0 * radius_px).round().max(1.0) as i64;
        let half = (side as f32 - 1.0) * 0.5;
        let (sx, sy) = (
            self.center_m[0] - self.half_extent_m[0],
            self.center_m[1] + self.half_extent_m[1],
        );
        let ppm = self.px_per_m;
        for p in xy_m {
            let x = ((f64::from(p[0]) - sx) * ppm) as f32 - half;
            let y = ((sy - f64::from(p[1])) * ppm) as f32 - half;
            if x.is_finite() && y.is_finite() {
                self.blend_rect(x.floor() as i64, y.floor() as i64, side, side, color);
            }
        }
    }

    /// The pixels that at least one of `xy_m` falls in, each blended once with
    /// `color`: coverage that does not saturate where points are dense (the ground
    /// next to a sensor). Returns how many pixels were covered.
    pub fn draw_coverage(&mut self, xy_m: &[[f32; 2]], color: Rgba) -> usize {
        let (w, h) = (self.width() as usize, self.height() as usize);
        let mut hit = vec![false; w * h];
        let (sx, sy) = (
            self.center_m[0] - self.half_extent_m[0],
            self.center_m[1] + self.half_extent_m[1],
        );
        for p in xy_m {
            let x = ((f64::from(p[0]) - sx) * self.px_per_m).floor();
            let y = ((sy - f64::from(p[1])) * self.px_per_m).floor();
            if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                hit[y as usize * w + x as usize] = true;
            }
        }
        let mut covered = 0;
        for (i, _) in hit.iter().enumerate().filter(|(_, h)| **h) {
            self.blend_rect((i % w) as i64, (i / w) as i64, 1, 1, color);
            covered += 1;
        }
        covered
    }

    /// Blends `color` over the pixel rectangle at `(x, y)` of `w x h` pixels (clipped).
    pub fn blend_rect(&mut self, x: i64, y: i64, w: i64, h: i64, color: Rgba) {
        let (width, height) = (i64::from(self.width()), i64::from(self.height()));
        let (x0, y0) = (x.max(0), y.max(0));
        let (x1, y1) = ((x + w).min(width), (y + h).min(height));
        if x0 >= x1 || y0 >= y1 || color.a == 0 {
            return;
        }
        let a = u32::from(color.a);
        let pm = |c: u8| ((u32::from(c) * a + 127) / 255) as u8;
        let (sr, sg, sb) = (pm(color.r), pm(color.g), pm(color.b));
        let inv = 255 - a;
        let blend = |s: u8, d: u8| (u32::from(s) + (u32::from(d) * inv + 127) / 255).min(255) as u8;
        let pixels = self.pixmap.pixels_mut();
        for yy in y0..y1 {
            let row = (yy * width) as usize;
            for xx in x0..x1 {
                let d = pixels[row + xx as usize];
                let out_a = blend(color.a, d.alpha());
                let out = PremultipliedColorU8::from_rgba(
                    blend(sr, d.red()).min(out_a),
                    blend(sg, d.green()).min(out_a),
                    blend(sb, d.blue()).min(out_a),
                    out_a,
                );
                if let Some(out) = out {
                    pixels[row + xx as usize] = out;
                }
            }
        }
    }

    /// Text in the 8x8 bitmap font (ASCII; others print as `?`), its top-left corner
    /// at `xy_px`, each font pixel `scale x scale` pixels.
    pub fn draw_text(&mut self, xy_px: [f32; 2], text: &str, color: Rgba, scale: u32) {
        let s = i64::from(scale.max(1));
        let mut x0 = xy_px[0].round() as i64;
        let y0 = xy_px[1].round() as i64;
        for c in text.chars() {
            for (row, bits) in glyph(c).iter().enumerate() {
                let mut col = 0i64;
                while col < 8 {
                    if bits >> col & 1 == 1 {
                        // Merge a run of set bits into one rectangle.
                        let start = col;
                        while col < 8 && bits >> col & 1 == 1 {
                            col += 1;
                        }
                        self.blend_rect(
                            x0 + start * s,
                            y0 + row as i64 * s,
                            (col - start) * s,
                            s,
                            color,
                        );
                    } else {
                        col += 1;
                    }
                }
            }
            x0 += 8 * s;
        }
    }

    /// Size of `text` drawn by [`draw_text`](Self::draw_text), pixels.
    pub fn text_size_px(text: &str, scale: u32) -> [u32; 2] {
        let s = scale.max(1);
        [text.chars().count() as u32 * GLYPH_PX * s, GLYPH_PX * s]
    }

    /// Text with a one-pixel dark halo, legible over points and lines.
    pub fn draw_label(&mut self, xy_px: [f32; 2], text: &str, color: Rgba, scale: u32) {
        let halo = palette::HALO.with_alpha(0.85);
        for (dx, dy) in [
            (-1.0, 0.0),
            (1.0, 0.0),
            (0.0, -1.0),
            (0.0, 1.0),
            (-1.0, -1.0),
            (1.0, 1.0),
            (-1.0, 1.0),
            (1.0, -1.0),
        ] {
            self.draw_text([xy_px[0] + dx, xy_px[1] + dy], text, halo, scale);
        }
        self.draw_text(xy_px, text, color, scale);
    }

    /// A label centred horizontally on `xy_m` with its bottom `gap_px` above it.
    pub fn draw_label_above(
        &mut self,
        xy_m: [f64; 2],
        gap_px: f32,
        text: &str,
        color: Rgba,
        scale: u32,
    ) {
        let p = self.to_px(xy_m);
        let [w, h] = Self::text_size_px(text, scale);
        self.draw_label(
            [p[0] - w as f32 * 0.5, p[1] - gap_px - h as f32],
            text,
            color,
            scale,
        );
    }

    /// The corners of a box in `map` (front-left, rear-left, rear-right, front-right).
    pub fn box_corners(
        center_m: [f64; 2],
        yaw_rad: f64,
        length_m: f64,
        width_m: f64,
    ) -> [[f64; 2]; 4] {
        let (s, c) = yaw_rad.sin_cos();
        let (hl, hw) = (length_m * 0.5, width_m * 0.5);
        let at = |l: f64, w: f64| [center_m[0] + c * l - s * w, center_m[1] + s * l + c * w];
        [at(hl, hw), at(-hl, hw), at(-hl, -hw), at(hl, -hw)]
    }

    /// A rotated box (centre and heading in `map`) outlined in `color` with a heading
    /// tick, and `label` above it.
    pub fn draw_box(
        &mut self,
        center_m: [f64; 2],
        yaw_rad: f64,
        length_m: f64,
        width_m: f64,
        color: Rgba,
        label: Option<&str>,
    ) {
        self.draw_box_styled(
            center_m,
            yaw_rad,
            length_m,
            width_m,
            &BoxStyle::outline(color),
            label,
        );
    }

    /// A rotated box drawn in `style`. Boxes are drawn at least 3 px on a side so that
    /// pedestrians stay visible when zoomed out.
    pub fn draw_box_styled(
        &mut self,
        center_m: [f64; 2],
        yaw_rad: f64,
        length_m: f64,
        width_m: f64,
        style: &BoxStyle,
        label: Option<&str>,
    ) {
        let min_m = 3.0 / self.px_per_m;
        let (length_m, width_m) = (length_m.max(min_m), width_m.max(min_m));
        let corners = Self::box_corners(center_m, yaw_rad, length_m, width_m);
        let px: Vec<[f32; 2]> = corners.iter().map(|&p| self.to_px(p)).collect();
        if let Some(path) = Self::path_px(&px, true) {
            if let Some(f) = style.fill {
                self.fill_px(&path, f);
            }
            let dash = style.dashed.then_some((2.0 * style.width_px).max(3.0));
            self.stroke_px(&path, style.color, style.width_px, dash);
        }
        if style.heading_tick {
            let (s, c) = yaw_rad.sin_cos();
            let front = [
                center_m[0] + c * length_m * 0.5,
                center_m[1] + s * length_m * 0.5,
            ];
            if let Some(path) = Self::path_px(&[self.to_px(center_m), self.to_px(front)], false) {
                self.stroke_px(&path, style.color, style.width_px, None);
            }
        }
        if let Some(text) = label {
            // Centred just above the box's topmost corner.
            let top_px = px.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
            let [w, h] = Self::text_size_px(text, 1);
            let x = self.to_px(center_m)[0] - w as f32 * 0.5;
            self.draw_label([x, top_px - 3.0 - h as f32], text, style.color, 1);
        }
    }

    /// A trajectory (predicted or past) through `points_m`: a line with a dot at each
    /// waypoint, fading from opaque at the first to `end_alpha` at the last.
    pub fn draw_trajectory(
        &mut self,
        points_m: &[[f64; 2]],
        color: Rgba,
        width_px: f32,
        end_alpha: f32,
    ) {
        let n = points_m.len();
        if n == 0 {
            return;
        }
        let start_alpha = f32::from(color.a) / 255.0;
        for (i, pair) in points_m.windows(2).enumerate() {
            let f = (i as f32 + 0.5) / (n.max(2) - 1) as f32;
            let a = start_alpha + (end_alpha - start_alpha) * f;
            self.draw_polyline(pair, color.with_alpha(a), width_px, false);
        }
        let radius = (width_px * 1.2).max(1.5);
        for (i, p) in points_m.iter().enumerate() {
            let f = i as f32 / (n.max(2) - 1) as f32;
            let a = start_alpha + (end_alpha - start_alpha) * f;
            self.draw_points(&[[p[0] as f32, p[1] as f32]], color.with_alpha(a), radius);
        }
    }

    /// A filled panel (pixel rectangle) for text.
    pub fn draw_panel(&mut self, xy_px: [f32; 2], size_px: [f32; 2], color: Rgba) {
        if let Some(rect) = tiny_skia::Rect::from_xywh(xy_px[0], xy_px[1], size_px[0], size_px[1]) {
            self.pixmap
                .fill_rect(rect, &color.paint(), Transform::identity(), None);
        }
    }

    /// A marker shape centred on a pixel position: `size_px` across.
    pub fn draw_symbol_px(
        &mut self,
        center_px: [f32; 2],
        yaw_rad: f64,
        symbol: LegendSymbol,
        color: Rgba,
        size_px: f32,
    ) {
        let h = size_px * 0.5;
        let [cx, cy] = center_px;
        let outline = palette::HALO.with_alpha(0.9);
        match symbol {
            LegendSymbol::Dot => {
                let mut pb = PathBuilder::new();
                pb.push_circle(cx, cy, h * 0.6);
                if let Some(path) = pb.finish() {
                    self.fill_px(&path, color);
                }
            }
            LegendSymbol::Triangle => {
                // Pixel y points down, so the heading's y flips.
                let (s, c) = (yaw_rad.sin() as f32, yaw_rad.cos() as f32);
                let at = |l: f32, w: f32| [cx + c * l - s * w, cy - (s * l + c * w)];
                let pts = [
                    at(h * 1.3, 0.0),
                    at(-h, h * 0.9),
                    at(-h * 0.5, 0.0),
                    at(-h, -h * 0.9),
                ];
                if let Some(path) = Self::path_px(&pts, true) {
                    self.fill_px(&path, color);
                    self.stroke_px(&path, outline, 1.5, None);
                }
            }
            LegendSymbol::Square => {
                let pts = [
                    [cx - h, cy - h],
                    [cx + h, cy - h],
                    [cx + h, cy + h],
                    [cx - h, cy + h],
                ];
                if let Some(path) = Self::path_px(&pts, true) {
                    self.fill_px(&path, color);
                    self.stroke_px(&path, outline, 1.5, None);
                }
            }
            LegendSymbol::Box | LegendSymbol::DashedBox => {
                let pts = [
                    [cx - h, cy - h * 0.5],
                    [cx + h, cy - h * 0.5],
                    [cx + h, cy + h * 0.5],
                    [cx - h, cy + h * 0.5],
                ];
                if let Some(path) = Self::path_px(&pts, true) {
                    let dash = (symbol == LegendSymbol::DashedBox).then_some(3.0);
                    self.stroke_px(&path, color, 1.5, dash);
                }
            }
            LegendSymbol::Line => {
                if let Some(path) = Self::path_px(&[[cx - h, cy], [cx + h, cy]], false) {
                    self.stroke_px(&path, color, 2.0, None);
                }
            }
        }
    }

    /// The legend: a panel in the top-right corner (below the title, if drawn first)
    /// with one row per entry.
    pub fn draw_legend(&mut self, entries: &[LegendEntry]) {
        if entries.is_empty() {
            return;
        }
        let scale = 1;
        let row = 16.0_f32;
        let pad = 8.0_f32;
        let symbol_w = 20.0_f32;
        let text_w = entries
            .iter()
            .map(|e| Self::text_size_px(&e.text, scale)[0])
            .max()
            .unwrap_or(0) as f32;
        let w = pad * 2.0 + symbol_w + 6.0 + text_w;
        let h = pad * 2.0 + row * entries.len() as f32 - (row - GLYPH_PX as f32);
        let x = self.width() as f32 - w - 8.0;
        let y = self.top_reserved_px + 8.0;
        self.draw_panel([x, y], [w, h], palette::PANEL);
        for (i, e) in entries.iter().enumerate() {
            let top = y + pad + row * i as f32;
            let mid = top + GLYPH_PX as f32 * 0.5;
            self.draw_symbol_px(
                [x + pad + symbol_w * 0.5, mid],
                0.0,
                e.symbol,
                e.color,
                11.0,
            );
            self.draw_text(
                [x + pad + symbol_w + 6.0, top],
                &e.text,
                palette::TEXT,
                scale,
            );
        }
    }

    /// A title line (font scale 2) and an optional smaller subtitle on a panel across
    /// the top; a legend drawn afterwards goes below it.
    pub fn draw_title(&mut self, text: &str, subtitle: Option<&str>) {
        let h = Self::text_size_px(text, 2)[1];
        let sh = subtitle.map_or(0, |s| Self::text_size_px(s, 1)[1]);
        let height = h as f32
            + 12.0
            + if subtitle.is_some() {
                sh as f32 + 6.0
            } else {
                0.0
            };
        self.draw_panel([0.0, 0.0], [self.width() as f32, height], palette::PANEL);
        self.draw_text([8.0, 6.0], text, palette::TEXT, 2);
        if let Some(sub) = subtitle {
            self.draw_text([8.0, h as f32 + 12.0], sub, palette::SUBTLE_TEXT, 1);
        }
        self.top_reserved_px = height;
    }

    /// A scale bar in the bottom-left corner: the round length nearest a sixth of the
    /// picture's width.
    pub fn draw_scale_bar(&mut self) {
        let target_m = f64::from(self.width()) / self.px_per_m / 6.0;
        let length_m = [
            1.0, 2.0, 5.0, 10.0, 20.0, 25.0, 50.0, 100.0, 200.0, 500.0, 1000.0,
        ]
        .into_iter()
        .min_by(|a: &f64, b: &f64| (a - target_m).abs().total_cmp(&(b - target_m).abs()))
        .unwrap_or(10.0);
        let len_px = (length_m * self.px_per_m) as f32;
        let y = self.height() as f32 - 14.0;
        let x = 14.0;
        let text = format!("{length_m} m");
        let [tw, _] = Self::text_size_px(&text, 1);
        self.draw_panel(
            [x - 6.0, y - 18.0],
            [len_px.max(tw as f32) + 12.0, 26.0],
            palette::PANEL,
        );
        let bar = [[x, y - 4.0], [x, y], [x + len_px, y], [x + len_px, y - 4.0]];
        if let Some(path) = Self::path_px(&bar, false) {
            self.stroke_px(&path, palette::TEXT, 2.0, None);
        }
        self.draw_text([x, y - 15.0], &text, palette::TEXT, 1);
    }
}

/// How one lane type is drawn: colour, width in pixels, dashed; `None` for types not
/// drawn.
pub fn lane_style(lane_type: u8, px_per_m: f64) -> Option<(Rgba, f32, bool)> {
    let m = |metres: f64| (metres * px_per_m) as f32;
    Some(match lane_type {
        Polyline::LANE_DRIVING => (palette::LANE_CENTER, 1.0, true),
        Polyline::LANE_SIDEWALK => (palette::SIDEWALK.with_alpha(0.45), m(2.5).max(2.0), false),
        Polyline::LANE_SHOULDER => (palette::SHOULDER.with_alpha(0.35), m(2.0).max(2.0), false),
        Polyline::LANE_PARKING => (palette::PARKING.with_alpha(0.35), m(2.4).max(2.0), false),
        Polyline::LANE_BOUNDARY => (palette::LANE_BOUNDARY, 1.5, false),
        Polyline::LANE_CROSSWALK => (palette::CROSSWALK.with_alpha(0.8), 1.0, false),
        _ => (palette::LANE_CENTER.with_alpha(0.6), 1.0, false),
    })
}

/// The vector map: bands for sidewalks, shoulders and parking lanes, crosswalks as
/// outlines with a faint fill, solid road boundaries, dashed lane centrelines.
pub fn draw_vector_map(canvas: &mut BevCanvas, map: &VectorMap) {
    let order = [
        Polyline::LANE_SIDEWALK,
        Polyline::LANE_SHOULDER,
        Polyline::LANE_PARKING,
        Polyline::LANE_CROSSWALK,
        Polyline::LANE_UNKNOWN,
        Polyline::LANE_BOUNDARY,
        Polyline::LANE_DRIVING,
    ];
    for lane_type in order {
        let Some((color, width, dashed)) = lane_style(lane_type, canvas.px_per_m()) else {
            continue;
        };
        for line in map.polylines.iter().filter(|p| {
            p.lane_type == lane_type
                || (lane_type == Polyline::LANE_UNKNOWN && p.lane_type > Polyline::LANE_CROSSWALK)
        }) {
            let pts: Vec<[f64; 2]> = line.points.iter().map(|p| [p.x, p.y]).collect();
            if lane_type == Polyline::LANE_CROSSWALK {
                canvas.draw_polygon(
                    &pts,
                    Some(palette::CROSSWALK.with_alpha(0.10)),
                    Some((color, width)),
                );
            } else {
                canvas.draw_polyline(&pts, color, width, dashed);
            }
        }
    }
}

/// Whether a ground-truth class is a vulnerable road user.
pub fn is_vru(object_class: u8) -> bool {
    matches!(
        object_class,
        GroundTruthObject::CLASS_PEDESTRIAN
            | GroundTruthObject::CLASS_SCOOTER
            | GroundTruthObject::CLASS_MOTORCYCLE
            | GroundTruthObject::CLASS_BICYCLE
    )
}

/// The outline colour of a ground-truth object: static grey, else VRU or vehicle.
pub fn ground_truth_color(object: &GroundTruthObject) -> Rgba {
    if object.is_static {
        palette::STATIC
    } else if is_vru(object.object_class) {
        palette::VRU
    } else {
        palette::VEHICLE
    }
}

/// Ground-truth boxes with their ids: coloured by [`ground_truth_color`] (an agent's
/// own body in that agent's colour, from `agent_color`), dashed when no agent sees
/// the object. Objects outside the view are skipped.
pub fn draw_ground_truth(
    canvas: &mut BevCanvas,
    ground_truth: &GroundTruth,
    agent_color: &dyn Fn(&str) -> Option<Rgba>,
    labels: bool,
) {
    for o in &ground_truth.objects {
        let c = [o.pose.position.x, o.pose.position.y];
        let reach = 0.5 * o.dimensions.x.hypot(o.dimensions.y);
        if !canvas.contains(c, reach + 2.0) {
            continue;
        }
        let own = (!o.agent_id.is_empty())
            .then(|| agent_color(&o.agent_id))
            .flatten();
        let style = BoxStyle {
            color: own.unwrap_or_else(|| ground_truth_color(o)),
            width_px: 1.5,
            dashed: o.seen_by.is_empty() && own.is_none(),
            fill: None,
            heading_tick: !o.is_static,
        };
        let id = o.id.to_string();
        let label = (labels && own.is_none()).then_some(id.as_str());
        canvas.draw_box_styled(
            c,
            o.pose.orientation.yaw(),
            o.dimensions.x,
            o.dimensions.y,
            &style,
            label,
        );
    }
}

/// An agent's pose: a triangle along its heading for a CAV, a square for an RSU, with
/// its name beside it.
pub fn draw_agent_marker(
    canvas: &mut BevCanvas,
    xy_m: [f64; 2],
    yaw_rad: f64,
    kind: AgentType,
    color: Rgba,
    name: &str,
) {
    let p = canvas.to_px(xy_m);
    let (symbol, size) = match kind {
        AgentType::Cav => (LegendSymbol::Triangle, 16.0),
        AgentType::Rsu => (LegendSymbol::Square, 13.0),
    };
    canvas.draw_symbol_px(p, yaw_rad, symbol, color, size);
    canvas.draw_label([p[0] + size * 0.5 + 6.0, p[1] - 8.0], name, color, 2);
}

/// The ego's evaluation range: the rectangle `x_range_m x y_range_m` of the ego's
/// frame (pose `xy_m`, `yaw_rad` in `map`), outlined with a faint fill.
pub fn draw_eval_range(
    canvas: &mut BevCanvas,
    xy_m: [f64; 2],
    yaw_rad: f64,
    x_range_m: [f64; 2],
    y_range_m: [f64; 2],
    color: Rgba,
) {
    let (s, c) = yaw_rad.sin_cos();
    let at = |x: f64, y: f64| [xy_m[0] + c * x - s * y, xy_m[1] + s * x + c * y];
    let corners = [
        at(x_range_m[0], y_range_m[0]),
        at(x_range_m[1], y_range_m[0]),
        at(x_range_m[1], y_range_m[1]),
        at(x_range_m[0], y_range_m[1]),
    ];
    canvas.draw_polygon(&corners, Some(color.with_alpha(0.05)), None);
    let mut closed = corners.to_vec();
    closed.push(corners[0]);
    canvas.draw_polyline(&closed, color.with_alpha(0.9), 1.5, true);
}

/// One agent at the rendered instant.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentView {
    /// Its name (`cav1`).
    pub name: String,
    /// CAV or RSU.
    pub kind: AgentType,
    /// Its colour (by its index among all of the bag's agents, so that it does not
    /// change when clouds are filtered).
    pub color: Rgba,
    /// Its pose in `map` at the rendered instant: x, y (metres) and yaw (radians);
    /// `None` without odometry.
    pub pose_xy_yaw: Option<[f64; 3]>,
    /// Stamp of the cloud drawn, if any.
    pub cloud_stamp_ns: Option<i64>,
    /// The cloud's points in `map`, metres.
    pub points_in_map: Vec<[f32; 3]>,
}

/// Everything [`render_snapshot`] draws: one instant of a bag.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    /// The bag's name, for the title.
    pub bag_name: String,
    /// A line about the scene for the subtitle (preset, seed), if known.
    pub scene: Option<String>,
    /// Log time of the bag's first message.
    pub start_ns: u64,
    /// The rendered instant (log time).
    pub stamp_ns: u64,
    /// The ego, if the bag names one.
    pub ego: Option<String>,
    /// The agents, in the bag's order.
    pub agents: Vec<AgentView>,
    /// The ground truth nearest the instant.
    pub ground_truth: Option<GroundTruth>,
    /// The vector map.
    pub map: Option<VectorMap>,
}

/// The ego's evaluation range in its own frame (SPEC section 4): x, metres.
pub const EVAL_RANGE_X_M: [f64; 2] = [-70.0, 70.0];
/// The ego's evaluation range in its own frame: y, metres.
pub const EVAL_RANGE_Y_M: [f64; 2] = [-40.0, 40.0];

/// How [`render_snapshot`] frames and styles the picture.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Centre in `map`; `None`: the middle of the agents' positions.
    pub center_m: Option<[f64; 2]>,
    /// Half extent (both axes), metres.
    pub range_m: f64,
    /// Pixels per metre.
    pub px_per_m: f64,
    /// Opacity of one LiDAR point above the ground.
    pub point_alpha: f32,
    /// Opacity of the ground returns (see [`ground_mask`]), drawn as coverage: each
    /// pixel with at least one ground return of an agent is blended once.
    pub ground_alpha: f32,
    /// Radius of a LiDAR point, pixels (under 1.5: square splats).
    pub point_radius_px: f32,
    /// Draw the ground-truth ids.
    pub labels: bool,
    /// Draw the legend.
    pub legend: bool,
}

impl Default for View {
    fn default() -> Self {
        Self {
            center_m: None,
            range_m: 80.0,
            px_per_m: 6.0,
            point_alpha: 0.5,
            ground_alpha: 0.22,
            point_radius_px: 1.0,
            labels: true,
            legend: true,
        }
    }
}

/// Cell of the ground grid of [`ground_mask`], metres.
pub const GROUND_CELL_M: f64 = 1.0;
/// Half width, in cells, of the neighbourhood whose lowest point is the ground.
pub const GROUND_WINDOW_CELLS: usize = 2;
/// Points less than this above the local ground are ground returns, metres.
pub const GROUND_HEIGHT_M: f32 = 0.3;

/// Which points are ground returns, per cloud: those within [`GROUND_HEIGHT_M`] of
/// the lowest point of all clouds in the 5 m x 5 m around them (a grid of
/// [`GROUND_CELL_M`] over the canvas; points outside it count as ground). Robust to
/// the terrain's grade and hills, which rise well under 0.3 m over that span.
pub fn ground_mask(canvas: &BevCanvas, clouds: &[&[[f32; 3]]]) -> Vec<Vec<bool>> {
    let [cx, cy] = canvas.center_m();
    let [hx, hy] = canvas.half_extent_m();
    let nx = (2.0 * hx / GROUND_CELL_M).ceil() as usize;
    let ny = (2.0 * hy / GROUND_CELL_M).ceil() as usize;
    let cell = |p: &[f32; 3]| -> Option<usize> {
        let i = ((f64::from(p[0]) - (cx - hx)) / GROUND_CELL_M).floor();
        let j = ((f64::from(p[1]) - (cy - hy)) / GROUND_CELL_M).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < nx && (j as usize) < ny)
            .then(|| j as usize * nx + i as usize)
    };
    let mut lowest = vec![f32::INFINITY; nx * ny];
    for cloud in clouds {
        for p in cloud.iter() {
            if let Some(c) = cell(p) {
                lowest[c] = lowest[c].min(p[2]);
            }
        }
    }
    // Separable min filter over the window.
    let w = GROUND_WINDOW_CELLS;
    let mut rows = lowest.clone();
    for j in 0..ny {
        for i in 0..nx {
            let (a, b) = (i.saturating_sub(w), (i + w).min(nx - 1));
            rows[j * nx + i] = lowest[j * nx + a..=j * nx + b]
                .iter()
                .copied()
                .fold(f32::INFINITY, f32::min);
        }
    }
    let mut ground = rows.clone();
    for j in 0..ny {
        let (a, b) = (j.saturating_sub(w), (j + w).min(ny - 1));
        for i in 0..nx {
            ground[j * nx + i] = (a..=b)
                .map(|jj| rows[jj * nx + i])
                .fold(f32::INFINITY, f32::min);
        }
    }
    clouds
        .iter()
        .map(|cloud| {
            cloud
                .iter()
                .map(|p| cell(p).is_none_or(|c| p[2] < ground[c] + GROUND_HEIGHT_M))
                .collect()
        })
        .collect()
}

impl Snapshot {
    /// The middle of the bounding box of the agents' positions (the origin without
    /// any).
    pub fn agents_center_m(&self) -> [f64; 2] {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in self.agents.iter().filter_map(|a| a.pose_xy_yaw) {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if lo[0].is_finite() {
            [(lo[0] + hi[0]) * 0.5, (lo[1] + hi[1]) * 0.5]
        } else {
            [0.0, 0.0]
        }
    }

    /// Seconds from the bag's start to the instant.
    pub fn time_secs(&self) -> f64 {
        self.stamp_ns.saturating_sub(self.start_ns) as f64 * 1e-9
    }

    /// The title line: bag, time from its start and ego.
    pub fn title(&self) -> String {
        let mut title = format!("{}   t = {:.2} s", self.bag_name, self.time_secs());
        if let Some(ego) = &self.ego {
            title.push_str(&format!("   ego {ego}"));
        }
        title
    }

    /// The subtitle: stamp, scene and the stamps of the clouds drawn.
    pub fn subtitle(&self, view: &View) -> String {
        let ns = |t: u64| format!("{}.{:09}", t / 1_000_000_000, t % 1_000_000_000);
        let mut parts = vec![format!("stamp {} s", ns(self.stamp_ns))];
        if let Some(scene) = &self.scene {
            parts.push(scene.clone());
        }
        let side = 2.0 * view.range_m;
        parts.push(format!("view {side:.0} x {side:.0} m of map"));
        parts.join("  |  ")
    }
}

/// Draws a snapshot in layers: map, evaluation range, points (ground returns faint),
/// ground truth, agents, title, legend and scale bar. Draw more (detections,
/// predictions) on the result.
pub fn render_snapshot(snapshot: &Snapshot, view: &View) -> Result<BevCanvas> {
    let center = view.center_m.unwrap_or_else(|| snapshot.agents_center_m());
    let mut canvas = BevCanvas::new(
        center,
        [view.range_m, view.range_m],
        view.px_per_m,
        palette::BACKGROUND,
    )?;
    if let Some(map) = &snapshot.map {
        draw_vector_map(&mut canvas, map);
    }
    let ego = snapshot
        .ego
        .as_ref()
        .and_then(|e| snapshot.agents.iter().find(|a| &a.name == e));
    if let Some(p) = ego.and_then(|a| a.pose_xy_yaw) {
        draw_eval_range(
            &mut canvas,
            [p[0], p[1]],
            p[2],
            EVAL_RANGE_X_M,
            EVAL_RANGE_Y_M,
            palette::EVAL_RANGE,
        );
    }
    let clouds: Vec<&[[f32; 3]]> = snapshot
        .agents
        .iter()
        .map(|a| a.points_in_map.as_slice())
        .collect();
    let ground = ground_mask(&canvas, &clouds);
    for pass_ground in [true, false] {
        for (a, is_ground) in snapshot.agents.iter().zip(&ground) {
            let xy: Vec<[f32; 2]> = a
                .points_in_map
                .iter()
                .zip(is_ground)
                .filter(|(_, g)| **g == pass_ground)
                .map(|(p, _)| [p[0], p[1]])
                .collect();
            let alpha = if pass_ground {
                view.ground_alpha
            } else {
                view.point_alpha
            };
            if pass_ground {
                canvas.draw_coverage(&xy, a.color.with_alpha(alpha));
            } else {
                canvas.draw_points(&xy, a.color.with_alpha(alpha), view.point_radius_px);
            }
        }
    }
    if let Some(gt) = &snapshot.ground_truth {
        let color_of = |name: &str| {
            snapshot
                .agents
                .iter()
                .find(|a| a.name == name)
                .map(|a| a.color)
        };
        draw_ground_truth(&mut canvas, gt, &color_of, view.labels);
    }
    for a in &snapshot.agents {
        if let Some(p) = a.pose_xy_yaw {
            draw_agent_marker(&mut canvas, [p[0], p[1]], p[2], a.kind, a.color, &a.name);
        }
    }
    let mut legend = Vec::new();
    for a in &snapshot.agents {
        let symbol = match a.kind {
            AgentType::Cav => LegendSymbol::Triangle,
            AgentType::Rsu => LegendSymbol::Square,
        };
        let mut text = a.name.clone();
        if snapshot.ego.as_deref() == Some(a.name.as_str()) {
            text.push_str(" (ego)");
        }
        match a.points_in_map.len() {
            0 => {}
            n if n < 10_000 => text.push_str(&format!(": {n} points")),
            n => text.push_str(&format!(": {}k points", (n + 500) / 1000)),
        }
        legend.push(LegendEntry::new(symbol, a.color, text));
    }
    if snapshot.ground_truth.is_some() {
        legend.push(LegendEntry::new(
            LegendSymbol::Box,
            palette::VEHICLE,
            "vehicle",
        ));
        legend.push(LegendEntry::new(
            LegendSymbol::Box,
            palette::VRU,
            "pedestrian, two-wheeler",
        ));
        legend.push(LegendEntry::new(
            LegendSymbol::Box,
            palette::STATIC,
            "static (parked, barrier)",
        ));
        legend.push(LegendEntry::new(
            LegendSymbol::DashedBox,
            palette::TEXT,
            "seen by no agent",
        ));
    }
    if ego.and_then(|a| a.pose_xy_yaw).is_some() {
        legend.push(LegendEntry::new(
            LegendSymbol::Line,
            palette::EVAL_RANGE,
            "ego evaluation range",
        ));
    }
    canvas.draw_title(&snapshot.title(), Some(&snapshot.subtitle(view)));
    if view.legend {
        canvas.draw_legend(&legend);
    }
    canvas.draw_scale_bar();
    Ok(canvas)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    fn canvas() -> BevCanvas {
        BevCanvas::new([10.0, -5.0], [20.0, 10.0], 5.0, palette::BACKGROUND).unwrap()
    }

    #[test]
    fn pixel_mapping_round_trips_with_y_up() {
        let c = canvas();
        assert_eq!((c.width(), c.height()), (200, 100));
        assert_eq!(c.to_px([10.0, -5.0]), [100.0, 50.0]);
        assert_eq!(c.to_px([-10.0, 5.0]), [0.0, 0.0]);
        let p = c.to_px([13.0, -2.0]);
        assert!(p[0] > 100.0 && p[1] < 50.0, "{p:?}");
        assert_eq!(c.to_map(p), [13.0, -2.0]);
    }

    #[test]
    fn rejects_bad_geometry() {
        assert!(BevCanvas::new([0.0, 0.0], [0.0, 10.0], 5.0, palette::BACKGROUND).is_err());
        assert!(BevCanvas::new([0.0, 0.0], [10.0, 10.0], f64::NAN, palette::BACKGROUND).is_err());
        assert!(BevCanvas::new([0.0, 0.0], [1e6, 10.0], 5.0, palette::BACKGROUND).is_err());
    }

    #[test]
    fn points_box_and_text_land_where_expected() {
        let mut c = canvas();
        assert_eq!(c.pixel(5, 5), Some(palette::BACKGROUND));
        c.draw_points(&[[0.0, 0.0]], Rgba::rgb(255, 0, 0), 1.0);
        let p = c.to_px([0.0, 0.0]);
        let hit = c.pixel(p[0] as u32, p[1] as u32).unwrap();
        assert_eq!(hit, Rgba::rgb(255, 0, 0));

        // A 10 m x 4 m box along x at (20, -5): its front edge is at x = 25.
        c.draw_box([20.0, -5.0], 0.0, 10.0, 4.0, Rgba::rgb(0, 255, 0), None);
        let edge = c.to_px([25.0, -4.0]);
        let g = c
            .pixel(edge[0].round() as u32, edge[1].round() as u32)
            .unwrap();
        assert!(g.g > 120 && g.r < 60, "{g:?}");
        // The inside stays background apart from the heading tick.
        let inside = c.to_px([18.0, -4.0]);
        assert_eq!(
            c.pixel(inside[0] as u32, inside[1] as u32),
            Some(palette::BACKGROUND)
        );

        // 'I' in the 8x8 font has columns 2 and 3 set in rows 0..=6, column 0 of row 0 clear.
        c.draw_text([150.0, 10.0], "I", Rgba::rgb(255, 255, 255), 2);
        assert_eq!(
            c.pixel(150 + 3 * 2, 10 + 3 * 2),
            Some(Rgba::rgb(255, 255, 255))
        );
        assert_eq!(c.pixel(150, 10), Some(palette::BACKGROUND));
    }

    #[test]
    fn alpha_splats_accumulate() {
        let mut c = canvas();
        let before = c.pixel(100, 50).unwrap();
        c.draw_points(
            &[[10.0, -5.0]],
            Rgba::rgb(255, 255, 255).with_alpha(0.3),
            0.5,
        );
        let once = c.pixel(100, 50).unwrap();
        c.draw_points(
            &[[10.0, -5.0]; 5],
            Rgba::rgb(255, 255, 255).with_alpha(0.3),
            0.5,
        );
        let more = c.pixel(100, 50).unwrap();
        assert!(
            before.r < once.r && once.r < more.r,
            "{before:?} {once:?} {more:?}"
        );
        assert_eq!(more.a, 255);
    }

    #[test]
    fn ground_mask_follows_a_slope_and_keeps_objects() {
        let c = canvas();
        // A 3 % slope sampled every 0.5 m, and a box side 1 m above it at (10, -5).
        let mut ground = Vec::new();
        for i in 0..80 {
            for j in 0..40 {
                let (x, y) = (-10.0 + i as f32 * 0.5, -15.0 + j as f32 * 0.5);
                ground.push([x, y, 0.03 * x]);
            }
        }
        let object: Vec<[f32; 3]> = (0..10)
            .map(|k| [10.0, -5.0 + k as f32 * 0.1, 1.3])
            .collect();
        let mask = ground_mask(&c, &[&ground, &object]);
        assert!(mask[0].iter().all(|g| *g));
        assert!(mask[1].iter().all(|g| !*g));
    }

    #[test]
    fn coverage_blends_each_pixel_once() {
        let mut a = canvas();
        let mut b = canvas();
        let color = Rgba::rgb(255, 255, 255).with_alpha(0.3);
        assert_eq!(a.draw_coverage(&[[10.0, -5.0]], color), 1);
        assert_eq!(b.draw_coverage(&[[10.0, -5.0]; 50], color), 1);
        assert_eq!(a.pixel(100, 50), b.pixel(100, 50));
        assert_ne!(a.pixel(100, 50), Some(palette::BACKGROUND));
    }

    #[test]
    fn agent_kind_from_metadata_or_name() {
        assert_eq!(AgentType::guess("rsu1", None), AgentType::Rsu);
        assert_eq!(AgentType::guess("cav2", None), AgentType::Cav);
        assert_eq!(AgentType::guess("tower", Some("rsu")), AgentType::Rsu);
        assert_eq!(AgentType::guess("rsu9", Some("cav")), AgentType::Cav);
    }
}
