//! Small, seeded, random but valid checkpoints, written by tests and benchmarks that
//! need a model folder without a trained one (the loading-error tests corrupt them).
//! The weights mean nothing; the physics parameters are C172-like so that rollouts stay
//! finite for a few seconds.

use std::collections::BTreeMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::Dtype;

use super::card::Components;
use super::tensors::{FnoSizes, Layout, Role};

/// The FNO sizes of the operator-variant fixtures (e6-e8): width 8, 4 modes, 2 layers.
pub const FIXTURE_FNO: (usize, usize, usize) = (8, 4, 2);

fn is_operator(variant: &str) -> bool {
    matches!(variant, "e6" | "e7" | "e8")
}

/// What to build. Defaults: `e5`, Euler, hidden 16, head 16, history 50, seed 1, a
/// log-variance head, no innovation inputs.
#[derive(Debug, Clone)]
pub struct FixtureSpec {
    /// `e1` .. `e8` (e6-e8 with the FNO encoder of [`FIXTURE_FNO`]).
    pub variant: String,
    /// `euler` or `rk4`.
    pub integrator: String,
    /// GRU hidden size.
    pub hidden: usize,
    /// Head hidden width.
    pub head: usize,
    /// Window length.
    pub history: usize,
    /// Seed of the weights.
    pub seed: u64,
    /// Include a log-variance head (e2-e5; never for e6-e8, which have none).
    pub logvar: bool,
    /// The GRU also reads the innovation inputs (`architecture.innovation`; e3-e5).
    pub innovation: bool,
    /// The last sample's innovation is held through `innovation_gain`
    /// (`architecture.innovation_hold`; with `innovation`).
    pub innovation_hold: bool,
    /// Predictions carry the warm start's mean innovation
    /// (`architecture.innovation_context`; with `innovation`).
    pub innovation_context: bool,
}

impl Default for FixtureSpec {
    fn default() -> Self {
        FixtureSpec {
            variant: "e5".into(),
            integrator: "euler".into(),
            hidden: 16,
            head: 16,
            history: 50,
            seed: 1,
            logvar: true,
            innovation: false,
            innovation_hold: false,
            innovation_context: false,
        }
    }
}

/// SplitMix64, for seeded weights without a dependency.
pub struct SplitMix(pub u64);

impl SplitMix {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// C172-like nominal parameters (SI), every key of `physics.nominal`.
pub fn nominal_c172() -> BTreeMap<String, f64> {
    [
        ("mass", 1043.3),
        ("Ixx", 1285.3),
        ("Iyy", 1824.9),
        ("Izz", 2666.9),
        ("Ixz", 0.0),
        ("S", 16.17),
        ("b", 10.91),
        ("c", 1.494),
        ("rho", 1.225),
        ("g", 9.80665),
        ("CL0", 0.31),
        ("CLa", 5.143),
        ("CLq", 3.9),
        ("CLde", -0.43),
        ("CD0", 0.031),
        ("CDk", 0.054),
        ("CYb", -0.31),
        ("CYdr", -0.187),
        ("Clb", -0.089),
        ("Clp", -0.47),
        ("Clr", 0.096),
        ("Clda", 0.178),
        ("Cldr", -0.0147),
        ("Cm0", -0.015),
        ("Cma", -0.89),
        ("Cmq", -12.4),
        ("Cmde", 1.28),
        ("Cnb", 0.065),
        ("Cnp", -0.03),
        ("Cnr", -0.099),
        ("Cnda", -0.053),
        ("Cndr", 0.0657),
        ("T0", 2400.0),
        ("T1", -12.0),
        ("de_max_pos", 0.4887),
        ("de_max_neg", 0.4887),
        ("da_max_pos", 0.2618),
        ("da_max_neg", 0.2618),
        ("dr_max_pos", 0.2793),
        ("dr_max_neg", 0.2793),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

/// Components of a variant as the fixture builds it.
pub fn components_for(variant: &str, logvar: bool) -> Components {
    let (physics, residual, gate, tau) = match variant {
        "e1" => (true, false, false, false),
        "e2" | "e6" => (false, true, false, false),
        "e3" => (true, true, false, true),
        _ => (true, true, true, true),
    };
    Components {
        physics,
        residual,
        gate,
        tau,
        logvar: logvar && residual && !is_operator(variant),
    }
}

/// Scalers of the fixture: `(mean, scale)` for x, u, w, xdot (the order of the
/// checkpoint's scaler tensors).
pub fn fixture_scalers() -> [(Vec<f64>, Vec<f64>); 4] {
    [
        (
            vec![52.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.03, 0.0, 0.0, 0.0, 0.0],
            vec![
                4.0, 1.5, 1.5, 0.1, 0.08, 0.06, 0.15, 0.06, 1.8, 1.0, 1.0, 0.3,
            ],
        ),
        (vec![0.0, 0.0, 0.0, 0.6], vec![0.1, 0.1, 0.1, 0.15]),
        (vec![0.0, 0.0, 0.0], vec![3.0, 3.0, 0.5]),
        (
            vec![0.0; 12],
            vec![
                0.8, 0.6, 0.9, 0.2, 0.15, 0.1, 0.1, 0.06, 0.06, 50.0, 50.0, 3.0,
            ],
        ),
    ]
}

/// Writes `dir/model.safetensors` and `dir/model.json` (dir is created).
pub fn write_fixture(dir: &Path, spec: &FixtureSpec) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let comps = components_for(&spec.variant, spec.logvar);
    let (nh, hh) = (spec.hidden, spec.head);
    let mut rng = SplitMix(spec.seed);
    let sc = fixture_scalers();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
    let tau_logit: f32 = -0.4;
    let log_scales: Vec<f32> = (0..7).map(|_| (0.05 * rng.uniform()) as f32).collect();
    let mut layout = Layout::new(&comps, nh, hh);
    let (fw, fm, fl) = FIXTURE_FNO;
    if is_operator(&spec.variant) {
        layout = layout.with_fno(
            FnoSizes {
                width: fw,
                modes: fm,
                layers: fl,
            },
            nh,
        );
    } else if spec.innovation {
        layout = layout.with_innovation(nh);
    }
    if spec.innovation_hold {
        layout = layout.with_innovation_gain();
    }
    for t in layout.all() {
        let len: usize = t.shape.iter().product();
        let vals: Vec<f32> = match t.role {
            Role::Scaler { index, mean } => {
                let v = if mean { &sc[index].0 } else { &sc[index].1 };
                v.iter().map(|x| *x as f32).collect()
            }
            Role::TauLogit => vec![tau_logit],
            Role::PhysicsLogScales => log_scales.clone(),
            Role::LogvarOffset => (0..len).map(|_| rng.uniform() as f32).collect(),
            Role::InnovationGain => (0..len)
                .map(|_| (1.0 + 0.5 * rng.uniform()) as f32)
                .collect(),
            Role::Layer => {
                let fan_in = match t.shape.len() {
                    2 => t.shape[1],
                    _ => nh.max(1),
                };
                let amp = 1.0 / (fan_in as f64).sqrt();
                (0..len).map(|_| (amp * rng.uniform()) as f32).collect()
            }
        };
        tensors.push((t.name.clone(), t.shape.clone(), vals));
    }
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(n, s, v)| {
            (
                n.clone(),
                s.clone(),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            )
        })
        .collect();
    let views: Vec<(String, TensorView)> = bytes
        .iter()
        .map(|(n, s, b)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).expect("consistent tensor"),
            )
        })
        .collect();
    let st = safetensors::tensor::serialize(views, &None)
        .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
    std::fs::write(dir.join("model.safetensors"), st)?;

    let ms = |k: usize| {
        let f = |v: &Vec<f64>| v.iter().map(|x| *x as f32 as f64).collect::<Vec<f64>>();
        serde_json::json!({"mean": f(&sc[k].0), "scale": f(&sc[k].1)})
    };
    let tau = 1.0 / (1.0 + (-(tau_logit as f64)).exp());
    let mut card = serde_json::json!({
        "format": "ustar-checkpoint",
        "format_version": 1,
        "name": format!("fixture-{}", spec.variant),
        "variant": spec.variant,
        "architecture": {
            "state_dim": 12, "control_dim": 4, "wind_dim": 3,
            "history": spec.history, "dt": 0.02, "hidden_size": nh, "head_hidden": hh,
            "gate_floor": 0.02, "logvar_clip": [-12.0, 6.0], "integrator": spec.integrator,
            "tau_init": 0.35,
            "components": comps,
        },
        "scalers": {"x": ms(0), "u": ms(1), "w": ms(2), "xdot": ms(3)},
        "training": {"profile": "fixture", "seed": spec.seed},
        "metrics": {},
    });
    if comps.tau {
        card["tau"] = serde_json::json!(tau);
    }
    if is_operator(&spec.variant) {
        let a = &mut card["architecture"];
        a["encoder"] = serde_json::json!("fno");
        a["fno_width"] = serde_json::json!(fw);
        a["fno_modes"] = serde_json::json!(fm);
        a["fno_layers"] = serde_json::json!(fl);
    }
    if spec.innovation {
        card["architecture"]["innovation"] = serde_json::json!(true);
    }
    if spec.innovation_hold {
        card["architecture"]["innovation_hold"] = serde_json::json!(true);
    }
    if spec.innovation_context {
        card["architecture"]["innovation_context"] = serde_json::json!(true);
    }
    if comps.physics {
        card["physics"] = serde_json::json!({
            "nominal": nominal_c172(),
            "scale_names": super::SCALE_NAMES,
            "scales": log_scales.iter().map(|v| (*v as f64).exp()).collect::<Vec<f64>>(),
            "source": "ustar test fixture (C172-like values, not a trained model)",
        });
    }
    let text = serde_json::to_string_pretty(&card).map_err(std::io::Error::other)?;
    std::fs::write(dir.join("model.json"), text)
}

/// [`synthetic_flight`] as an episode (`t` from 0 at 50 Hz, observations equal to the
/// states), for tests and benchmarks that read episodes.
pub fn synthetic_episode(id: i64, split: &str, n: usize, seed: u64) -> ustar_episode::Episode {
    let (x, u, w) = synthetic_flight(n, seed);
    ustar_episode::Episode {
        id,
        split: split.into(),
        name: String::new(),
        t: (0..n).map(|i| i as f64 * 0.02).collect(),
        controls: u,
        wind: w,
        obs_mask: vec![1; n],
        obs: x.clone(),
        state: x,
        extra_names: vec![],
        extra: vec![],
    }
}

/// The states, controls and wind of a flight, one row per sample.
pub type Flight = (Vec<[f64; 12]>, Vec<[f64; 4]>, Vec<[f64; 3]>);

/// A smooth synthetic flight of `n` samples (a gentle climbing turn with noise-free
/// kinematics), for tests and benchmarks that need windows.
pub fn synthetic_flight(n: usize, seed: u64) -> Flight {
    let mut rng = SplitMix(seed);
    let ph = [rng.uniform(), rng.uniform(), rng.uniform()];
    let mut x = Vec::with_capacity(n);
    let mut u = Vec::with_capacity(n);
    let mut w = Vec::with_capacity(n);
    let (mut pn, mut pe, mut pd) = (0.0, 0.0, -1000.0);
    for i in 0..n {
        let t = i as f64 * 0.02;
        let psi = ustar_episode::frames::wrap_angle(0.05 * t + ph[0]);
        let phi = 0.2 * (0.3 * t + ph[1]).sin();
        let theta = 0.04 + 0.02 * (0.2 * t + ph[2]).sin();
        let uu = 50.0 + 2.0 * (0.1 * t).sin();
        let s = [
            uu,
            0.3 * (0.5 * t).sin(),
            2.0 + 0.5 * (0.4 * t).cos(),
            0.02 * (0.3 * t).cos(),
            0.01 * (0.2 * t).sin(),
            0.05,
            phi,
            theta,
            psi,
            pn,
            pe,
            pd,
        ];
        let r = ustar_episode::frames::body_to_ned([s[0], s[1], s[2]], [phi, theta, psi]);
        pn += r[0] * 0.02;
        pe += r[1] * 0.02;
        pd += r[2] * 0.02;
        x.push(s);
        u.push([
            0.05 * (0.7 * t).sin(),
            0.03 * (0.5 * t).cos(),
            0.01 * (0.3 * t).sin(),
            0.6 + 0.1 * (0.1 * t).sin(),
        ]);
        w.push([2.0 + 0.5 * (0.05 * t).sin(), -1.0, 0.1 * (0.3 * t).sin()]);
    }
    (x, u, w)
}
