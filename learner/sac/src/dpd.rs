//! Dual Policy Distillation (Lai et al. 2020, arXiv 2006.04061) on SAC: two learners, each
//! also pulled toward its partner's actions on states where the partner's critic says the
//! partner is better.
//!
//! For a student S, its partner (teacher) T and a batch of states s_b from T's replay buffer,
//! with deterministic actions a_S = tanh(mu_S(s)), a_T = tanh(mu_T(s)) (in the [-1, 1] action
//! space the critics and the replay buffer use):
//!
//!   xi_b = Q_T(s_b, a_T) - Q_S(s_b, a_T)              (Q: the minimum of the twin critics)
//!   w_b  = clip(exp(beta xi_b), 0.01, 100),   w~_b = w_b / mean_b(w_b)
//!   L    = mean_b w~_b || tanh(mu_S(s_b)) - a_T ||^2
//!
//! The student's critic is read at the teacher's action, as in the DPD code (`dis_train` in
//! kiminh/dual-policy-distillation, baselines/dpd_ddpg/ddpg.py); `student_q = "own-action"`
//! reads it at the student's own action a_S instead. The DPD code normalises the weights by
//! their sum and averages the squared error over action dimensions; the mean and the sum here
//! differ from it by the constant factor act_dim, which Adam's step size does not see.
//!
//! Only the student's actor gets a gradient; both critics and the teacher's actor are read
//! under no_grad. The squared error on the squashed mean is DPD's deterministic-policy loss
//! carried over to a squashed Gaussian: it moves the mode toward the teacher's action and
//! leaves log_std to SAC's entropy term (a log-likelihood loss would also shrink the student's
//! variance, fighting the temperature). docs/ALGORITHMS.md gives the full reasoning.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::{Adam, Sac};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DpdConfig {
    /// beta, the temperature of the advantage weight (DPD code: 1).
    pub beta: f64,
    /// States per distillation step (DPD code: 512).
    pub batch_size: usize,
    /// Learning rate of the distillation optimiser (`None`: the actor's).
    pub lr: Option<f64>,
    /// Where the student's critic is read in the advantage xi (DPD code: the teacher's
    /// action). A file without the field reads as `own-action`, the setting it was written with.
    #[serde(default = "StudentQ::before_the_option")]
    pub student_q: StudentQ,
}

/// The action at which the student's critic is read in the distillation weight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StudentQ {
    /// Q_S(s, a_T): how much better the teacher's action is, by both critics' judgement of it
    /// (the DPD code).
    TeacherAction,
    /// Q_S(s, a_S): the teacher's value of its action against the student's of its own.
    OwnAction,
}

impl StudentQ {
    fn before_the_option() -> Self {
        Self::OwnAction
    }

    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Self::TeacherAction => "teacher-action",
            Self::OwnAction => "own-action",
        }
    }
}

impl std::str::FromStr for StudentQ {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "teacher-action" => Ok(Self::TeacherAction),
            "own-action" => Ok(Self::OwnAction),
            _ => Err(format!(
                "unknown student-q {s:?}: expected teacher-action or own-action"
            )),
        }
    }
}

impl Default for DpdConfig {
    fn default() -> Self {
        Self {
            beta: 1.0,
            batch_size: 512,
            lr: None,
            student_q: StudentQ::TeacherAction,
        }
    }
}

/// The clip range of the weights, as in the DPD code.
pub const WEIGHT_MIN: f64 = 0.01;
pub const WEIGHT_MAX: f64 = 100.0;

/// w~ = w / mean(w) with w = clip(exp(beta (q_teacher - q_student)), 0.01, 100).
pub fn distillation_weights(q_teacher: &Tensor, q_student: &Tensor, beta: f64) -> Tensor {
    let w = ((q_teacher - q_student) * beta)
        .exp()
        .clamp(WEIGHT_MIN, WEIGHT_MAX);
    &w / w.mean(Kind::Float)
}

/// mean_b w_b || a_student_b - a_teacher_b ||^2.
pub fn distillation_loss(a_student: &Tensor, a_teacher: &Tensor, weights: &Tensor) -> Tensor {
    let sq = (a_student - a_teacher)
        .square()
        .sum_dim_intlist(-1, false, Kind::Float);
    (sq * weights).mean(Kind::Float)
}

/// Scalars of one distillation step.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct DistillStats {
    pub loss: f64,
    /// Share of the batch where the teacher's Q is the higher one (xi > 0).
    pub teacher_better: f64,
}

/// What a student needs of its teacher for one step: states s_b from the teacher's replay
/// buffer, the teacher's action a_T = tanh(mu_T(s_b)) and Q_T(s_b, a_T). In one process it is
/// computed from the partner's learner ([`TeacherBatch::sample`]); in the cluster the partner's
/// own process computes it and sends it over gRPC (`LearnerService.DistillBatch`), and
/// [`TeacherBatch::from_rows`] checks what arrived.
pub struct TeacherBatch {
    /// B x obs_dim.
    pub obs: Tensor,
    /// B x act_dim, in [-1, 1].
    pub action: Tensor,
    /// B.
    pub q: Tensor,
}

impl TeacherBatch {
    /// `n` states drawn (with `rng`) from `teacher`'s replay buffer, with its actions and Q.
    pub fn sample(
        teacher: &mut crate::Learner,
        n: usize,
        rng: &mut impl rand::Rng,
    ) -> Option<Self> {
        if teacher.replay.is_empty() {
            return None;
        }
        let obs = teacher.replay.sample(n, rng, teacher.device).obs;
        Some(Self::label(&teacher.sac, obs))
    }

    /// The teacher's actions and Q-values on `obs`.
    pub fn label(teacher: &Sac, obs: Tensor) -> Self {
        tch::no_grad(|| {
            let action = teacher.actor.forward(&obs).0.tanh();
            let q = teacher.critic.forward(&obs, &action).amin(0, false);
            Self { obs, action, q }
        })
    }

    pub fn len(&self) -> usize {
        self.q.size()[0] as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The batch as flat row-major vectors (obs, action, q): the wire format.
    pub fn to_rows(&self) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let flat = |t: &Tensor| Vec::<f32>::try_from(t.reshape([-1])).unwrap_or_default();
        (flat(&self.obs), flat(&self.action), flat(&self.q))
    }

    /// Rebuilds a batch from the wire format, refusing wrong shapes and non-finite values.
    pub fn from_rows(
        obs: &[f32],
        action: &[f32],
        q: &[f32],
        obs_dim: usize,
        act_dim: usize,
        device: tch::Device,
    ) -> Result<Self, String> {
        let b = q.len();
        if b == 0 {
            return Err("an empty distillation batch".into());
        }
        if obs.len() != b * obs_dim || action.len() != b * act_dim {
            return Err(format!(
                "a batch of {b} states needs obs of {b} x {obs_dim} and actions of {b} x {act_dim}, got {} and {} values",
                obs.len(),
                action.len()
            ));
        }
        if !obs.iter().chain(action).chain(q).all(|v| v.is_finite()) {
            return Err("the distillation batch holds NaN or infinite values".into());
        }
        if action.iter().any(|a| a.abs() > 1.0) {
            return Err("teacher actions must lie in [-1, 1]".into());
        }
        let t = |v: &[f32], shape: &[i64]| Tensor::from_slice(v).reshape(shape).to_device(device);
        Ok(Self {
            obs: t(obs, &[b as i64, obs_dim as i64]),
            action: t(action, &[b as i64, act_dim as i64]),
            q: t(q, &[b as i64]),
        })
    }
}

/// The distillation optimiser of one learner (Adam over its actor's parameters).
pub struct Distiller {
    pub config: DpdConfig,
    pub opt: Adam,
}

impl Distiller {
    pub fn new(config: DpdConfig, student: &Sac) -> Self {
        let lr = config.lr.unwrap_or(student.config.actor_lr);
        Self {
            opt: Adam::new(&student.actor.params.flat, lr, student.config.adam_eps),
            config,
        }
    }

    /// One step of L on a teacher batch.
    pub fn step(&mut self, student: &mut Sac, teacher: &TeacherBatch) -> DistillStats {
        let obs = &teacher.obs;
        // One student forward, with gradients for the loss; its critic is read under no_grad.
        let a_student = student.actor.forward(obs).0.tanh();
        let q_s = tch::no_grad(|| {
            let at = match self.config.student_q {
                StudentQ::TeacherAction => teacher.action.shallow_clone(),
                StudentQ::OwnAction => a_student.detach(),
            };
            student.critic.forward(obs, &at).amin(0, false)
        });
        let weights = distillation_weights(&teacher.q, &q_s, self.config.beta);
        let loss = distillation_loss(&a_student, &teacher.action, &weights);
        let params: Vec<&Tensor> = student.actor.params.params.iter().collect();
        let grads = Tensor::run_backward(&[&loss], &params, false, false);
        self.opt.step_grads(&mut student.actor.params.flat, &grads);
        DistillStats {
            loss: loss.double_value(&[]),
            teacher_better: teacher
                .q
                .gt_tensor(&q_s)
                .to_kind(Kind::Float)
                .mean(Kind::Float)
                .double_value(&[]),
        }
    }

    /// The optimiser's moments, for checkpoints.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        self.opt.state(STATE_PREFIX)
    }

    /// Restores what [`Distiller::state`] saved.
    pub fn load_state(
        &mut self,
        named: &std::collections::HashMap<String, Tensor>,
    ) -> Result<(), String> {
        self.opt.load_state(STATE_PREFIX, named)
    }
}

const STATE_PREFIX: &str = "distill_opt";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SacConfig;
    use selftransfer_policy::ActionScale;
    use tch::Device;

    #[test]
    fn weights_by_hand() {
        // xi = 0, ln 2, -10, 10 with beta = 1: exp = 1, 2, 4.5e-5 -> 0.01, 22026 -> 100;
        // mean = 103.01 / 4 = 25.7525.
        let qt = Tensor::from_slice(&[0.0f32, std::f32::consts::LN_2, -10.0, 10.0]);
        let w = distillation_weights(&qt, &Tensor::zeros([4], (Kind::Float, Device::Cpu)), 1.0);
        let w: Vec<f32> = Vec::try_from(&w).unwrap();
        let mean = (1.0 + 2.0 + 0.01 + 100.0) / 4.0;
        for (got, want) in w
            .iter()
            .zip([1.0 / mean, 2.0 / mean, 0.01 / mean, 100.0 / mean])
        {
            assert!((f64::from(*got) - want).abs() < 1e-5, "{got} vs {want}");
        }
        // beta scales the advantage: beta = 0.5 at xi = 2 ln 2 gives exp(ln 2) = 2.
        let qt = Tensor::from_slice(&[2.0 * std::f32::consts::LN_2, 0.0]);
        let w: Vec<f32> = Vec::try_from(distillation_weights(
            &qt,
            &Tensor::zeros([2], (Kind::Float, Device::Cpu)),
            0.5,
        ))
        .unwrap();
        assert!((w[0] - 2.0 / 1.5).abs() < 1e-5 && (w[1] - 1.0 / 1.5).abs() < 1e-5);
    }

    #[test]
    fn loss_by_hand() {
        // Two states, 2-D actions: squared errors 0.25 + 0 = 0.25 and 0.01 + 0.04 = 0.05;
        // weights 1.5 and 0.5: L = (1.5 * 0.25 + 0.5 * 0.05) / 2 = 0.2.
        let a_s = Tensor::from_slice(&[0.5f32, 0.0, 0.1, -0.2]).view([2, 2]);
        let a_t = Tensor::from_slice(&[0.0f32, 0.0, 0.2, 0.0]).view([2, 2]);
        let w = Tensor::from_slice(&[1.5f32, 0.5]);
        let l = distillation_loss(&a_s, &a_t, &w).double_value(&[]);
        assert!((l - 0.2).abs() < 1e-6, "{l}");
    }

    #[test]
    fn wire_rows_round_trip_and_bad_rows_are_refused() {
        let teacher = sac(3);
        let obs = Tensor::from_slice(&[0.1f32, -0.2, 0.3, 1.0, 0.0, -1.0]).reshape([2, 3]);
        let batch = TeacherBatch::label(&teacher, obs);
        let (o, a, q) = batch.to_rows();
        assert_eq!((o.len(), a.len(), q.len()), (6, 4, 2));
        let back = TeacherBatch::from_rows(&o, &a, &q, 3, 2, Device::Cpu).unwrap();
        assert!(back.obs.equal(&batch.obs) && back.action.equal(&batch.action));
        assert!(back.q.equal(&batch.q));
        let err = |o: &[f32], a: &[f32], q: &[f32]| {
            TeacherBatch::from_rows(o, a, q, 3, 2, Device::Cpu)
                .err()
                .unwrap()
        };
        assert!(err(&o[..5], &a, &q).contains("2 x 3"));
        assert!(err(&o, &a, &[]).contains("empty"));
        let mut nan = o.clone();
        nan[4] = f32::NAN;
        assert!(err(&nan, &a, &q).contains("NaN"));
        assert!(err(&o, &[0.0, 2.0, 0.0, 0.0], &q).contains("[-1, 1]"));
    }

    fn sac(seed: u64) -> Sac {
        let cfg = SacConfig {
            hidden: vec![16, 16],
            ..SacConfig::default()
        };
        Sac::new(
            cfg,
            3,
            ActionScale::new(vec![-2.0, -1.0], vec![2.0, 1.0]),
            seed,
            Device::Cpu,
        )
    }

    #[test]
    fn a_step_moves_only_the_students_actor_toward_the_teacher() {
        let (mut student, teacher) = (sac(1), sac(2));
        let mut d = Distiller::new(DpdConfig::default(), &student);
        let obs = selftransfer_policy::with_torch_seed(11, || {
            tch::no_grad(|| Tensor::randn([64, 3], (Kind::Float, Device::Cpu)))
        });
        let snapshot = |s: &Sac| {
            (
                s.actor.params.flat.copy(),
                s.critic.params.flat.copy(),
                s.critic_target.params.flat.copy(),
            )
        };
        let (t_actor, t_critic, t_target) = snapshot(&teacher);
        let (s_actor0, s_critic0, _) = snapshot(&student);
        let gap = |s: &Sac| {
            tch::no_grad(|| {
                (s.actor.forward(&obs).0.tanh() - teacher.actor.forward(&obs).0.tanh())
                    .square()
                    .mean(Kind::Float)
                    .double_value(&[])
            })
        };
        let before = gap(&student);
        for _ in 0..50 {
            d.step(
                &mut student,
                &TeacherBatch::label(&teacher, obs.shallow_clone()),
            );
        }
        let after = gap(&student);
        assert!(after < 0.5 * before, "gap {before} -> {after}");
        // The teacher is untouched, and so is the student's critic.
        let (a, c, t) = snapshot(&teacher);
        assert!(a.equal(&t_actor) && c.equal(&t_critic) && t.equal(&t_target));
        assert!(student.critic.params.flat.equal(&s_critic0));
        assert!(!student.actor.params.flat.equal(&s_actor0));
    }

    /// With the two critics equal, reading the student's critic at the teacher's action (the
    /// DPD code) finds no advantage anywhere; reading it at the student's own action finds
    /// the teacher better on some states and worse on others.
    #[test]
    fn the_student_q_is_read_where_configured() {
        let teacher = sac(2);
        let obs = selftransfer_policy::with_torch_seed(11, || {
            tch::no_grad(|| Tensor::randn([64, 3], (Kind::Float, Device::Cpu)))
        });
        let teacher_better = |student_q: StudentQ| {
            let mut student = sac(1);
            tch::no_grad(|| {
                student
                    .critic
                    .params
                    .flat
                    .copy_(&teacher.critic.params.flat)
            });
            let config = DpdConfig {
                student_q,
                ..DpdConfig::default()
            };
            let mut d = Distiller::new(config, &student);
            d.step(
                &mut student,
                &TeacherBatch::label(&teacher, obs.shallow_clone()),
            )
            .teacher_better
        };
        assert_eq!(teacher_better(StudentQ::TeacherAction), 0.0);
        let own = teacher_better(StudentQ::OwnAction);
        assert!(own > 0.0 && own < 1.0, "{own}");
        assert_eq!(DpdConfig::default().student_q, StudentQ::TeacherAction);
        // A config without the field reads as own-action.
        let old: DpdConfig = toml::from_str("beta = 1.0\nbatch_size = 512").unwrap();
        assert_eq!(old.student_q, StudentQ::OwnAction);
    }
}
