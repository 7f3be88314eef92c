//! Commissioning from the control loop: the rig crate's step-wise routine
//! ([`cdcr_rig::commission::Commissioning`]) run one control period per tick, its progress
//! forwarded as [`Event::Commission`], its result stored in the rig configuration file, and
//! every way it can end before the end (a limit, a stop, an e-stop, a lost operator, a fault)
//! turned into the same outcome: every drive disabled, the previous zeros back, the e-stop
//! latched with the reason.

use std::time::{Duration, Instant};

use cdcr_rig::commission::{self as routine, CommissionStatus, Stage};

use super::{Activity, ControlError, ControlLoop, ControlReply, TickReport};
use crate::protocol::Event;

/// Progress events at most this often (and at every change of stage).
const PROGRESS_EVERY: Duration = Duration::from_millis(100);

/// Commissioning in progress.
pub(super) struct Commissioning {
    routine: routine::Commissioning,
    stage: Option<Stage>,
    last_event: Option<Instant>,
}

impl ControlLoop {
    /// Starts commissioning (the loop has checked the e-stop, the lease and the operator).
    pub(super) fn start_commission(&mut self) -> Result<ControlReply, ControlError> {
        self.fault = None;
        self.set_period(self.config.idle_period);
        self.activity = Activity::Commission(Box::new(Commissioning {
            routine: routine::Commissioning::new(self.config.commission.clone()),
            stage: None,
            last_event: None,
        }));
        self.runlog.event(
            "commission",
            format!(
                "started: pretension {} A, contact {} A, current limit {} A, tilt tolerance {}°",
                self.config.commission.pretension_a,
                self.config.commission.contact_a,
                self.config.commission.current_limit_a,
                self.config.commission.tilt_tolerance_deg
            ),
        );
        Ok(ControlReply::Done)
    }

    /// One period of commissioning.
    pub(super) fn commission_tick(&mut self) -> TickReport {
        let Activity::Commission(mut c) = std::mem::replace(&mut self.activity, Activity::Idle)
        else {
            return TickReport::default();
        };
        match c.routine.step(&mut *self.rig, self.period) {
            Ok(CommissionStatus::InProgress(progress)) => {
                let now = Instant::now();
                let due = c.stage != Some(progress.stage)
                    || c.last_event.is_none_or(|t| now - t >= PROGRESS_EVERY);
                if due {
                    c.stage = Some(progress.stage);
                    c.last_event = Some(now);
                    self.emit(Event::Commission {
                        progress: serde_json::to_value(&progress).unwrap_or_default(),
                    });
                }
                self.activity = Activity::Commission(c);
            }
            Ok(CommissionStatus::Done(result)) => {
                // The rig holds at the balanced, straight pose; the zeros are in use.
                let (saved, previous, not_saved) = match &self.config.rig_config_path {
                    Some(path) => match routine::save_commissioning(path, &result) {
                        Ok(s) => (
                            Some(s.path.display().to_string()),
                            s.previous.map(|p| p.display().to_string()),
                            None,
                        ),
                        Err(e) => (None, None, Some(format!("not stored: {e}"))),
                    },
                    None => (
                        None,
                        None,
                        Some(
                            "not stored: the bridge was started without --rig-config, so the \
                             zeros are in use until it stops"
                                .to_owned(),
                        ),
                    ),
                };
                self.runlog.event(
                    "commission_done",
                    format!(
                        "zeros {:?} turns (were {:?}), loads {:?} A, tilt {:?}°, {:.1} s; {}",
                        result.zeros,
                        result.previous_zeros,
                        result.loads_a,
                        result.tilt.as_ref().map(|t| t.tilt_deg),
                        result.duration_s,
                        saved.as_deref().map_or_else(
                            || not_saved.clone().unwrap_or_default(),
                            |p| format!("stored in {p}")
                        )
                    ),
                );
                if let Some(why) = &not_saved {
                    tracing::warn!("commissioning: {why}");
                }
                self.emit(Event::CommissionDone {
                    result: serde_json::to_value(&result).unwrap_or_default(),
                    saved,
                    previous,
                    not_saved,
                });
            }
            Err(e) => {
                // The routine has disabled every drive and put the previous zeros back.
                self.commission_failed(e.code(), &e.to_string());
            }
        }
        TickReport::default()
    }

    /// Ends commissioning in progress, if there is one, because of `reason` (a stop, an
    /// e-stop, a lost operator, a fault): every drive disabled, the previous zeros back.
    pub(super) fn abort_commission(&mut self, reason: &str) {
        // Only commissioning is taken out: any other activity stays for its own ending.
        if !matches!(self.activity, Activity::Commission(_)) {
            return;
        }
        let Activity::Commission(mut c) = std::mem::replace(&mut self.activity, Activity::Idle)
        else {
            return;
        };
        let error = c.routine.cancel(&mut *self.rig);
        self.commission_failed(error.code(), &format!("stopped by {reason}"));
    }

    /// Commissioning ended early (the drives are disabled): the e-stop latches with the reason,
    /// as for any other stop of every drive, so that the rig is enabled again only by a reset.
    fn commission_failed(&mut self, code: &str, reason: &str) {
        tracing::warn!("commissioning stopped: {reason}");
        self.runlog
            .event("commission_failed", format!("{code}: {reason}"));
        self.emit(Event::CommissionFailed {
            code: code.to_owned(),
            reason: reason.to_owned(),
        });
        if !self
            .shared
            .estop_latched
            .load(std::sync::atomic::Ordering::Acquire)
        {
            let why = format!("commissioning stopped: {reason}");
            self.latch_estop(None, Instant::now(), &why);
        }
    }
}
