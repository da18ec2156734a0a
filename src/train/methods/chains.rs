//! What the recipes that mix images share (AugMix, AugMax): the clean batch, the network input's
//! views, a clean validation, and AugMix's op chains: per image of the
//! step, `AUGMIX_WIDTH` chains of up to `AUGMIX_DEPTH` Single cases, each pass drawn on the GPU
//! by the schedule kernel (`Draw::AugMixOp`; the identity past the chain's drawn depth) and
//! applied to the previous pass's 8-bit result, as the original applies ops to u8 images.

use crate::error::Result;
use crate::frame;
use crate::graph::Mode;
use crate::input::InputStage;
use crate::models::{EVALUATE, Session};
use crate::ops::augment::augmix::{MIX_WEIGHTS, Mix};
use crate::ops::augment::perturb::{CompactImages, ImageList, Perturb};
use crate::ops::{DType, Op, View};
use crate::perturb::{AUGMIX_DEPTH, AUGMIX_WIDTH, Draw, SPEC_WORDS, augmix_slot};

/// Chain `j`'s result (f32 CHW, the batch), by name in the session.
pub fn chain_buffer(j: usize) -> String {
    format!("augmix chain {j}")
}

/// The ops that draw and apply the chains of mixed image `a` (0 or 1) for the step's batch;
/// returns the three chains' result buffers. Every pass writes its images' f32 result; a pass
/// after the first runs only over the images whose chain is that long (listed on the GPU, the
/// grid read from the list), so a chain of depth d costs d passes and its last one's result
/// stands.
pub fn chain_ops(
    session: &mut Session,
    input: &InputStage,
    a: usize,
    ops: &mut Vec<Op>,
) -> Result<[View; AUGMIX_WIDTH]> {
    let b = input.batch;
    let bytes = [
        View::whole(session.scratch("augmix pass 0", b * frame::LEN, DType::U32)?),
        View::whole(session.scratch("augmix pass 1", b * frame::LEN, DType::U32)?),
    ];
    let list = ImageList {
        images: View::whole(session.scratch("augmix pass images", b, DType::U32)?),
        grid: View::whole(session.scratch("augmix pass grid", 3, DType::U32)?),
    };
    let mut chains = Vec::with_capacity(AUGMIX_WIDTH);
    for j in 0..AUGMIX_WIDTH {
        let chain = View::whole(session.scratch(&chain_buffer(j), b * frame::LEN, DType::F32)?);
        for t in 0..AUGMIX_DEPTH {
            let specs = View::whole(session.scratch(&format!("augmix specs {t}"), b * SPEC_WORDS, DType::U32)?);
            ops.push(input.schedule_op(Draw::AugMixOp(augmix_slot(a, j, t)), specs));
            let mut pass = Perturb { network: Some(chain), ..input.perturb(specs) };
            if t > 0 {
                // Only the chains that reach depth t: the draw is the identity past a chain's end.
                let (height, width) = (frame::HEIGHT, frame::WIDTH);
                ops.push(CompactImages { specs, batch: b, height, width, list }.op());
                pass.only = Some(list);
                pass.source = bytes[(t - 1) % 2];
                pass.unpacked_source = true;
            }
            if t + 1 < AUGMIX_DEPTH {
                pass.bytes = Some(bytes[t % 2]);
            }
            ops.push(pass.op());
        }
        chains.push(chain);
    }
    Ok(chains.try_into().expect("one buffer per chain"))
}

const CLEAN: &str = "augmix clean";
/// All-zero weights: a "mix" that is the clean image (validation feeds it to every view).
const NO_MIX: &str = "augmix no-mix weights";

/// The views of each image in the session's batch (1 when the network sees one image each).
pub fn views(session: &Session, input: &InputStage) -> usize {
    session.batch() / input.batch
}

/// Gather, and the clean batch into a buffer of its own, returned (and, `into_network`, into
/// view 0 of the network input).
pub fn clean_ops(session: &mut Session, input: &InputStage, into_network: bool) -> Result<(Vec<Op>, View)> {
    let clean = View::whole(session.scratch(CLEAN, input.batch * frame::LEN, DType::F32)?);
    let network = into_network.then(|| session.built.value(session.net.image));
    let perturb = Perturb { network, clean: Some(clean), ..input.perturb(input.fixed_specs()) };
    Ok((vec![input.gather_op(), perturb.op()], clean))
}

/// View `v` of the network input (views are blocks of the input batch).
pub fn view_of(session: &Session, input: &InputStage, v: usize) -> View {
    let image = session.built.value(session.net.image);
    View::at(image.buf, v * input.batch * frame::LEN)
}

/// The validation program of a network over several views: the clean batch in every view, so
/// the consistency term is zero and the validation loss is the task loss on clean frames, as
/// for every other method.
pub fn compile_clean_validation(session: &mut Session, input: &InputStage) -> Result<()> {
    let (mut ops, clean) = clean_ops(session, input, true)?;
    let none = View::whole(session.scratch(NO_MIX, input.batch * MIX_WEIGHTS, DType::F32)?);
    for v in 1..views(session, input) {
        let out = view_of(session, input, v);
        ops.push(
            Mix { batch: input.batch, len: frame::LEN, weights: none, x: clean, chains: [clean; AUGMIX_WIDTH], out }
                .op(),
        );
    }
    ops.extend(session.forward_ops(Mode::Eval));
    session.compile(EVALUATE, &ops)
}
