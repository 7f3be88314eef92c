//! An experiment on the rig from the control loop: a run's start (checked, its controller
//! measured on the planner thread, then admitted or refused), each step split around the
//! planner thread ([`RigRun::observe`] here, [`Planner::plan`] there, the safety policy here,
//! then [`RigRun::apply`]), a late plan, and the run's end.

use std::sync::mpsc::RecvTimeoutError;
use std::time::{Duration, Instant};

use cdcr_core::experiment::{ExperimentConfig, Plan, tracking_error};
use cdcr_core::trajectory::ReferenceTrajectory;
use cdcr_rig::rig::RigSample;
use cdcr_rig::run::{Observation, RigRun};
use tokio::sync::oneshot;

use super::planner::Job;
use super::{Activity, ControlError, ControlLoop, ControlReply, PLAN_SHARE, TickReport, micros};
use crate::protocol::{ConfigJson, Event, SolverStatus};
use crate::runlog::{LogEntry, SampleRow, unix_now};

pub(super) struct RunningExperiment {
    pub(super) id: i64,
    pub(super) run: RigRun,
    pub(super) error_sum: f64,
    /// Late ticks in a row.
    pub(super) late: u32,
    /// The plan request of this tick.
    pub(super) request: Option<u64>,
    pub(super) ready: Option<Result<Plan, String>>,
    pub(super) last_solver: Option<SolverStatus>,
}

impl RunningExperiment {
    #[allow(clippy::cast_precision_loss)]
    pub(super) fn mean_error(&self) -> f64 {
        let k = self.run.next_step();
        if k == 0 {
            0.0
        } else {
            self.error_sum / k as f64
        }
    }
}

/// A run waiting for its admission measure.
pub(super) struct PendingStart {
    pub(super) request: u64,
    pub(super) config: Box<ExperimentConfig>,
    pub(super) json: ConfigJson,
    pub(super) reference: ReferenceTrajectory,
    pub(super) run: RigRun,
    pub(super) generation: Option<u64>,
    pub(super) reply: Option<oneshot::Sender<Result<ControlReply, ControlError>>>,
}

impl ControlLoop {
    pub(super) fn next_request(&mut self) -> u64 {
        self.next_request += 1;
        self.next_request
    }

    /// Checks a run and sends its controller to be measured; the client is answered when the
    /// measure is back ([`admit`](Self::admit)).
    pub(super) fn start(
        &mut self,
        config: Box<ExperimentConfig>,
        json: ConfigJson,
        generation: Option<u64>,
        reply: Option<oneshot::Sender<Result<ControlReply, ControlError>>>,
    ) -> Result<(), ControlError> {
        let refuse = |reply: Option<oneshot::Sender<_>>, e: ControlError| {
            if let Some(reply) = reply {
                let _ = reply.send(Err(e.clone()));
            }
            Err(e)
        };
        if let Err(e) = self
            .check_motion(generation)
            .and_then(|()| self.check_zero())
        {
            return refuse(reply, e);
        }
        // Validated where it was read (the server, `ExperimentConfig::from_json`): sampled once
        // here, for the limits, the run's steps and the planner.
        let reference = match config.sample_reference() {
            Ok(r) => r,
            Err(e) => return refuse(reply, ControlError::Config(e.to_string())),
        };
        let run = RigRun::with_steps((*config).clone(), reference.steps());
        if let Err(e) = self.policy.check_experiment(&config, &reference) {
            return refuse(reply, e.into());
        }
        let estimate = self.last_sample.as_ref().map_or([0.0; 5], |s| s.estimate);
        let request = self.next_request();
        let job = Job::Admit {
            request,
            config: config.clone(),
            reference: reference.clone(),
            estimate,
            steps: self.config.admission_steps.max(1),
            limit: config.period * self.config.admission_share,
        };
        if self.planner.send(job).is_err() {
            return refuse(reply, ControlError::ShuttingDown);
        }
        self.pending_start = Some(PendingStart {
            request,
            config,
            json,
            reference,
            run,
            generation,
            reply,
        });
        Ok(())
    }

    pub(super) fn refuse_pending(&mut self, error: ControlError) {
        if let Some(pending) = self.pending_start.take()
            && let Some(reply) = pending.reply
        {
            let _ = reply.send(Err(error));
        }
    }

    /// The measure is back: the run starts, or is refused.
    pub(super) fn admit(&mut self, pending: PendingStart, measured: Result<f64, String>) {
        let PendingStart {
            config,
            json,
            reference,
            run,
            generation,
            reply,
            ..
        } = pending;
        let period = config.period;
        let outcome = match measured {
            Err(e) => Err(ControlError::Config(e)),
            Ok(worst) if worst > period * self.config.admission_share => {
                Err(ControlError::TooSlow {
                    measured_ms: worst * 1e3,
                    budget_ms: period * self.config.admission_share * 1e3,
                    share: self.config.admission_share * 100.0,
                    period_ms: period * 1e3,
                })
            }
            // Things may have changed while the controller was measured.
            Ok(_) => self
                .check_motion(generation)
                .map(|()| self.begin_run(config, &json, reference, run)),
        };
        if let Err(e) = &outcome {
            self.runlog.event("start_refused", e.to_string());
        }
        if let Some(reply) = reply {
            let _ = reply.send(outcome);
        }
    }

    pub(super) fn begin_run(
        &mut self,
        config: Box<ExperimentConfig>,
        json: &ConfigJson,
        reference: ReferenceTrajectory,
        run: RigRun,
    ) -> ControlReply {
        let id = self.runlog.next_run_id();
        let steps = run.steps() as u64;
        let _ = self.planner.send(Job::Begin {
            run: id,
            config: config.clone(),
            reference,
        });
        let config = *config;
        self.runlog.send(LogEntry::RunStarted {
            id,
            // The text the operator's client sent, as it came.
            config: json.get().to_owned(),
            rig: self.kind.clone(),
            task: config.task.name().to_owned(),
            controller: config.controller.name().to_owned(),
            period: config.period,
            steps,
            started_at: unix_now(),
        });
        self.runlog.set_current_run(Some(id));
        self.emit(Event::RunStarted {
            run: id,
            task: config.task.name().to_owned(),
            controller: config.controller.name().to_owned(),
            steps,
            period_s: config.period,
            config: Some(json.clone()),
        });
        self.set_period(config.period);
        self.deadline = Instant::now();
        self.fault = None;
        self.activity = Activity::Experiment(Box::new(RunningExperiment {
            id,
            run,
            error_sum: 0.0,
            late: 0,
            request: None,
            ready: None,
            last_solver: None,
        }));
        ControlReply::RunStarted(id)
    }

    /// Ends a run in progress with `status`.
    pub(super) fn end_run(&mut self, status: &str) {
        self.abort_commission(status);
        if let Activity::Experiment(run) = std::mem::replace(&mut self.activity, Activity::Idle) {
            let _ = self.planner.send(Job::End);
            let mean = run.mean_error();
            self.runlog.send(LogEntry::RunFinished {
                id: run.id,
                ended_at: unix_now(),
                status: status.to_owned(),
                mean_error_cm: mean,
            });
            self.runlog.set_current_run(None);
            self.emit(Event::RunFinished {
                run: run.id,
                status: status.to_owned(),
                steps: run.run.next_step() as u64,
                mean_error_cm: mean,
            });
            self.set_period(self.config.idle_period);
        }
        self.activity = Activity::Idle;
    }

    /// Waits for the plan of request `request` until `until`, still handling the inbox and
    /// servicing the rig. `None` if it is not there in time or the run ended meanwhile.
    pub(super) fn await_plan(
        &mut self,
        request: u64,
        until: Instant,
    ) -> Option<Result<Plan, String>> {
        loop {
            match &mut self.activity {
                Activity::Experiment(run) if run.request == Some(request) => {
                    if let Some(plan) = run.ready.take() {
                        return Some(plan);
                    }
                }
                _ => return None,
            }
            let now = Instant::now();
            if now >= until {
                return None;
            }
            if now.duration_since(self.last_service) >= self.config.service_interval {
                self.service();
            }
            let wait = (until - now).min(self.config.service_interval);
            match self.inbox.recv_timeout(wait) {
                Ok(input) => {
                    if !self.handle_input(input) {
                        // Shut down while waiting: the loop ends at its next wait.
                        return None;
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return None,
            }
        }
    }

    pub(super) fn experiment_tick(&mut self, sample: &RigSample) -> TickReport {
        let period = self.period;
        let request = self.next_request();
        let (id, observation) = {
            let Activity::Experiment(run) = &mut self.activity else {
                return TickReport::default();
            };
            let Some(observation) = run.run.observe(sample.clone()) else {
                return TickReport::default();
            };
            run.request = Some(request);
            run.ready = None;
            (run.id, observation)
        };
        let k = observation.k;
        let job = Job::Step {
            request,
            run: id,
            k,
            estimate: *observation.estimate(),
        };
        if self.planner.send(job).is_err() {
            self.fault("the planner thread has stopped".into());
            return TickReport::default();
        }
        let until = self.deadline + Duration::from_secs_f64(period * PLAN_SHARE);
        let planned = self.await_plan(request, until);
        if !matches!(&self.activity, Activity::Experiment(r) if r.id == id) {
            // Stopped while the plan was on its way.
            return TickReport::default();
        }
        let plan = match planned {
            Some(Ok(plan)) => plan,
            Some(Err(e)) => {
                self.fault(format!("controller at step {k}: {e}"));
                return TickReport::default();
            }
            None => return self.late_step(k),
        };
        self.apply_plan(observation, &plan)
    }

    /// The step's plan did not come in time: the rig holds; too many in a row end the run.
    pub(super) fn late_step(&mut self, k: usize) -> TickReport {
        if self.quit {
            return TickReport::default();
        }
        let max = self.config.max_late_ticks.max(1);
        let late = match &mut self.activity {
            Activity::Experiment(run) => {
                run.late += 1;
                run.request = None;
                run.late
            }
            _ => return TickReport::default(),
        };
        if late >= max {
            self.hard_fault(format!(
                "overrun: the controller's step was not ready within {:.0} % of the {:.1} ms \
                 period for {late} ticks in a row (step {k})",
                PLAN_SHARE * 100.0,
                self.period * 1e3
            ));
        }
        TickReport::default()
    }

    pub(super) fn apply_plan(&mut self, observation: Observation, plan: &Plan) -> TickReport {
        let k = plan.k;
        if let Err(e) = self.policy.check_control(plan.control) {
            self.fault(format!("controller at step {k}: {e}"));
            return TickReport::default();
        }
        let Activity::Experiment(run) = &mut self.activity else {
            return TickReport::default();
        };
        let started = Instant::now();
        let sample = observation.sample.clone();
        if let Err(e) = run.run.apply(self.rig.as_mut(), observation, plan) {
            self.fault(format!("rig apply at step {k}: {e}"));
            return TickReport::default();
        }
        run.late = 0;
        run.request = None;
        let error = tracking_error(
            sample.truth.as_ref().unwrap_or(&sample.estimate),
            &plan.reference,
        );
        run.error_sum += error;
        let solver = SolverStatus {
            time_us: plan.solver_time * 1e6,
            iterations: plan.iterations,
            cost: plan.cost,
        };
        run.last_solver = Some(solver);
        self.runlog.send(LogEntry::Sample(Box::new(SampleRow {
            run: run.id,
            k: k as u64,
            t: plan.time,
            wall: unix_now(),
            rig_time: sample.time,
            reference: plan.reference,
            estimate: sample.estimate,
            truth: sample.truth,
            control: plan.control,
            cables: sample.cables,
            cable_targets: sample.cable_targets,
            error_cm: error,
            solver_us: plan.solver_time * 1e6,
            iterations: plan.iterations,
            cost: plan.cost,
            late_us: self.timing.last_late_us(),
            busy_us: micros(started.elapsed()),
            deadline_misses: self.timing.misses(),
        })));
        let finished = run.run.is_finished();
        let report = TickReport {
            control: plan.control,
            reference: Some(plan.reference),
            error_cm: Some(error),
            solver: Some(solver),
        };
        if finished {
            let result = self.rig.stop();
            self.end_run("completed");
            if let Err(e) = result {
                self.fault(format!("rig stop at the end of the run: {e}"));
            }
        }
        report
    }
}
