//! The run's TensorBoard log (`RUN/tb/`, `tensorboard --logdir RUN/tb`): per epoch every loss of
//! the method, the validation loss, c and the speed; for methods with a decoder, the last
//! training step's first frames as the network saw them, as the decoder rebuilt them, and clean.

use super::EpochLog;
use crate::error::Result;
use crate::frame::{HEIGHT, LEN, WIDTH};
use crate::models::Session;
use crate::plot::{BLACK, CHAR_HEIGHT, Canvas, WHITE};
use crate::run::RunDir;
use crate::tensorboard::{EventWriter, Value, image, scalar};

/// Frames shown per epoch.
const SHOWN: usize = 4;
/// The height of the column titles over the frames.
const TITLE: usize = CHAR_HEIGHT + 4;

pub struct Board {
    writer: EventWriter,
}

impl Board {
    /// A new event file in the run's board (a resumed run adds one; TensorBoard reads them in
    /// turn). An epoch's events follow its checkpoint, so a resumed run never repeats a step.
    pub fn open(run: &RunDir) -> Result<Board> {
        Ok(Board { writer: EventWriter::create(&run.file(crate::run::BOARD))? })
    }

    /// One epoch's scalars (and the reconstructions, if any), at step `log.epoch`.
    pub fn epoch(&mut self, log: &EpochLog, reconstructions: Option<Value>) -> Result<()> {
        let mut values: Vec<Value> = log.train.iter().map(|(name, v)| scalar(&format!("train/{name}"), *v)).collect();
        values.push(scalar("train/total", log.train_total));
        values.push(scalar("validation/loss", log.validation));
        values.push(scalar("curriculum/c", log.c));
        values.push(scalar("speed/images_per_s", log.images_per_second as f32));
        values.push(scalar("speed/epoch_seconds", log.seconds as f32));
        if let Some((scale, skipped)) = log.loss_scale {
            values.push(scalar("precision/loss_scale", scale));
            values.push(scalar("precision/skipped_steps", skipped as f32));
        }
        values.extend(reconstructions);
        self.writer.summary(log.epoch as i64, values)
    }
}

/// For a network with a decoder, the last step's first frames in three columns: the input (the
/// perturbed frame), the decoder's output and the clean target. Read before anything else runs
/// the network again.
pub fn reconstructions(session: &Session) -> Result<Option<Value>> {
    let net = &session.net;
    let (Some(reconstruction), Some(clean)) = (net.reconstruction, net.clean) else { return Ok(None) };
    let shown = session.batch().min(SHOWN);
    let columns = [("input", net.image), ("reconstruction", reconstruction), ("clean", clean)];
    let mut canvas = Canvas::new(WIDTH * columns.len(), TITLE + HEIGHT * shown, WHITE);
    for (c, (title, tensor)) in columns.iter().enumerate() {
        canvas.text(c * WIDTH + 2, 2, title, BLACK, 1);
        let frames = crate::frame::from_network(&session.read(*tensor)?[..shown * LEN]);
        for (row, frame) in frames.chunks(LEN).enumerate() {
            canvas.blit(c * WIDTH, TITLE + row * HEIGHT, WIDTH, HEIGHT, frame);
        }
    }
    Ok(Some(image("reconstructions", canvas.width, canvas.height, &canvas.pixels)?))
}
