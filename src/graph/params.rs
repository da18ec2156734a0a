//! Parameters: named tensors at offsets of one flat buffer, so that zeroing, Adam and
//! checkpointing each touch one buffer.

use rand::{Rng, SeedableRng};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ParamId(pub usize);

#[derive(Clone, Debug)]
pub struct Param {
    /// PyTorch's state-dict name, e.g. `conv1.weight`.
    pub name: String,
    /// PyTorch's layout: conv `[out, in, kh, kw]`, transposed conv `[in, out, kh, kw]`,
    /// linear `[out, in]`, bias `[out]`.
    pub shape: Vec<usize>,
    pub offset: usize,
    pub len: usize,
    pub init: Init,
    /// Adam trains it; a non-trained state tensor (BatchNorm's running statistics) gets no
    /// gradient, so Adam leaves it exactly as its layer writes it.
    pub trained: bool,
}

/// How a parameter starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// PyTorch's default for Linear, Conv2d and ConvTranspose2d weights and biases:
    /// kaiming_uniform(a = sqrt(5)), which is U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
    Uniform { fan_in: usize },
    /// Every element `value` (BatchNorm's gamma = 1, beta = 0).
    Constant(f32),
}

impl Init {
    /// The bound of a uniform initialiser, the value of a constant one.
    pub fn bound(self) -> f32 {
        match self {
            Init::Uniform { fan_in } => 1.0 / (fan_in.max(1) as f32).sqrt(),
            Init::Constant(v) => v.abs(),
        }
    }
}

#[derive(Clone, Debug, Default)]
pub struct ParamSet {
    params: Vec<Param>,
}

impl ParamSet {
    pub fn add(&mut self, name: &str, shape: &[usize], init: Init) -> ParamId {
        self.push(name, shape, init, true)
    }

    /// A non-trained state tensor, saved and loaded with the parameters.
    pub fn add_state(&mut self, name: &str, shape: &[usize], init: Init) -> ParamId {
        self.push(name, shape, init, false)
    }

    fn push(&mut self, name: &str, shape: &[usize], init: Init, trained: bool) -> ParamId {
        let offset = self.total();
        let len = shape.iter().product();
        self.params.push(Param { name: name.to_string(), shape: shape.to_vec(), offset, len, init, trained });
        ParamId(self.params.len() - 1)
    }

    /// Elements Adam trains (state tensors not counted).
    pub fn trained_total(&self) -> usize {
        self.params.iter().filter(|p| p.trained).map(|p| p.len).sum()
    }

    pub fn get(&self, id: ParamId) -> &Param {
        &self.params[id.0]
    }

    pub fn iter(&self) -> impl Iterator<Item = (ParamId, &Param)> {
        self.params.iter().enumerate().map(|(i, p)| (ParamId(i), p))
    }

    pub fn id_by_name(&self, name: &str) -> Option<ParamId> {
        self.params.iter().position(|p| p.name == name).map(ParamId)
    }

    pub fn by_name(&self, name: &str) -> Option<&Param> {
        self.params.iter().find(|p| p.name == name)
    }

    pub fn len(&self) -> usize {
        self.params.len()
    }

    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Elements over all parameters.
    pub fn total(&self) -> usize {
        self.params.last().map_or(0, |p| p.offset + p.len)
    }

    /// Every parameter by its initialiser; uniform ones draw in parameter order from one
    /// seeded stream (constants draw nothing).
    pub fn initial_values(&self, seed: u64) -> Vec<f32> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut values = Vec::with_capacity(self.total());
        for p in &self.params {
            match p.init {
                Init::Uniform { .. } => {
                    let bound = p.init.bound();
                    values.extend((0..p.len).map(|_| rng.random_range(-bound..bound)));
                }
                Init::Constant(v) => values.extend(std::iter::repeat_n(v, p.len)),
            }
        }
        values
    }
}
