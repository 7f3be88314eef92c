//! The paper's printed figures (Chen, Qin, Li 2022), to print beside ours. Never used in a
//! computation.

/// Simulation 2 (circle): mean tracking error, cm, and response time, s.
pub fn circle(controller: &str) -> Option<(f64, f64)> {
    match controller {
        "qpso-mpc" => Some((2.64, 3.0)),
        "pso-mpc" => Some((3.73, 3.1)),
        "mpc" => Some((4.16, 3.5)),
        _ => None,
    }
}

/// Table 2: mean Euclidean error, cm, on task 1 (cardioid), 2 (polyline), 3 (spiral), their
/// average and standard deviation.
pub fn table2(controller: &str) -> Option<[f64; 5]> {
    match controller {
        "qpso-mpc" => Some([2.19, 2.57, 3.07, 2.61, 0.44]),
        "pso-mpc" => Some([2.79, 3.22, 3.74, 3.25, 0.48]),
        "mpc" => Some([3.05, 3.91, 4.26, 3.74, 0.62]),
        _ => None,
    }
}
