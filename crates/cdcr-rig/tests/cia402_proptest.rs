//! Random frames into every CANopen decoder, the simulated drive and the driver: no panic, every
//! frame accounted for, the state machine only takes CiA 402 transitions; and encode → decode
//! round trips for random messages.

// Test helpers outside #[test] functions unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use std::sync::{Arc, Mutex};

use proptest::prelude::*;
use proptest::strategy::ValueTree;

use cdcr_rig::bus::{VirtualBus, VirtualNode};
use cdcr_rig::frame::CanFrame;
use cdcr_rig::servo::Actuator;
use cdcr_rig::servo::cia402::{
    CanOpenMessage, Cia402Config, Cia402Servo, DriveState, Emergency, Heartbeat, Nmt, NmtCommand,
    NmtState, NodeId, ObjectAddress, SdoRequest, SdoResponse, SdoValue, SyncMessage,
};
use cdcr_rig::sim::SimServo;
use cdcr_rig::sim::cia402_drive::SimCia402Drive;

/// Any frame, with identifiers biased toward node 1's and the broadcast ones.
fn any_frame() -> impl Strategy<Value = CanFrame> {
    let id = prop_oneof![
        Just(0x000u32),
        Just(0x080),
        Just(0x081),
        Just(0x581),
        Just(0x601),
        Just(0x701),
        0u32..=0x7FF,
    ];
    (
        id,
        any::<bool>(),
        proptest::collection::vec(any::<u8>(), 0..=8),
    )
        .prop_map(|(id, extended, data)| {
            if extended {
                CanFrame::new_extended(id, &data).unwrap()
            } else {
                CanFrame::new(id, &data).unwrap()
            }
        })
}

/// Frames a host could send to node 1: controlword writes with any value, other SDO requests,
/// NMT commands, anything.
fn host_frame() -> impl Strategy<Value = CanFrame> {
    prop_oneof![
        any::<u16>().prop_map(|cw| {
            let [lo, hi] = cw.to_le_bytes();
            CanFrame::new(0x601, &[0x2B, 0x40, 0x60, 0x00, lo, hi, 0, 0]).unwrap()
        }),
        (
            prop_oneof![
                Just(0x6040u16),
                Just(0x6060),
                Just(0x607A),
                Just(0x1017),
                any::<u16>()
            ],
            any::<u8>(),
            any::<[u8; 5]>()
        )
            .prop_map(|(index, cmd, d)| {
                let [i0, i1] = index.to_le_bytes();
                CanFrame::new(0x601, &[cmd, i0, i1, d[0], d[1], d[2], d[3], d[4]]).unwrap()
            }),
        (any::<u8>(), prop_oneof![Just(0u8), Just(1), any::<u8>()])
            .prop_map(|(c, n)| CanFrame::new(0x000, &[c, n]).unwrap()),
        any_frame(),
    ]
}

fn node() -> impl Strategy<Value = NodeId> {
    (1u8..=127).prop_map(|n| NodeId::new(n).unwrap())
}

fn value() -> impl Strategy<Value = SdoValue> {
    prop_oneof![
        any::<u8>().prop_map(SdoValue::from_u8),
        any::<i16>().prop_map(SdoValue::from_i16),
        any::<i32>().prop_map(SdoValue::from_i32),
        proptest::collection::vec(any::<u8>(), 1..=4)
            .prop_map(|b| SdoValue::from_bytes(&b).unwrap()),
        any::<[u8; 4]>().prop_map(SdoValue::size_not_indicated),
    ]
}

/// Whether `from → to` is one of CiA 402's transitions (or no change).
fn allowed(from: DriveState, to: DriveState) -> bool {
    use DriveState as S;
    from == to
        || matches!(
            (from, to),
            (S::SwitchOnDisabled, S::ReadyToSwitchOn)
                | (
                    S::ReadyToSwitchOn,
                    S::SwitchedOn | S::OperationEnabled | S::SwitchOnDisabled
                )
                | (
                    S::SwitchedOn,
                    S::OperationEnabled | S::ReadyToSwitchOn | S::SwitchOnDisabled
                )
                | (
                    S::OperationEnabled,
                    S::SwitchedOn | S::ReadyToSwitchOn | S::SwitchOnDisabled | S::QuickStopActive
                )
                | (
                    S::QuickStopActive,
                    S::OperationEnabled | S::SwitchOnDisabled
                )
                | (S::Fault, S::SwitchOnDisabled)
        )
}

proptest! {
    #[test]
    fn decoders_never_panic(frame in any_frame()) {
        let _ = Nmt::decode(&frame);
        let _ = Heartbeat::decode(&frame);
        let _ = SyncMessage::decode(&frame);
        let _ = Emergency::decode(&frame);
        let _ = SdoRequest::decode(&frame);
        let _ = SdoResponse::decode(&frame);
        let decoded = CanOpenMessage::decode(&frame);
        // Whatever decodes re-encodes to a frame with the same identifier.
        if let Ok(message) = decoded {
            let id = match message {
                CanOpenMessage::Nmt(m) => m.encode().unwrap().id(),
                CanOpenMessage::Sync(m) => m.encode().unwrap().id(),
                CanOpenMessage::Emergency(m) => m.encode().unwrap().id(),
                CanOpenMessage::SdoRequest(n, m) => m.encode(n).unwrap().id(),
                CanOpenMessage::SdoResponse(n, m) => m.encode(n).unwrap().id(),
                CanOpenMessage::Heartbeat(m) => m.encode().unwrap().id(),
            };
            prop_assert_eq!(id, frame.id());
        }
    }

    #[test]
    fn statusword_decoding_is_total(sw in any::<u16>()) {
        if let Some(state) = DriveState::from_statusword(sw) {
            // The defining bits alone give the same state.
            prop_assert_eq!(DriveState::from_statusword(sw & 0x6F), Some(state));
        }
    }

    #[test]
    fn sdo_messages_round_trip(
        n in node(),
        index in any::<u16>(),
        subindex in any::<u8>(),
        value in value(),
        code in any::<u32>(),
    ) {
        let object = ObjectAddress::new(index, subindex);
        for request in [
            SdoRequest::download(object, value),
            SdoRequest::upload(object),
            SdoRequest::abort(object, code),
        ] {
            let frame = request.encode(n).unwrap();
            prop_assert_eq!(frame.len(), 8);
            prop_assert_eq!(SdoRequest::decode(&frame).unwrap(), (n, request));
        }
        for response in [
            SdoResponse::downloaded(object),
            SdoResponse::uploaded(object, value),
            SdoResponse::abort(object, code),
        ] {
            let frame = response.encode(n).unwrap();
            prop_assert_eq!(SdoResponse::decode(&frame).unwrap(), (n, response));
        }
    }

    #[test]
    fn other_messages_round_trip(
        n in node(),
        code in any::<u16>(),
        register in any::<u8>(),
        vendor in any::<[u8; 5]>(),
        state in prop_oneof![
            Just(NmtState::BootUp),
            Just(NmtState::Stopped),
            Just(NmtState::Operational),
            Just(NmtState::PreOperational),
        ],
        command in prop_oneof![
            Just(NmtCommand::Start),
            Just(NmtCommand::Stop),
            Just(NmtCommand::EnterPreOperational),
            Just(NmtCommand::ResetNode),
            Just(NmtCommand::ResetCommunication),
        ],
        broadcast in any::<bool>(),
    ) {
        let emcy = Emergency { node: n, code, register, vendor };
        prop_assert_eq!(Emergency::decode(&emcy.encode().unwrap()).unwrap(), emcy);
        let hb = Heartbeat { node: n, state };
        prop_assert_eq!(Heartbeat::decode(&hb.encode().unwrap()).unwrap(), hb);
        let nmt = Nmt { command, node: (!broadcast).then_some(n) };
        prop_assert_eq!(Nmt::decode(&nmt.encode().unwrap()).unwrap(), nmt);
    }

    #[test]
    fn the_simulated_drive_takes_any_frames_and_only_cia402_transitions(
        frames in proptest::collection::vec(
            (host_frame(), any::<bool>(), -5.0f64..5.0, 0u8..40),
            1..64,
        ),
    ) {
        let mut drive = SimCia402Drive::new(&Cia402Config::for_node(1));
        let mut out = Vec::new();
        let mut now = 0.0;
        for (frame, tick, position, fault) in frames {
            let before = drive.state();
            drive.on_frame(&frame, &mut out);
            prop_assert!(
                allowed(before, drive.state()),
                "{:?} -> {:?} on {}", before, drive.state(), frame
            );
            if tick {
                now += 0.01;
                drive.tick(now, &mut out);
            }
            drive.set_feedback(position, 0.0, 0.0);
            if fault == 0 {
                drive.raise_fault(0x2310);
                prop_assert_eq!(drive.state(), DriveState::Fault);
            }
            // The statusword always shows the state, and a target exists only while powered.
            prop_assert_eq!(DriveState::from_statusword(drive.statusword()), Some(drive.state()));
            prop_assert_eq!(
                drive.target().is_some(),
                matches!(drive.state(), DriveState::OperationEnabled | DriveState::QuickStopActive)
            );
            // Everything it sends is a well-formed CANopen message from node 1.
            for reply in out.drain(..) {
                let message = CanOpenMessage::decode(&reply);
                prop_assert!(
                    matches!(
                        message,
                        Ok(CanOpenMessage::SdoResponse(..)
                            | CanOpenMessage::Heartbeat(_)
                            | CanOpenMessage::Emergency(_))
                    ),
                    "{} -> {:?}", reply, message
                );
                prop_assert_eq!(reply.id() & 0x7F, 1);
            }
        }
    }

    #[test]
    fn the_driver_accounts_for_every_frame(frames in proptest::collection::vec(any_frame(), 0..64)) {
        let bus = VirtualBus::new();
        let mut servo = Cia402Servo::new(bus.endpoint(), Cia402Config::for_node(1)).unwrap();
        for frame in &frames {
            bus.inject(*frame);
        }
        // Errors (an EMCY among the frames, a reboot) are fine; panics and lost frames are not.
        let _ = servo.poll();
        let stats = servo.stats();
        prop_assert_eq!(stats.received + stats.malformed + stats.foreign, frames.len() as u64);
        prop_assert_eq!(stats.sent, 0);
        let _ = servo.poll();
    }
}

#[test]
fn the_driver_survives_random_traffic_around_a_real_drive() {
    // Deterministic companion to the properties: foreign and malformed frames interleaved with a
    // working exchange (kept off node 1's NMT and SDO ids, which would change the drive).
    let bus = VirtualBus::new();
    let drive = Arc::new(Mutex::new(SimCia402Drive::new(&Cia402Config::for_node(1))));
    let node: Arc<Mutex<dyn VirtualNode>> = drive.clone();
    bus.attach(node);
    let mut servo = Cia402Servo::new(bus.endpoint(), Cia402Config::for_node(1)).unwrap();
    servo.enable().unwrap();
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    for round in 0..50 {
        let frame = any_frame().new_tree(&mut runner).unwrap().current();
        if frame.id() == 0x000 || frame.id() == 0x601 || frame.id() == 0x081 {
            continue;
        }
        bus.inject(frame);
        let turns = f64::from(round) * 0.01;
        servo.set_target(turns).unwrap();
        assert_eq!(drive.lock().unwrap().target(), Some(servo_turns(turns)));
        assert!(servo.read().unwrap().enabled);
    }
}

/// The turns the drive holds for a target of `turns` (rounded to whole counts).
fn servo_turns(turns: f64) -> f64 {
    (turns * 131_072.0).round() / 131_072.0
}
