//! Pictures for people, never for the agent: an RGB [`Canvas`] with a small bitmap font,
//! the top-down subtask map (occupancy, field, graph nodes by state, trajectory, legend)
//! drawn from core's types, line plots ([`plot`], laid out by plotters), and the one place
//! that encodes PNG.
//!
//! It depends on `cgfm-core` only, so that both the simulator (its frame and plan
//! pictures) and the robot stages (the reasoning stage's subtask maps) can draw without
//! linking each other.

mod canvas;
pub mod map;
pub mod plot;
mod png_file;

pub use canvas::{Canvas, GLYPH_ADVANCE_PX, GLYPH_HEIGHT_PX, text_width_px};
pub use map::{NodeMark, SubtaskScene, draw_subtask, draw_world, draw_world_with_goals};
pub use png_file::{PngError, encode_rgb_png, write_png, write_rgb_png};
