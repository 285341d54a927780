//! Side views of environment scenes and animated GIFs of episodes.
//!
//! A [`Renderer`] draws a [`Scene`] orthographically onto the x–z plane (x to the right, z up,
//! seen from the -y side so that bodies at larger y are farther and drawn first): capsules as
//! thick round-capped lines, spheres as discs, the ground as a line with tick marks every
//! 0.25 m (longer every metre) so that motion shows, and a camera that keeps the scene's focus
//! at the centre column. A [`GifWriter`] turns frames into an animated GIF with one fixed
//! palette built from the few colours the renderer uses (and their anti-aliasing blends), so
//! every frame maps pixels by a table lookup and files stay small; each frame after the first
//! only stores the rectangle that changed. [`EpisodeRecorder`] ties both to an episode.
//! [`chart`] draws learning curves and the paper's figures (plotters).

pub mod chart;
mod draw;
mod encode;

pub use draw::{Renderer, ViewConfig};
pub use encode::{GifWriter, Palette};
pub use selftransfer_envs::{Primitive, Scene};

/// Control step of the locomotion environments (4 physics sub-steps of 4.125 ms).
pub const LOCOMOTION_STEP_SECONDS: f64 = 0.0165;

/// How an episode becomes a GIF.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecordOptions {
    pub view: ViewConfig,
    /// Simulated seconds per environment step.
    pub step_seconds: f64,
    /// Draw every k-th step (2 at 0.0165 s per step: about 30 frames per second).
    pub frame_every: u32,
    /// Extra time the last frame stays on screen before the GIF loops.
    pub hold_seconds: f64,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            view: ViewConfig::default(),
            step_seconds: LOCOMOTION_STEP_SECONDS,
            frame_every: 2,
            hold_seconds: 1.0,
        }
    }
}

/// Draws the states of one episode into a GIF: call [`EpisodeRecorder::capture`] after the
/// reset and after every step; every `frame_every`-th state and the last one become frames.
pub struct EpisodeRecorder<W: std::io::Write> {
    renderer: Renderer,
    writer: GifWriter<W>,
    frame_every: u32,
    state: u64,
}

impl<W: std::io::Write> EpisodeRecorder<W> {
    pub fn new(opts: &RecordOptions, out: W) -> Result<Self, gif::EncodingError> {
        let every = opts.frame_every.max(1);
        let renderer = Renderer::new(opts.view);
        let writer = GifWriter::new(
            out,
            opts.view.width,
            opts.view.height,
            Palette::for_renderer(),
            opts.step_seconds * f64::from(every),
            opts.hold_seconds,
        )?;
        Ok(Self {
            renderer,
            writer,
            frame_every: every,
            state: 0,
        })
    }

    /// Records the current state; `last` forces a frame (the episode's final state).
    pub fn capture(&mut self, scene: &dyn Scene, last: bool) -> Result<(), gif::EncodingError> {
        if last || self.state.is_multiple_of(u64::from(self.frame_every)) {
            self.renderer.draw_scene(scene);
            self.writer.push(self.renderer.rgba())?;
        }
        self.state += 1;
        Ok(())
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.writer.frames()
    }

    /// Ends an episode: its last frame stays `seconds` longer, and the next capture (the next
    /// episode's first state) is always drawn.
    pub fn end_episode(&mut self, seconds: f64) {
        self.writer.hold(seconds);
        self.state = 0;
    }

    /// Writes the pending frame and the GIF trailer; returns the output and the frame count.
    pub fn finish(self) -> Result<(W, u64), gif::EncodingError> {
        let n = self.writer.frames();
        Ok((self.writer.finish()?, n))
    }
}
