//! A simulated CiA 402 drive in profile position mode: a CANopen node with the object
//! dictionary [`Cia402Servo`](crate::servo::cia402::Cia402Servo) uses, the CiA 402 state
//! machine driven by controlword writes, NMT states, a heartbeat producer, EMCY on faults and
//! the new-set-point handshake. The plant moves it through [`SimServo`].
//!
//! Modelling choices (a real drive may differ; each is the CiA 402 default or the simplest
//! reading of it):
//! - After power-on and every reset the node is PRE-OPERATIONAL with the heartbeat producer off
//!   (0x1017 = 0), and its boot-up message goes out with the next frame it sends.
//! - NOT READY TO SWITCH ON is passed at once (transitions 0 and 1): the drive starts in
//!   SWITCH ON DISABLED. FAULT REACTION ACTIVE is likewise instantaneous.
//! - Quick stop behaves as quick-stop option code 6: stop and stay in QUICK STOP ACTIVE, from
//!   which enable operation (transition 16) or disable voltage (12) leave.
//! - SDO works in PRE-OPERATIONAL and OPERATIONAL, not in STOPPED; EMCY frames wait while
//!   STOPPED. No PDOs. Halt (controlword bit 8) is not modelled.
//! - Set-points are taken only in OPERATION ENABLED with 0x6061 = 1. With bit 5 (change set
//!   immediately) the new target replaces the running one; without it, one set-point is
//!   buffered while a move runs and bit 12 stays set until the buffer frees. Relative targets
//!   (bit 6) add to the running target.
//! - The position window (0x6067) defaults to 1/1000 turn; bit 10 (target reached) is set when
//!   |position − target| ≤ window and no set-point is buffered.
//! - A heartbeat consumer (0x1016, one entry: sub 1 = `node << 16 | ms`): monitoring starts
//!   with the first heartbeat from that node after the entry is written (CiA 301); when none
//!   comes for the consumer time, the drive sends EMCY 0x8130 (heartbeat error), goes to FAULT
//!   (the 0x6007 abort connection option "fault", the common default) and, if OPERATIONAL,
//!   to PRE-OPERATIONAL (0x1029's default). Reset communication clears the entry.
//! - Objects can be left out ([`SimCia402Drive::without`]): an SDO transfer to one is aborted
//!   with 0x06020000, as a drive without it answers.
//! - The identity 0x1018 is [`SIM_IDENTITY`] with the node id as serial number; 0x6077 (torque
//!   actual) is absent, as on drives that measure only current, unless
//!   [`SimCia402Drive::with_torque_actual`]: then it reports the torque as per-mille of the
//!   rated torque, which for the simulated motor is the current's per-mille of the rated
//!   current (torque `k_t·i`, rated torque `k_t` times the rated current).

use crate::bus::VirtualNode;
use crate::frame::CanFrame;
use crate::servo::cia402::{
    Cia402Config, Cia402Scaling, DEFAULT_SIM_RATED_CURRENT_MA, DriveState, Emergency,
    HEARTBEAT_BASE, Heartbeat, NMT_ID, Nmt, NmtCommand, NmtState, NodeId, ObjectAddress,
    SDO_REQUEST_BASE, SdoRequest, SdoRequestKind, SdoResponse, SdoResponseKind, SdoValue, abort,
    controlword as cw, current_per_mille, error_register, object, statusword as sw,
};
use crate::sim::SimServo;

/// The profile velocity (0x6081) and acceleration (0x6083) after power-on, drive units.
const DEFAULT_PROFILE: u32 = 0;

/// The simulated drive's identity 0x1018 sub 1–3: vendor id 0 (none: CiA assigns real ones),
/// product code 0x402, revision 1.0 (major.minor in the high and low 16 bits). Sub 4, the serial
/// number, is the node id.
pub const SIM_IDENTITY: [u32; 3] = [0x0000_0000, 0x0000_0402, 0x0001_0000];

/// A controlword's device control command (CiA 402 Table 4), bit 7 clear.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Command {
    Shutdown,
    SwitchOn,
    EnableOperation,
    DisableVoltage,
    QuickStop,
}

impl Command {
    fn from_controlword(c: u16) -> Self {
        if c & 0x02 == 0 {
            Self::DisableVoltage
        } else if c & 0x04 == 0 {
            Self::QuickStop
        } else if c & 0x01 == 0 {
            Self::Shutdown
        } else if c & 0x08 == 0 {
            Self::SwitchOn
        } else {
            Self::EnableOperation
        }
    }
}

/// A CiA 402 drive on a virtual bus.
pub struct SimCia402Drive {
    node: NodeId,
    scaling: Cia402Scaling,
    default_window: u32,
    default_rated_ma: u32,
    silent: bool,
    nmt: NmtState,
    boot_pending: bool,
    emcy_outbox: Vec<CanFrame>,
    heartbeat_ms: u16,
    last_heartbeat: Option<f64>,
    state: DriveState,
    controlword: u16,
    mode: i8,
    /// 0x607A as written.
    target_position: i32,
    /// The target the drive is moving to (or holding), counts.
    active_target: i32,
    pending_set_point: Option<i32>,
    set_point_ack: bool,
    position: i32,
    velocity: i32,
    current_amps: f64,
    position_window: u32,
    profile_velocity: u32,
    profile_acceleration: u32,
    rated_current_ma: u32,
    error_code: u16,
    error_register: u8,
    missing: Vec<u16>,
    torque_actual: bool,
    consumer: Option<(u8, u16)>,
    consumer_last: Option<f64>,
    /// A heartbeat of the watched node came since the last tick.
    consumer_heard: bool,
    consumer_lost: Option<HeartbeatLoss>,
    now: f64,
}

/// A heartbeat consumer timeout of the simulated drive: when the watched node was last heard
/// and when the drive gave up on it, simulated time, s.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeartbeatLoss {
    /// The watched node.
    pub node: u8,
    /// Its last heartbeat.
    pub last_heard: f64,
    /// When the drive raised EMCY 0x8130.
    pub detected: f64,
}

impl SimCia402Drive {
    /// A drive at `config.node_id` with `config`'s scaling, just powered on. Expects a valid
    /// configuration; an out-of-range node id is clamped into 1..=127 and a bad scale replaced
    /// by the defaults. The motor rated current is `config.rated_current_ma`, else
    /// [`DEFAULT_SIM_RATED_CURRENT_MA`].
    #[must_use]
    pub fn new(config: &Cia402Config) -> Self {
        let node = NodeId::clamped(config.node_id);
        let mut scaling = config.scaling();
        if !(scaling.counts_per_turn.is_finite() && scaling.counts_per_turn > 0.0) {
            scaling.counts_per_turn = Cia402Config::default().counts_per_turn;
        }
        if !(scaling.velocity_per_turn_per_s.is_finite() && scaling.velocity_per_turn_per_s > 0.0) {
            scaling.velocity_per_turn_per_s = scaling.counts_per_turn;
        }
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let default_window = (scaling.counts_per_turn / 1000.0).round().clamp(1.0, 1e9) as u32;
        let default_rated_ma = config
            .rated_current_ma
            .filter(|&ma| ma > 0)
            .unwrap_or(DEFAULT_SIM_RATED_CURRENT_MA);
        Self {
            node,
            scaling,
            default_window,
            default_rated_ma,
            silent: false,
            nmt: NmtState::PreOperational,
            boot_pending: true,
            emcy_outbox: Vec::new(),
            heartbeat_ms: 0,
            last_heartbeat: None,
            state: DriveState::SwitchOnDisabled,
            controlword: 0,
            mode: 0,
            target_position: 0,
            active_target: 0,
            pending_set_point: None,
            set_point_ack: false,
            position: 0,
            velocity: 0,
            current_amps: 0.0,
            position_window: default_window,
            profile_velocity: DEFAULT_PROFILE,
            profile_acceleration: DEFAULT_PROFILE,
            rated_current_ma: default_rated_ma,
            error_code: 0,
            error_register: 0,
            missing: Vec::new(),
            torque_actual: false,
            consumer: None,
            consumer_last: None,
            consumer_heard: false,
            consumer_lost: None,
            now: 0.0,
        }
    }

    /// The same drive without the objects `indices` (e.g. 0x606C velocity actual, optional in
    /// profile position mode, or 0x1016): transfers to them are aborted with "object does not
    /// exist".
    #[must_use]
    pub fn without(mut self, indices: &[u16]) -> Self {
        self.missing.extend_from_slice(indices);
        self
    }

    /// The same drive with torque actual 0x6077 (see the [module documentation](self)).
    #[must_use]
    pub fn with_torque_actual(mut self) -> Self {
        self.torque_actual = true;
        self
    }

    /// The heartbeat consumer entry (node, ms), if written.
    #[must_use]
    pub fn heartbeat_consumer(&self) -> Option<(u8, u16)> {
        self.consumer
    }

    /// The latest heartbeat consumer timeout, if one happened.
    #[must_use]
    pub fn heartbeat_loss(&self) -> Option<HeartbeatLoss> {
        self.consumer_lost
    }

    /// The node id.
    #[must_use]
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The CiA 402 state.
    #[must_use]
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// The NMT state.
    #[must_use]
    pub fn nmt_state(&self) -> NmtState {
        self.nmt
    }

    /// The statusword 0x6041 as the drive would report it now.
    #[must_use]
    pub fn statusword(&self) -> u16 {
        let mut word = self.state.statusword_bits() | sw::VOLTAGE_ENABLED | sw::REMOTE;
        match self.state {
            DriveState::OperationEnabled => {
                if self.at_target() && self.pending_set_point.is_none() {
                    word |= sw::TARGET_REACHED;
                }
                if self.set_point_ack {
                    word |= sw::SET_POINT_ACKNOWLEDGE;
                }
            }
            DriveState::QuickStopActive if self.at_target() => word |= sw::TARGET_REACHED,
            _ => {}
        }
        word
    }

    /// The last controlword written (0x6040).
    #[must_use]
    pub fn controlword(&self) -> u16 {
        self.controlword
    }

    /// Modes of operation (0x6060 = 0x6061).
    #[must_use]
    pub fn mode(&self) -> i8 {
        self.mode
    }

    /// Heartbeat producer time (0x1017), ms.
    #[must_use]
    pub fn heartbeat_period_ms(&self) -> u16 {
        self.heartbeat_ms
    }

    /// Profile velocity (0x6081), drive units.
    #[must_use]
    pub fn profile_velocity(&self) -> u32 {
        self.profile_velocity
    }

    /// Profile acceleration (0x6083), drive units.
    #[must_use]
    pub fn profile_acceleration(&self) -> u32 {
        self.profile_acceleration
    }

    /// Target position as last written to 0x607A, counts.
    #[must_use]
    pub fn target_position(&self) -> i32 {
        self.target_position
    }

    /// Error code 0x603F (0 when not faulted).
    #[must_use]
    pub fn error_code(&self) -> u16 {
        self.error_code
    }

    fn at_target(&self) -> bool {
        (i64::from(self.position) - i64::from(self.active_target)).unsigned_abs()
            <= u64::from(self.position_window)
    }

    fn enter(&mut self, next: DriveState) {
        let previous = self.state;
        self.state = next;
        match next {
            // Transitions 4, 16, 3+4: hold where the motor is until a set-point comes.
            DriveState::OperationEnabled if previous != DriveState::OperationEnabled => {
                self.active_target = self.position;
            }
            DriveState::OperationEnabled => return,
            // Transition 11: stop and hold.
            DriveState::QuickStopActive => self.active_target = self.position,
            _ => {}
        }
        self.pending_set_point = None;
        self.set_point_ack = false;
    }

    fn on_controlword(&mut self, new: u16) {
        use DriveState as S;
        let old = self.controlword;
        self.controlword = new;
        let next = if new & cw::FAULT_RESET != 0 {
            // Fault reset on the rising edge (transition 15); while bit 7 is high no other
            // command is defined.
            (self.state == S::Fault && old & cw::FAULT_RESET == 0).then_some(S::SwitchOnDisabled)
        } else {
            match (self.state, Command::from_controlword(new)) {
                (S::SwitchOnDisabled, Command::Shutdown)
                | (S::SwitchedOn | S::OperationEnabled, Command::Shutdown) => {
                    Some(S::ReadyToSwitchOn)
                }
                (S::ReadyToSwitchOn, Command::SwitchOn)
                | (S::OperationEnabled, Command::SwitchOn) => Some(S::SwitchedOn),
                (
                    S::ReadyToSwitchOn | S::SwitchedOn | S::QuickStopActive,
                    Command::EnableOperation,
                ) => Some(S::OperationEnabled),
                (
                    S::ReadyToSwitchOn | S::SwitchedOn,
                    Command::DisableVoltage | Command::QuickStop,
                )
                | (S::OperationEnabled | S::QuickStopActive, Command::DisableVoltage) => {
                    Some(S::SwitchOnDisabled)
                }
                (S::OperationEnabled, Command::QuickStop) => Some(S::QuickStopActive),
                _ => None,
            }
        };
        if let Some(next) = next {
            if self.state == S::Fault {
                self.clear_fault();
            }
            self.enter(next);
        }
        if self.state == S::OperationEnabled && self.mode == object::MODE_PROFILE_POSITION {
            let (was, is) = (old & cw::NEW_SET_POINT != 0, new & cw::NEW_SET_POINT != 0);
            if is && !was {
                self.new_set_point(new);
            } else if was && !is {
                self.set_point_ack = self.pending_set_point.is_some();
            }
        }
    }

    fn new_set_point(&mut self, control: u16) {
        let target = if control & cw::RELATIVE != 0 {
            self.active_target.saturating_add(self.target_position)
        } else {
            self.target_position
        };
        if control & cw::CHANGE_SET_IMMEDIATELY != 0 || self.at_target() {
            self.active_target = target;
            self.pending_set_point = None;
            self.set_point_ack = true;
        } else if self.pending_set_point.is_none() {
            self.pending_set_point = Some(target);
            self.set_point_ack = true;
        }
        // Else the buffer is full: the set-point is not acknowledged.
    }

    fn clear_fault(&mut self) {
        self.error_code = 0;
        self.error_register = 0;
        self.queue_emergency(0x0000, 0);
    }

    fn queue_emergency(&mut self, code: u16, register: u8) {
        let emcy = Emergency {
            node: self.node,
            code,
            register,
            vendor: [0; 5],
        };
        if let Ok(frame) = emcy.encode() {
            self.emcy_outbox.push(frame);
        }
    }

    fn upload(&self, index: u16, subindex: u8) -> Result<SdoValue, u32> {
        use object as o;
        if self.missing.contains(&index) {
            return Err(abort::NO_OBJECT);
        }
        if index == o::IDENTITY {
            return match subindex {
                0 => Ok(SdoValue::from_u8(4)),
                1..=3 => Ok(SdoValue::from_u32(SIM_IDENTITY[usize::from(subindex - 1)])),
                4 => Ok(SdoValue::from_u32(u32::from(self.node.get()))),
                _ => Err(abort::NO_SUBINDEX),
            };
        }
        if index == o::HEARTBEAT_CONSUMER_TIME {
            return match subindex {
                0 => Ok(SdoValue::from_u8(1)),
                1 => Ok(SdoValue::from_u32(self.consumer.map_or(0, |(node, ms)| {
                    (u32::from(node) << 16) | u32::from(ms)
                }))),
                _ => Err(abort::NO_SUBINDEX),
            };
        }
        let value = match index {
            o::DEVICE_TYPE => SdoValue::from_u32(o::DEVICE_TYPE_SERVO_402),
            o::ERROR_REGISTER => SdoValue::from_u8(self.error_register),
            o::HEARTBEAT_PRODUCER_TIME => SdoValue::from_u16(self.heartbeat_ms),
            o::ERROR_CODE => SdoValue::from_u16(self.error_code),
            o::CONTROLWORD => SdoValue::from_u16(self.controlword),
            o::STATUSWORD => SdoValue::from_u16(self.statusword()),
            o::MODES_OF_OPERATION | o::MODES_OF_OPERATION_DISPLAY => SdoValue::from_i8(self.mode),
            o::POSITION_ACTUAL => SdoValue::from_i32(self.position),
            o::POSITION_WINDOW => SdoValue::from_u32(self.position_window),
            o::VELOCITY_ACTUAL => SdoValue::from_i32(self.velocity),
            o::MOTOR_RATED_CURRENT => SdoValue::from_u32(self.rated_current_ma),
            o::CURRENT_ACTUAL => {
                SdoValue::from_i16(current_per_mille(self.current_amps, self.rated_current_ma))
            }
            o::TORQUE_ACTUAL if self.torque_actual => {
                SdoValue::from_i16(current_per_mille(self.current_amps, self.rated_current_ma))
            }
            o::TARGET_POSITION => SdoValue::from_i32(self.target_position),
            o::PROFILE_VELOCITY => SdoValue::from_u32(self.profile_velocity),
            o::PROFILE_ACCELERATION => SdoValue::from_u32(self.profile_acceleration),
            _ => return Err(abort::NO_OBJECT),
        };
        if subindex != 0 {
            return Err(abort::NO_SUBINDEX);
        }
        Ok(value)
    }

    fn download(&mut self, index: u16, subindex: u8, value: SdoValue) -> Result<(), u32> {
        use object as o;
        let size = self.upload(index, subindex)?.size().unwrap_or(4);
        if index == o::HEARTBEAT_CONSUMER_TIME {
            if subindex != 1 {
                return Err(abort::READ_ONLY);
            }
            let Some(entry) = value.to_u32().filter(|_| value.fits(4)) else {
                return Err(abort::LENGTH_MISMATCH);
            };
            let node = u8::try_from((entry >> 16) & 0xFF).unwrap_or(0);
            let ms = u16::try_from(entry & 0xFFFF).unwrap_or(0);
            self.consumer = (node != 0 && ms != 0).then_some((node, ms));
            self.consumer_last = None;
            self.consumer_heard = false;
            return Ok(());
        }
        let writable = matches!(
            index,
            o::HEARTBEAT_PRODUCER_TIME
                | o::CONTROLWORD
                | o::MODES_OF_OPERATION
                | o::POSITION_WINDOW
                | o::MOTOR_RATED_CURRENT
                | o::TARGET_POSITION
                | o::PROFILE_VELOCITY
                | o::PROFILE_ACCELERATION
        );
        if !writable {
            return Err(abort::READ_ONLY);
        }
        if !value.fits(size) {
            return Err(abort::LENGTH_MISMATCH);
        }
        let u16v = value.to_u16().unwrap_or_default();
        let u32v = value.to_u32().unwrap_or_default();
        match index {
            o::HEARTBEAT_PRODUCER_TIME => {
                self.heartbeat_ms = u16v;
                self.last_heartbeat = None;
            }
            o::CONTROLWORD => self.on_controlword(u16v),
            o::MODES_OF_OPERATION => match value.to_i8() {
                Some(m @ (0 | object::MODE_PROFILE_POSITION)) => self.mode = m,
                _ => return Err(abort::VALUE_RANGE),
            },
            o::POSITION_WINDOW => self.position_window = u32v,
            o::MOTOR_RATED_CURRENT if u32v == 0 => return Err(abort::VALUE_RANGE),
            o::MOTOR_RATED_CURRENT => self.rated_current_ma = u32v,
            o::TARGET_POSITION => self.target_position = value.to_i32().unwrap_or_default(),
            o::PROFILE_VELOCITY => self.profile_velocity = u32v,
            o::PROFILE_ACCELERATION => self.profile_acceleration = u32v,
            _ => return Err(abort::READ_ONLY),
        }
        Ok(())
    }

    /// The reply to an SDO request frame, if it calls for one.
    fn on_sdo(&mut self, frame: &CanFrame) -> Option<CanFrame> {
        let response = match SdoRequest::decode(frame) {
            Ok((_, SdoRequest { object, kind })) => {
                let ObjectAddress { index, subindex } = object;
                let answer = match kind {
                    SdoRequestKind::Upload => {
                        self.upload(index, subindex).map(SdoResponseKind::Uploaded)
                    }
                    SdoRequestKind::Download(value) => self
                        .download(index, subindex, value)
                        .map(|()| SdoResponseKind::Downloaded),
                    // The client gave up the transfer: nothing to answer.
                    SdoRequestKind::Abort(_) => return None,
                };
                SdoResponse {
                    object,
                    kind: answer.unwrap_or_else(SdoResponseKind::Abort),
                }
            }
            // Eight bytes but a segmented, block or unknown command.
            Err(crate::error::DecodeError::Content { .. }) => match frame.data() {
                [_, i0, i1, subindex, ..] => SdoResponse::abort(
                    ObjectAddress::new(u16::from_le_bytes([*i0, *i1]), *subindex),
                    abort::COMMAND_SPECIFIER,
                ),
                _ => return None,
            },
            // Not eight bytes: not an SDO frame at all.
            Err(_) => return None,
        };
        response.encode(self.node).ok()
    }

    fn on_nmt(&mut self, command: NmtCommand) {
        match command {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetNode => {
                self.reset_application();
                self.reset_communication();
            }
            NmtCommand::ResetCommunication => self.reset_communication(),
        }
    }

    fn reset_communication(&mut self) {
        self.consumer = None;
        self.consumer_last = None;
        self.heartbeat_ms = 0;
        self.last_heartbeat = None;
        self.nmt = NmtState::PreOperational;
        self.boot_pending = true;
        self.emcy_outbox.clear();
    }

    fn reset_application(&mut self) {
        self.state = DriveState::SwitchOnDisabled;
        self.controlword = 0;
        self.mode = 0;
        self.target_position = 0;
        self.active_target = self.position;
        self.pending_set_point = None;
        self.set_point_ack = false;
        self.position_window = self.default_window;
        self.profile_velocity = DEFAULT_PROFILE;
        self.profile_acceleration = DEFAULT_PROFILE;
        self.rated_current_ma = self.default_rated_ma;
        self.error_code = 0;
        self.error_register = 0;
    }

    /// The heartbeat consumer: a watched node silent for the consumer time is a heartbeat
    /// event (CiA 301 §7.2.8.3.2.2).
    fn watch_consumer(&mut self, now: f64) {
        if std::mem::take(&mut self.consumer_heard) && self.consumer.is_some() {
            self.consumer_last = Some(now);
        }
        let (Some((node, ms)), Some(last)) = (self.consumer, self.consumer_last) else {
            return;
        };
        if now - last <= f64::from(ms) * 1e-3 {
            return;
        }
        // Monitoring starts again with the node's next heartbeat.
        self.consumer_last = None;
        self.consumer_lost = Some(HeartbeatLoss {
            node,
            last_heard: last,
            detected: now,
        });
        if self.nmt == NmtState::Operational {
            self.nmt = NmtState::PreOperational;
        }
        self.raise_fault(0x8130);
    }

    /// Sends what waits: the boot-up message, then EMCY frames (not while STOPPED).
    fn flush(&mut self, out: &mut Vec<CanFrame>) {
        if self.boot_pending {
            self.boot_pending = false;
            let boot = Heartbeat {
                node: self.node,
                state: NmtState::BootUp,
            };
            if let Ok(frame) = boot.encode() {
                out.push(frame);
            }
        }
        if self.nmt != NmtState::Stopped {
            out.append(&mut self.emcy_outbox);
        }
    }
}

impl VirtualNode for SimCia402Drive {
    fn on_frame(&mut self, frame: &CanFrame, out: &mut Vec<CanFrame>) {
        if self.silent || frame.is_extended() {
            return;
        }
        self.flush(out);
        let id = frame.id();
        if let Some((node, _)) = self.consumer
            && id == HEARTBEAT_BASE + u32::from(node)
            && frame.len() == 1
        {
            // Heard at the next tick: frames reach the drive between ticks, whose clock is the
            // simulation's (which may lag the wall clock, then catch up).
            self.consumer_heard = true;
        }
        if id == NMT_ID {
            if let Ok(nmt) = Nmt::decode(frame)
                && nmt.node.is_none_or(|n| n == self.node)
            {
                self.on_nmt(nmt.command);
            }
        } else if id == SDO_REQUEST_BASE + u32::from(self.node.get())
            && self.nmt != NmtState::Stopped
            && let Some(reply) = self.on_sdo(frame)
        {
            out.push(reply);
        }
        self.flush(out);
    }

    fn tick(&mut self, now: f64, out: &mut Vec<CanFrame>) {
        self.now = now;
        if self.silent {
            self.emcy_outbox.clear();
            return;
        }
        self.watch_consumer(now);
        self.flush(out);
        if self.heartbeat_ms == 0 {
            return;
        }
        let period = f64::from(self.heartbeat_ms) * 1e-3;
        let due = self
            .last_heartbeat
            .is_none_or(|last| now < last || now - last >= period - 1e-9);
        if due {
            self.last_heartbeat = Some(now);
            let hb = Heartbeat {
                node: self.node,
                state: self.nmt,
            };
            if let Ok(frame) = hb.encode() {
                out.push(frame);
            }
        }
    }
}

impl SimServo for SimCia402Drive {
    /// The running target in OPERATION ENABLED, the stop position in QUICK STOP ACTIVE, else
    /// `None`.
    fn target(&self) -> Option<f64> {
        matches!(
            self.state,
            DriveState::OperationEnabled | DriveState::QuickStopActive
        )
        .then(|| self.scaling.position_turns(self.active_target))
    }

    fn set_feedback(&mut self, position: f64, speed: f64, current: f64) {
        self.position = self.scaling.position_counts_saturating(position);
        self.velocity = self.scaling.velocity_saturating(speed);
        self.current_amps = if current.is_finite() { current } else { 0.0 };
        if self.state == DriveState::OperationEnabled
            && self.at_target()
            && let Some(next) = self.pending_set_point.take()
        {
            self.active_target = next;
            if self.controlword & cw::NEW_SET_POINT == 0 {
                self.set_point_ack = false;
            }
        }
    }

    fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
    }

    fn is_enabled(&self) -> bool {
        self.state == DriveState::OperationEnabled
    }

    fn heartbeat_loss(&self) -> Option<(f64, f64)> {
        self.consumer_lost.map(|l| (l.last_heard, l.detected))
    }

    fn state_name(&self) -> String {
        if self.state.is_fault() {
            format!("{} {:#06x}", self.state, self.error_code)
        } else {
            self.state.to_string()
        }
    }

    /// Goes to FAULT (through an instantaneous FAULT REACTION ACTIVE) and sends an EMCY with
    /// the low 16 bits of `code` (0x1000 generic error if those are a "no error" code 0x00xx);
    /// 0x603F and 0x1001 show the code and its error register until a fault reset.
    fn raise_fault(&mut self, code: u32) {
        let code = u16::try_from(code & 0xFFFF).unwrap_or(0x1000);
        let code = if code & 0xFF00 == 0 { 0x1000 } else { code };
        self.error_code = code;
        self.error_register = error_register::for_code(code);
        self.enter(DriveState::Fault);
        self.queue_emergency(code, self.error_register);
    }
}
