//! The one acting loop of every run. `ActingLoop` steps K environments through episodes and
//! hands each step to a `LearnerLink`; advised actions come from an `Advise`. Both traits have
//! an in-process implementation (the embedded `train`: the `Trainer` itself and the frozen
//! `AdvisorPolicy`) and a gRPC one (`selftransfer actor`: the learner service and the advisor
//! service), so the embedded run and the cluster act through the same code.

use anyhow::Result;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use selftransfer_policy::distribution::sample_squashed;
use selftransfer_policy::intersection::{self, Params, Scratch, SquashedGaussian, state_rng};
use selftransfer_policy::{AdvisorPolicy, GaussianActor};

use crate::{ActionChoice, ActionSelector, ActionSource, Rollout, StepRecord};

/// One intersection query over `states` observations (row-major, `obs_dim` per state) and the
/// learner's pre-tanh Gaussians for them (`act_dim` per state).
pub struct AdviceQuery<'a> {
    pub obs: &'a [f32],
    pub learner_mean: &'a [f32],
    pub learner_log_std: &'a [f32],
    pub params: Params,
    /// Decides every draw: state `i` uses `intersection::state_rng(seed, i)`.
    pub seed: u64,
}

/// How one executed action was chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepAdvice {
    /// No advisor was asked (random phase, or the learner's policy).
    Unadvised,
    /// The intersection chose it (`source`: the advisor's candidate, the learner's sample, or
    /// the Gaussian product).
    Advised {
        source: ActionSource,
        accepted_index: Option<u32>,
        /// The accepted candidate was the learner's most likely of the N.
        accepted_argmax: bool,
    },
    /// The advisor was wanted but unreachable: the learner's own sample.
    Fallback,
}

/// Where advised actions come from.
pub trait Advise {
    /// Fills `actions` (squashed, `act_dim` per state) and `advice` (one per state) for the
    /// query. An error leaves both undefined; the loop then acts with the learner alone.
    fn intersect(
        &self,
        query: &AdviceQuery<'_>,
        actions: &mut [f32],
        advice: &mut [StepAdvice],
    ) -> Result<()>;
}

/// The in-process advisor's working space, reused by every query on a thread so that acting
/// does not allocate: the intersection scratch and the advisor's Gaussians for the states.
#[derive(Default)]
struct AdvisorScratch {
    intersection: Scratch,
    mean: Vec<f32>,
    log_std: Vec<f32>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<AdvisorScratch> = std::cell::RefCell::default();
}

/// The in-process advisor: the same per-state generators as the advisor service, so for one
/// seed both answer alike.
impl Advise for AdvisorPolicy {
    fn intersect(
        &self,
        query: &AdviceQuery<'_>,
        actions: &mut [f32],
        advice: &mut [StepAdvice],
    ) -> Result<()> {
        let d = self.act_dim();
        let states = advice.len();
        anyhow::ensure!(
            query.obs.len() == states * self.obs_dim()
                && query.learner_mean.len() == states * d
                && query.learner_log_std.len() == states * d
                && actions.len() == states * d,
            "a query over {states} states needs {} observation values and {} values each of \
             mean, log_std and actions; got {}, {}, {} and {}",
            states * self.obs_dim(),
            states * d,
            query.obs.len(),
            query.learner_mean.len(),
            query.learner_log_std.len(),
            actions.len()
        );
        SCRATCH.with_borrow_mut(|scratch| {
            let AdvisorScratch {
                intersection: scratch,
                mean,
                log_std,
            } = scratch;
            mean.resize(states * d, 0.0);
            log_std.resize(states * d, 0.0);
            self.gaussian_params(query.obs, mean, log_std);
            for (i, (out, how)) in actions
                .chunks_exact_mut(d)
                .zip(advice.iter_mut())
                .enumerate()
            {
                let s = i * d..(i + 1) * d;
                let outcome = intersection::intersect(
                    &query.params,
                    SquashedGaussian {
                        mean: &query.learner_mean[s.clone()],
                        log_std: &query.learner_log_std[s.clone()],
                    },
                    SquashedGaussian {
                        mean: &mean[s.clone()],
                        log_std: &log_std[s],
                    },
                    &mut state_rng(query.seed, i),
                    scratch,
                    out,
                );
                *how = StepAdvice::Advised {
                    source: outcome.source.into(),
                    accepted_index: outcome.accepted_index,
                    accepted_argmax: outcome.accepted_argmax,
                };
            }
        });
        Ok(())
    }
}

/// What the acting loop needs from the learner for one round of actions.
pub struct Acting<'a> {
    /// `Random`, `Stochastic` or `Advised` (advised needs `policy` and `advisor`; without them
    /// the loop acts stochastically).
    pub choice: ActionChoice,
    /// The learner's current policy (`None` before the first weights arrive).
    pub policy: Option<&'a GaussianActor>,
    pub advisor: Option<&'a dyn Advise>,
    /// Action noise and query seeds.
    pub rng: &'a mut ChaCha8Rng,
}

/// The learner as the acting loop sees it: in the same process (`train`) or the learner service
/// (`selftransfer actor`).
pub trait LearnerLink {
    /// Brings the policy and the phase up to date and says how to act now.
    fn acting(&mut self) -> Result<Acting<'_>>;
    /// Takes environment `env`'s step, chosen as `advice` says.
    fn record(&mut self, env: usize, step: &StepRecord<'_>, advice: StepAdvice) -> Result<()>;
    /// Ends the round (every environment stepped once): the in-process learner trains and
    /// books finished episodes, the remote one sends a full batch. Returns true when the run
    /// is done.
    fn end_round(&mut self) -> Result<bool>;
}

/// K environments stepped in lockstep: every round chooses K actions (advised ones in one
/// query), steps each environment once and hands the steps to the learner.
pub struct ActingLoop {
    rollouts: Vec<Rollout>,
    selector: ActionSelector,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    mean: Vec<f32>,
    log_std: Vec<f32>,
    actions: Vec<f32>,
    advice: Vec<StepAdvice>,
}

impl ActingLoop {
    pub fn new(rollouts: Vec<Rollout>) -> Self {
        assert!(!rollouts.is_empty(), "an acting loop needs an environment");
        let spec = rollouts[0].env().spec();
        let (obs_dim, act_dim, k) = (spec.obs_dim(), spec.act_dim(), rollouts.len());
        Self {
            selector: ActionSelector::new(act_dim),
            obs_dim,
            act_dim,
            obs: vec![0.0; k * obs_dim],
            mean: vec![0.0; k * act_dim],
            log_std: vec![0.0; k * act_dim],
            actions: vec![0.0; k * act_dim],
            advice: vec![StepAdvice::Unadvised; k],
            rollouts,
        }
    }

    /// One round; returns true when the learner says the run is done.
    pub fn round(&mut self, link: &mut impl LearnerLink) -> Result<bool> {
        self.choose(link.acting()?);
        for (i, r) in self.rollouts.iter_mut().enumerate() {
            let advice = self.advice[i];
            r.step(|s| link.record(i, s, advice))?;
        }
        link.end_round()
    }

    /// Writes every rollout's next action and `self.advice`.
    fn choose(&mut self, acting: Acting<'_>) {
        let Acting {
            choice,
            policy,
            advisor,
            rng,
        } = acting;
        if let (ActionChoice::Advised(params), Some(policy), Some(advisor)) =
            (choice, policy, advisor)
        {
            self.advise(params, policy, advisor, rng);
            return;
        }
        // Advised without an advisor acts with the policy; the policy's choices without
        // weights yet act at random.
        let choice = match (choice, policy) {
            (
                ActionChoice::Stochastic | ActionChoice::Deterministic | ActionChoice::Advised(_),
                None,
            ) => ActionChoice::Random,
            (ActionChoice::Advised(_), Some(_)) => ActionChoice::Stochastic,
            (choice, _) => choice,
        };
        for r in &mut self.rollouts {
            let (obs, action) = r.obs_and_action_mut();
            self.selector.select(choice, policy, None, obs, rng, action);
        }
        self.advice.fill(StepAdvice::Unadvised);
    }

    /// All K states in one query; if the advisor fails, the learner's own samples.
    fn advise(
        &mut self,
        params: Params,
        policy: &GaussianActor,
        advisor: &dyn Advise,
        rng: &mut ChaCha8Rng,
    ) {
        let (o, d) = (self.obs_dim, self.act_dim);
        for (i, r) in self.rollouts.iter().enumerate() {
            self.obs[i * o..(i + 1) * o].copy_from_slice(r.obs());
        }
        policy.gaussian_params(&self.obs, &mut self.mean, &mut self.log_std);
        let query = AdviceQuery {
            obs: &self.obs,
            learner_mean: &self.mean,
            learner_log_std: &self.log_std,
            params,
            seed: rng.random(),
        };
        let answered = advisor
            .intersect(&query, &mut self.actions, &mut self.advice)
            .is_ok();
        for (i, r) in self.rollouts.iter_mut().enumerate() {
            let s = i * d..(i + 1) * d;
            if answered {
                r.action_mut().copy_from_slice(&self.actions[s]);
            } else {
                sample_squashed(&self.mean[s.clone()], &self.log_std[s], rng, r.action_mut());
                self.advice[i] = StepAdvice::Fallback;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use selftransfer_policy::intersection::Method;
    use selftransfer_policy::{ActionScale, ActorConfig};

    fn actor(seed: u64) -> GaussianActor {
        let scale = ActionScale::new(vec![-2.0], vec![2.0]);
        // Under the process-wide lock: tests run in parallel and share libtorch's generator.
        selftransfer_policy::with_torch_seed(seed, || {
            GaussianActor::new(ActorConfig::new(3, 1, scale), tch::Device::Cpu)
        })
    }

    /// An advisor that is never reachable.
    struct Down;
    impl Advise for Down {
        fn intersect(
            &self,
            _: &AdviceQuery<'_>,
            _: &mut [f32],
            _: &mut [StepAdvice],
        ) -> Result<()> {
            anyhow::bail!("connection refused")
        }
    }

    /// A learner link that records what the loop hands it.
    struct Recorder<'a> {
        choice: ActionChoice,
        policy: &'a GaussianActor,
        advisor: Option<&'a dyn Advise>,
        rng: ChaCha8Rng,
        steps: Vec<(usize, Vec<f32>, StepAdvice)>,
        rounds: usize,
        done_after: usize,
    }
    impl LearnerLink for Recorder<'_> {
        fn acting(&mut self) -> Result<Acting<'_>> {
            Ok(Acting {
                choice: self.choice,
                policy: Some(self.policy),
                advisor: self.advisor,
                rng: &mut self.rng,
            })
        }
        fn record(&mut self, env: usize, step: &StepRecord<'_>, advice: StepAdvice) -> Result<()> {
            self.steps.push((env, step.action.to_vec(), advice));
            Ok(())
        }
        fn end_round(&mut self) -> Result<bool> {
            self.rounds += 1;
            Ok(self.rounds >= self.done_after)
        }
    }

    fn pendulums(k: usize) -> ActingLoop {
        ActingLoop::new(
            (0..k)
                .map(|i| Rollout::new(selftransfer_envs::make("pendulum").unwrap(), i as u64, 0))
                .collect(),
        )
    }

    fn run<'a>(choice: ActionChoice, advisor: Option<&'a dyn Advise>, seed: u64) -> Recorder<'a> {
        let policy: &'static GaussianActor = Box::leak(Box::new(actor(1)));
        let mut link = Recorder {
            choice,
            policy,
            advisor,
            rng: ChaCha8Rng::seed_from_u64(seed),
            steps: Vec::new(),
            rounds: 0,
            done_after: 5,
        };
        let mut acting = pendulums(3);
        while !acting.round(&mut link).unwrap() {}
        link
    }

    const SAMPLED: ActionChoice = ActionChoice::Advised(Params {
        method: Method::Sampled,
        candidates: 256,
        psi: 0.1,
    });

    #[test]
    fn every_env_steps_once_per_round_until_the_learner_says_done() {
        let link = run(ActionChoice::Stochastic, None, 0);
        assert_eq!(link.rounds, 5);
        let envs: Vec<usize> = link.steps.iter().map(|s| s.0).collect();
        assert_eq!(envs, [0, 1, 2].repeat(5));
        assert!(link.steps.iter().all(|s| s.2 == StepAdvice::Unadvised));
        assert!(link.steps.iter().all(|s| (-1.0..=1.0).contains(&s.1[0])));
    }

    #[test]
    fn an_unreachable_advisor_means_the_learners_own_samples_marked_as_fallback() {
        let link = run(SAMPLED, Some(&Down as &dyn Advise), 0);
        assert_eq!(link.steps.len(), 15);
        assert!(link.steps.iter().all(|s| s.2 == StepAdvice::Fallback));
        assert!(link.steps.iter().all(|s| (-1.0..=1.0).contains(&s.1[0])));
    }

    #[test]
    fn advised_rounds_use_the_advisors_answer_and_are_reproducible_from_the_seed() {
        let advisor = AdvisorPolicy::Native(actor(2));
        let advisor = Some(&advisor as &dyn Advise);
        let (a, b, c) = (
            run(SAMPLED, advisor, 7),
            run(SAMPLED, advisor, 7),
            run(SAMPLED, advisor, 8),
        );
        let actions = |l: &Recorder| l.steps.iter().map(|s| s.1[0]).collect::<Vec<_>>();
        assert_eq!(actions(&a), actions(&b));
        assert_ne!(actions(&a), actions(&c));
        assert!(
            a.steps
                .iter()
                .all(|s| matches!(s.2, StepAdvice::Advised { .. }))
        );
        // Two wide Gaussians overlap: some advisor candidates are accepted, each with its index.
        let accepted = a
            .steps
            .iter()
            .filter(|s| {
                matches!(
                    s.2,
                    StepAdvice::Advised {
                        source: ActionSource::Advisor,
                        accepted_index: Some(_),
                        ..
                    }
                )
            })
            .count();
        assert!(accepted > 0, "no advisor action among {:?}", a.steps);
    }

    #[test]
    fn the_in_process_advisor_rejects_a_query_of_the_wrong_shape() {
        let advisor = AdvisorPolicy::Native(actor(2));
        let query = AdviceQuery {
            obs: &[0.0; 5],
            learner_mean: &[0.0; 2],
            learner_log_std: &[0.0; 2],
            params: Params {
                method: Method::Sampled,
                candidates: 16,
                psi: 0.1,
            },
            seed: 1,
        };
        let err = advisor
            .intersect(&query, &mut [0.0; 2], &mut [StepAdvice::Unadvised; 2])
            .unwrap_err();
        assert!(
            err.to_string().contains("needs 6 observation values"),
            "{err}"
        );
    }
}
