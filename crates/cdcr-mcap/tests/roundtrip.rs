//! A simulated run written as MCAP and read back with the `mcap` crate: the channels and their
//! schemas, the message counts, increasing log times from the run's start, the metadata with
//! the configuration, and a prediction that equals the truth of the same simulation.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

use cdcr_core::experiment::{ControllerSpec, ExperimentConfig, no_clock, run};
use cdcr_core::plant::PlantConfig;
use cdcr_core::trajectory::Task;
use cdcr_mcap::{RunEvent, RunRecord, topic, write_to_vec};
use serde_json::Value;

const START: f64 = 1_797_087_062.0;

fn config(task: Task, controller: &str) -> ExperimentConfig {
    ExperimentConfig::paper(
        task,
        ControllerSpec::from_name(controller).unwrap(),
        PlantConfig::lab(),
        1,
    )
}

/// What the `mcap` crate reads of a file: per topic its schema name and encodings, and its
/// messages' log times and JSON; the metadata by name.
struct Read {
    channels: BTreeMap<String, (String, String, String)>,
    messages: BTreeMap<String, Vec<(u64, Value)>>,
    counts: BTreeMap<String, u64>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
}

fn read(bytes: &[u8]) -> Read {
    let summary = mcap::Summary::read(bytes).unwrap().expect("a summary");
    let mut channels = BTreeMap::new();
    for channel in summary.channels.values() {
        let schema = channel.schema.as_ref().expect("every channel has a schema");
        // The schema is JSON Schema naming itself.
        let definition: Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(
            definition["title"],
            schema.name.as_str(),
            "{}",
            channel.topic
        );
        assert_eq!(definition["type"], "object");
        channels.insert(
            channel.topic.clone(),
            (
                schema.name.clone(),
                schema.encoding.clone(),
                channel.message_encoding.clone(),
            ),
        );
    }
    let stats = summary.stats.as_ref().expect("statistics");
    let counts = stats
        .channel_message_counts
        .iter()
        .map(|(id, n)| (summary.channels[id].topic.clone(), *n))
        .collect();
    let mut messages: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    for message in mcap::MessageStream::new(bytes).unwrap() {
        let message = message.unwrap();
        assert_eq!(message.log_time, message.publish_time);
        let json: Value = serde_json::from_slice(&message.data).unwrap();
        messages
            .entry(message.channel.topic.clone())
            .or_default()
            .push((message.log_time, json));
    }
    let metadata = summary
        .metadata_indexes
        .iter()
        .map(|index| {
            let m = mcap::read::metadata(bytes, index).unwrap();
            (m.name, m.metadata)
        })
        .collect();
    Read {
        channels,
        messages,
        counts,
        metadata,
    }
}

fn ns(t: f64) -> u64 {
    (START * 1e9).round() as u64 + (t * 1e9).round() as u64
}

#[test]
fn a_simulated_run_reads_back_with_its_channels_counts_times_and_metadata() {
    let config = config(Task::Circle, "qpso-mpc");
    let (log, metrics) = run(&config, &mut no_clock).unwrap();
    let steps = log.records.len();
    assert_eq!(steps, 125);
    let record = RunRecord::from_simulation(&config, &log, START);
    let (bytes, written) = write_to_vec(&record).unwrap();
    let got = read(&bytes);

    let per_step = [
        topic::REFERENCE,
        topic::MEASURED,
        topic::TRUTH,
        topic::ROBOT,
        topic::STATE,
        topic::CONTROL,
        topic::CABLES,
        topic::SOLVER,
    ];
    let expected: BTreeSet<&str> = per_step
        .iter()
        .copied()
        .chain([topic::REFERENCE_PATH, topic::EVENTS])
        .collect();
    assert_eq!(
        got.channels
            .keys()
            .map(String::as_str)
            .collect::<BTreeSet<_>>(),
        expected,
        "no /tip/predicted: a simulated run is its own prediction"
    );
    for (topic, (schema, schema_encoding, message_encoding)) in &got.channels {
        assert_eq!(
            (schema_encoding.as_str(), message_encoding.as_str()),
            ("jsonschema", "json"),
            "{topic}"
        );
        let want = match topic.as_str() {
            t if t.starts_with("/tip/") => "foxglove.PoseInFrame",
            "/robot" | "/reference_path" => "foxglove.SceneUpdate",
            "/events" => "foxglove.Log",
            "/state" => "cdcr.State",
            "/control" => "cdcr.Control",
            "/cables" => "cdcr.Cables",
            "/solver" => "cdcr.Solver",
            other => panic!("unexpected {other}"),
        };
        assert_eq!(schema, want, "{topic}");
    }

    // Counts: the summary's statistics, the messages read, and what the writer said agree.
    for topic in per_step {
        assert_eq!(got.counts[topic], steps as u64, "{topic}");
    }
    assert_eq!(got.counts[topic::REFERENCE_PATH], 1);
    assert_eq!(got.counts[topic::EVENTS], 2, "run_started, run_finished");
    for (topic, n) in &got.counts {
        assert_eq!(got.messages[topic].len() as u64, *n, "{topic}");
        assert_eq!(written.messages[topic], *n, "{topic}");
    }

    // Log time: the run's start plus k·T, increasing; each message says the same time.
    for topic in per_step {
        let messages = &got.messages[topic];
        for (k, (time, json)) in messages.iter().enumerate() {
            assert_eq!(*time, ns(log.records[k].time), "{topic} step {k}");
            let stamp = if topic == topic::ROBOT {
                &json["entities"][0]["timestamp"]
            } else {
                &json["timestamp"]
            };
            assert_eq!(
                stamp["sec"].as_u64().unwrap() * 1_000_000_000 + stamp["nsec"].as_u64().unwrap(),
                *time
            );
        }
        assert!(messages.windows(2).all(|w| w[0].0 < w[1].0), "{topic}");
    }
    let events = &got.messages[topic::EVENTS];
    assert_eq!(events[0].0, ns(0.0));
    assert!(
        events[0].1["message"]
            .as_str()
            .unwrap()
            .starts_with("run_started: circle with qpso-mpc")
    );
    assert_eq!(events[1].0, ns(125.0 * config.period));
    assert_eq!(events[1].1["level"], 2);

    // The numbers: cm and rad on /state, metres on the poses, the end disk's orientation.
    let k = 60;
    let r = &log.records[k];
    let state = &got.messages[topic::STATE][k].1;
    assert_eq!(state["measured"]["x_cm"].as_f64().unwrap(), r.estimate[0]);
    assert_eq!(state["truth"]["alpha_rad"].as_f64().unwrap(), r.state[4]);
    assert_eq!(state["error_cm"].as_f64().unwrap(), r.tracking_error());
    let pose = &got.messages[topic::TRUTH][k].1;
    assert_eq!(pose["frame_id"], "base");
    assert!((pose["pose"]["position"]["z"].as_f64().unwrap() - r.state[2] / 100.0).abs() < 1e-15);
    let q = &pose["pose"]["orientation"];
    let norm: f64 = ["x", "y", "z", "w"]
        .iter()
        .map(|c| q[c].as_f64().unwrap().powi(2))
        .sum();
    assert!((norm - 1.0).abs() < 1e-12);
    let control = &got.messages[topic::CONTROL][k].1;
    assert_eq!(control["theta_dot_rad_s"].as_f64().unwrap(), r.control[0]);
    let cables = &got.messages[topic::CABLES][k].1;
    assert_eq!(cables["measured"]["dl3_cm"].as_f64().unwrap(), r.cables[2]);
    let solver = &got.messages[topic::SOLVER][k].1;
    assert_eq!(
        solver["iterations"].as_u64().unwrap(),
        u64::from(r.iterations)
    );
    let robot = &got.messages[topic::ROBOT][k].1;
    let ids: Vec<&str> = robot["entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["measured", "truth"]);
    let path = &got.messages[topic::REFERENCE_PATH][0].1["entities"][0]["lines"][0]["points"];
    assert_eq!(path.as_array().unwrap().len(), steps);

    // Metadata: the run, and the whole configuration that replays it.
    let run = &got.metadata["cdcr.run"];
    assert_eq!(run["source"], "simulation");
    assert_eq!(run["task"], "circle");
    assert_eq!(run["controller"], "qpso-mpc");
    assert_eq!(run["status"], "completed");
    assert_eq!(run["samples"], "125");
    assert_eq!(run["mean_error_cm"], metrics.mean_error_cm.to_string());
    assert_eq!(run["predicted"], "none");
    assert_eq!(
        ExperimentConfig::from_json(&got.metadata["cdcr.config"]["json"]).unwrap(),
        config
    );
    assert_eq!(written.metadata, ["cdcr.run", "cdcr.config"]);
}

#[test]
fn a_prediction_and_events_get_their_channels() {
    let mut config = config(Task::Circle, "mpc");
    config.duration = 1.0;
    let (log, _) = run(&config, &mut no_clock).unwrap();
    let mut record = RunRecord::from_simulation(&config, &log, START);
    // As a rig's run: the prediction, an e-stop and a stop.
    assert_eq!(record.add_prediction(&config).unwrap(), 20);
    record.events.insert(
        1,
        RunEvent {
            t: 0.42,
            kind: "estop".into(),
            detail: "e-stop command by client 3".into(),
        },
    );
    record.events.insert(
        2,
        RunEvent {
            t: 0.43,
            kind: "stop".into(),
            detail: "command".into(),
        },
    );
    let (bytes, _) = write_to_vec(&record).unwrap();
    let got = read(&bytes);
    assert_eq!(got.counts[topic::PREDICTED], 20);
    // The same configuration simulated again is the same run, bit for bit.
    assert_eq!(got.messages[topic::PREDICTED], got.messages[topic::TRUTH]);
    let state = &got.messages[topic::STATE][7].1;
    assert_eq!(state["predicted"], state["truth"]);
    assert_eq!(
        state["predicted_error_cm"].as_f64().unwrap(),
        state["error_cm"].as_f64().unwrap()
    );
    let robot = &got.messages[topic::ROBOT][7].1["entities"];
    assert_eq!(robot[2]["id"], "predicted");
    let events: Vec<(u64, i64, &str)> = got.messages[topic::EVENTS]
        .iter()
        .map(|(t, m)| {
            (
                *t,
                m["level"].as_i64().unwrap(),
                m["message"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(events.len(), 4);
    assert_eq!(
        events[1],
        (ns(0.42), 4, "estop: e-stop command by client 3")
    );
    assert_eq!((events[2].0, events[2].1), (ns(0.43), 3));
    assert_eq!(
        got.metadata["cdcr.run"]["predicted"],
        "the core's simulation of the same configuration, from the straight robot"
    );
    // All messages in log-time order in the file, events among the steps.
    let mut all: Vec<u64> = Vec::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        all.push(message.unwrap().log_time);
    }
    assert!(all.windows(2).all(|w| w[0] <= w[1]));
}

/// The figures of the report: file size and write time of the paper's circle (125 steps) and
/// spiral (628 steps). `cargo test --release -p cdcr-mcap --test roundtrip -- --nocapture`.
#[test]
fn sizes_and_write_times() {
    for (task, steps) in [(Task::Circle, 125), (Task::Spiral, 628)] {
        let name = task.name();
        let config = config(task, "qpso-mpc");
        let (log, _) = run(&config, &mut no_clock).unwrap();
        assert_eq!(log.records.len(), steps);
        let mut record = RunRecord::from_simulation(&config, &log, START);
        let plain = write_to_vec(&record).unwrap().0.len();
        record.add_prediction(&config).unwrap();
        let started = Instant::now();
        let (bytes, written) = write_to_vec(&record).unwrap();
        let elapsed = started.elapsed();
        let messages: u64 = written.messages.values().sum();
        println!(
            "{} ({steps} steps): {plain} bytes, {} bytes with the prediction, {messages} \
             messages, written in {:.1} ms",
            name,
            bytes.len(),
            elapsed.as_secs_f64() * 1e3
        );
        // zstd keeps a step's eleven messages small.
        assert!(bytes.len() < 3_000 * steps, "{} bytes", bytes.len());
    }
}
