//! Real frame traffic across processes: the `cdcr-socketcand` binary serves a virtual bus, two
//! `SocketcandClient`s in this process talk through it, and killing it closes them.

use std::process::Command;
use std::time::{Duration, Instant};

use cdcr_rig::bus::CanBus;
use cdcr_rig::bus::socketcand::SocketcandClient;
use cdcr_rig::{BusError, CanFrame};

mod common;
use common::{WAIT, start};

#[test]
fn two_clients_talk_through_the_daemon_and_see_it_die() {
    let (mut daemon, addr) = start(&["--bus", "vcan0"]);
    assert!(addr.starts_with("127.0.0.1:"), "{addr}");
    assert!(!addr.ends_with(":0"), "a real port: {addr}");

    let mut a = SocketcandClient::connect(&addr, "vcan0", WAIT).unwrap();
    let mut b = SocketcandClient::connect(&addr, "vcan0", WAIT).unwrap();

    let a_to_b = [
        CanFrame::new(0x123, &[]).unwrap(),
        CanFrame::new(0x7FF, &[0, 1, 2, 3, 4, 5, 6, 7]).unwrap(),
        CanFrame::new_extended(0x1ABC_DEF0, &[0xDE, 0xAD, 0xBE, 0xEF, 0, 0, 0, 0xFF]).unwrap(),
        CanFrame::new_extended(0x0000_0042, &[]).unwrap(),
    ];
    let b_to_a = [
        CanFrame::new_extended(0x1FFF_FFFF, &[]).unwrap(),
        CanFrame::new(0x001, &[0x80; 8]).unwrap(),
        CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0x00]).unwrap(),
    ];
    for frame in &a_to_b {
        a.send(frame).unwrap();
    }
    for frame in &b_to_a {
        b.send(frame).unwrap();
    }
    for frame in &a_to_b {
        assert_eq!(b.recv_timeout(WAIT).unwrap(), Some(*frame));
    }
    for frame in &b_to_a {
        assert_eq!(a.recv_timeout(WAIT).unwrap(), Some(*frame));
    }
    // Nobody hears their own frames.
    assert_eq!(a.recv_timeout(Duration::from_millis(50)).unwrap(), None);
    assert_eq!(b.recv_timeout(Duration::from_millis(50)).unwrap(), None);
    assert!(a.ping(WAIT).is_ok());

    // A bus the daemon does not serve is refused.
    assert!(matches!(
        SocketcandClient::connect(&addr, "can1", WAIT),
        Err(BusError::Open { .. })
    ));

    daemon.0.kill().unwrap();
    daemon.0.wait().unwrap();

    for client in [&mut a, &mut b] {
        let start = Instant::now();
        let result = client.recv_timeout(WAIT);
        assert!(
            matches!(result, Err(BusError::Closed | BusError::Io(_))),
            "{result:?}"
        );
        assert!(start.elapsed() < WAIT, "noticed at once, not by timeout");
        assert!(client.state().is_err());
        assert!(client.send(&CanFrame::new(0x1, &[]).unwrap()).is_err());
    }
}

#[test]
fn the_daemon_reports_bad_arguments() {
    let out = Command::new(env!("CARGO_BIN_EXE_cdcr-socketcand"))
        .args(["--bus", "not a bus"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("usage"));
}
