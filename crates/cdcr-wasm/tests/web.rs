//! The bindings in the browser (`wasm-pack test --headless --chrome crates/cdcr-wasm`): they
//! build experiments from JSON and URLs, run them, and report what the core reports. (Natively
//! `JsError` cannot be built, so these run in the browser only.)

#![cfg(target_family = "wasm")]

use wasm_bindgen_test::wasm_bindgen_test as test;
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cdcr_wasm::{
    JsExperiment, catalog, config_to_query, controller_names, controller_of, describe_config,
    paper_config, plant_presets, query_to_config, task_names, tip_position_js, validate_config,
};

const GOLDEN: &str = include_str!("../../cdcr-core/tests/golden/digests.txt");

fn golden(task: &str, controller: &str) -> String {
    GOLDEN
        .lines()
        .find_map(|l| {
            let parts: Vec<&str> = l.split_whitespace().collect();
            (parts.len() == 3 && parts[0] == task && parts[1] == controller)
                .then(|| parts[2].to_owned())
        })
        .expect("recorded digest")
}

#[test]
fn a_run_from_json_matches_the_native_golden_digest() {
    let json = paper_config("circle", "qpso-mpc", "lab", 7)
        .map_err(|_| ())
        .expect("known names");
    let mut experiment = JsExperiment::new(&json)
        .map_err(|_| ())
        .expect("valid config");
    assert_eq!(experiment.steps_total(), 125);
    assert_eq!(experiment.step(10).map_err(|_| ()).expect("steps"), 10);
    assert_eq!(experiment.steps_done(), 10);
    assert_eq!(
        experiment
            .column("error")
            .map_err(|_| ())
            .expect("column")
            .len(),
        10
    );
    let metrics = experiment.run().map_err(|_| ()).expect("runs");
    assert!(experiment.finished());
    assert!(metrics.contains("\"mean_error_cm\""), "{metrics}");
    assert_eq!(experiment.digest(), golden("circle", "qpso-mpc"));
    assert_eq!(experiment.state().len(), 5);
    assert_eq!(experiment.cables().len(), 4);
    assert_eq!(experiment.reference_path().len() % 5, 0);
    assert!(experiment.to_csv(false).lines().count() == 126);
}

#[test]
fn urls_round_trip_and_replay_the_same_run() {
    let json = paper_config("spiral", "mpc", "lab", 7)
        .map_err(|_| ())
        .expect("known names");
    let query = config_to_query(&json).map_err(|_| ()).expect("encodes");
    assert!(
        query.starts_with("v=3&task=spiral&controller=mpc&plant=lab&seed=7"),
        "{query}"
    );
    assert_eq!(
        query_to_config(&query).map_err(|_| ()).expect("decodes"),
        json
    );
    let mut replay = JsExperiment::from_query(&format!("https://cdcr.example/#{query}"))
        .map_err(|_| ())
        .expect("replays");
    let _ = replay.run().map_err(|_| ()).expect("runs");
    assert_eq!(replay.digest(), golden("spiral", "mpc"));
    assert_eq!(replay.query(), query);
}

#[test]
fn bad_input_becomes_an_error_not_a_panic() {
    assert!(JsExperiment::new("{").is_err());
    assert!(JsExperiment::from_query("v=1&controller.solver.particles=100000000").is_err());
    assert!(paper_config("lemniscate", "mpc", "lab", 0).is_err());
    let json = paper_config("circle", "mpc", "ideal", 0)
        .map_err(|_| ())
        .expect("known");
    let experiment = JsExperiment::new(&json).map_err(|_| ()).expect("valid");
    assert!(experiment.column("colour").is_err());
}

#[test]
fn tip_position_is_the_paper_check_value() {
    let p = tip_position_js(
        5.0 * std::f64::consts::PI / 6.0,
        std::f64::consts::PI / 3.0,
        30.0,
    );
    assert!(
        (p[0] - 10.69).abs() < 0.01 && (p[1] - 18.52).abs() < 0.01 && (p[2] - 5.73).abs() < 0.01
    );
}

#[test]
fn traced_steps_show_the_swarm_and_replay_the_same_run() {
    let json = paper_config("circle", "qpso-mpc", "lab", 7)
        .map_err(|_| ())
        .expect("known names");
    let mut experiment = JsExperiment::new(&json)
        .map_err(|_| ())
        .expect("valid config");
    experiment.step(3).map_err(|_| ()).expect("steps");
    let trace = experiment.step_traced().map_err(|_| ()).expect("steps");
    assert_eq!(experiment.steps_done(), 4);
    // Table 1: 50 particles, 50 iterations, Md = 1.
    assert_eq!(
        (trace.dim(), trace.particles(), trace.generations()),
        (2, 50, 51)
    );
    assert_eq!(trace.positions().len(), 51 * 2 * 50);
    assert_eq!(trace.leader().len(), 51 * 2);
    assert_eq!(trace.mean_best().len(), 51 * 2);
    assert_eq!(trace.leader_cost().len(), 51);
    assert_eq!(trace.eta()[0], 1.0);
    assert_eq!((trace.lower().len(), trace.upper().len()), (2, 2));
    while !experiment.finished() {
        experiment.step_traced().map_err(|_| ()).expect("steps");
    }
    assert_eq!(experiment.digest(), golden("circle", "qpso-mpc"));
    let json = paper_config("circle", "mpc", "lab", 7)
        .map_err(|_| ())
        .expect("known names");
    let mut exact = JsExperiment::new(&json).map_err(|_| ()).expect("valid");
    let none = exact.step_traced().map_err(|_| ()).expect("steps");
    assert_eq!((none.particles(), none.generations()), (0, 0));
}

#[test]
fn the_core_lists_its_tasks_controllers_and_presets() {
    assert_eq!(
        task_names(),
        ["setpoint", "circle", "cardioid", "polyline", "spiral"]
    );
    assert_eq!(
        controller_names(),
        ["qpso-mpc", "pso-mpc", "mpc", "qpso-nmpc"]
    );
    assert_eq!(plant_presets(), ["ideal", "lab", "lab-ekf"]);
    for plant in plant_presets() {
        for controller in controller_names() {
            let json = paper_config("circle", &controller, &plant, 0)
                .map_err(|_| ())
                .expect("known names");
            assert_eq!(
                controller_of(&json).map_err(|_| ()).expect("valid"),
                controller
            );
            // Every preset's link opens (lab-ekf was written as changes to lab).
            let query = config_to_query(&json).map_err(|_| ()).expect("encodes");
            assert!(query.contains(&format!("plant={plant}&")), "{query}");
            assert_eq!(
                query_to_config(&query).map_err(|_| ()).expect("decodes"),
                json
            );
        }
    }
}

#[test]
fn the_catalog_lists_names_defaults_and_ranges() {
    let json = catalog();
    for name in task_names()
        .iter()
        .chain(&controller_names())
        .chain(&plant_presets())
    {
        assert!(json.contains(&format!("\"name\":\"{name}\"")), "{name}");
    }
    // The ranges by JSON path, as validation enforces them.
    assert!(
        json.contains(
            r#"{"path":"controller.solver.eta_start","min":1e-6,"max":2.0,"integer":false}"#
        ),
        "{json}"
    );
    assert!(json.contains(r#""path":"controller.weights.state.3""#));
    assert!(json.contains(r#""path":"plant.servo.time_constant""#));
    assert!(json.contains(r#""swarm":"controller.qpso""#));
}

#[test]
fn describe_names_the_controller_and_the_preset() {
    let json = paper_config("spiral", "pso-mpc", "lab-ekf", 2)
        .map_err(|_| ())
        .expect("known names");
    let described = describe_config(&json).map_err(|_| ()).expect("valid");
    assert_eq!(
        described,
        r#"{"task":"spiral","controller":"pso-mpc","plant_preset":"lab-ekf","plant_base":"lab-ekf","swarm":"controller.solver"}"#
    );
    let edited = json.replacen("\"backlash\": 0.05", "\"backlash\": 0.07", 1);
    assert_ne!(edited, json);
    let described = describe_config(&edited).map_err(|_| ()).expect("valid");
    assert!(
        described.contains(r#""plant_preset":null,"plant_base":"lab-ekf""#),
        "{described}"
    );
    assert!(describe_config("{").is_err());
}

#[test]
fn validate_names_the_json_path_value_and_reason() {
    let json = paper_config("circle", "qpso-mpc", "lab", 0)
        .map_err(|_| ())
        .expect("known names");
    assert_eq!(validate_config(&json), "null");
    let bad = json.replacen("\"eta_start\": 1.0", "\"eta_start\": 5.0", 1);
    assert_ne!(bad, json);
    assert_eq!(
        validate_config(&bad),
        r#"{"path":"controller.solver.eta_start","value":5.0,"reason":"out of its valid range","message":"invalid configuration: invalid controller.solver.eta_start = 5: out of its valid range"}"#
    );
    assert!(validate_config("{").starts_with(r#"{"path":null,"value":null,"#));
}
