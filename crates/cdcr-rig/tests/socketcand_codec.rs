//! The socketcand element codec: golden strings both ways (written by hand from
//! linux-can/socketcand `doc/protocol.md` and the `sprintf` formats in `src/state_raw.c`),
//! rejections, and the stream decoder under partial reads and garbage.

use std::time::Duration;

use cdcr_rig::BusError;
use cdcr_rig::CanFrame;
use cdcr_rig::bus::socketcand::{Element, ElementDecoder, MAX_ELEMENT, parse_target};
use proptest::prelude::*;

fn std_frame(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).expect("a valid 11-bit frame")
}

fn ext_frame(id: u32, data: &[u8]) -> CanFrame {
    CanFrame::new_extended(id, data).expect("a valid 29-bit frame")
}

/// Golden pairs that encode to exactly this text and parse back to exactly this element.
fn golden() -> Vec<(&'static str, Element)> {
    vec![
        ("< hi >", Element::Hi),
        ("< ok >", Element::Ok),
        ("< echo >", Element::Echo),
        ("< rawmode >", Element::RawMode),
        ("< bcmmode >", Element::BcmMode),
        ("< controlmode >", Element::ControlMode),
        ("< isotpmode >", Element::IsotpMode),
        ("< open can0 >", Element::Open { bus: "can0".into() }),
        // protocol.md: "// ID: 123, no data  < send 123 0 >"
        ("< send 123 0 >", Element::Send(std_frame(0x123, &[]))),
        // protocol.md: "// ID: 1AAAAAAA, Length: 2, Data: 0x01 0xF1  < send 1AAAAAAA 2 1 f1 >"
        (
            "< send 1AAAAAAA 2 1 f1 >",
            Element::Send(ext_frame(0x1AAA_AAAA, &[0x01, 0xF1])),
        ),
        // Standard ids are three digits, zero padded.
        ("< send 001 1 0 >", Element::Send(std_frame(0x001, &[0x00]))),
        (
            "< send 7FF 8 0 1 22 33 a4 ff 10 9 >",
            Element::Send(std_frame(
                0x7FF,
                &[0x00, 0x01, 0x22, 0x33, 0xA4, 0xFF, 0x10, 0x09],
            )),
        ),
        // An extended id below 0x800 keeps eight digits, which is what marks it extended.
        ("< send 00000005 0 >", Element::Send(ext_frame(0x5, &[]))),
        // protocol.md: "< frame 123 23.424242 1A220344 >"
        (
            "< frame 123 23.424242 1A220344 >",
            Element::Frame {
                frame: std_frame(0x123, &[0x1A, 0x22, 0x03, 0x44]),
                timestamp: Duration::new(23, 424_242_000),
            },
        ),
        // No data: state_raw.c writes "< frame %03X %lld.%06lld " then " >": two spaces.
        (
            "< frame 123 23.000001  >",
            Element::Frame {
                frame: std_frame(0x123, &[]),
                timestamp: Duration::new(23, 1_000),
            },
        ),
        (
            "< frame 1FFFFFFF 1700000000.000000 0011223344556677 >",
            Element::Frame {
                frame: ext_frame(
                    0x1FFF_FFFF,
                    &[0x00, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77],
                ),
                timestamp: Duration::new(1_700_000_000, 0),
            },
        ),
        (
            "< frame 00000000 0.000000  >",
            Element::Frame {
                frame: ext_frame(0, &[]),
                timestamp: Duration::ZERO,
            },
        ),
        // state_raw.c: "< error %03X %lld.%06lld >" with the error class.
        (
            "< error 040 5.250000 >",
            Element::ErrorFrame {
                class: 0x40,
                timestamp: Duration::new(5, 250_000_000),
            },
        ),
        (
            "< error 100 0.000001 >",
            Element::ErrorFrame {
                class: 0x100,
                timestamp: Duration::new(0, 1_000),
            },
        ),
        // state_nobus.c / state_raw.c command errors.
        (
            "< error unknown command >",
            Element::Error {
                message: "unknown command".into(),
            },
        ),
        (
            "< error could not open bus >",
            Element::Error {
                message: "could not open bus".into(),
            },
        ),
        (
            "< stat 8 1 16 2 >",
            Element::Stat {
                rx_bytes: 8,
                rx_packets: 1,
                tx_bytes: 16,
                tx_packets: 2,
            },
        ),
        (
            "< subscribe 0 0 123 >",
            Element::Other {
                words: vec!["subscribe".into(), "0".into(), "0".into(), "123".into()],
            },
        ),
    ]
}

#[test]
fn golden_elements_encode_exactly() {
    for (text, element) in golden() {
        assert_eq!(element.encode(), text, "encoding {element:?}");
        assert_eq!(element.to_string(), text);
    }
}

#[test]
fn golden_elements_parse_exactly() {
    for (text, element) in golden() {
        assert_eq!(Element::parse(text).unwrap(), element, "parsing {text:?}");
    }
}

#[test]
fn parsing_tolerates_whitespace_and_case() {
    assert_eq!(Element::parse("<hi>").unwrap(), Element::Hi);
    assert_eq!(Element::parse("  <\t ok \n >  ").unwrap(), Element::Ok);
    // Lowercase ids and frame data; single space for an empty frame.
    assert_eq!(
        Element::parse("< frame 1aaaaaaa 1.000000 ab >").unwrap(),
        Element::Frame {
            frame: ext_frame(0x1AAA_AAAA, &[0xAB]),
            timestamp: Duration::new(1, 0)
        }
    );
    assert_eq!(
        Element::parse("< frame 7ff 1.000000 >").unwrap(),
        Element::Frame {
            frame: std_frame(0x7FF, &[]),
            timestamp: Duration::new(1, 0)
        }
    );
    // python-can writes the length with {:X} and bytes with {:x}: the same for 0 to 8.
    assert_eq!(
        Element::parse("< send 123 3 a B 0c >").unwrap(),
        Element::Send(std_frame(0x123, &[0x0A, 0x0B, 0x0C]))
    );
}

#[test]
fn malformed_elements_are_protocol_errors() {
    for text in [
        "< >",
        "<>",
        "hi",
        "< hi",
        "< send 123 9 1 2 3 4 5 6 7 8 9 >",
        "< send 123 2 1 >",
        "< send 123 1 1 2 >",
        "< send 123 1 100 >",
        "< send 123 1 zz >",
        "< send 800 0 >",
        "< send 123456789 0 >",
        "< send 12G 0 >",
        "< send +12 0 >",
        "< send 123 >",
        "< send 123 -1 >",
        "< frame 123 23.424242 1A2 >",
        "< frame 123 23.424242 1A 22 >",
        "< frame 123 23.424242 001122334455667788 >",
        "< frame 123 abc 00 >",
        "< frame 123 23 00 >",
        "< frame 800 1.000000 >",
        "< frame 123 >",
        "< frame 123 1.0 zz >",
        "< open >",
        "< open can0 can1 >",
        "< open averyveryverylongbusname >",
        "< stat 1 2 3 >",
        "< stat 1 2 3 x >",
    ] {
        match Element::parse(text) {
            Err(BusError::Protocol(_)) => {}
            other => panic!("{text:?} gave {other:?}"),
        }
    }
    assert!(matches!(
        Element::parse_bytes(b"< \xff\xfe >"),
        Err(BusError::Protocol(_))
    ));
}

fn decode(chunks: &[&[u8]]) -> Vec<Result<Element, String>> {
    let mut decoder = ElementDecoder::new();
    let mut out = Vec::new();
    for chunk in chunks {
        decoder.feed(chunk);
        while let Some(item) = decoder.next_element() {
            out.push(item.map_err(|e| e.to_string()));
        }
    }
    out
}

#[test]
fn the_decoder_splits_several_elements_in_one_read() {
    let got = decode(&[b"< hi >< ok >\n< frame 123 23.424242 1A220344 >   < echo >"]);
    assert_eq!(
        got,
        vec![
            Ok(Element::Hi),
            Ok(Element::Ok),
            Ok(Element::Frame {
                frame: std_frame(0x123, &[0x1A, 0x22, 0x03, 0x44]),
                timestamp: Duration::new(23, 424_242_000)
            }),
            Ok(Element::Echo),
        ]
    );
}

#[test]
fn the_decoder_joins_partial_reads() {
    let got = decode(&[
        b"< fr",
        b"ame 1",
        b"23 23.4242",
        b"42 1A22",
        b"0344 ",
        b">",
        b"<",
        b" ok >",
    ]);
    assert_eq!(
        got,
        vec![
            Ok(Element::Frame {
                frame: std_frame(0x123, &[0x1A, 0x22, 0x03, 0x44]),
                timestamp: Duration::new(23, 424_242_000)
            }),
            Ok(Element::Ok),
        ]
    );
}

#[test]
fn the_decoder_waits_for_an_unfinished_element() {
    let mut decoder = ElementDecoder::new();
    decoder.feed(b"< frame 123 1.000000 00");
    assert!(decoder.next_element().is_none());
    assert!(!decoder.has_output());
    decoder.feed(b" >");
    assert!(matches!(
        decoder.next_element(),
        Some(Ok(Element::Frame { .. }))
    ));
}

#[test]
fn the_decoder_recovers_from_garbage() {
    let got = decode(&[b"garbage< hi > >< ok << echo >"]);
    assert_eq!(got.len(), 6, "{got:?}");
    assert!(got[0].as_ref().is_err_and(|e| e.contains("7 stray bytes")));
    assert_eq!(got[1], Ok(Element::Hi));
    assert!(got[2].as_ref().is_err_and(|e| e.contains("1 stray bytes")));
    // "< ok " is cut off by the first '<', and the lone "<" by the second.
    assert!(
        got[3]
            .as_ref()
            .is_err_and(|e| e.contains("\"< ok \" cut off"))
    );
    assert!(got[4].as_ref().is_err_and(|e| e.contains("\"<\" cut off")));
    assert_eq!(got[5], Ok(Element::Echo));

    let mut long = b"<".to_vec();
    long.extend(std::iter::repeat_n(b'x', MAX_ELEMENT * 2));
    long.extend_from_slice(b"> < hi >");
    let got = decode(&[&long]);
    assert_eq!(got.len(), 2, "{got:?}");
    assert!(got[0].is_err());
    assert_eq!(got[1], Ok(Element::Hi));
}

#[test]
fn targets_split_into_address_and_bus() {
    assert_eq!(
        parse_target("192.168.1.20:29536:can0").unwrap(),
        ("192.168.1.20:29536".to_owned(), "can0".to_owned())
    );
    assert_eq!(
        parse_target("rig-pc.local:29536:vcan1").unwrap(),
        ("rig-pc.local:29536".to_owned(), "vcan1".to_owned())
    );
    assert_eq!(
        parse_target("[::1]:29536:can0").unwrap(),
        ("[::1]:29536".to_owned(), "can0".to_owned())
    );
    for bad in [
        "",
        "can0",
        "host:can0",
        "host:29536:",
        ":29536:can0",
        "host:port:can0",
        "host:70000:can0",
        "host:29536:can 0",
        "host:29536:<can0>",
    ] {
        assert!(
            matches!(parse_target(bad), Err(BusError::Open { .. })),
            "{bad:?}"
        );
    }
}

fn arb_frame() -> impl Strategy<Value = CanFrame> {
    (
        any::<bool>(),
        any::<u32>(),
        proptest::collection::vec(any::<u8>(), 0..=8),
    )
        .prop_map(|(extended, id, data)| {
            if extended {
                ext_frame(id & 0x1FFF_FFFF, &data)
            } else {
                std_frame(id & 0x7FF, &data)
            }
        })
}

fn arb_element() -> impl Strategy<Value = Element> {
    prop_oneof![
        Just(Element::Hi),
        Just(Element::Ok),
        Just(Element::Echo),
        Just(Element::RawMode),
        arb_frame().prop_map(Element::Send),
        (arb_frame(), 0u64..4_000_000_000, 0u32..1_000_000).prop_map(|(frame, s, us)| {
            Element::Frame {
                frame,
                timestamp: Duration::new(s, us * 1_000),
            }
        }),
        (0u32..0x1FFF_FFFF, 0u64..4_000_000_000, 0u32..1_000_000).prop_map(|(class, s, us)| {
            Element::ErrorFrame {
                class,
                timestamp: Duration::new(s, us * 1_000),
            }
        }),
        "[a-z]{1,8}( [a-z]{1,8}){0,3}".prop_map(|message| Element::Error { message }),
    ]
}

/// A stream made of valid elements, whitespace and garbage bytes (biased towards `<`, `>`).
fn arb_stream() -> impl Strategy<Value = Vec<u8>> {
    let piece = prop_oneof![
        4 => arb_element().prop_map(|e| e.encode().into_bytes()),
        1 => Just(b" \n\t".to_vec()),
        1 => proptest::collection::vec(
            prop_oneof![Just(b'<'), Just(b'>'), Just(b' '), any::<u8>()],
            0..12
        ),
    ];
    proptest::collection::vec(piece, 0..24).prop_map(|pieces| pieces.concat())
}

proptest! {
    #[test]
    fn random_bytes_never_panic_the_decoder(
        bytes in proptest::collection::vec(any::<u8>(), 0..2048),
        cut in 1usize..64,
    ) {
        let mut decoder = ElementDecoder::new();
        for chunk in bytes.chunks(cut) {
            decoder.feed(chunk);
            while decoder.next_element().is_some() {}
        }
        let _ = Element::parse_bytes(&bytes);
    }

    #[test]
    fn random_text_never_panics_the_parser(text in "<[ -~]{0,80}>") {
        let _ = Element::parse(&text);
    }

    #[test]
    fn chunked_feeding_gives_what_whole_feeding_gives(
        stream in arb_stream(),
        cuts in proptest::collection::vec(0usize..4096, 0..16),
    ) {
        let whole = decode(&[&stream]);
        let mut points: Vec<usize> = cuts.iter().map(|c| c % (stream.len() + 1)).collect();
        points.push(0);
        points.push(stream.len());
        points.sort_unstable();
        let chunks: Vec<&[u8]> = points.windows(2).map(|w| &stream[w[0]..w[1]]).collect();
        prop_assert_eq!(decode(&chunks), whole);
    }

    #[test]
    fn elements_round_trip(element in arb_element()) {
        let text = element.encode();
        prop_assert_eq!(Element::parse(&text).unwrap(), element.clone());
        let got = decode(&[text.as_bytes()]);
        prop_assert_eq!(got, vec![Ok(element)]);
    }

    #[test]
    fn valid_elements_survive_surrounding_noise(
        element in arb_element(),
        noise in proptest::collection::vec(any::<u8>().prop_filter("no <", |b| *b != b'<'), 0..32),
    ) {
        // Noise, then the element: whatever the noise did, the element comes out whole.
        let mut stream = noise;
        stream.extend_from_slice(element.encode().as_bytes());
        let got = decode(&[&stream]);
        prop_assert_eq!(got.last().cloned(), Some(Ok(element)));
    }
}
