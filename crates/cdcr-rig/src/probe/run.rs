//! The probe's I/O: opening the buses a spec names and running a [`Prober`] on them against
//! the wall clock.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::prober::{BusLayout, BusRole, ProbeOptions, Prober};
use super::report::{BusReport, ProbeReport};
use crate::bus::socketcan::SocketCanBus;
use crate::bus::socketcand::SocketcandClient;
use crate::bus::{CanBus, VirtualBus};
use crate::error::{BusError, RigError};
use crate::select::{RigConfig, RigSpec, SimOptions, simulated_devices_with};
use crate::sim::rig::SimRigRunner;

/// The longest the loop sleeps between looks at the buses and the clock.
const POLL: Duration = Duration::from_millis(1);

/// One bus of the probe, and what happened on it.
struct ProbeBus {
    role: BusRole,
    name: String,
    bus: Option<Box<dyn CanBus>>,
    error: Option<String>,
    received: u64,
    sent: u64,
}

impl ProbeBus {
    fn open(role: BusRole, name: &str, opened: Result<Box<dyn CanBus>, BusError>) -> Self {
        let (bus, error) = match opened {
            Ok(bus) => (Some(bus), None),
            Err(e) => (None, Some(e.to_string())),
        };
        Self {
            role,
            name: name.to_owned(),
            bus,
            error,
            received: 0,
            sent: 0,
        }
    }

    fn fail(&mut self, e: &BusError) {
        self.error.get_or_insert_with(|| e.to_string());
        self.bus = None;
    }

    fn report(&mut self, shared: bool) -> BusReport {
        let state = match self.bus.as_mut().map(|b| b.state()) {
            Some(Ok(state)) => Some(state),
            Some(Err(e)) => {
                self.fail(&e);
                None
            }
            None => None,
        };
        BusReport {
            name: self.name.clone(),
            role: match (self.role, shared) {
                (BusRole::Servo, true) => "servos+imu",
                (BusRole::Servo, false) => "servos",
                (BusRole::Imu, _) => "imu",
            }
            .to_owned(),
            state,
            error: self.error.clone(),
            received: self.received,
            sent: self.sent,
        }
    }
}

/// Runs `prober` on `buses` until it is done.
fn run_loop(mut prober: Prober, mut buses: Vec<ProbeBus>, shared: bool) -> ProbeReport {
    let t0 = Instant::now();
    loop {
        let now = t0.elapsed();
        while let Some((role, frame)) = prober.poll_transmit(now) {
            if let Some(b) = buses.iter_mut().find(|b| b.role == role)
                && let Some(bus) = b.bus.as_mut()
            {
                match bus.send(&frame) {
                    Ok(()) => b.sent += 1,
                    Err(e) => b.fail(&e),
                }
            }
        }
        if prober.is_done(t0.elapsed()) {
            break;
        }
        let mut heard = false;
        for b in &mut buses {
            while let Some(bus) = b.bus.as_mut() {
                match bus.try_recv() {
                    Ok(Some(frame)) => {
                        b.received += 1;
                        heard = true;
                        prober.handle_frame(b.role, &frame, t0.elapsed());
                    }
                    Ok(None) => break,
                    Err(e) => b.fail(&e),
                }
            }
        }
        if heard {
            continue;
        }
        // Sleep rather than block on a socket: a socket's receive timeout counts in kernel
        // ticks (4 ms at 250 Hz), which would space a scan's requests 4 ms apart.
        let wait = prober
            .poll_timeout()
            .map_or(POLL, |at| at.saturating_sub(t0.elapsed()))
            .min(POLL);
        std::thread::sleep(wait);
    }
    let reports = buses.iter_mut().map(|b| b.report(shared)).collect();
    prober.finish(t0.elapsed(), reports)
}

/// Probes the rig `spec` names (`sim`, `socketcan:…`, `socketcand:…`; not `plant`, which has
/// no buses), configured by `config`: listens and asks on its buses, and reports what it found
/// against the configuration. A bus that cannot be opened is reported (and the probe goes on
/// with the other); it is not an error here.
///
/// # Errors
/// [`RigError::Config`] for a bad spec or configuration, or the `plant` spec.
pub fn probe(
    spec: &str,
    config: &RigConfig,
    options: &ProbeOptions,
) -> Result<ProbeReport, RigError> {
    config.validate()?;
    let timeout = Duration::from_millis(config.connect_timeout_ms);
    match RigSpec::parse(spec)? {
        RigSpec::Plant => Err(RigError::Config(
            "the plant rig has no buses to probe: give sim, socketcan:… or socketcand:…".into(),
        )),
        RigSpec::Sim { commissioning } => {
            let servo_bus = VirtualBus::new();
            let imu_bus = VirtualBus::new();
            let sim_options = if commissioning {
                SimOptions::commissioning(config.seed)
            } else {
                SimOptions::default()
            };
            let sim = simulated_devices_with(config, &servo_bus, &imu_bus, &sim_options)?;
            let _runner = SimRigRunner::start(Arc::new(Mutex::new(sim)), Duration::from_millis(1))?;
            let layout = BusLayout {
                servo: "sim-servo".into(),
                imu: "sim-imu".into(),
            };
            let buses = vec![
                ProbeBus::open(
                    BusRole::Servo,
                    &layout.servo,
                    Ok(Box::new(servo_bus.endpoint())),
                ),
                ProbeBus::open(BusRole::Imu, &layout.imu, Ok(Box::new(imu_bus.endpoint()))),
            ];
            let prober = Prober::new(spec, config, layout, options.clone())?;
            Ok(run_loop(prober, buses, false))
        }
        RigSpec::SocketCan { servo, imu } => {
            let layout = BusLayout { servo, imu };
            let open = |name: &str| -> Result<Box<dyn CanBus>, BusError> {
                Ok(Box::new(SocketCanBus::open(name)?))
            };
            run_on(spec, config, layout, options, open)
        }
        RigSpec::Socketcand { addr, servo, imu } => {
            let layout = BusLayout { servo, imu };
            let config = config.with_extra_timeouts(config.socketcand_extra_timeout_ms);
            let open = |name: &str| -> Result<Box<dyn CanBus>, BusError> {
                Ok(Box::new(SocketcandClient::connect(&addr, name, timeout)?))
            };
            run_on(spec, &config, layout, options, open)
        }
    }
}

/// Opens the layout's buses with `open` and runs the probe on them.
fn run_on(
    spec: &str,
    config: &RigConfig,
    layout: BusLayout,
    options: &ProbeOptions,
    open: impl Fn(&str) -> Result<Box<dyn CanBus>, BusError>,
) -> Result<ProbeReport, RigError> {
    let shared = layout.shared();
    let buses = layout
        .roles()
        .into_iter()
        .map(|role| {
            let name = layout.name(role).to_owned();
            ProbeBus::open(role, &name, open(&name))
        })
        .collect();
    let prober = Prober::new(spec, config, layout, options.clone())?;
    Ok(run_loop(prober, buses, shared))
}
