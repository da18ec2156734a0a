//! One built network on one backend, with named programs compiled once and run many times.

use std::collections::HashMap;

use super::{Net, NetTensors};
use crate::error::{Error, Result};
use crate::graph::{Built, Mode, TensorId};
use crate::ops::nn::adam::{Adam, AdamConfig};
use crate::ops::{Backend, BufId, DType, Op, Program, View};

/// The program [`Session::train_step`] runs: forward, losses, backward and Adam.
pub const TRAIN: &str = "train";
/// The program [`Session::evaluate`] runs: forward and losses in evaluation mode.
pub const EVALUATE: &str = "evaluate";

/// Another build of a session's network over its parameters.
pub struct Twin {
    pub net: NetTensors,
    pub built: Built,
}

pub struct Session {
    pub net: NetTensors,
    pub built: Built,
    pub backend: Backend,
    pub adam: AdamConfig,
    programs: HashMap<String, Program>,
    /// Buffers programs share beyond the network's own, by name (a recipe's step state).
    scratch: HashMap<String, BufId>,
    /// Other builds of the network over the same parameters, by name (see [`Session::add_twin`]).
    twins: HashMap<String, Twin>,
    /// Adam steps taken so far.
    pub step: u64,
}

impl Session {
    /// Build `net` on `backend` with parameters initialised from `seed`, and compile the
    /// default [`TRAIN`] and [`EVALUATE`] programs (no input stage: the caller writes the
    /// inputs with [`Session::set_images`] and [`Session::set_labels`]).
    pub fn new(mut backend: Backend, net: Net, seed: u64, adam: AdamConfig) -> Result<Session> {
        let tensors = net.tensors;
        let built = net.graph.build(&mut backend, seed)?;
        let mut session = Session {
            net: tensors,
            built,
            backend,
            adam,
            programs: HashMap::new(),
            scratch: HashMap::new(),
            twins: HashMap::new(),
            step: 0,
        };
        session.compile(TRAIN, &session.step_ops())?;
        session.compile(EVALUATE, &session.forward_ops(Mode::Eval))?;
        Ok(session)
    }

    /// The forward pass with every loss added to its slot.
    pub fn forward_ops(&self, mode: Mode) -> Vec<Op> {
        self.built.forward(mode, false, true)
    }

    /// Forward and backward in `mode`: every parameter gradient (and every input gradient
    /// asked for), no update.
    pub fn gradient_ops(&self, mode: Mode) -> Vec<Op> {
        let mut ops = self.built.forward(mode, true, true);
        ops.extend(self.built.backward(mode, true));
        ops
    }

    /// Forward and backward in `mode` for the input gradients asked for only (no parameter
    /// gradients: what an attack step needs).
    pub fn input_gradient_ops(&self, mode: Mode) -> Vec<Op> {
        let mut ops = self.built.forward(mode, true, true);
        ops.extend(self.built.backward(mode, false));
        ops
    }

    /// The dynamic loss scale's state, where gradients are halves (waits for queued work).
    pub fn loss_scale(&self) -> Result<Option<crate::ops::nn::loss_scale::State>> {
        match self.built.buffers.loss_scale {
            None => Ok(None),
            Some(id) => Ok(Some(crate::ops::nn::loss_scale::State::from_words(&self.backend.read_u32(id)?))),
        }
    }

    /// The Adam update of every parameter from its gradient; with half-precision gradients,
    /// inside the loss scale's overflow check and update.
    pub fn update_ops(&self) -> Vec<Op> {
        use crate::ops::nn::loss_scale::{GROWTH_INTERVAL, LossScale};
        let b = self.built.buffers;
        let n = self.built.graph.params.total();
        let state = b.loss_scale.map(View::whole);
        let adam = Adam {
            config: self.adam,
            params: View::whole(b.params),
            grads: View::whole(b.grads),
            m: View::whole(b.m),
            v: View::whole(b.v),
            n,
            scalars: View::whole(b.scalars),
            loss_scale: state,
        }
        .op();
        match state {
            None => vec![adam],
            Some(state) => vec![
                LossScale::FindOverflow { grads: View::whole(b.grads), n, state }.op(),
                adam,
                LossScale::Update { state, interval: GROWTH_INTERVAL }.op(),
            ],
        }
    }

    /// Forward, losses, backward and the Adam update.
    pub fn step_ops(&self) -> Vec<Op> {
        let mut ops = self.gradient_ops(Mode::Train);
        ops.extend(self.update_ops());
        ops
    }

    /// The buffer `name` (zero-filled when first asked for; later asks must agree on its size).
    pub fn scratch(&mut self, name: &str, len: usize, dtype: DType) -> Result<BufId> {
        if let Some(&id) = self.scratch.get(name) {
            if self.backend.len(id) != len {
                return Err(Error::invalid(format!(
                    "scratch buffer {name:?} holds {}, not {len}",
                    self.backend.len(id)
                )));
            }
            return Ok(id);
        }
        let id = self.backend.alloc(len, dtype, name)?;
        self.scratch.insert(name.to_string(), id);
        Ok(id)
    }

    /// Build `net` (the same network, e.g. at another batch size or with other losses) over this
    /// session's parameters as the twin `name`: what it computes from them is the trained
    /// network's, and an update through either moves both.
    pub fn add_twin(&mut self, name: &str, net: Net) -> Result<&Twin> {
        let graph = net.graph.with_precision(self.built.graph.precision());
        let built = graph.build_sharing(&mut self.backend, &self.built)?;
        self.twins.insert(name.to_string(), Twin { net: net.tensors, built });
        Ok(&self.twins[name])
    }

    pub fn twin(&self, name: &str) -> Result<&Twin> {
        self.twins.get(name).ok_or_else(|| Error::invalid(format!("this session has no twin network {name:?}")))
    }

    /// A forward pass whose losses do not count (see [`Built::forward_scratch`]).
    pub fn forward_scratch_ops(&self, mode: Mode) -> Vec<Op> {
        self.built.forward_scratch(mode)
    }

    /// Compile `ops` into the program `name` (replacing one of that name).
    pub fn compile(&mut self, name: &str, ops: &[Op]) -> Result<()> {
        let program = self.backend.compile(ops)?;
        self.programs.insert(name.to_string(), program);
        Ok(())
    }

    /// Drop a program and the scratch buffers it holds.
    pub fn drop_program(&mut self, name: &str) {
        self.programs.remove(name);
    }

    pub fn program(&self, name: &str) -> Option<&Program> {
        self.programs.get(name)
    }

    /// Queue program `name` (does not wait on the GPU).
    pub fn run(&self, name: &str) -> Result<()> {
        let program =
            self.programs.get(name).ok_or_else(|| Error::invalid(format!("this session has no {name:?} program")))?;
        self.backend.run(program)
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

    /// Write the speeds (over [`super::SPEED_SCALE`]) of the next step, where the network takes
    /// them.
    pub fn set_speed(&mut self, speed: &[f32]) -> Result<()> {
        match self.net.speed {
            Some(t) => self.write(t, speed),
            None => Ok(()),
        }
    }

    /// Write the throttle targets of the next step, where the network has a throttle output.
    pub fn set_throttle(&mut self, throttle: &[f32]) -> Result<()> {
        match self.net.throttle_label {
            Some(t) => self.write(t, throttle),
            None => Ok(()),
        }
    }

    fn write(&mut self, t: TensorId, data: &[f32]) -> Result<()> {
        let expected = self.built.len(t);
        if data.len() != expected {
            return Err(Error::invalid(format!("expected {expected} values for the batch, got {}", data.len())));
        }
        self.backend.write_f32(self.built.value(t).buf, 0, data)
    }

    /// One training step on the current batch: Adam's scalars for the next step, then the
    /// [`TRAIN`] program (queued; does not wait on the GPU).
    pub fn train_step(&mut self) -> Result<()> {
        self.train_step_of(TRAIN)
    }

    /// As [`Session::train_step`], with the step program `program` (a method with several).
    pub fn train_step_of(&mut self, program: &str) -> Result<()> {
        self.step += 1;
        let scalars = self.adam.step_scalars(self.step);
        self.backend.write_f32(self.built.buffers.scalars, 0, &scalars)?;
        self.run(program)
    }

    /// The [`EVALUATE`] program: forward pass and losses only.
    pub fn evaluate(&mut self) -> Result<()> {
        self.run(EVALUATE)
    }

    /// Each loss term's name and its sum since the last [`Session::reset_losses`], in graph order.
    pub fn losses(&self) -> Result<Vec<(String, f32)>> {
        let values = self.backend.read_f32(self.built.buffers.losses)?;
        Ok(self.built.loss_names().iter().cloned().zip(values).collect())
    }

    /// A fresh Adam: moments zeroed and the step count restarted (the parameters stay).
    pub fn reset_optimizer(&mut self) -> Result<()> {
        let n = self.built.graph.params.total();
        for buf in [self.built.buffers.m, self.built.buffers.v] {
            self.backend.write_f32(buf, 0, &vec![0.0; n])?;
        }
        self.step = 0;
        Ok(())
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
        2.0 * self.built.step_macs() as f64
    }
}
