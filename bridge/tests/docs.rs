//! Every JSON example in `docs/protocol.md` is a message of the protocol: client examples
//! parse as commands (experiment configurations as the core reads them), server examples as
//! server messages; every command type and error code is documented.

#![allow(clippy::unwrap_used)]

use cdcr_bridge::protocol::{ClientMessage, Command, ErrorCode, ServerMessage};
use cdcr_core::experiment::ExperimentConfig;

fn examples(kind: &str) -> Vec<String> {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/protocol.md"))
        .unwrap();
    let fence = format!("```json {kind}");
    let mut out = Vec::new();
    let mut lines = doc.lines();
    while let Some(line) = lines.next() {
        if line.trim() == fence {
            let block: Vec<&str> = lines.by_ref().take_while(|l| l.trim() != "```").collect();
            out.push(block.join("\n"));
        }
    }
    out
}

#[test]
fn client_examples_are_commands() {
    let examples = examples("client");
    let mut seen = Vec::new();
    for text in &examples {
        let message = ClientMessage::parse(text).unwrap_or_else(|e| panic!("{text}: {e:?}"));
        if let Command::StartExperiment { config } = &message.command {
            ExperimentConfig::from_json(config.get()).unwrap();
        }
        seen.push(message.command.name());
    }
    for name in Command::TYPES {
        assert!(seen.contains(&name), "no example of {name}");
    }
}

#[test]
fn server_examples_are_server_messages() {
    let examples = examples("server");
    assert!(examples.len() >= 10);
    let mut kinds = Vec::new();
    for text in &examples {
        let message: ServerMessage =
            serde_json::from_str(text).unwrap_or_else(|e| panic!("{text}: {e}"));
        kinds.push(std::mem::discriminant(&message));
    }
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/protocol.md"))
        .unwrap();
    for code in [
        ErrorCode::Malformed,
        ErrorCode::TooLarge,
        ErrorCode::UnknownType,
        ErrorCode::Binary,
        ErrorCode::NotOperator,
        ErrorCode::BadToken,
        ErrorCode::TokenLocked,
        ErrorCode::EstopLatched,
        ErrorCode::OutOfRange,
        ErrorCode::InvalidConfig,
        ErrorCode::Rig,
        ErrorCode::Busy,
        ErrorCode::TooSlow,
        ErrorCode::ShuttingDown,
        ErrorCode::Internal,
    ] {
        let name = serde_json::to_string(&code).unwrap();
        let row = format!("| `{}` |", name.trim_matches('"'));
        assert!(doc.contains(&row), "error code {name} is not documented");
    }
}
