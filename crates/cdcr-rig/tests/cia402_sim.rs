//! The simulated CiA 402 drive, spoken to with hand-written frames on a virtual bus: NMT,
//! heartbeat, the object dictionary and its aborts, the state machine's transitions, the
//! set-point handshake, faults and EMCY.

// Test helpers outside #[test] functions unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use std::sync::{Arc, Mutex, MutexGuard};

use cdcr_rig::bus::{CanBus, VirtualBus, VirtualEndpoint, VirtualNode};
use cdcr_rig::frame::CanFrame;
use cdcr_rig::servo::cia402::{Cia402Config, DriveState, NmtState};
use cdcr_rig::sim::SimServo;
use cdcr_rig::sim::cia402_drive::SimCia402Drive;

const NODE: u8 = 5;
/// Counts per turn in these tests (a round number makes the hand-written bytes readable).
const CPT: f64 = 1000.0;

struct Rig {
    bus: VirtualBus,
    host: VirtualEndpoint,
    drive: Arc<Mutex<SimCia402Drive>>,
}

impl Rig {
    fn new() -> Self {
        Self::with(Cia402Config {
            node_id: NODE,
            counts_per_turn: CPT,
            ..Cia402Config::default()
        })
    }

    fn with(config: Cia402Config) -> Self {
        let bus = VirtualBus::new();
        let drive = Arc::new(Mutex::new(SimCia402Drive::new(&config)));
        let node: Arc<Mutex<dyn VirtualNode>> = drive.clone();
        bus.attach(node);
        let host = bus.endpoint();
        let mut rig = Self { bus, host, drive };
        // Take the boot-up message out of the way (it goes with the first frame the node sends).
        rig.bus.tick(0.0);
        assert_eq!(rig.drain(), vec![f(0x705, &[0x00])]);
        rig
    }

    fn drive(&self) -> MutexGuard<'_, SimCia402Drive> {
        self.drive.lock().unwrap()
    }

    fn drain(&mut self) -> Vec<CanFrame> {
        let mut out = Vec::new();
        while let Some(frame) = self.host.try_recv().unwrap() {
            out.push(frame);
        }
        out
    }

    /// Sends `data` to the node's SDO server and returns everything that came back.
    fn sdo(&mut self, data: [u8; 8]) -> Vec<CanFrame> {
        self.host.send(&f(0x605, &data)).unwrap();
        self.drain()
    }

    /// Writes the controlword, checks the one SDO acknowledge, and returns any other frames
    /// that came with it (EMCY).
    fn write_cw(&mut self, cw: u8) -> Vec<CanFrame> {
        let (acks, others): (Vec<_>, Vec<_>) = self
            .sdo([0x2B, 0x40, 0x60, 0x00, cw, 0x00, 0x00, 0x00])
            .into_iter()
            .partition(|frame| frame.id() == 0x585);
        assert_eq!(acks, vec![f(0x585, &[0x60, 0x40, 0x60, 0x00, 0, 0, 0, 0])]);
        others
    }

    fn statusword(&mut self) -> u16 {
        let reply = self.sdo([0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0]);
        assert_eq!(reply.len(), 1, "{reply:?}");
        let d = reply[0].data();
        assert_eq!(&d[..4], &[0x4B, 0x41, 0x60, 0x00]);
        u16::from_le_bytes([d[4], d[5]])
    }

    fn enable(&mut self) {
        self.sdo([0x2F, 0x60, 0x60, 0x00, 0x01, 0, 0, 0]);
        for cw in [0x06, 0x07, 0x0F] {
            self.write_cw(cw);
        }
        assert_eq!(self.drive().state(), DriveState::OperationEnabled);
    }
}

fn f(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

#[test]
fn answers_the_statusword_and_device_type_after_power_on() {
    let mut rig = Rig::new();
    // SWITCH ON DISABLED | voltage enabled | remote = 0x0250.
    assert_eq!(
        rig.sdo([0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x4B, 0x41, 0x60, 0x00, 0x50, 0x02, 0x00, 0x00])]
    );
    assert_eq!(
        rig.sdo([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00])]
    );
    // Requests to another node, PDOs and 29-bit frames get nothing.
    rig.host
        .send(&f(0x606, &[0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0]))
        .unwrap();
    rig.host.send(&f(0x205, &[0x0F, 0x00])).unwrap();
    rig.host
        .send(&CanFrame::new_extended(0x605, &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0]).unwrap())
        .unwrap();
    assert!(rig.drain().is_empty());
}

#[test]
fn the_enable_sequence_walks_the_state_machine() {
    let mut rig = Rig::new();
    assert_eq!(rig.statusword(), 0x0250);
    rig.write_cw(0x06);
    assert_eq!(rig.statusword(), 0x0231, "READY TO SWITCH ON");
    rig.write_cw(0x07);
    assert_eq!(rig.statusword(), 0x0233, "SWITCHED ON");
    rig.write_cw(0x0F);
    // OPERATION ENABLED, holding at 0 so target reached (bit 10).
    assert_eq!(rig.statusword(), 0x0637, "OPERATION ENABLED");
    assert_eq!(rig.drive().target(), Some(0.0));
    // Disable operation (transition 5), shutdown (6), disable voltage (7).
    rig.write_cw(0x07);
    assert_eq!(rig.drive().state(), DriveState::SwitchedOn);
    rig.write_cw(0x06);
    assert_eq!(rig.drive().state(), DriveState::ReadyToSwitchOn);
    rig.write_cw(0x00);
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    // Switch on + enable operation from READY TO SWITCH ON (transitions 3 + 4).
    rig.write_cw(0x06);
    rig.write_cw(0x0F);
    assert_eq!(rig.drive().state(), DriveState::OperationEnabled);
    // Shutdown from OPERATION ENABLED (8), disable voltage from OPERATION ENABLED (9).
    rig.write_cw(0x06);
    assert_eq!(rig.drive().state(), DriveState::ReadyToSwitchOn);
    rig.write_cw(0x0F);
    rig.write_cw(0x00);
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    assert_eq!(rig.drive().target(), None);
}

#[test]
fn a_wrong_sequence_does_not_enable() {
    let mut rig = Rig::new();
    // Enable operation and switch on straight from SWITCH ON DISABLED: no transition.
    rig.write_cw(0x0F);
    assert_eq!(rig.statusword(), 0x0250);
    rig.write_cw(0x07);
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    // A quick stop from READY TO SWITCH ON goes back to SWITCH ON DISABLED (transition 7).
    rig.write_cw(0x06);
    rig.write_cw(0x02);
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    // Bit 7 high: no command is defined, even the shutdown pattern.
    rig.write_cw(0x86);
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    assert_eq!(rig.drive().target(), None);
}

#[test]
fn quick_stop_holds_the_stop_position_until_enable_or_disable_voltage() {
    let mut rig = Rig::new();
    rig.enable();
    rig.drive().set_feedback(0.25, 1.0, 0.5);
    rig.write_cw(0x02);
    // QUICK STOP ACTIVE = 0x07 | voltage | remote; stopped at its position so bit 10 too.
    assert_eq!(rig.statusword(), 0x0617);
    assert_eq!(rig.drive().target(), Some(0.25));
    // Shutdown does not leave QUICK STOP ACTIVE.
    rig.write_cw(0x06);
    assert_eq!(rig.drive().state(), DriveState::QuickStopActive);
    // Enable operation does (transition 16), holding where it is.
    rig.write_cw(0x0F);
    assert_eq!(rig.drive().state(), DriveState::OperationEnabled);
    assert_eq!(rig.drive().target(), Some(0.25));
    // And disable voltage (12).
    rig.write_cw(0x02);
    rig.write_cw(0x00);
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    assert_eq!(rig.drive().target(), None);
}

#[test]
fn the_new_set_point_handshake() {
    let mut rig = Rig::new();
    rig.enable();
    // Target 1500 counts = 1.5 turns.
    assert_eq!(
        rig.sdo([0x23, 0x7A, 0x60, 0x00, 0xDC, 0x05, 0x00, 0x00]),
        vec![f(0x585, &[0x60, 0x7A, 0x60, 0x00, 0, 0, 0, 0])]
    );
    // Writing 0x607A alone does not move the drive.
    assert_eq!(rig.drive().target(), Some(0.0));
    rig.write_cw(0x3F);
    // Set-point acknowledged (bit 12), target not reached (bit 10 clear).
    assert_eq!(rig.statusword(), 0x1237);
    assert_eq!(rig.drive().target(), Some(1.5));
    rig.write_cw(0x2F);
    assert_eq!(rig.statusword(), 0x0237);
    // The plant gets there: within the window (1 count at 1000 counts/turn).
    rig.drive().set_feedback(1.4992, 0.0, 0.0);
    assert_eq!(rig.statusword(), 0x0637);
    // A new target without a rising edge of bit 4 is not taken.
    rig.sdo([0x23, 0x7A, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00]);
    rig.write_cw(0x2F);
    assert_eq!(rig.drive().target(), Some(1.5));
    // Relative (bit 6): 1.5 + (-0.5).
    rig.sdo([0x23, 0x7A, 0x60, 0x00, 0x0C, 0xFE, 0xFF, 0xFF]);
    rig.write_cw(0x7F);
    assert_eq!(rig.drive().target(), Some(1.0));
}

#[test]
fn buffered_set_points_wait_for_the_running_move() {
    let mut rig = Rig::new();
    rig.enable();
    // 1.0 turn, without change-immediately: taken at once since the drive is at its target.
    rig.sdo([0x23, 0x7A, 0x60, 0x00, 0xE8, 0x03, 0x00, 0x00]);
    rig.write_cw(0x1F);
    assert_eq!(rig.drive().target(), Some(1.0));
    rig.write_cw(0x0F);
    assert_eq!(rig.statusword() & 0x1000, 0);
    // 2.0 turns while moving: buffered, acknowledged, and bit 12 stays set (buffer full).
    rig.sdo([0x23, 0x7A, 0x60, 0x00, 0xD0, 0x07, 0x00, 0x00]);
    rig.write_cw(0x1F);
    rig.write_cw(0x0F);
    assert_eq!(rig.drive().target(), Some(1.0));
    assert_eq!(rig.statusword(), 0x1237);
    // A third is refused while the buffer is full.
    rig.sdo([0x23, 0x7A, 0x60, 0x00, 0xB8, 0x0B, 0x00, 0x00]);
    rig.write_cw(0x1F);
    rig.write_cw(0x0F);
    // Reaching 1.0 starts the buffered move and frees the buffer.
    rig.drive().set_feedback(1.0, 0.0, 0.0);
    assert_eq!(rig.drive().target(), Some(2.0));
    assert_eq!(rig.statusword(), 0x0237);
}

#[test]
fn object_dictionary_aborts_with_the_standard_codes() {
    let mut rig = Rig::new();
    let cases: [([u8; 8], [u8; 8]); 7] = [
        // Upload of an object that does not exist: 0x06020000.
        (
            [0x40, 0x00, 0x20, 0x00, 0, 0, 0, 0],
            [0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06],
        ),
        // Subindex 1 of the statusword: 0x06090011.
        (
            [0x40, 0x41, 0x60, 0x01, 0, 0, 0, 0],
            [0x80, 0x41, 0x60, 0x01, 0x11, 0x00, 0x09, 0x06],
        ),
        // Writing the statusword: read-only, 0x06010002.
        (
            [0x2B, 0x41, 0x60, 0x00, 0x0F, 0x00, 0, 0],
            [0x80, 0x41, 0x60, 0x00, 0x02, 0x00, 0x01, 0x06],
        ),
        // Four bytes into the 16-bit controlword: 0x06070010.
        (
            [0x23, 0x40, 0x60, 0x00, 0x0F, 0x00, 0, 0],
            [0x80, 0x40, 0x60, 0x00, 0x10, 0x00, 0x07, 0x06],
        ),
        // Mode 3 (profile velocity) is not supported: 0x06090030.
        (
            [0x2F, 0x60, 0x60, 0x00, 0x03, 0, 0, 0],
            [0x80, 0x60, 0x60, 0x00, 0x30, 0x00, 0x09, 0x06],
        ),
        // A segmented download: command specifier not supported, 0x05040001.
        (
            [0x21, 0x7A, 0x60, 0x00, 0x04, 0, 0, 0],
            [0x80, 0x7A, 0x60, 0x00, 0x01, 0x00, 0x04, 0x05],
        ),
        // Writing an unknown object: 0x06020000.
        (
            [0x23, 0x00, 0x20, 0x00, 1, 2, 3, 4],
            [0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06],
        ),
    ];
    for (request, reply) in cases {
        assert_eq!(rig.sdo(request), vec![f(0x585, &reply)], "{request:02X?}");
    }
    // Size not indicated (0x22) into the controlword is fine: it takes two bytes.
    assert_eq!(
        rig.sdo([0x22, 0x40, 0x60, 0x00, 0x06, 0x00, 0, 0]),
        vec![f(0x585, &[0x60, 0x40, 0x60, 0x00, 0, 0, 0, 0])]
    );
    assert_eq!(rig.drive().state(), DriveState::ReadyToSwitchOn);
    // A client abort and a short frame get no answer.
    assert!(
        rig.sdo([0x80, 0x41, 0x60, 0x00, 0x00, 0x00, 0x04, 0x05])
            .is_empty()
    );
    rig.host.send(&f(0x605, &[0x40, 0x41, 0x60])).unwrap();
    assert!(rig.drain().is_empty());
}

#[test]
fn nmt_states_gate_sdo_and_reset_sends_boot_up() {
    let mut rig = Rig::new();
    assert_eq!(rig.drive().nmt_state(), NmtState::PreOperational);
    // Start node 5, then stop it: SDO stops working.
    rig.host.send(&f(0x000, &[0x01, 0x05])).unwrap();
    assert_eq!(rig.drive().nmt_state(), NmtState::Operational);
    rig.host.send(&f(0x000, &[0x02, 0x05])).unwrap();
    assert_eq!(rig.drive().nmt_state(), NmtState::Stopped);
    assert!(rig.sdo([0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0]).is_empty());
    // A command for node 6 does not concern it; one for all nodes (0) does.
    rig.host.send(&f(0x000, &[0x80, 0x06])).unwrap();
    assert_eq!(rig.drive().nmt_state(), NmtState::Stopped);
    rig.host.send(&f(0x000, &[0x80, 0x00])).unwrap();
    assert_eq!(rig.drive().nmt_state(), NmtState::PreOperational);
    assert_eq!(rig.sdo([0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0]).len(), 1);

    // Reset node from OPERATION ENABLED: boot-up, SWITCH ON DISABLED, heartbeat off, mode 0.
    rig.enable();
    rig.sdo([0x2B, 0x17, 0x10, 0x00, 0x14, 0x00, 0, 0]);
    rig.host.send(&f(0x000, &[0x81, 0x05])).unwrap();
    assert_eq!(rig.drain(), vec![f(0x705, &[0x00])]);
    let drive = rig.drive();
    assert_eq!(drive.state(), DriveState::SwitchOnDisabled);
    assert_eq!(drive.nmt_state(), NmtState::PreOperational);
    assert_eq!(drive.heartbeat_period_ms(), 0);
    assert_eq!(drive.mode(), 0);
    drop(drive);
    // Reset communication keeps the drive state but turns the heartbeat off.
    rig.enable();
    rig.sdo([0x2B, 0x17, 0x10, 0x00, 0x14, 0x00, 0, 0]);
    rig.host.send(&f(0x000, &[0x82, 0x05])).unwrap();
    assert_eq!(rig.drain(), vec![f(0x705, &[0x00])]);
    assert_eq!(rig.drive().state(), DriveState::OperationEnabled);
    assert_eq!(rig.drive().heartbeat_period_ms(), 0);
}

#[test]
fn heartbeat_at_the_0x1017_period() {
    let mut rig = Rig::new();
    rig.bus.tick(0.5);
    assert!(rig.drain().is_empty(), "producer off after power-on");
    // 20 ms.
    rig.sdo([0x2B, 0x17, 0x10, 0x00, 0x14, 0x00, 0, 0]);
    assert_eq!(
        rig.sdo([0x40, 0x17, 0x10, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x4B, 0x17, 0x10, 0x00, 0x14, 0x00, 0, 0])]
    );
    rig.bus.tick(1.0);
    assert_eq!(rig.drain(), vec![f(0x705, &[0x7F])]);
    rig.bus.tick(1.01);
    assert!(rig.drain().is_empty());
    rig.bus.tick(1.02);
    assert_eq!(rig.drain(), vec![f(0x705, &[0x7F])]);
    rig.host.send(&f(0x000, &[0x01, 0x05])).unwrap();
    rig.bus.tick(1.05);
    assert_eq!(rig.drain(), vec![f(0x705, &[0x05])]);
    rig.host.send(&f(0x000, &[0x02, 0x05])).unwrap();
    rig.bus.tick(1.1);
    assert_eq!(rig.drain(), vec![f(0x705, &[0x04])]);
}

#[test]
fn a_fault_sends_emcy_and_a_fault_reset_clears_it() {
    let mut rig = Rig::new();
    rig.enable();
    rig.drive().raise_fault(0x2310);
    assert_eq!(rig.drive().target(), None);
    rig.bus.tick(0.1);
    // Continuous overcurrent, error register generic | current.
    assert_eq!(
        rig.drain(),
        vec![f(0x085, &[0x10, 0x23, 0x03, 0, 0, 0, 0, 0])]
    );
    // FAULT | voltage | remote.
    assert_eq!(rig.statusword(), 0x0218);
    assert_eq!(
        rig.sdo([0x40, 0x3F, 0x60, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x4B, 0x3F, 0x60, 0x00, 0x10, 0x23, 0, 0])]
    );
    assert_eq!(
        rig.sdo([0x40, 0x01, 0x10, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x4F, 0x01, 0x10, 0x00, 0x03, 0, 0, 0])]
    );
    // The enable sequence does nothing in FAULT.
    for cw in [0x06, 0x07, 0x0F] {
        rig.write_cw(cw);
    }
    assert_eq!(rig.drive().state(), DriveState::Fault);
    // Fault reset: rising edge of bit 7; the "error reset" EMCY follows the SDO reply.
    assert_eq!(
        rig.sdo([0x2B, 0x40, 0x60, 0x00, 0x80, 0x00, 0, 0]),
        vec![
            f(0x585, &[0x60, 0x40, 0x60, 0x00, 0, 0, 0, 0]),
            f(0x085, &[0, 0, 0, 0, 0, 0, 0, 0]),
        ]
    );
    assert_eq!(rig.statusword(), 0x0250);
    assert_eq!(rig.drive().error_code(), 0);
    rig.enable();
}

#[test]
fn fault_reset_needs_a_rising_edge() {
    let mut rig = Rig::new();
    rig.write_cw(0x80);
    rig.drive().raise_fault(0x8611);
    // The EMCY goes out with the next frame the drive sends.
    assert_eq!(
        rig.write_cw(0x80),
        vec![f(0x085, &[0x11, 0x86, 0x21, 0, 0, 0, 0, 0])]
    );
    assert_eq!(
        rig.drive().state(),
        DriveState::Fault,
        "bit 7 was already high"
    );
    assert!(rig.write_cw(0x00).is_empty());
    assert_eq!(rig.drive().state(), DriveState::Fault);
    assert_eq!(rig.write_cw(0x80), vec![f(0x085, &[0; 8])]);
    assert_eq!(rig.drive().state(), DriveState::SwitchOnDisabled);
    // Code 0 (no error) raises a generic error instead.
    rig.drive().raise_fault(0);
    assert_eq!(rig.drive().error_code(), 0x1000);
}

#[test]
fn a_silent_drive_answers_nothing_and_sends_no_heartbeat() {
    let mut rig = Rig::new();
    rig.sdo([0x2B, 0x17, 0x10, 0x00, 0x14, 0x00, 0, 0]);
    rig.drive().set_silent(true);
    assert!(rig.sdo([0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0]).is_empty());
    rig.bus.tick(1.0);
    rig.drive().raise_fault(0x5000);
    rig.bus.tick(2.0);
    assert!(rig.drain().is_empty());
    rig.drive().set_silent(false);
    rig.bus.tick(3.0);
    assert_eq!(rig.drain(), vec![f(0x705, &[0x7F])]);
}

#[test]
fn feedback_is_reported_in_counts_velocity_units_and_per_mille() {
    let mut rig = Rig::with(Cia402Config {
        node_id: NODE,
        counts_per_turn: CPT,
        rated_current_ma: Some(4000),
        ..Cia402Config::default()
    });
    rig.drive().set_feedback(-2.5, 0.5, 1.0);
    // -2500 counts = 0xFFFFF63C.
    assert_eq!(
        rig.sdo([0x40, 0x64, 0x60, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x43, 0x64, 0x60, 0x00, 0x3C, 0xF6, 0xFF, 0xFF])]
    );
    // 0.5 turn/s = 500 counts/s.
    assert_eq!(
        rig.sdo([0x40, 0x6C, 0x60, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x43, 0x6C, 0x60, 0x00, 0xF4, 0x01, 0x00, 0x00])]
    );
    // 1 A of 4 A rated = 250 per mille.
    assert_eq!(
        rig.sdo([0x40, 0x78, 0x60, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x4B, 0x78, 0x60, 0x00, 0xFA, 0x00, 0, 0])]
    );
    assert_eq!(
        rig.sdo([0x40, 0x75, 0x60, 0x00, 0, 0, 0, 0]),
        vec![f(0x585, &[0x43, 0x75, 0x60, 0x00, 0xA0, 0x0F, 0, 0])]
    );
}
