//! `cdcr-rig probe`: what is on the rig's buses, against what the configuration says should be.
//!
//! The probe listens on both buses for a while ([`ProbeOptions::listen`], default 1 s) and asks
//! each configured device what a read can tell, all at once:
//!
//! - SCA actuators, per configured id: heartbeat `00` (present? online?), power state `2B`,
//!   mode `55`, alarms `FF`, and the position (`94`, or `06` without `sca.combined_read`).
//! - CiA 402 drives, per configured node: heartbeats and boot-ups heard (NMT state, period),
//!   emergencies, and SDO uploads of the device type 0x1000, the identity 0x1018 sub 1–4, the
//!   statusword 0x6041 (0x603F too when in FAULT), the position 0x6064, the heartbeat producer
//!   time 0x1017 and the optional objects the driver probes at enable (0x6075, 0x606C, 0x6078)
//!   with 0x6077 and the heartbeat consumer 0x1016 sub 1. SDO works in PRE-OPERATIONAL and
//!   OPERATIONAL; a node whose heartbeat shows STOPPED is reported as such.
//! - The MTi: which messages arrive, how often, the last quaternion and status word.
//! - Everything else heard: devices at ids nobody configured (CiA 402 heartbeats, emergencies,
//!   PDOs; scan replies), another host talking to the devices (SCA requests, SDO requests,
//!   NMT, SYNC, the host's heartbeat: a bridge running), frames from unknown ids, and the
//!   controller state of each bus.
//!
//! A device silent on its bus is then asked on the other bus (unless the request would go out
//! on an id the MTi sends on). With [`ProbeOptions::scan`] every unconfigured id is asked too,
//! one request a millisecond: SCA ids 1..=255 with `00`, CiA 402 nodes 1..=127 with an upload
//! of 0x1000 (as python-canopen's `NodeScanner` does: listening alone misses drives whose
//! heartbeat is off, the default of many drives and of the simulated one); on a shared bus
//! ids the MTi sends on are skipped.
//!
//! **The probe never changes a device**: no SCA write (power, mode, target, clear), no SDO
//! download, no NMT command. It can run beside a bridge (whose traffic it then reports).
//!
//! # Findings
//!
//! Each [`Finding`] has a [`Severity`] and a stable `code`:
//!
//! | code | severity | what |
//! |---|---|---|
//! | `servo-absent` | error | a configured servo does not answer on the servo bus (nor on the MTi's) |
//! | `servo-on-imu-bus` | error | a configured servo answers on the MTi's bus |
//! | `imu-absent` | error | no MTi output on its bus |
//! | `imu-on-servo-bus` | error | the MTi's output arrives on the servos' bus |
//! | `id-collision` | error | on a shared bus, an MTi id is also a servo's (the Error message's 0x001 is SCA servo 1's) |
//! | `imu-rate` | error | the MTi's rate is more than [`ProbeOptions::rate_tolerance`] from the plant preset's `imu.rate` |
//! | `imu-no-orientation` | error | neither Quaternion nor EulerAngles |
//! | `not-cia402` | error | device type 0x1000 is not profile 402, or is refused |
//! | `sdo-silent` | error | heartbeats but no SDO answer |
//! | `servo-alarm` | error | SCA alarms latched (a warning with `sca.clear_alarms_on_enable`) |
//! | `duplicate-id` | error | replies nobody asked for (two devices with one id) |
//! | `bus-error`, `bus-state` | error | a bus that cannot be opened or failed; bus-off, error-passive (error-warning: warning; not reported: info) |
//! | `servo-not-ready`, `servo-powered`, `servo-fault` | warning | SCA not online; powered or OPERATION ENABLED; CiA 402 FAULT |
//! | `sdo-unavailable` | warning | NMT STOPPED |
//! | `heartbeat-missing`, `emergency`, `no-heartbeat-consumer`, `no-reply` | warning | |
//! | `imu-quaternion`, `imu-status`, `imu-error` | warning | norm not 1 (byte order?), orientation not valid, Error messages |
//! | `unconfigured-device`, `other-host`, `foreign-frames` | warning | |
//! | `heartbeat-off`, `boot-up`, `object-absent`, `imu-messages` | info | |
//!
//! The report is [`ProbeReport::complete`] when every configured device is present on its bus,
//! and [`ProbeReport::ok`] when it is complete and no finding is an error;
//! [`ProbeReport::exit_code`] is 0 then, 2 when a bus failed, else 1.
//!
//! [`Prober`] is the probe as a sans-IO state machine (frames and time in, requests out, the
//! report at the end), built on the drivers' codecs; [`probe`] runs it on the buses of a spec.

mod prober;
mod report;
mod run;

pub use prober::{
    BusLayout, BusRole, DEFAULT_LISTEN_MS, ProbeOptions, Prober, SCA_SCAN_MAX, SCAN_INTERVAL,
};
pub use report::{
    BusReport, Cia402Status, Finding, ForeignFrames, Identity, ImuMessageReport, ImuReport,
    ObjectProbe, ProbeReport, ScaStatus, ServoReport, Severity, UnconfiguredDevice,
};
pub use run::probe;
