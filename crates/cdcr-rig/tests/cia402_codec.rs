//! Golden frames for every CANopen / CiA 402 message the driver and the simulated drive use, in
//! both directions. The expected bytes are written out by hand from CiA 301 (little-endian
//! fields; SDO command bytes 0x23/0x27/0x2B/0x2F/0x22, 0x40, 0x43/0x47/0x4B/0x4F/0x42, 0x60,
//! 0x80), never computed with the encoder.

// Test helpers outside #[test] functions unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use cdcr_rig::error::DecodeError;
use cdcr_rig::frame::CanFrame;
use cdcr_rig::servo::cia402::{
    CanOpenMessage, DriveState, Emergency, Heartbeat, Nmt, NmtCommand, NmtState, NodeId,
    ObjectAddress, SdoRequest, SdoResponse, SdoResponseKind, SdoValue, SyncMessage, controlword,
    emergency_text, sdo_abort_text,
};

fn f(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

#[test]
fn node_ids_are_1_to_127() {
    assert!(NodeId::new(0).is_err());
    assert!(NodeId::new(128).is_err());
    assert_eq!(NodeId::new(127).unwrap().get(), 127);
    assert_eq!(NodeId::clamped(0).get(), 1);
    assert_eq!(NodeId::clamped(200).get(), 127);
}

#[test]
fn nmt_commands() {
    let cases = [
        (NmtCommand::Start, 0x01),
        (NmtCommand::Stop, 0x02),
        (NmtCommand::EnterPreOperational, 0x80),
        (NmtCommand::ResetNode, 0x81),
        (NmtCommand::ResetCommunication, 0x82),
    ];
    for (command, byte) in cases {
        let msg = Nmt {
            command,
            node: Some(node(5)),
        };
        let golden = f(0x000, &[byte, 0x05]);
        assert_eq!(msg.encode().unwrap(), golden, "{command:?}");
        assert_eq!(Nmt::decode(&golden).unwrap(), msg);
    }
    // Node 0 addresses every node.
    let all = f(0x000, &[0x81, 0x00]);
    let msg = Nmt {
        command: NmtCommand::ResetNode,
        node: None,
    };
    assert_eq!(msg.encode().unwrap(), all);
    assert_eq!(Nmt::decode(&all).unwrap(), msg);
}

#[test]
fn nmt_decoder_refuses_what_is_not_an_nmt_command() {
    assert!(matches!(
        Nmt::decode(&f(0x000, &[0x03, 0x01])),
        Err(DecodeError::Content { .. })
    ));
    assert!(matches!(
        Nmt::decode(&f(0x000, &[0x01, 0x80])),
        Err(DecodeError::Content { .. })
    ));
    assert!(matches!(
        Nmt::decode(&f(0x000, &[0x01])),
        Err(DecodeError::Length {
            got: 1,
            expected: 2,
            ..
        })
    ));
    assert!(matches!(
        Nmt::decode(&f(0x001, &[0x01, 0x01])),
        Err(DecodeError::UnknownId(_))
    ));
    assert!(matches!(
        Nmt::decode(&CanFrame::new_extended(0x000, &[0x01, 0x01]).unwrap()),
        Err(DecodeError::UnknownId(_))
    ));
}

#[test]
fn heartbeats_and_boot_up() {
    let cases = [
        (NmtState::BootUp, 0x00),
        (NmtState::Stopped, 0x04),
        (NmtState::Operational, 0x05),
        (NmtState::PreOperational, 0x7F),
    ];
    for (state, byte) in cases {
        let msg = Heartbeat {
            node: node(0x12),
            state,
        };
        let golden = f(0x712, &[byte]);
        assert_eq!(msg.encode().unwrap(), golden, "{state:?}");
        assert_eq!(Heartbeat::decode(&golden).unwrap(), msg);
    }
    assert!(matches!(
        Heartbeat::decode(&f(0x712, &[0x06])),
        Err(DecodeError::Content { .. })
    ));
    assert!(matches!(
        Heartbeat::decode(&f(0x712, &[])),
        Err(DecodeError::Length { .. })
    ));
    assert!(matches!(
        Heartbeat::decode(&f(0x712, &[0x05, 0x00])),
        Err(DecodeError::Length { .. })
    ));
    // 0x700 (node 0) and 0x780.. (node above 127) are not heartbeats.
    assert!(matches!(
        Heartbeat::decode(&f(0x700, &[0x05])),
        Err(DecodeError::UnknownId(_))
    ));
    assert!(matches!(
        Heartbeat::decode(&f(0x780, &[0x05])),
        Err(DecodeError::UnknownId(_))
    ));
}

#[test]
fn sync_with_and_without_counter() {
    assert_eq!(
        SyncMessage { counter: None }.encode().unwrap(),
        f(0x080, &[])
    );
    assert_eq!(
        SyncMessage { counter: Some(7) }.encode().unwrap(),
        f(0x080, &[0x07])
    );
    assert_eq!(SyncMessage::decode(&f(0x080, &[])).unwrap().counter, None);
    assert_eq!(
        SyncMessage::decode(&f(0x080, &[0x07])).unwrap().counter,
        Some(7)
    );
    assert!(SyncMessage::decode(&f(0x080, &[0x00])).is_err());
    assert!(SyncMessage::decode(&f(0x080, &[241])).is_err());
    assert!(SyncMessage::decode(&f(0x080, &[1, 2])).is_err());
}

#[test]
fn emergency_messages() {
    let msg = Emergency {
        node: node(3),
        code: 0x8611,
        register: 0x21,
        vendor: [1, 2, 3, 4, 5],
    };
    let golden = f(0x083, &[0x11, 0x86, 0x21, 0x01, 0x02, 0x03, 0x04, 0x05]);
    assert_eq!(msg.encode().unwrap(), golden);
    assert_eq!(Emergency::decode(&golden).unwrap(), msg);
    assert_eq!(msg.text(), "following error");
    assert!(!msg.is_reset());

    let reset = Emergency::decode(&f(0x0FF, &[0, 0, 0, 0, 0, 0, 0, 0])).unwrap();
    assert_eq!(reset.node.get(), 127);
    assert!(reset.is_reset());
    assert_eq!(reset.text(), "error reset or no error");

    assert!(matches!(
        Emergency::decode(&f(0x083, &[0x11, 0x86, 0x21, 0x01])),
        Err(DecodeError::Length {
            got: 4,
            expected: 8,
            ..
        })
    ));
    // 0x080 is SYNC, 0x100 is beyond node 127.
    assert!(matches!(
        Emergency::decode(&f(0x080, &[0; 8])),
        Err(DecodeError::UnknownId(_))
    ));
    assert!(matches!(
        Emergency::decode(&f(0x100, &[0; 8])),
        Err(DecodeError::UnknownId(_))
    ));
}

#[test]
fn emergency_code_texts() {
    let cases = [
        (0x0000, "error reset or no error"),
        (0x1000, "generic error"),
        (0x2310, "continuous overcurrent"),
        (0x2399, "current, device output side"),
        (0x2000, "current"),
        (0x3210, "DC link overvoltage"),
        (0x3000, "voltage"),
        (0x4210, "device temperature"),
        (0x4000, "temperature"),
        (0x5530, "device hardware"),
        (0x6100, "internal software"),
        (0x6000, "device software"),
        (0x7000, "additional modules"),
        (0x8100, "communication error"),
        (0x8130, "life guard or heartbeat error"),
        (0x8611, "following error"),
        (0x8400, "velocity speed controller"),
        (0x8000, "monitoring"),
        (0x9000, "external error"),
        (0xFF00, "device specific"),
        (0xFF42, "device specific"),
        (0xE000, "unknown error code"),
    ];
    for (code, text) in cases {
        assert_eq!(emergency_text(code), text, "{code:#06x}");
    }
}

#[test]
fn sdo_expedited_downloads() {
    let n = node(2);
    let cases = [
        (
            SdoRequest::download(
                ObjectAddress::new(0x607A, 0),
                SdoValue::from_u32(0x1234_5678),
            ),
            [0x23, 0x7A, 0x60, 0x00, 0x78, 0x56, 0x34, 0x12],
        ),
        (
            SdoRequest::download(ObjectAddress::new(0x607A, 0), SdoValue::from_i32(-2)),
            [0x23, 0x7A, 0x60, 0x00, 0xFE, 0xFF, 0xFF, 0xFF],
        ),
        (
            SdoRequest::download(ObjectAddress::new(0x1017, 0), SdoValue::from_u16(20)),
            [0x2B, 0x17, 0x10, 0x00, 0x14, 0x00, 0x00, 0x00],
        ),
        (
            SdoRequest::download(ObjectAddress::new(0x6060, 0), SdoValue::from_i8(1)),
            [0x2F, 0x60, 0x60, 0x00, 0x01, 0x00, 0x00, 0x00],
        ),
        (
            SdoRequest::download(
                ObjectAddress::new(0x2000, 1),
                SdoValue::from_bytes(&[1, 2, 3]).unwrap(),
            ),
            [0x27, 0x00, 0x20, 0x01, 0x01, 0x02, 0x03, 0x00],
        ),
        (
            SdoRequest::download(
                ObjectAddress::new(0x1017, 0),
                SdoValue::size_not_indicated([0x14, 0, 0, 0]),
            ),
            [0x22, 0x17, 0x10, 0x00, 0x14, 0x00, 0x00, 0x00],
        ),
    ];
    for (request, bytes) in cases {
        let golden = f(0x602, &bytes);
        assert_eq!(request.encode(n).unwrap(), golden, "{request:?}");
        assert_eq!(SdoRequest::decode(&golden).unwrap(), (n, request));
    }
}

#[test]
fn sdo_download_response() {
    let golden = f(0x582, &[0x60, 0x7A, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00]);
    let response = SdoResponse::downloaded(ObjectAddress::new(0x607A, 0));
    assert_eq!(response.encode(node(2)).unwrap(), golden);
    assert_eq!(SdoResponse::decode(&golden).unwrap(), (node(2), response));
}

#[test]
fn sdo_upload_request() {
    let golden = f(0x602, &[0x40, 0x41, 0x60, 0x00, 0x00, 0x00, 0x00, 0x00]);
    let request = SdoRequest::upload(ObjectAddress::new(0x6041, 0));
    assert_eq!(request.encode(node(2)).unwrap(), golden);
    assert_eq!(SdoRequest::decode(&golden).unwrap(), (node(2), request));
}

#[test]
fn sdo_upload_responses() {
    let n = node(2);
    // Statusword 0x0237: OPERATION ENABLED, voltage enabled, remote.
    let golden = f(0x582, &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0x00, 0x00]);
    let response = SdoResponse::uploaded(ObjectAddress::new(0x6041, 0), SdoValue::from_u16(0x0237));
    assert_eq!(response.encode(n).unwrap(), golden);
    let (_, decoded) = SdoResponse::decode(&golden).unwrap();
    assert_eq!(decoded, response);
    let SdoResponseKind::Uploaded(value) = decoded.kind else {
        unreachable!()
    };
    assert_eq!(value.to_u16(), Some(0x0237));
    assert_eq!(value.to_u32(), None, "a 2-byte value is not a u32");
    assert_eq!(
        DriveState::from_statusword(0x0237),
        Some(DriveState::OperationEnabled)
    );

    // Position actual -131072 counts (0xFFFE0000).
    let golden = f(0x582, &[0x43, 0x64, 0x60, 0x00, 0x00, 0x00, 0xFE, 0xFF]);
    let response =
        SdoResponse::uploaded(ObjectAddress::new(0x6064, 0), SdoValue::from_i32(-131_072));
    assert_eq!(response.encode(n).unwrap(), golden);
    assert_eq!(SdoResponse::decode(&golden).unwrap(), (n, response));

    // Mode display 1, one byte.
    let golden = f(0x582, &[0x4F, 0x61, 0x60, 0x00, 0x01, 0x00, 0x00, 0x00]);
    let response = SdoResponse::uploaded(ObjectAddress::new(0x6061, 0), SdoValue::from_i8(1));
    assert_eq!(response.encode(n).unwrap(), golden);
    assert_eq!(SdoResponse::decode(&golden).unwrap(), (n, response));

    // Three bytes (0x47).
    let golden = f(0x582, &[0x47, 0x00, 0x20, 0x02, 0x0A, 0x0B, 0x0C, 0x00]);
    let (_, decoded) = SdoResponse::decode(&golden).unwrap();
    assert_eq!(
        decoded,
        SdoResponse::uploaded(
            ObjectAddress::new(0x2000, 2),
            SdoValue::from_bytes(&[0x0A, 0x0B, 0x0C]).unwrap()
        )
    );
    assert_eq!(decoded.encode(n).unwrap(), golden);

    // Size not indicated (0x42): the reader takes the object's width.
    let golden = f(0x582, &[0x42, 0x41, 0x60, 0x00, 0x50, 0x02, 0x00, 0x00]);
    let (_, decoded) = SdoResponse::decode(&golden).unwrap();
    let SdoResponseKind::Uploaded(value) = decoded.kind else {
        panic!("{decoded:?}")
    };
    assert_eq!(value.size(), None);
    assert_eq!(value.to_u16(), Some(0x0250));
    assert_eq!(value.to_u32(), Some(0x0250));
    assert_eq!(decoded.encode(n).unwrap(), golden);
}

#[test]
fn sdo_aborts_both_directions() {
    let n = node(2);
    // Server: object 0x2000 does not exist (0x06020000).
    let golden = f(0x582, &[0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06]);
    let response = SdoResponse::abort(ObjectAddress::new(0x2000, 0), 0x0602_0000);
    assert_eq!(response.encode(n).unwrap(), golden);
    assert_eq!(SdoResponse::decode(&golden).unwrap(), (n, response));
    // Client: SDO protocol timed out (0x05040000).
    let golden = f(0x602, &[0x80, 0x7A, 0x60, 0x00, 0x00, 0x00, 0x04, 0x05]);
    let request = SdoRequest::abort(ObjectAddress::new(0x607A, 0), 0x0504_0000);
    assert_eq!(request.encode(n).unwrap(), golden);
    assert_eq!(SdoRequest::decode(&golden).unwrap(), (n, request));
}

#[test]
fn sdo_abort_texts() {
    let cases = [
        (0x0504_0000, "SDO protocol timed out"),
        (0x0601_0000, "unsupported access to an object"),
        (0x0601_0002, "attempt to write a read-only object"),
        (
            0x0602_0000,
            "object does not exist in the object dictionary",
        ),
        (0x0604_0041, "object cannot be mapped to the PDO"),
        (
            0x0607_0010,
            "data type does not match, length of service parameter does not match",
        ),
        (0x0609_0011, "sub-index does not exist"),
        (
            0x0609_0030,
            "invalid value for parameter (value range exceeded)",
        ),
        (0x0800_0000, "general error"),
        (
            0x0800_0020,
            "data cannot be transferred or stored to the application",
        ),
        (
            0x0800_0021,
            "data cannot be transferred or stored to the application because of local control",
        ),
        (
            0x0800_0022,
            "data cannot be transferred or stored to the application because of the present device state",
        ),
        (0x1234_5678, "unknown abort code"),
    ];
    for (code, text) in cases {
        assert_eq!(sdo_abort_text(code), text, "{code:#010x}");
    }
}

#[test]
fn sdo_decoders_refuse_segmented_block_and_short_frames() {
    // Segmented upload response (0x41), segmented download initiate (0x21), upload segment
    // request (0x60 from the client), block download (0xC0).
    for (id, cmd) in [(0x582, 0x41), (0x602, 0x21), (0x602, 0x60), (0x602, 0xC0)] {
        let frame = f(id, &[cmd, 0x41, 0x60, 0x00, 0, 0, 0, 0]);
        let err = if id == 0x582 {
            SdoResponse::decode(&frame).unwrap_err()
        } else {
            SdoRequest::decode(&frame).unwrap_err()
        };
        assert!(matches!(err, DecodeError::Content { .. }), "{cmd:#04x}");
    }
    assert!(matches!(
        SdoResponse::decode(&f(0x582, &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0x00])),
        Err(DecodeError::Length {
            got: 7,
            expected: 8,
            ..
        })
    ));
    assert!(matches!(
        SdoRequest::decode(&f(0x582, &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0])),
        Err(DecodeError::UnknownId(_))
    ));
}

#[test]
fn controlword_writes() {
    let n = node(1);
    let cases = [
        (controlword::SHUTDOWN, 0x06),
        (controlword::SWITCH_ON, 0x07),
        (controlword::ENABLE_OPERATION, 0x0F),
        (controlword::QUICK_STOP, 0x02),
        (controlword::DISABLE_VOLTAGE, 0x00),
        (controlword::FAULT_RESET, 0x80),
        (
            controlword::ENABLE_OPERATION
                | controlword::NEW_SET_POINT
                | controlword::CHANGE_SET_IMMEDIATELY,
            0x3F,
        ),
        (
            controlword::ENABLE_OPERATION | controlword::CHANGE_SET_IMMEDIATELY,
            0x2F,
        ),
    ];
    for (cw, byte) in cases {
        let request = SdoRequest::download(ObjectAddress::new(0x6040, 0), SdoValue::from_u16(cw));
        assert_eq!(
            request.encode(n).unwrap(),
            f(0x601, &[0x2B, 0x40, 0x60, 0x00, byte, 0x00, 0x00, 0x00]),
            "{cw:#06x}"
        );
    }
}

#[test]
fn statusword_read_replies_decode_to_states() {
    let cases = [
        ([0x10, 0x02], DriveState::NotReadyToSwitchOn),
        ([0x50, 0x02], DriveState::SwitchOnDisabled),
        ([0x31, 0x02], DriveState::ReadyToSwitchOn),
        ([0x33, 0x02], DriveState::SwitchedOn),
        ([0x37, 0x16], DriveState::OperationEnabled),
        ([0x17, 0x06], DriveState::QuickStopActive),
        ([0x1F, 0x02], DriveState::FaultReactionActive),
        ([0x18, 0x02], DriveState::Fault),
    ];
    for ([lo, hi], state) in cases {
        let frame = f(0x581, &[0x4B, 0x41, 0x60, 0x00, lo, hi, 0x00, 0x00]);
        let (_, response) = SdoResponse::decode(&frame).unwrap();
        let SdoResponseKind::Uploaded(value) = response.kind else {
            panic!("{response:?}")
        };
        let sw = value.to_u16().unwrap();
        assert_eq!(DriveState::from_statusword(sw), Some(state), "{sw:#06x}");
    }
    // Bits 10 and 12 of 0x1637: target reached, set-point acknowledge.
    assert_ne!(
        0x1637 & cdcr_rig::servo::cia402::statusword::TARGET_REACHED,
        0
    );
    assert_ne!(
        0x1637 & cdcr_rig::servo::cia402::statusword::SET_POINT_ACKNOWLEDGE,
        0
    );
}

#[test]
fn any_message_dispatches_on_its_id() {
    assert!(matches!(
        CanOpenMessage::decode(&f(0x000, &[0x01, 0x00])),
        Ok(CanOpenMessage::Nmt(_))
    ));
    assert!(matches!(
        CanOpenMessage::decode(&f(0x080, &[])),
        Ok(CanOpenMessage::Sync(_))
    ));
    assert!(matches!(
        CanOpenMessage::decode(&f(0x081, &[0; 8])),
        Ok(CanOpenMessage::Emergency(_))
    ));
    assert!(matches!(
        CanOpenMessage::decode(&f(0x581, &[0x60, 0, 0, 0, 0, 0, 0, 0])),
        Ok(CanOpenMessage::SdoResponse(..))
    ));
    assert!(matches!(
        CanOpenMessage::decode(&f(0x601, &[0x40, 0, 0, 0, 0, 0, 0, 0])),
        Ok(CanOpenMessage::SdoRequest(..))
    ));
    assert!(matches!(
        CanOpenMessage::decode(&f(0x701, &[0x7F])),
        Ok(CanOpenMessage::Heartbeat(_))
    ));
    // TPDO1, LSS, a 29-bit frame: not ours.
    for frame in [
        f(0x181, &[1, 2]),
        f(0x7E5, &[0; 8]),
        CanFrame::new_extended(0x701, &[0x05]).unwrap(),
    ] {
        assert!(matches!(
            CanOpenMessage::decode(&frame),
            Err(DecodeError::UnknownId(_))
        ));
    }
}
