//! Golden parity: every task × controller, seeded, on the `lab` plant, must give a log whose
//! digest equals the one recorded in `tests/golden/digests.txt` — natively and, through
//! `wasm-pack test`, in headless Chromium. Equal to the file on both sides means equal to each
//! other: the core gives the same bits on every platform.
//!
//! `tests/golden/digests-v1.txt` holds the digests recorded before configuration version 2
//! (the `lab` servo read as 200 rpm at the motor, the |θ̇| ≤ 2, |α̇| ≤ 4 box); the same runs
//! made from `v=1` links must still give them, so an old link replays as it did.
//! `tests/golden/digests-v2.txt` likewise holds version 2's (before the exact QP's `auto`
//! method and the swarms' `lanes` generator became the defaults), which `v=2` links and
//! version-2 files must still give.
//!
//! After a change that is meant to alter results, re-record natively with
//! `CDCR_BLESS=1 cargo test --release -p cdcr-core --test parity` and commit the file (the
//! files of earlier versions are never re-recorded).

#[cfg(target_family = "wasm")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_family = "wasm")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cdcr_core::experiment::{self, ControllerSpec, ExperimentConfig, no_clock};
use cdcr_core::plant::PlantConfig;
use cdcr_core::share;
use cdcr_core::trajectory::Task;

const GOLDEN: &str = include_str!("golden/digests.txt");
const GOLDEN_V1: &str = include_str!("golden/digests-v1.txt");
const GOLDEN_V2: &str = include_str!("golden/digests-v2.txt");
const SEED: u64 = 7;

fn digests(version: u32) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    for task in Task::BUILT_IN {
        for name in ControllerSpec::NAMES {
            let config = if version < experiment::CONFIG_VERSION {
                let query = format!(
                    "v={version}&task={}&controller={name}&plant=lab&seed={SEED}",
                    task.name()
                );
                share::from_query(&query).expect("an earlier version's link")
            } else {
                let controller = ControllerSpec::from_name(name).expect("known controller");
                ExperimentConfig::paper(task.clone(), controller, PlantConfig::lab(), SEED)
            };
            let (log, _) = experiment::run(&config, &mut no_clock).expect("run");
            out.push((
                task.name().to_owned(),
                name.to_owned(),
                format!("{:016x}", log.digest()),
            ));
        }
    }
    out
}

fn recorded(golden: &str) -> Vec<(String, String, String)> {
    golden
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let mut parts = l.split_whitespace().map(str::to_owned);
            let mut next = || parts.next().expect("three columns");
            (next(), next(), next())
        })
        .collect()
}

fn assert_matches(computed: &[(String, String, String)], recorded: &[(String, String, String)]) {
    assert_eq!(
        recorded.len(),
        computed.len(),
        "one recorded digest per task × controller"
    );
    for (got, want) in computed.iter().zip(recorded) {
        assert_eq!(
            got, want,
            "digest of {} with {} differs from the recorded one",
            got.0, got.1
        );
    }
}

#[test]
fn version_1_links_give_the_digests_recorded_before_version_2() {
    assert_matches(&digests(1), &recorded(GOLDEN_V1));
}

#[test]
fn version_2_links_give_the_digests_recorded_before_version_3() {
    assert_matches(&digests(2), &recorded(GOLDEN_V2));
}

#[test]
fn every_task_and_controller_matches_the_recorded_digest() {
    let computed = digests(experiment::CONFIG_VERSION);
    #[cfg(not(target_family = "wasm"))]
    if std::env::var_os("CDCR_BLESS").is_some() {
        let mut text = String::from(
            "# task controller digest (lab plant, seed 7, configuration version 3); see tests/parity.rs\n",
        );
        for (task, controller, digest) in &computed {
            text.push_str(&format!("{task} {controller} {digest}\n"));
        }
        std::fs::write(
            concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/digests.txt"),
            text,
        )
        .expect("write golden file");
        return;
    }
    assert_matches(&computed, &recorded(GOLDEN));
}
