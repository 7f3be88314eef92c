//! The planner thread: the controller beside the control loop, so that a slow controller never
//! delays a stop. It measures a run's controller before the run is admitted
//! ([`Job::Admit`]), builds the run's [`Planner`] ([`Job::Begin`]) and plans each step
//! ([`Job::Step`]), answering in the loop's inbox ([`Input`]).

use std::sync::mpsc::{Receiver, Sender};
use std::time::{Duration, Instant};

use cdcr_core::experiment::{ExperimentConfig, Planner};
use cdcr_core::trajectory::ReferenceTrajectory;

use super::Input;

/// What the planner thread is asked.
pub(super) enum Job {
    /// Measure the controller of `config` for `steps` steps from `estimate`; stop early past
    /// `limit` s.
    Admit {
        request: u64,
        config: Box<ExperimentConfig>,
        reference: ReferenceTrajectory,
        estimate: [f64; 5],
        steps: usize,
        limit: f64,
    },
    /// Build the run's planner.
    Begin {
        run: i64,
        config: Box<ExperimentConfig>,
        reference: ReferenceTrajectory,
    },
    /// Plan step `k` of `run` from `estimate`.
    Step {
        request: u64,
        run: i64,
        k: usize,
        estimate: [f64; 5],
    },
    /// The run is over.
    End,
}

/// The planner thread: builds controllers and plans steps, answering in the loop's inbox. The
/// controller is built here and never leaves (it is not `Send`).
pub(super) fn planner_thread(
    jobs: &Receiver<Job>,
    answers: &Sender<Input>,
    slow: Option<Duration>,
) {
    let epoch = Instant::now();
    let mut clock = move || epoch.elapsed().as_secs_f64();
    let mut current: Option<(i64, Planner)> = None;
    while let Ok(job) = jobs.recv() {
        let answer = match job {
            Job::Admit {
                request,
                config,
                reference,
                estimate,
                steps,
                limit,
            } => {
                let result = Planner::with_reference(&config, reference)
                    .map_err(|e| e.to_string())
                    .and_then(|mut planner| {
                        let mut worst: f64 = 0.0;
                        for k in 0..steps.min(planner.steps()) {
                            let started = Instant::now();
                            planner
                                .plan(k, &estimate, &mut clock, None)
                                .map_err(|e| e.to_string())?;
                            worst = worst.max(started.elapsed().as_secs_f64());
                            if worst > limit {
                                break;
                            }
                        }
                        Ok(worst)
                    });
                Some(Input::Admitted { request, result })
            }
            Job::Begin {
                run,
                config,
                reference,
            } => match Planner::with_reference(&config, reference) {
                Ok(planner) => {
                    current = Some((run, planner));
                    None
                }
                Err(e) => {
                    current = None;
                    tracing::warn!("planner for run {run}: {e}");
                    None
                }
            },
            Job::Step {
                request,
                run,
                k,
                estimate,
            } => {
                let started = Instant::now();
                let result = match &mut current {
                    Some((id, planner)) if *id == run => planner
                        .plan(k, &estimate, &mut clock, None)
                        .map_err(|e| e.to_string()),
                    _ => Err(format!("no planner for run {run}")),
                };
                if let Some(slow) = slow
                    && let Some(rest) = slow.checked_sub(started.elapsed())
                {
                    std::thread::sleep(rest);
                }
                Some(Input::Planned { request, result })
            }
            Job::End => {
                current = None;
                None
            }
        };
        if let Some(answer) = answer
            && answers.send(answer).is_err()
        {
            break;
        }
    }
}
