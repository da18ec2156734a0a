//! `autojoin ablate`: the paper's ablation studies as comparisons of AutoJoin variants, each
//! trained and evaluated alike by [`super::run_variants`] into `OUT/<variant>/`.

use super::{Comparison, Progress, Shared, Variant};
use crate::device::DeviceChoice;
use crate::error::Result;
use crate::train::{Method, TrainConfig};

/// An ablation study.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Study {
    /// Subsets of the 15 training ops (without RGB, without HSV, RGB only, ...) against all.
    Ops,
    /// Wider intensity ranges: c_max 1.1 .. 1.4 and c_min 0.1 .. 0.4 against [0, c).
    Intensity,
    /// With and without the full set of ops per block (FS) and random intensities (RI).
    Fsri,
    /// With and without the decoder (AutoJoin against Standard (FSRI)).
    Dae,
    /// The feedback loop's (lambda1, lambda2, lambda3) triples against AutoJoin.
    Feedback,
}

crate::named::impl_named!(Study {
    Ops = "ops": "subsets of the 15 training ops (without RGB, without HSV, RGB only, ...) and the 15 with the four lighting changes, against all 15",
    Intensity = "intensity": "wider intensity ranges: c_max 1.1 .. 1.4 and c_min 0.1 .. 0.4 against [0, c)",
    Fsri = "fsri": "with and without the full set of ops per block (FS) and random intensities (RI)",
    Dae = "dae": "with and without the decoder (AutoJoin against Standard (FSRI))",
    Feedback = "feedback": "the feedback loop's (lambda1, lambda2, lambda3) triples against AutoJoin",
});

const RGB: [&str; 6] = ["r_darker", "r_lighter", "g_darker", "g_lighter", "b_darker", "b_lighter"];
const HSV: [&str; 6] = ["h_darker", "h_lighter", "s_darker", "s_lighter", "v_darker", "v_lighter"];

/// The ops of the named groups.
fn ops(groups: &[&[&str]]) -> Vec<String> {
    groups.iter().flat_map(|g| g.iter().map(|o| o.to_string())).collect()
}

/// A variant of `method` named `name` (its folder the name in lower case, spaces as dashes)
/// with `change` applied to the shared settings.
fn variant(shared: &Shared, method: &str, name: &str, change: impl FnOnce(&mut TrainConfig)) -> Result<Variant> {
    let folder: String =
        name.to_lowercase().chars().map(|c| if c.is_ascii_alphanumeric() || c == '.' { c } else { '-' }).collect();
    let mut config = shared.train_config(Method::parse(method)?, &folder);
    change(&mut config);
    Ok(Variant { name: name.to_string(), config })
}

/// The study's variants, the unablated AutoJoin first.
pub fn variants(study: Study, shared: &Shared) -> Result<Vec<Variant>> {
    let mut out = vec![variant(shared, "autojoin", "autojoin", |_| {})?];
    let blur_noise_distort: &[&str] = &["blur", "noise", "distort"];
    match study {
        Study::Ops => {
            let sets: [(&str, Vec<String>); 9] = [
                ("without RGB", ops(&[&HSV, blur_noise_distort])),
                ("without HSV", ops(&[&RGB, blur_noise_distort])),
                ("without blur noise distort", ops(&[&RGB, &HSV])),
                ("RGB only", ops(&[&RGB])),
                ("HSV only", ops(&[&HSV])),
                ("RGB and noise", ops(&[&RGB, &["noise"]])),
                ("HSV and noise", ops(&[&HSV, &["noise"]])),
                ("without blur and distort", ops(&[&RGB, &HSV, &["noise"]])),
                ("with lighting", ops(&[&["paper", "lighting"]])),
            ];
            for (name, set) in sets {
                out.push(variant(shared, "autojoin", name, |c| c.ops = set)?);
            }
        }
        Study::Intensity => {
            for max in [1.1f32, 1.2, 1.3, 1.4] {
                out.push(variant(shared, "autojoin", &format!("c max {max}"), |c| c.intensity_max = Some(max))?);
            }
            for min in [0.1f32, 0.2, 0.3, 0.4] {
                out.push(variant(shared, "autojoin", &format!("c min {min}"), |c| c.intensity_min = min)?);
            }
        }
        Study::Fsri => {
            out.push(variant(shared, "autojoin", "without FS", |c| c.no_fs = true)?);
            out.push(variant(shared, "autojoin", "without RI", |c| c.no_ri = true)?);
            out.push(variant(shared, "autojoin", "without FS and RI", |c| {
                c.no_fs = true;
                c.no_ri = true;
            })?);
        }
        Study::Dae => out.push(variant(shared, "fsri", "without decoder", |_| {})?),
        Study::Feedback => {
            for (l1, l2, l3) in [(10.0, 1.0, 1.0), (1.0, 10.0, 1.0), (1.0, 1.0, 10.0)] {
                out.push(variant(shared, "autojoin", &format!("feedback {l1} {l2} {l3}"), |c| {
                    c.joint = crate::train::JointSettings { lambda1: l1, lambda2: l2, lambda3: l3 };
                })?);
            }
        }
    }
    Ok(out)
}

/// Run the study: every variant trained (or resumed, or kept), evaluated, tabled in `shared.out`.
pub fn run(study: Study, shared: &Shared, device: DeviceChoice, progress: &mut dyn Progress) -> Result<Comparison> {
    super::run_variants(shared, variants(study, shared)?, device, progress)
}
