//! `selftransfer train`: the embedded run, one process holding the rollout and the learner.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use selftransfer_actor::{
    Acting, ActingLoop, ActionSource, Advise, EpisodeEnd, LearnerLink, Rollout, StepAdvice,
    StepRecord,
};
use selftransfer_sac::Transition;

use crate::config::TrainConfig;
use crate::run::{EpisodeAdvice, RunOptions, TrainSummary, Trainer};

/// The embedded run: one rollout and the learner in one process.
pub fn run(cfg: &TrainConfig, opts: &RunOptions) -> Result<TrainSummary> {
    let mut trainer = Trainer::open(cfg, opts)?;
    let bar = steps_bar(cfg.steps, opts.progress);
    bar.set_position(trainer.learner.counters.env_steps);

    let mut worker = Worker::new(&trainer)?;
    while !trainer.done() {
        let episode_end = worker.step(&mut trainer)?;
        bar.inc(1);
        if let Some(end) = episode_end {
            bar.set_message(format!(
                "ep {} | return {:.1} (last 10: {:.1}) | {:.0} steps/s",
                trainer.learner.counters.episodes,
                end.episode_return,
                trainer.last_mean_return(10),
                trainer.steps_per_sec()
            ));
        }
    }
    bar.finish();
    trainer.finish()
}

/// The progress bar of a run of `steps` environment steps (hidden unless `visible`), shared by
/// `train`, `train --method dpd` and `experiment`.
pub fn steps_bar(steps: u64, visible: bool) -> ProgressBar {
    let bar = if visible {
        ProgressBar::new(steps)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps | {msg} (eta {eta})",
        )
        .expect("valid template"),
    );
    bar
}

/// The rollout side of the embedded run: one environment, stepped by the same `ActingLoop` as
/// the cluster's actors, with the trainer itself as the learner link.
pub struct Worker {
    acting: ActingLoop,
    advice: EpisodeAdvice,
}

impl Worker {
    /// A rollout seeded by the run's seed, continuing at the trainer's episode count.
    pub fn new(trainer: &Trainer) -> Result<Self> {
        let env = selftransfer_envs::make(&trainer.cfg.env)?;
        let rollout = Rollout::new(env, trainer.cfg.seed, trainer.learner.counters.episodes);
        Ok(Self {
            acting: ActingLoop::new(vec![rollout]),
            advice: EpisodeAdvice::default(),
        })
    }

    /// One environment step: choose the action, insert the transition, run the updates that
    /// are due, and book the episode if it ended. Returns the ended episode.
    pub fn step(&mut self, trainer: &mut Trainer) -> Result<Option<EpisodeEnd>> {
        let mut link = InProcessLearner {
            trainer,
            advice: &mut self.advice,
            pending_end: None,
            ended: None,
        };
        self.acting.round(&mut link)?;
        Ok(link.ended)
    }
}

/// The trainer as the acting loop's learner: transitions go straight into its replay buffer,
/// and the advisor is the in-process `AdvisorPolicy`.
struct InProcessLearner<'a> {
    trainer: &'a mut Trainer,
    advice: &'a mut EpisodeAdvice,
    pending_end: Option<EpisodeEnd>,
    ended: Option<EpisodeEnd>,
}

impl LearnerLink for InProcessLearner<'_> {
    fn acting(&mut self) -> Result<Acting<'_>> {
        let t = &mut *self.trainer;
        Ok(Acting {
            choice: t.choice(),
            policy: Some(&t.learner.sac.actor),
            advisor: t.advisor.as_ref().map(|a| a as &dyn Advise),
            rng: &mut t.state.actor_rng,
        })
    }

    fn record(&mut self, _env: usize, step: &StepRecord<'_>, advice: StepAdvice) -> Result<()> {
        self.trainer.learner.insert(&Transition {
            obs: step.obs,
            action: step.action,
            reward: step.reward as f32,
            next_obs: step.next_obs,
            terminated: step.terminated,
        });
        match advice {
            StepAdvice::Advised {
                source,
                accepted_index,
                accepted_argmax,
            } => self.advice.record(source, accepted_index, accepted_argmax),
            StepAdvice::Unadvised | StepAdvice::Fallback => {
                self.advice.record(ActionSource::Learner, None, false)
            }
        }
        self.pending_end = step.episode_end;
        Ok(())
    }

    fn end_round(&mut self) -> Result<bool> {
        self.trainer.train_due()?;
        if let Some(end) = self.pending_end.take() {
            self.trainer.end_episode(
                end.episode_return,
                end.length,
                !end.truncated,
                self.advice,
            )?;
            *self.advice = EpisodeAdvice::default();
            self.ended = Some(end);
        }
        Ok(self.trainer.done())
    }
}
