//! Rasterising a scene from the side with tiny-skia.

use selftransfer_envs::{Primitive, Scene};
use tiny_skia::{Color, FillRule, LineCap, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

/// Image size and the orthographic projection: `column = (x - camera_x) * scale + width / 2`,
/// `row = ground_row - z * scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewConfig {
    pub width: u32,
    pub height: u32,
    /// Pixels per metre.
    pub scale: f32,
    /// Image row (from the top, in pixels) of the ground plane z = 0.
    pub ground_row: f32,
}

impl ViewConfig {
    /// A view of `width` x `height` pixels showing 2.4 m of height, 0.4 m of it below the
    /// ground line (the Hopper and Walker stand about 1.5 m tall).
    pub fn new(width: u32, height: u32) -> Self {
        let h = height as f32;
        Self {
            width,
            height,
            scale: h * 5.0 / 12.0,
            ground_row: h * 5.0 / 6.0,
        }
    }

    /// Image coordinates (column, row; pixel centres at +0.5) of world point `p` for a camera
    /// centred on world x `camera_x`.
    pub fn project(&self, camera_x: f32, p: [f32; 3]) -> (f32, f32) {
        (
            (p[0] - camera_x) * self.scale + self.width as f32 / 2.0,
            self.ground_row - p[2] * self.scale,
        )
    }
}

impl Default for ViewConfig {
    fn default() -> Self {
        Self::new(320, 240)
    }
}

/// The renderer's colours, as RGB. [`crate::Palette::for_renderer`] is built from these.
pub(crate) mod colors {
    pub const SKY: [u8; 3] = [244, 246, 250];
    pub const GROUND: [u8; 3] = [222, 214, 199];
    pub const GROUND_LINE: [u8; 3] = [92, 82, 68];
    /// Body fill and outline for the far, middle and near depth tiers.
    pub const BODY: [[u8; 3]; 3] = [[158, 190, 232], [58, 123, 213], [28, 78, 160]];
    pub const OUTLINE: [[u8; 3]; 3] = [[104, 132, 170], [30, 62, 110], [12, 34, 72]];

    pub fn all() -> Vec<[u8; 3]> {
        let mut v = vec![SKY, GROUND, GROUND_LINE];
        v.extend_from_slice(&BODY);
        v.extend_from_slice(&OUTLINE);
        v
    }
}

/// Minor tick spacing on the ground, metres; every fourth tick (each metre) is longer.
const TICK_SPACING: f32 = 0.25;
/// Depth (world y, relative to the focus) beyond which a body counts as near or far.
const DEPTH_TIER: f32 = 0.05;
/// Outline width in pixels, on each side of a body.
const OUTLINE_PX: f32 = 1.25;

/// Draws scenes into an RGBA image it owns (reused from frame to frame).
pub struct Renderer {
    view: ViewConfig,
    pixmap: Pixmap,
    prims: Vec<Primitive>,
    order: Vec<(f32, usize)>,
}

impl Renderer {
    /// Panics if the view has a zero dimension.
    pub fn new(view: ViewConfig) -> Self {
        let pixmap = Pixmap::new(view.width, view.height).expect("a non-empty image");
        Self {
            view,
            pixmap,
            prims: Vec::new(),
            order: Vec::new(),
        }
    }

    pub fn view(&self) -> &ViewConfig {
        &self.view
    }

    /// The last drawn image, RGBA row by row (every pixel opaque).
    pub fn rgba(&self) -> &[u8] {
        self.pixmap.data()
    }

    pub fn pixmap(&self) -> &Pixmap {
        &self.pixmap
    }

    /// Draws the scene's current state with the camera on its focus.
    pub fn draw_scene(&mut self, scene: &dyn Scene) {
        let mut prims = std::mem::take(&mut self.prims);
        prims.clear();
        scene.primitives(&mut prims);
        self.draw(&prims, scene.focus());
        self.prims = prims;
    }

    /// Draws `prims` with the camera centred on `focus` x (its y sets the depth tiers).
    pub fn draw(&mut self, prims: &[Primitive], focus: [f32; 3]) {
        let v = self.view;
        let camera_x = focus[0];
        let (w, h) = (v.width as f32, v.height as f32);
        self.pixmap.fill(rgb(colors::SKY));

        // Ground: fill below the line, the line, then ticks hanging from it.
        let mut paint = Paint {
            anti_alias: true,
            ..Paint::default()
        };
        if v.ground_row < h {
            let top = v.ground_row.max(0.0);
            if let Some(r) = Rect::from_xywh(0.0, top, w, h - top) {
                paint.set_color(rgb(colors::GROUND));
                self.pixmap
                    .fill_rect(r, &paint, Transform::identity(), None);
            }
        }
        paint.set_color(rgb(colors::GROUND_LINE));
        let mut pb = PathBuilder::new();
        pb.move_to(0.0, v.ground_row);
        pb.line_to(w, v.ground_row);
        let half_width = w / 2.0 / v.scale;
        let first = ((camera_x - half_width) / TICK_SPACING).floor() as i64;
        let last = ((camera_x + half_width) / TICK_SPACING).ceil() as i64;
        // (A non-finite or astronomically far camera gives no sensible ticks.)
        for k in (first..=last).take(4096) {
            let (col, _) = v.project(camera_x, [k as f32 * TICK_SPACING, 0.0, 0.0]);
            let len = if k.rem_euclid(4) == 0 { 10.0 } else { 4.0 };
            pb.move_to(col, v.ground_row);
            pb.line_to(col, v.ground_row + len);
        }
        if let Some(path) = pb.finish() {
            let stroke = Stroke {
                width: 1.5,
                ..Stroke::default()
            };
            self.pixmap
                .stroke_path(&path, &paint, &stroke, Transform::identity(), None);
        }

        // Bodies, far (large y) first.
        self.order.clear();
        self.order.extend(prims.iter().enumerate().map(|(i, p)| {
            let y = match *p {
                Primitive::Capsule { a, b, .. } => 0.5 * (a[1] + b[1]),
                Primitive::Sphere { center, .. } => center[1],
            };
            (y, i)
        }));
        self.order
            .sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for k in 0..self.order.len() {
            let (y, i) = self.order[k];
            let tier = if y > focus[1] + DEPTH_TIER {
                0
            } else if y < focus[1] - DEPTH_TIER {
                2
            } else {
                1
            };
            let (a, b, radius) = match prims[i] {
                Primitive::Capsule { a, b, radius } => (a, b, radius),
                Primitive::Sphere { center, radius } => (center, center, radius),
            };
            let pa = v.project(camera_x, a);
            let pb = v.project(camera_x, b);
            let r = radius * v.scale;
            paint.set_color(rgb(colors::OUTLINE[tier]));
            self.segment(pa, pb, r + OUTLINE_PX, &paint);
            paint.set_color(rgb(colors::BODY[tier]));
            self.segment(pa, pb, r, &paint);
        }
    }

    /// A round-capped segment of half-width `r` (a disc when the ends coincide on screen).
    fn segment(&mut self, a: (f32, f32), b: (f32, f32), r: f32, paint: &Paint) {
        if !(r > 0.0 && a.0.is_finite() && a.1.is_finite() && b.0.is_finite() && b.1.is_finite()) {
            return;
        }
        let len = ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
        if len < 0.05 {
            if let Some(path) = PathBuilder::from_circle(a.0, a.1, r) {
                self.pixmap
                    .fill_path(&path, paint, FillRule::Winding, Transform::identity(), None);
            }
            return;
        }
        let mut pb = PathBuilder::new();
        pb.move_to(a.0, a.1);
        pb.line_to(b.0, b.1);
        if let Some(path) = pb.finish() {
            let stroke = Stroke {
                width: 2.0 * r,
                line_cap: LineCap::Round,
                ..Stroke::default()
            };
            self.pixmap
                .stroke_path(&path, paint, &stroke, Transform::identity(), None);
        }
    }
}

fn rgb(c: [u8; 3]) -> Color {
    Color::from_rgba8(c[0], c[1], c[2], 255)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel(r: &Renderer, col: u32, row: u32) -> [u8; 3] {
        let i = 4 * (row * r.view().width + col) as usize;
        let d = r.rgba();
        [d[i], d[i + 1], d[i + 2]]
    }

    fn is_body(c: [u8; 3]) -> bool {
        colors::BODY.contains(&c)
    }

    /// Bounding box (min col, min row, max col, max row) of body-fill pixels.
    fn body_bbox(r: &Renderer) -> Option<(u32, u32, u32, u32)> {
        let v = r.view();
        let mut bb: Option<(u32, u32, u32, u32)> = None;
        for row in 0..v.height {
            for col in 0..v.width {
                if is_body(pixel(r, col, row)) {
                    bb = Some(match bb {
                        None => (col, row, col, row),
                        Some((a, b, c, d)) => (a.min(col), b.min(row), c.max(col), d.max(row)),
                    });
                }
            }
        }
        bb
    }

    #[test]
    fn projection_maps_focus_to_centre_and_ground_to_its_row() {
        let v = ViewConfig::default();
        assert_eq!((v.width, v.height), (320, 240));
        assert_eq!(v.project(3.0, [3.0, 7.0, 0.0]), (160.0, 200.0));
        let (c, r) = v.project(3.0, [4.0, 0.0, 1.2]);
        assert!(
            (c - 260.0).abs() < 1e-4 && (r - 80.0).abs() < 1e-4,
            "{c} {r}"
        );
    }

    #[test]
    fn a_capsule_lands_where_the_projection_says() {
        let v = ViewConfig::default(); // 100 px per metre
        let mut r = Renderer::new(v);
        // Horizontal capsule from x = 0.5 to 1.0 at z = 1, radius 0.05, camera at x = 0.
        let cap = Primitive::Capsule {
            a: [0.5, 0.0, 1.0],
            b: [1.0, 0.0, 1.0],
            radius: 0.05,
        };
        r.draw(&[cap], [0.0, 0.0, 1.0]);
        let (c0, row) = v.project(0.0, [0.5, 0.0, 1.0]);
        let (c1, _) = v.project(0.0, [1.0, 0.0, 1.0]);
        assert_eq!((c0, c1, row), (210.0, 260.0, 100.0));
        let (x0, y0, x1, y1) = body_bbox(&r).expect("the capsule is drawn");
        // Fill spans [c0 - 5, c1 + 5] x [row - 5, row + 5], less anti-aliased edge pixels.
        assert!((204..=207).contains(&x0), "{x0}");
        assert!((263..=266).contains(&x1), "{x1}");
        assert!((94..=97).contains(&y0), "{y0}");
        assert!((102..=105).contains(&y1), "{y1}");
        assert!(is_body(pixel(&r, 235, 100)));
        assert!(!is_body(pixel(&r, 235, 90)));
        assert!(!is_body(pixel(&r, 200, 100)));
        // Sky above, ground below the ground line.
        assert_eq!(pixel(&r, 10, 10), colors::SKY);
        assert_eq!(pixel(&r, 5, 230), colors::GROUND);
    }

    #[test]
    fn a_sphere_is_a_disc_and_a_degenerate_capsule_too() {
        let v = ViewConfig::default();
        let mut r = Renderer::new(v);
        r.draw(
            &[Primitive::Sphere {
                center: [0.0, 0.0, 0.5],
                radius: 0.1,
            }],
            [0.0; 3],
        );
        let sphere = body_bbox(&r).unwrap();
        let (x0, y0, x1, y1) = sphere;
        assert!(
            (150..=152).contains(&x0) && (168..=170).contains(&x1),
            "{sphere:?}"
        );
        assert!(
            (140..=142).contains(&y0) && (158..=160).contains(&y1),
            "{sphere:?}"
        );
        let p = [0.0, 0.0, 0.5];
        r.draw(
            &[Primitive::Capsule {
                a: p,
                b: p,
                radius: 0.1,
            }],
            [0.0; 3],
        );
        assert_eq!(body_bbox(&r), Some(sphere));
    }

    #[test]
    fn the_camera_follows_the_focus() {
        let v = ViewConfig::default();
        let mut r = Renderer::new(v);
        let body = |x: f32| Primitive::Capsule {
            a: [x, 0.0, 0.8],
            b: [x, 0.0, 1.2],
            radius: 0.05,
        };
        r.draw(&[body(0.0)], [0.0, 0.0, 1.0]);
        let at_origin = body_bbox(&r).unwrap();
        r.draw(&[body(37.3)], [37.3, 0.0, 1.0]);
        assert_eq!(body_bbox(&r).unwrap(), at_origin, "the body stays centred");
        assert!((at_origin.0 + at_origin.2).abs_diff(2 * 160) <= 2);
        // Without following, the body leaves the picture.
        r.draw(&[body(37.3)], [0.0, 0.0, 1.0]);
        assert_eq!(body_bbox(&r), None);
    }

    #[test]
    fn ground_ticks_move_with_the_camera() {
        let v = ViewConfig::default();
        let mut r = Renderer::new(v);
        let row = v.ground_row as u32 + 7; // only the long (1 m) ticks reach this row
        let ticks = |r: &Renderer| -> Vec<u32> {
            (0..v.width)
                .filter(|&c| pixel(r, c, row) != colors::GROUND)
                .collect()
        };
        r.draw(&[], [0.0; 3]);
        let a = ticks(&r);
        assert!(
            a.contains(&160) && a.contains(&60) && a.contains(&260),
            "{a:?}"
        );
        r.draw(&[], [0.3, 0.0, 0.0]);
        let b = ticks(&r);
        assert!(
            b.contains(&130) && b.contains(&230) && !b.contains(&160),
            "{b:?}"
        );
    }

    #[test]
    fn nearer_bodies_are_drawn_over_farther_ones() {
        let v = ViewConfig::default();
        let mut r = Renderer::new(v);
        let leg = |y: f32| Primitive::Capsule {
            a: [0.0, y, 0.2],
            b: [0.0, y, 0.8],
            radius: 0.06,
        };
        // Listed near first: the far one must still end up underneath.
        r.draw(&[leg(-0.2), leg(0.2)], [0.0; 3]);
        assert_eq!(pixel(&r, 160, 150), colors::BODY[2]);
        r.draw(&[leg(0.2)], [0.0; 3]);
        assert_eq!(pixel(&r, 160, 150), colors::BODY[0]);
    }

    #[test]
    fn non_finite_primitives_are_skipped() {
        let mut r = Renderer::new(ViewConfig::default());
        r.draw(
            &[Primitive::Capsule {
                a: [f32::NAN, 0.0, 1.0],
                b: [0.0, 0.0, 1.0],
                radius: 0.05,
            }],
            [0.0; 3],
        );
        assert_eq!(body_bbox(&r), None);
    }
}
