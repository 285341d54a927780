//! Animated GIF encoding with a fixed palette and changed-rectangle frames.

use std::borrow::Cow;
use std::io::Write;

use gif::{DisposalMethod, EncodingError, Frame, Repeat};

use crate::draw::colors;

/// Blend levels between each pair of the renderer's colours (anti-aliased edges).
const BLEND_LEVELS: usize = 6;
/// Bits per channel of the lookup table's key.
const KEY_BITS: u32 = 6;
const UNSET: u16 = u16::MAX;

/// At most 256 RGB colours and a table that maps any RGB colour to its nearest entry.
pub struct Palette {
    colors: Vec<[u8; 3]>,
    /// Nearest entry for each colour quantised to `KEY_BITS` per channel, filled lazily.
    table: Vec<u16>,
}

impl Palette {
    /// Panics unless there are 1 to 256 colours.
    pub fn new(colors: Vec<[u8; 3]>) -> Self {
        assert!(
            (1..=256).contains(&colors.len()),
            "a GIF palette has 1 to 256 colours"
        );
        Self {
            colors,
            table: vec![UNSET; 1 << (3 * KEY_BITS)],
        }
    }

    /// The renderer's colours and `BLEND_LEVELS` blends between every pair of them.
    pub fn for_renderer() -> Self {
        let inks = colors::all();
        let mut all = inks.clone();
        for (i, a) in inks.iter().enumerate() {
            for b in &inks[i + 1..] {
                for k in 1..=BLEND_LEVELS {
                    let t = k as f32 / (BLEND_LEVELS + 1) as f32;
                    all.push(std::array::from_fn(|c| {
                        (f32::from(a[c]) * (1.0 - t) + f32::from(b[c]) * t).round() as u8
                    }));
                }
            }
        }
        Self::new(all)
    }

    pub fn colors(&self) -> &[[u8; 3]] {
        &self.colors
    }

    /// The index of the entry nearest to `c` (after quantising `c` to the table's key).
    pub fn index(&mut self, c: [u8; 3]) -> u8 {
        let shift = 8 - KEY_BITS;
        let key = ((usize::from(c[0]) >> shift) << (2 * KEY_BITS))
            | ((usize::from(c[1]) >> shift) << KEY_BITS)
            | (usize::from(c[2]) >> shift);
        let slot = self.table[key];
        if slot != UNSET {
            return slot as u8;
        }
        let nearest = self
            .colors
            .iter()
            .enumerate()
            .min_by_key(|(_, p)| {
                (0..3)
                    .map(|k| (i32::from(p[k]) - i32::from(c[k])).pow(2))
                    .sum::<i32>()
            })
            .map(|(i, _)| i)
            .unwrap_or(0);
        self.table[key] = nearest as u16;
        nearest as u8
    }

    /// The colours as GIF's flat RGB table, plus one spare entry (the transparent index of
    /// difference frames) when there is room.
    fn flat(&self) -> Vec<u8> {
        let mut v: Vec<u8> = self.colors.iter().flatten().copied().collect();
        if self.colors.len() < 256 {
            v.extend_from_slice(&[255, 0, 255]);
        }
        v
    }

    /// The index no colour uses, if any.
    fn spare(&self) -> Option<u8> {
        u8::try_from(self.colors.len()).ok()
    }
}

/// Writes frames of one size as a looping GIF in real time: frame n is shown from
/// `n * frame_seconds` plus the holds before it (rounded to the GIF's centiseconds, so
/// rounding never accumulates), and the last one `hold_seconds` longer ([`GifWriter::hold`]
/// lengthens any frame). Each frame is held back until the next arrives (to
/// know which is last); frames after the first store only the rectangle that changed.
pub struct GifWriter<W: Write> {
    encoder: gif::Encoder<W>,
    width: u16,
    height: u16,
    palette: Palette,
    frame_seconds: f64,
    hold_seconds: f64,
    /// Extra time for the pending frame.
    pending_hold: f64,
    /// Where the next written frame starts, seconds.
    clock: f64,
    /// Frames pushed, and frames written to the encoder.
    pushed: u64,
    written: u64,
    /// The picture as shown after the written frames, and the pending frame (indices).
    shown: Vec<u8>,
    pending: Vec<u8>,
    region: Vec<u8>,
}

impl<W: Write> GifWriter<W> {
    /// Fails for sizes beyond 65535 pixels (GIF's limit) or an empty image.
    pub fn new(
        out: W,
        width: u32,
        height: u32,
        palette: Palette,
        frame_seconds: f64,
        hold_seconds: f64,
    ) -> Result<Self, EncodingError> {
        let size = |v: u32| {
            u16::try_from(v)
                .ok()
                .filter(|&v| v > 0)
                .ok_or_else(|| std::io::Error::other(format!("a GIF side of {v} pixels")))
        };
        let (w, h) = (size(width)?, size(height)?);
        let mut encoder = gif::Encoder::new(out, w, h, &palette.flat())?;
        encoder.set_repeat(Repeat::Infinite)?;
        let n = usize::from(w) * usize::from(h);
        Ok(Self {
            encoder,
            width: w,
            height: h,
            palette,
            frame_seconds,
            hold_seconds: hold_seconds.max(0.0),
            pending_hold: 0.0,
            clock: 0.0,
            pushed: 0,
            written: 0,
            shown: vec![0; n],
            pending: vec![0; n],
            region: Vec::with_capacity(n),
        })
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.pushed
    }

    /// Adds a frame: RGBA (or premultiplied RGBA of opaque pixels), row by row.
    pub fn push(&mut self, rgba: &[u8]) -> Result<(), EncodingError> {
        assert_eq!(
            rgba.len(),
            4 * self.pending.len(),
            "a frame of the GIF's size"
        );
        if self.pushed > self.written {
            self.write_pending()?;
        }
        for (dst, px) in self.pending.iter_mut().zip(rgba.chunks_exact(4)) {
            *dst = self.palette.index([px[0], px[1], px[2]]);
        }
        self.pushed += 1;
        Ok(())
    }

    /// Writes the last frame and the trailer, and returns the output.
    pub fn finish(mut self) -> Result<W, EncodingError> {
        if self.pushed > self.written {
            self.pending_hold += self.hold_seconds;
            self.write_pending()?;
        }
        self.encoder.into_inner().map_err(EncodingError::from)
    }

    /// Shows the latest frame `seconds` longer (e.g. a pause at the end of an episode).
    pub fn hold(&mut self, seconds: f64) {
        if self.pushed > self.written {
            self.pending_hold += seconds.max(0.0);
        }
    }

    fn write_pending(&mut self) -> Result<(), EncodingError> {
        let cs = |t: f64| (t * 100.0).round() as i64;
        let start = cs(self.clock);
        self.clock += self.frame_seconds + std::mem::take(&mut self.pending_hold);
        let end = cs(self.clock);
        // Viewers show delays under 2 cs as 10 cs; never ask for them.
        let delay = (end - start).clamp(2, i64::from(u16::MAX)) as u16;

        let w = usize::from(self.width);
        let (mut x0, mut y0, mut x1, mut y1) = (0, 0, w - 1, usize::from(self.height) - 1);
        if self.written > 0 {
            match changed_rect(&self.shown, &self.pending, w) {
                Some(r) => (x0, y0, x1, y1) = r,
                None => (x1, y1) = (0, 0),
            }
        }
        // Inside the rectangle, unchanged pixels become transparent (long runs compress well).
        let transparent = self.palette.spare().filter(|_| self.written > 0);
        self.region.clear();
        for row in y0..=y1 {
            let span = row * w + x0..=row * w + x1;
            match transparent {
                Some(t) => self.region.extend(
                    self.pending[span.clone()]
                        .iter()
                        .zip(&self.shown[span])
                        .map(|(&new, &old)| if new == old { t } else { new }),
                ),
                None => self.region.extend_from_slice(&self.pending[span]),
            }
        }
        let frame = Frame {
            delay,
            dispose: DisposalMethod::Keep,
            left: x0 as u16,
            top: y0 as u16,
            width: (x1 - x0 + 1) as u16,
            height: (y1 - y0 + 1) as u16,
            transparent,
            buffer: Cow::Borrowed(&self.region),
            ..Frame::default()
        };
        self.encoder.write_frame(&frame)?;
        std::mem::swap(&mut self.shown, &mut self.pending);
        self.written += 1;
        Ok(())
    }
}

/// The smallest rectangle (x0, y0, x1, y1; inclusive) outside which `a` and `b` agree.
fn changed_rect(a: &[u8], b: &[u8], width: usize) -> Option<(usize, usize, usize, usize)> {
    let rows = a.len() / width;
    let differs = |r: usize| a[r * width..(r + 1) * width] != b[r * width..(r + 1) * width];
    let y0 = (0..rows).find(|&r| differs(r))?;
    let y1 = (y0..rows).rev().find(|&r| differs(r))?;
    let (mut x0, mut x1) = (width, 0);
    for r in y0..=y1 {
        let (ra, rb) = (
            &a[r * width..(r + 1) * width],
            &b[r * width..(r + 1) * width],
        );
        if let Some(first) = (0..width).find(|&x| ra[x] != rb[x]) {
            x0 = x0.min(first);
            x1 = x1.max((first..width).rev().find(|&x| ra[x] != rb[x]).unwrap());
        }
    }
    Some((x0, y0, x1, y1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EpisodeRecorder, Primitive, RecordOptions, Renderer, Scene, ViewConfig};

    /// Decodes a GIF into (logical width, height, per-frame delays, composited RGB frames).
    fn decode(bytes: &[u8]) -> (u16, u16, Vec<u16>, Vec<Vec<u8>>) {
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::Indexed);
        let mut d = opts.read_info(bytes).unwrap();
        let (w, h) = (d.width(), d.height());
        let pal = d.global_palette().unwrap().to_vec();
        let mut canvas = vec![0u8; usize::from(w) * usize::from(h)];
        let (mut delays, mut frames) = (Vec::new(), Vec::new());
        while let Some(f) = d.read_next_frame().unwrap() {
            for row in 0..usize::from(f.height) {
                for col in 0..usize::from(f.width) {
                    let i = f.buffer[row * usize::from(f.width) + col];
                    if Some(i) != f.transparent {
                        canvas[(usize::from(f.top) + row) * usize::from(w)
                            + usize::from(f.left)
                            + col] = i;
                    }
                }
            }
            delays.push(f.delay);
            frames.push(
                canvas
                    .iter()
                    .flat_map(|&i| pal[3 * usize::from(i)..3 * usize::from(i) + 3].to_vec())
                    .collect(),
            );
        }
        (w, h, delays, frames)
    }

    fn rgb_of(rgba: &[u8]) -> Vec<u8> {
        rgba.chunks_exact(4).flat_map(|p| p[..3].to_vec()).collect()
    }

    struct Walker {
        x: f32,
    }
    impl Scene for Walker {
        fn primitives(&self, out: &mut Vec<Primitive>) {
            out.push(Primitive::Capsule {
                a: [self.x, 0.0, 1.0],
                b: [self.x + 0.2, 0.0, 0.1],
                radius: 0.05,
            });
            out.push(Primitive::Sphere {
                center: [self.x, 0.0, 1.1],
                radius: 0.1,
            });
        }
        fn focus(&self) -> [f32; 3] {
            [self.x, 0.0, 1.0]
        }
    }

    #[test]
    fn palette_holds_the_inks_and_maps_them_exactly() {
        let mut p = Palette::for_renderer();
        assert!(p.colors().len() <= 256);
        for c in colors::all() {
            let i = p.index(c);
            assert_eq!(p.colors()[usize::from(i)], c);
        }
        // A blend halfway between sky and body maps to a colour between them.
        let (s, b) = (colors::SKY, colors::BODY[1]);
        let mid = std::array::from_fn(|k| ((u16::from(s[k]) + u16::from(b[k])) / 2) as u8);
        let i = p.index(mid);
        let got = p.colors()[usize::from(i)];
        assert!((0..3).all(|k| (i32::from(got[k]) - i32::from(mid[k])).abs() <= 24));
    }

    #[test]
    fn an_episode_decodes_to_the_frames_drawn() {
        let opts = RecordOptions::default();
        let mut rec = EpisodeRecorder::new(&opts, Vec::new()).unwrap();
        let mut renderer = Renderer::new(opts.view);
        let mut expected = Vec::new();
        let mut palette = Palette::for_renderer();
        // 11 states (reset + 10 steps): states 0, 2, 4, 6, 8, 10 become frames.
        for t in 0..=10 {
            let scene = Walker {
                x: 0.013 * t as f32,
            };
            rec.capture(&scene, t == 10).unwrap();
            if t % 2 == 0 {
                renderer.draw_scene(&scene);
                let q: Vec<u8> = renderer
                    .rgba()
                    .chunks_exact(4)
                    .flat_map(|p| {
                        let i = palette.index([p[0], p[1], p[2]]);
                        palette.colors()[usize::from(i)]
                    })
                    .collect();
                expected.push(q);
            }
        }
        assert_eq!(rec.frames(), 6);
        let (bytes, n) = rec.finish().unwrap();
        assert_eq!(n, 6);
        let (w, h, delays, frames) = decode(&bytes);
        assert_eq!((w, h), (320, 240));
        assert_eq!(frames.len(), 6);
        // 2 x 16.5 ms per frame: 3 or 4 cs, 3.3 cs on average; the last one held 1 s longer.
        assert!(
            delays[..5].iter().all(|d| (3..=4).contains(d)),
            "{delays:?}"
        );
        assert_eq!(delays.iter().sum::<u16>(), 20 + 100, "{delays:?}");
        for (k, (got, want)) in frames.iter().zip(&expected).enumerate() {
            assert!(got == want, "frame {k} differs from the drawing");
        }
        assert!(bytes.len() < 20_000, "{} bytes", bytes.len());
    }

    #[test]
    fn the_last_state_is_always_a_frame_and_still_frames_are_tiny() {
        let opts = RecordOptions {
            frame_every: 4,
            ..RecordOptions::default()
        };
        let mut rec = EpisodeRecorder::new(&opts, Vec::new()).unwrap();
        let scene = Walker { x: 0.0 };
        for t in 0..=5 {
            rec.capture(&scene, t == 5).unwrap();
        }
        let (bytes, n) = rec.finish().unwrap();
        assert_eq!(n, 3, "states 0, 4 and the last (5)");
        let (_, _, delays, frames) = decode(&bytes);
        assert_eq!(frames.len(), 3);
        assert!(
            delays[..2].iter().all(|d| (6..=7).contains(d)),
            "{delays:?}"
        );
        assert!(delays[2] >= 106, "{delays:?}");
        assert!(frames.windows(2).all(|w| w[0] == w[1]));
    }

    #[test]
    fn episodes_chain_with_a_pause_between_them() {
        let opts = RecordOptions {
            frame_every: 2,
            hold_seconds: 1.0,
            ..RecordOptions::default()
        };
        let mut rec = EpisodeRecorder::new(&opts, Vec::new()).unwrap();
        // Episode 1: states 0..=3 (frames 0, 2, 3); episode 2: states 0..=2 (frames 0, 2).
        for t in 0..=3 {
            rec.capture(&Walker { x: 0.1 * t as f32 }, t == 3).unwrap();
        }
        rec.end_episode(0.5);
        for t in 0..=2 {
            rec.capture(&Walker { x: -0.1 * t as f32 }, t == 2).unwrap();
        }
        let (bytes, n) = rec.finish().unwrap();
        assert_eq!(n, 5);
        let (_, _, delays, frames) = decode(&bytes);
        assert_eq!(frames.len(), 5);
        assert!(delays[2] >= 50 && delays[4] >= 100, "{delays:?}");
        // 5 frames of 3.3 cs, 0.5 s and 1 s of holds.
        assert_eq!(delays.iter().sum::<u16>(), 17 + 50 + 100, "{delays:?}");
    }

    #[test]
    fn writer_checks_sizes() {
        assert!(GifWriter::new(Vec::new(), 0, 10, Palette::for_renderer(), 0.1, 0.0).is_err());
        assert!(GifWriter::new(Vec::new(), 70_000, 10, Palette::for_renderer(), 0.1, 0.0).is_err());
        let mut w = GifWriter::new(Vec::new(), 4, 2, Palette::for_renderer(), 0.1, 0.0).unwrap();
        let mut r = Renderer::new(ViewConfig::new(4, 2));
        r.draw(&[], [0.0; 3]);
        w.push(r.rgba()).unwrap();
        let (_, _, _, frames) = decode(&w.finish().unwrap());
        assert_eq!(frames, [rgb_of(r.rgba())]);
    }

    #[test]
    fn changed_rect_is_tight() {
        let a = vec![0u8; 5 * 4];
        let mut b = a.clone();
        assert_eq!(changed_rect(&a, &b, 5), None);
        b[5 + 3] = 1;
        b[2 * 5 + 1] = 1;
        assert_eq!(changed_rect(&a, &b, 5), Some((1, 1, 3, 2)));
    }
}
