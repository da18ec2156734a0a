//! The frame every image becomes before it reaches a model: RGB, 66 rows by 200 columns
//! (DESIGN §4). Data sets store it as HWC u8; networks take it as CHW f32 in [0, 1].

pub const WIDTH: usize = 200;
pub const HEIGHT: usize = 66;
pub const CHANNELS: usize = 3;
/// Values in one frame (bytes as u8, elements as f32).
pub const LEN: usize = CHANNELS * HEIGHT * WIDTH;
/// The per-sample shape of a network input, `[channels, height, width]`.
pub const SHAPE: [usize; 3] = [CHANNELS, HEIGHT, WIDTH];
