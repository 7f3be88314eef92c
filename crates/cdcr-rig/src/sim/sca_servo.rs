//! A simulated QDD-NU80-6 speaking the SCA protocol ([`crate::servo::sca`]) frame for frame.
//!
//! What it models, from the wiki and the SDK:
//! - every request on its id is answered as the table in [`crate::servo::sca`] says; the
//!   position target (`0A`) has no reply; malformed requests (wrong length, unknown command or
//!   mode) get no reply and are counted ([`SimScaServo::malformed`]);
//! - it follows position targets only while powered on in a position mode (3 or 6), and
//!   entering that state holds the present position;
//! - a target more than one turn from the present position is ignored and raises alarm
//!   0x0200 (wiki appendix D); the motor stays powered;
//! - while any alarm is latched, power-on is refused (`2A 00`: "otherwise the lower position
//!   machine is inoperable", wiki `FE`); `FE` clears the alarms;
//! - with position limits enabled (`8C 01`), targets are clamped to `84`..`83`;
//! - frames on other ids, and broadcasts (id 0, whose reply behaviour is not documented), are
//!   ignored.
//!
//! The plant moves it: [`SimServo::target`] is what it is told to hold, and
//! [`SimServo::set_feedback`] what it reports.

use crate::bus::VirtualNode;
use crate::frame::CanFrame;
use crate::servo::sca::{
    AlarmBits, Mode, Reply, Request, ScaCodec, ScaConfig, ScaScaling, command,
};
use crate::sim::SimServo;

/// A simulated SCA actuator.
#[derive(Clone, Debug)]
pub struct SimScaServo {
    codec: ScaCodec,
    scaling: ScaScaling,
    enabled: bool,
    mode: Mode,
    target: Option<f64>,
    position: f64,
    speed: f64,
    current: f64,
    alarms: u16,
    limit_high: f64,
    limit_low: f64,
    limits_enabled: bool,
    silent: bool,
    malformed: u64,
    ignored_steps: u64,
}

impl SimScaServo {
    /// A powered-off actuator at position 0 in current mode (its mode until told otherwise),
    /// answering on `config.id` with `config`'s position opcode and scalings. A configuration
    /// that does not validate falls back to id 1 and opcode 0x0A, so that a bad configuration
    /// shows up in the driver, which refuses it.
    #[must_use]
    pub fn new(config: &ScaConfig) -> Self {
        Self {
            codec: config.codec().unwrap_or_default(),
            scaling: config.scaling(),
            enabled: false,
            mode: Mode::Current,
            target: None,
            position: 0.0,
            speed: 0.0,
            current: 0.0,
            alarms: 0,
            limit_high: 127.0,
            limit_low: -127.0,
            limits_enabled: false,
            silent: false,
            malformed: 0,
            ignored_steps: 0,
        }
    }

    /// The codec (id and position opcode) the device answers with.
    #[must_use]
    pub fn codec(&self) -> &ScaCodec {
        &self.codec
    }

    /// Whether the motor is powered.
    #[must_use]
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// The operating mode.
    #[must_use]
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The latched alarm word.
    #[must_use]
    pub fn alarms(&self) -> AlarmBits {
        AlarmBits(self.alarms)
    }

    /// The position limits `[lower, upper]`, actuator units (turns), and whether they are on.
    #[must_use]
    pub fn position_limits(&self) -> ([f64; 2], bool) {
        ([self.limit_low, self.limit_high], self.limits_enabled)
    }

    /// Requests on its id that did not decode.
    #[must_use]
    pub fn malformed(&self) -> u64 {
        self.malformed
    }

    /// Position targets ignored for stepping more than one turn.
    #[must_use]
    pub fn ignored_steps(&self) -> u64 {
        self.ignored_steps
    }

    fn following(&self) -> bool {
        self.enabled && self.mode.is_position()
    }

    /// Entering the following state holds the present position.
    fn update_hold(&mut self, was_following: bool) {
        if self.following() {
            if !was_following {
                self.target = Some(self.position);
            }
        } else {
            self.target = None;
        }
    }

    fn handle(&mut self, request: Request) -> Option<Reply> {
        let ack = |command: u8, success: bool| Some(Reply::Ack { command, success });
        let was_following = self.following();
        match request {
            Request::Heartbeat => Some(Reply::Heartbeat { online: true }),
            Request::Power(on) => {
                if on && self.alarms != 0 {
                    return ack(command::POWER, false);
                }
                self.enabled = on;
                self.update_hold(was_following);
                ack(command::POWER, true)
            }
            Request::ReadPower => Some(Reply::Power {
                enabled: self.enabled,
            }),
            Request::SetMode(mode) => {
                self.mode = mode;
                self.update_hold(was_following);
                ack(command::SET_MODE, true)
            }
            Request::ReadMode => Some(Reply::Mode(self.mode)),
            Request::SetPosition(raw) => {
                if self.following() {
                    let units = f64::from(raw) / 16_777_216.0;
                    let present = self.position / self.scaling.turns_per_unit;
                    if (units - present).abs() > 1.0 {
                        self.alarms |= AlarmBits::POSITION_STEP;
                        self.ignored_steps += 1;
                    } else {
                        let units = if self.limits_enabled {
                            units.clamp(self.limit_low, self.limit_high)
                        } else {
                            units
                        };
                        self.target = Some(units * self.scaling.turns_per_unit);
                    }
                }
                None
            }
            Request::ReadPosition => {
                Some(Reply::Position(self.scaling.position_to_raw(self.position)))
            }
            Request::ReadSpeed => Some(Reply::Speed(self.scaling.speed_to_raw(self.speed))),
            Request::ReadCurrent => Some(Reply::Current(self.scaling.current_to_raw(self.current))),
            Request::ReadCombined => {
                let (position, speed, current) =
                    self.scaling
                        .combined_to_raw(self.position, self.speed, self.current);
                Some(Reply::Combined {
                    position,
                    speed,
                    current,
                })
            }
            Request::ReadAlarms => Some(Reply::Alarms(AlarmBits(self.alarms))),
            Request::ClearAlarms => {
                self.alarms = 0;
                ack(command::CLEAR_ALARMS, true)
            }
            Request::SetPositionLimitHigh(raw) => {
                self.limit_high = f64::from(raw) / 16_777_216.0;
                ack(command::POSITION_LIMIT_HIGH, true)
            }
            Request::SetPositionLimitLow(raw) => {
                self.limit_low = f64::from(raw) / 16_777_216.0;
                ack(command::POSITION_LIMIT_LOW, true)
            }
            Request::EnablePositionLimits(on) => {
                self.limits_enabled = on;
                ack(command::POSITION_LIMIT_ENABLE, true)
            }
        }
    }
}

impl VirtualNode for SimScaServo {
    fn on_frame(&mut self, frame: &CanFrame, out: &mut Vec<CanFrame>) {
        if self.silent || frame.is_extended() || frame.id() != self.codec.id() {
            return;
        }
        match self.codec.decode_request(frame) {
            Ok(request) => {
                if let Some(reply) = self.handle(request)
                    && let Ok(f) = self.codec.encode_reply(&reply)
                {
                    out.push(f);
                }
            }
            Err(_) => self.malformed += 1,
        }
    }

    /// The SCA sends nothing unprompted.
    fn tick(&mut self, _now: f64, _out: &mut Vec<CanFrame>) {}
}

impl SimServo for SimScaServo {
    fn target(&self) -> Option<f64> {
        if self.following() { self.target } else { None }
    }

    fn set_feedback(&mut self, position: f64, speed: f64, current: f64) {
        self.position = position;
        self.speed = speed;
        self.current = current;
    }

    fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
    }

    fn is_enabled(&self) -> bool {
        self.following()
    }

    fn state_name(&self) -> String {
        let power = if self.enabled { "powered" } else { "off" };
        if self.alarms == 0 {
            format!("{power}, mode {}", self.mode.byte())
        } else {
            format!(
                "{power}, mode {}, alarm {:#06x}",
                self.mode.byte(),
                self.alarms
            )
        }
    }

    /// Latches the alarm bits `code` (low 16 bits) and powers the motor off.
    fn raise_fault(&mut self, code: u32) {
        self.alarms |= u16::try_from(code & 0xFFFF).unwrap_or(u16::MAX);
        self.enabled = false;
        self.target = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(data: &[u8]) -> CanFrame {
        CanFrame::new(1, data).unwrap()
    }

    fn answer(sim: &mut SimScaServo, data: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        sim.on_frame(&frame(data), &mut out);
        out.iter().map(|f| f.data().to_vec()).collect()
    }

    #[test]
    fn holds_on_enable_and_ignores_big_steps() {
        let mut sim = SimScaServo::new(&ScaConfig::default());
        sim.set_feedback(2.0, 0.0, 0.0);
        assert_eq!(answer(&mut sim, &[0x07, 0x03]), vec![vec![0x07, 0x01]]);
        assert_eq!(sim.target(), None);
        assert_eq!(answer(&mut sim, &[0x2A, 0x01]), vec![vec![0x2A, 0x01]]);
        assert_eq!(sim.target(), Some(2.0));
        // 2.5 turns: accepted, no reply.
        assert!(answer(&mut sim, &[0x0A, 0x02, 0x80, 0x00, 0x00]).is_empty());
        assert_eq!(sim.target(), Some(2.5));
        // 3.5 turns is 1.5 from the present 2.0: ignored, alarm 0x0200.
        assert!(answer(&mut sim, &[0x0A, 0x03, 0x80, 0x00, 0x00]).is_empty());
        assert_eq!(sim.target(), Some(2.5));
        assert_eq!(answer(&mut sim, &[0xFF]), vec![vec![0xFF, 0x02, 0x00]]);
        assert_eq!(sim.ignored_steps(), 1);
    }

    #[test]
    fn faults_disable_and_block_power_on_until_cleared() {
        let mut sim = SimScaServo::new(&ScaConfig::default());
        answer(&mut sim, &[0x07, 0x03]);
        answer(&mut sim, &[0x2A, 0x01]);
        sim.raise_fault(0x0008);
        assert!(!sim.enabled());
        assert_eq!(sim.target(), None);
        assert_eq!(answer(&mut sim, &[0x2A, 0x01]), vec![vec![0x2A, 0x00]]);
        assert_eq!(answer(&mut sim, &[0xFE]), vec![vec![0xFE, 0x01]]);
        assert_eq!(answer(&mut sim, &[0x2A, 0x01]), vec![vec![0x2A, 0x01]]);
    }

    #[test]
    fn silent_and_foreign_and_malformed() {
        let mut sim = SimScaServo::new(&ScaConfig::default());
        let mut out = Vec::new();
        sim.on_frame(&CanFrame::new(2, &[0x00]).unwrap(), &mut out);
        sim.on_frame(&CanFrame::new(0, &[0x00]).unwrap(), &mut out);
        assert!(out.is_empty());
        assert!(answer(&mut sim, &[0x06, 0x00]).is_empty());
        assert!(answer(&mut sim, &[0x07, 0x04]).is_empty());
        assert_eq!(sim.malformed(), 2);
        sim.set_silent(true);
        assert!(answer(&mut sim, &[0x00]).is_empty());
    }
}
