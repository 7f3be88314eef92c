//! What a probe found: [`ProbeReport`], a plain serde type (`cdcr-rig probe --json` prints it),
//! and its text form ([`fmt::Display`]).

use std::fmt;
use std::fmt::Write as _;

use crate::bus::BusState;
use crate::select::ServoProtocol;

/// How much a finding matters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    /// Worth knowing; nothing to do.
    Info,
    /// The rig will run, but something is odd or will be degraded.
    Warning,
    /// The configured rig is not all there, or is misconfigured: fix it before driving.
    Error,
}

impl fmt::Display for Severity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(match self {
            Self::Info => "info",
            Self::Warning => "warning",
            Self::Error => "error",
        })
    }
}

/// One thing the probe concluded, against the configuration.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Finding {
    /// How much it matters.
    pub severity: Severity,
    /// A stable name of the kind of finding, for scripts (e.g. `servo-absent`,
    /// `imu-on-servo-bus`, `id-collision`, `imu-rate`; the list is in [`crate::probe`]).
    pub code: &'static str,
    /// The device or bus it is about (`servo 3`, `MTi`, `can0`), if one.
    pub device: Option<String>,
    /// What was found and what to do, in a sentence or two.
    pub message: String,
}

/// One bus as the probe saw it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BusReport {
    /// The bus name of the spec (`can0`).
    pub name: String,
    /// What is configured on it: `servos`, `imu`, or `servos+imu` (one shared bus).
    pub role: String,
    /// The controller state at the end of the probe; `None` if the bus could not be opened or
    /// read.
    pub state: Option<BusState>,
    /// Why the bus could not be opened or failed during the probe.
    pub error: Option<String>,
    /// Frames received.
    pub received: u64,
    /// Frames sent (requests: heartbeats, reads, SDO uploads; never a command that moves).
    pub sent: u64,
}

/// What an SCA actuator answered.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct ScaStatus {
    /// The heartbeat's online flag (`00 01`).
    pub online: Option<bool>,
    /// The power state (`2B`).
    pub powered: Option<bool>,
    /// The operating mode (`55`), e.g. `Position`.
    pub mode: Option<String>,
    /// The alarm word (`FF`), raw bits.
    pub alarms: Option<u16>,
    /// The alarms' names.
    pub alarm_names: Vec<&'static str>,
    /// Position (`94` or `06`), motor turns.
    pub position_turns: Option<f64>,
    /// Speed (with `94`), motor turns/s.
    pub speed_turns_per_s: Option<f64>,
    /// Current (with `94`), A.
    pub current_a: Option<f64>,
    /// Reads that got no reply (`mode`, `alarms`, …).
    pub unanswered: Vec<&'static str>,
}

/// The identity object 0x1018.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Identity {
    /// Sub 1, the vendor id CiA assigned.
    pub vendor_id: Option<u32>,
    /// Sub 2.
    pub product_code: Option<u32>,
    /// Sub 3 (major.minor in the high and low 16 bits).
    pub revision: Option<u32>,
    /// Sub 4.
    pub serial: Option<u32>,
}

/// One object the probe read, and whether the drive has it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ObjectProbe {
    /// The index.
    pub index: u16,
    /// The subindex.
    pub subindex: u8,
    /// What it is.
    pub name: &'static str,
    /// Whether the drive has it: `Some(false)` after an SDO abort, `None` without an answer.
    pub present: Option<bool>,
    /// Its value (as an unsigned number of its size), if read.
    pub value: Option<u32>,
    /// The abort code, if the drive refused it.
    pub abort: Option<u32>,
}

/// What a CiA 402 drive sent and answered.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Cia402Status {
    /// Whether a boot-up message (`0x700 + node`, `00`) came during the probe.
    pub boot_up: bool,
    /// Heartbeats heard.
    pub heartbeats: u64,
    /// The NMT state the last heartbeat showed (`PreOperational`, `Operational`, `Stopped`).
    pub nmt_state: Option<String>,
    /// The mean time between heartbeats, ms (with at least two).
    pub heartbeat_period_ms: Option<f64>,
    /// Device type 0x1000 (`0x00020192` for a CiA 402 servo drive).
    pub device_type: Option<u32>,
    /// Identity 0x1018.
    pub identity: Identity,
    /// Statusword 0x6041.
    pub statusword: Option<u16>,
    /// The CiA 402 state the statusword shows.
    pub state: Option<String>,
    /// Error code 0x603F, read when the drive is in FAULT.
    pub error_code: Option<u16>,
    /// Position actual 0x6064, motor turns.
    pub position_turns: Option<f64>,
    /// Heartbeat producer time 0x1017, ms (0: off; enable sets it).
    pub heartbeat_producer_ms: Option<u16>,
    /// The optional objects the driver probes at enable, and 0x6077 and 0x1016 sub 1.
    pub objects: Vec<ObjectProbe>,
    /// Emergency codes heard (other than "no error").
    pub emergencies: Vec<u16>,
    /// Reads that got no reply.
    pub unanswered: Vec<String>,
}

/// One configured servo.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ServoReport {
    /// The cable it drives, 1–4.
    pub cable: u8,
    /// Its configured id (SCA actuator id or CiA 402 node id).
    pub id: u8,
    /// Whether it answered (or, CiA 402, sent heartbeats) on the servo bus.
    pub present: bool,
    /// The bus it answered on, if any (the IMU's bus is the wrong one).
    pub bus: Option<String>,
    /// SCA answers.
    pub sca: Option<ScaStatus>,
    /// CiA 402 answers.
    pub cia402: Option<Cia402Status>,
}

/// One MTi message as heard on one bus.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ImuMessageReport {
    /// The message (`Quaternion`).
    pub message: String,
    /// Its identifier.
    pub id: u32,
    /// Frames heard.
    pub count: u64,
    /// Frames per second over the probe.
    pub rate_hz: f64,
}

/// The MTi.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ImuReport {
    /// The bus it is configured on.
    pub bus: String,
    /// Whether its output arrived there.
    pub present: bool,
    /// The buses its messages arrived on (the servo bus is the wrong one unless shared).
    pub heard_on: Vec<String>,
    /// The output rate the configuration's plant preset expects (`imu.rate`), Hz.
    pub expected_rate_hz: f64,
    /// The measured output rate on its bus: of its most frequent message, Hz.
    pub rate_hz: Option<f64>,
    /// The messages heard on its bus.
    pub messages: Vec<ImuMessageReport>,
    /// The last orientation, `[w, x, y, z]` (from Quaternion, or from EulerAngles).
    pub quaternion: Option<[f64; 4]>,
    /// The last StatusWord.
    pub status_word: Option<u32>,
    /// Error message codes heard.
    pub errors: Vec<u8>,
}

/// A device answering or talking that the configuration does not name.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct UnconfiguredDevice {
    /// The bus.
    pub bus: String,
    /// `sca` or `cia402`.
    pub protocol: &'static str,
    /// Its id.
    pub id: u8,
    /// How it showed itself: `heartbeat`, `emergency`, `pdo`, `boot-up`, `scan reply`.
    pub seen: Vec<&'static str>,
    /// Its device type 0x1000 (CiA 402, from a scan).
    pub device_type: Option<u32>,
}

/// Frames on an identifier nobody configured.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ForeignFrames {
    /// The bus.
    pub bus: String,
    /// The identifier.
    pub id: u32,
    /// Whether it is 29-bit.
    pub extended: bool,
    /// Frames heard.
    pub count: u64,
    /// The last one, in `candump`'s compact form (`123#DEADBEEF`).
    pub last: String,
}

/// Everything a probe found, and its findings against the configuration.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ProbeReport {
    /// The rig spec probed.
    pub rig: String,
    /// The configured servo protocol.
    pub servo_protocol: ServoProtocol,
    /// How long it listened at least, ms.
    pub listen_ms: u64,
    /// How long it took, ms.
    pub duration_ms: u64,
    /// Whether it scanned for unconfigured ids (`--scan`).
    pub scanned: bool,
    /// The buses.
    pub buses: Vec<BusReport>,
    /// The four configured servos, cable 1 first.
    pub servos: Vec<ServoReport>,
    /// The MTi.
    pub imu: ImuReport,
    /// Devices the configuration does not name.
    pub unconfigured: Vec<UnconfiguredDevice>,
    /// Frames from identifiers nobody configured.
    pub foreign: Vec<ForeignFrames>,
    /// The findings, errors first.
    pub findings: Vec<Finding>,
    /// Every configured device is present on its bus.
    pub complete: bool,
    /// Complete, and no finding is an error: the rig is ready for the bridge.
    pub ok: bool,
}

impl ProbeReport {
    /// Whether a bus could not be opened or failed during the probe.
    #[must_use]
    pub fn bus_failed(&self) -> bool {
        self.buses.iter().any(|b| b.error.is_some())
    }

    /// The exit status `cdcr-rig probe` gives: 0 when the configured rig is all there and
    /// nothing is an error, 2 when a bus could not be opened or failed, 1 otherwise.
    #[must_use]
    pub fn exit_code(&self) -> u8 {
        if self.bus_failed() {
            2
        } else if self.ok {
            0
        } else {
            1
        }
    }
}

fn hex_id(id: u32, extended: bool) -> String {
    if extended {
        format!("0x{id:08X}")
    } else {
        format!("0x{id:03X}")
    }
}

fn turns(t: Option<f64>) -> String {
    t.map_or_else(|| "?".into(), |t| format!("{t:+.4} turns"))
}

fn yes_no(b: Option<bool>, yes: &str, no: &str) -> String {
    match b {
        Some(true) => yes.into(),
        Some(false) => no.into(),
        None => "?".into(),
    }
}

fn state_text(state: Option<BusState>) -> &'static str {
    match state {
        Some(BusState::ErrorActive) => "error-active",
        Some(BusState::ErrorWarning) => "error-warning",
        Some(BusState::ErrorPassive) => "error-passive",
        Some(BusState::BusOff) => "BUS-OFF",
        Some(BusState::Unknown) => "state not reported",
        None => "not open",
    }
}

impl ScaStatus {
    fn line(&self) -> String {
        let mut s = format!(
            "{}, {}, mode {}, alarms {}",
            yes_no(self.online, "online", "NOT ready"),
            yes_no(self.powered, "POWERED", "power off"),
            self.mode.as_deref().unwrap_or("?"),
            match self.alarms {
                Some(0) => "none".to_owned(),
                Some(bits) => format!("{bits:#06x} ({})", self.alarm_names.join(", ")),
                None => "?".to_owned(),
            },
        );
        let _ = write!(s, ", position {}", turns(self.position_turns));
        if !self.unanswered.is_empty() {
            let _ = write!(s, "; no reply to {}", self.unanswered.join(", "));
        }
        s
    }
}

impl Cia402Status {
    fn lines(&self) -> Vec<String> {
        let mut lines = Vec::new();
        let device = match self.device_type {
            Some(t) if t & 0xFFFF == 402 => format!("CiA 402 (device type {t:#010x})"),
            Some(t) => format!("NOT CiA 402 (device type {t:#010x})"),
            None => "device type ?".into(),
        };
        let id = &self.identity;
        let field = |v: Option<u32>| v.map_or_else(|| "-".into(), |v| format!("{v:#010x}"));
        lines.push(format!(
            "{device}, vendor {} product {} revision {} serial {}",
            field(id.vendor_id),
            field(id.product_code),
            field(id.revision),
            field(id.serial)
        ));
        let heartbeat = match (self.heartbeats, &self.nmt_state) {
            (0, _) => format!(
                "no heartbeat (0x1017 = {})",
                self.heartbeat_producer_ms
                    .map_or_else(|| "?".into(), |ms| format!("{ms} ms"))
            ),
            (n, state) => format!(
                "{n} heartbeats{}, NMT {}",
                self.heartbeat_period_ms
                    .map_or_else(String::new, |p| format!(" every {p:.0} ms")),
                state.as_deref().unwrap_or("?")
            ),
        };
        lines.push(format!(
            "{heartbeat}{}; {}; position {}",
            if self.boot_up { ", boot-up seen" } else { "" },
            self.state.as_deref().unwrap_or("state ?"),
            turns(self.position_turns)
        ));
        if !self.objects.is_empty() {
            let objects: Vec<String> = self
                .objects
                .iter()
                .map(|o| {
                    format!(
                        "{:#06x} {}",
                        o.index,
                        match o.present {
                            Some(true) => "yes",
                            Some(false) => "no",
                            None => "?",
                        }
                    )
                })
                .collect();
            lines.push(format!("objects: {}", objects.join(", ")));
        }
        if !self.emergencies.is_empty() {
            let codes: Vec<String> = self
                .emergencies
                .iter()
                .map(|c| format!("{c:#06x}"))
                .collect();
            lines.push(format!("emergencies: {}", codes.join(", ")));
        }
        if !self.unanswered.is_empty() {
            lines.push(format!("no reply to {}", self.unanswered.join(", ")));
        }
        lines
    }
}

/// The report as `cdcr-rig probe` prints it without `--json`.
impl fmt::Display for ProbeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let protocol = match self.servo_protocol {
            ServoProtocol::Sca => "SCA",
            ServoProtocol::Cia402 => "CiA 402",
        };
        writeln!(
            f,
            "cdcr-rig probe {}: {protocol} servos, listened {} ms{}, took {} ms",
            self.rig,
            self.listen_ms,
            if self.scanned { " and scanned" } else { "" },
            self.duration_ms
        )?;
        writeln!(f, "buses")?;
        let width = self.buses.iter().map(|b| b.name.len()).max().unwrap_or(0);
        for b in &self.buses {
            write!(
                f,
                "  {:<width$}  {:<10} {}, {} frames in, {} out",
                b.name,
                b.role,
                state_text(b.state),
                b.received,
                b.sent
            )?;
            if let Some(e) = &b.error {
                write!(f, ": {e}")?;
            }
            writeln!(f)?;
        }
        writeln!(f, "servos")?;
        for s in &self.servos {
            let id = match self.servo_protocol {
                ServoProtocol::Sca => format!("SCA id {:#04x}", s.id),
                ServoProtocol::Cia402 => format!("node {}", s.id),
            };
            let place = match (&s.bus, s.present) {
                (Some(bus), true) => format!("present on {bus}"),
                (Some(bus), false) => format!("ON THE WRONG BUS: answers on {bus}"),
                (None, _) => "ABSENT".into(),
            };
            write!(f, "  cable {}  {id:<13} {place}", s.cable)?;
            if let Some(sca) = s.sca.as_ref().filter(|_| s.bus.is_some()) {
                write!(f, ": {}", sca.line())?;
            }
            writeln!(f)?;
            if let Some(c) = s.cia402.as_ref().filter(|_| s.bus.is_some()) {
                for line in c.lines() {
                    writeln!(f, "      {line}")?;
                }
            }
        }
        let imu = &self.imu;
        write!(
            f,
            "MTi on {} (expected {:.0} Hz): ",
            imu.bus, imu.expected_rate_hz
        )?;
        if imu.present {
            writeln!(
                f,
                "present, {} messages at {}",
                imu.messages.len(),
                imu.rate_hz
                    .map_or_else(|| "?".into(), |r| format!("{r:.1} Hz"))
            )?;
        } else if imu.heard_on.is_empty() {
            writeln!(f, "SILENT")?;
        } else {
            writeln!(f, "SILENT, heard on {}", imu.heard_on.join(", "))?;
        }
        for m in &imu.messages {
            writeln!(
                f,
                "      {:<16} {}  {:>5} frames  {:6.1} Hz",
                m.message,
                hex_id(m.id, m.id > 0x7FF),
                m.count,
                m.rate_hz
            )?;
        }
        if let Some([w, x, y, z]) = imu.quaternion {
            let norm = (w * w + x * x + y * y + z * z).sqrt();
            write!(
                f,
                "      quaternion w {w:+.4} x {x:+.4} y {y:+.4} z {z:+.4} (norm {norm:.4})"
            )?;
            if let Some(status) = imu.status_word {
                write!(f, ", status {status:#010x}")?;
            }
            writeln!(f)?;
        }
        if self.unconfigured.is_empty() {
            writeln!(f, "unconfigured devices: none")?;
        } else {
            writeln!(f, "unconfigured devices")?;
            for u in &self.unconfigured {
                write!(
                    f,
                    "  {} {} id {} ({})",
                    u.bus,
                    u.protocol,
                    u.id,
                    u.seen.join(", ")
                )?;
                if let Some(t) = u.device_type {
                    write!(f, ", device type {t:#010x}")?;
                }
                writeln!(f)?;
            }
        }
        if self.foreign.is_empty() {
            writeln!(f, "frames from unknown ids: none")?;
        } else {
            writeln!(f, "frames from unknown ids")?;
            for x in &self.foreign {
                writeln!(
                    f,
                    "  {} {}: {} frames, last {}",
                    x.bus,
                    hex_id(x.id, x.extended),
                    x.count,
                    x.last
                )?;
            }
        }
        if self.findings.is_empty() {
            writeln!(f, "findings: none")?;
        } else {
            writeln!(f, "findings")?;
            for x in &self.findings {
                let device = x
                    .device
                    .as_ref()
                    .map_or_else(String::new, |d| format!("{d}: "));
                writeln!(
                    f,
                    "  {:<7} {}{} [{}]",
                    x.severity, device, x.message, x.code
                )?;
            }
        }
        let verdict = match self.exit_code() {
            0 => "the configured rig is all there",
            2 => "a bus failed",
            _ if !self.complete => "the configured rig is NOT all there",
            _ => "the rig is misconfigured",
        };
        writeln!(f, "{verdict} (exit {})", self.exit_code())
    }
}
