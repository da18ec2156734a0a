//! One built network on one backend, with its training step compiled once.

use super::{Net, NetTensors};
use crate::error::{Error, Result};
use crate::graph::{Built, Layer, TensorId};
use crate::ops::adam::{Adam, AdamConfig};
use crate::ops::{Backend, Program};

pub struct Session {
    pub net: NetTensors,
    pub built: Built,
    pub backend: Backend,
    pub adam: AdamConfig,
    /// `None` for an inference-only session.
    train: Option<Program>,
    evaluate: Program,
    /// Adam steps taken so far.
    pub step: u64,
}

impl Session {
    /// Build `net` on `backend` with parameters initialised from `seed`, and compile its
    /// training step (forward, losses, backward, Adam: one program, one submission) and its
    /// evaluation pass (forward and losses only).
    pub fn new(mut backend: Backend, net: Net, seed: u64, adam: AdamConfig) -> Result<Session> {
        let tensors = net.tensors;
        let built = net.graph.build(&mut backend, seed)?;
        let mut session =
            Session { net: tensors, built, backend, adam, train: None, evaluate: Program::Cpu(Vec::new()), step: 0 };
        session.recompile(&[], &[])?;
        Ok(session)
    }

    /// Forward, losses, backward and the Adam update: the training step after its input.
    pub fn step_ops(&self) -> Vec<crate::ops::Op> {
        let b = self.built.buffers;
        let mut ops = self.built.forward(true, true);
        ops.extend(self.built.backward());
        ops.push(
            Adam {
                config: self.adam,
                params: crate::ops::View::whole(b.params),
                grads: crate::ops::View::whole(b.grads),
                m: crate::ops::View::whole(b.m),
                v: crate::ops::View::whole(b.v),
                n: self.built.graph.params.total(),
                scalars: crate::ops::View::whole(b.scalars),
            }
            .op(),
        );
        ops
    }

    /// Compile the training step and the evaluation pass, each after the given input ops (the
    /// GPU data pipeline that fills the image, clean and label tensors), into one program each.
    pub fn recompile(&mut self, train_input: &[crate::ops::Op], evaluate_input: &[crate::ops::Op]) -> Result<()> {
        let mut train = train_input.to_vec();
        train.extend(self.step_ops());
        self.train = Some(self.backend.compile(&train)?);
        self.recompile_evaluation(evaluate_input)
    }

    /// Compile the evaluation pass after `evaluate_input`.
    pub fn recompile_evaluation(&mut self, evaluate_input: &[crate::ops::Op]) -> Result<()> {
        let mut evaluate = evaluate_input.to_vec();
        evaluate.extend(self.built.forward(false, true));
        self.evaluate = self.backend.compile(&evaluate)?;
        Ok(())
    }

    /// Drop the training step and the scratch buffers it holds (an inference-only session).
    pub fn drop_training(&mut self) {
        self.train = None;
    }

    pub fn batch(&self) -> usize {
        self.built.graph.batch
    }

    /// Write the network input (and the reconstruction target) for the next step.
    pub fn set_images(&mut self, image: &[f32], clean: Option<&[f32]>) -> Result<()> {
        self.write(self.net.image, image)?;
        match (self.net.clean, clean) {
            (Some(t), Some(data)) => self.write(t, data),
            (Some(t), None) => self.write(t, image),
            (None, _) => Ok(()),
        }
    }

    pub fn set_labels(&mut self, labels: &[f32]) -> Result<()> {
        self.write(self.net.label, labels)
    }

    fn write(&mut self, t: TensorId, data: &[f32]) -> Result<()> {
        let expected = self.built.len(t);
        if data.len() != expected {
            return Err(Error::invalid(format!("expected {expected} values for the batch, got {}", data.len())));
        }
        self.backend.write_f32(self.built.value(t).buf, 0, data)
    }

    /// One training step on the current batch (queued; does not wait on the GPU).
    pub fn train_step(&mut self) -> Result<()> {
        self.step += 1;
        let scalars = self.adam.step_scalars(self.step);
        self.backend.write_f32(self.built.buffers.scalars, 0, &scalars)?;
        match &self.train {
            Some(program) => self.backend.run(program),
            None => Err(Error::invalid("this session was built for inference only")),
        }
    }

    /// Forward pass and losses only.
    pub fn evaluate(&mut self) -> Result<()> {
        self.backend.run(&self.evaluate)
    }

    /// The train and evaluation programs (for timing).
    pub fn train_program(&self) -> Option<&Program> {
        self.train.as_ref()
    }

    /// Loss sums since the last [`Session::reset_losses`]: (regression, reconstruction).
    pub fn losses(&self) -> Result<(f32, Option<f32>)> {
        let values = self.backend.read_f32(self.built.buffers.losses)?;
        let slot = |t: TensorId| self.built.loss_slot(t).map(|v| values[v.offset]);
        Ok((slot(self.net.regression_loss).unwrap_or(0.0), self.net.reconstruction_loss.and_then(slot)))
    }

    pub fn reset_losses(&mut self) -> Result<()> {
        let n = self.backend.len(self.built.buffers.losses);
        self.backend.write_f32(self.built.buffers.losses, 0, &vec![0.0; n])
    }

    pub fn read(&self, t: TensorId) -> Result<Vec<f32>> {
        let v = self.backend.read_f32(self.built.value(t).buf)?;
        Ok(v[..self.built.len(t)].to_vec())
    }

    /// All parameters, flat, in graph order.
    pub fn parameters(&self) -> Result<Vec<f32>> {
        self.backend.read_f32(self.built.buffers.params)
    }

    pub fn set_parameters(&mut self, values: &[f32]) -> Result<()> {
        if values.len() != self.built.graph.params.total() {
            return Err(Error::invalid(format!(
                "{} parameter values for a network of {}",
                values.len(),
                self.built.graph.params.total()
            )));
        }
        self.backend.write_f32(self.built.buffers.params, 0, values)
    }

    /// Floating-point operations of one training step, counted as 2 x the multiply-adds of
    /// every forward product, weight gradient and input gradient the step computes (the first
    /// layer computes no input gradient). Elementwise work is not counted.
    pub fn flops_per_step(&self) -> f64 {
        let g = &self.built.graph;
        let mut macs = 0usize;
        for node in &g.nodes {
            let input_grad = node.inputs.first().is_some_and(|&t| self.built.has_grad(t));
            let per_pass = match &node.layer {
                Layer::Linear { inputs, outputs, .. } => g.batch * inputs * outputs,
                Layer::Conv { geom, .. } | Layer::ConvTranspose { geom, .. } => geom.macs(),
                _ => 0,
            };
            macs += per_pass * (2 + input_grad as usize);
        }
        2.0 * macs as f64
    }
}
