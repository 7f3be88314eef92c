//! The peer: argmin's `ParticleSwarm` (SPSO 2011, the canonical PSO of the Rust ecosystem's
//! optimisation library) against cdcr's PSO and QPSO on the same problem with the same budget:
//! the QP of one Table 1 step (`Mq = 20`, `Md = 1`: two increments; the circle at k = 10, as in
//! `controller_step`), 50 particles, 50 iterations, the same objective (`QpProblem::cost`: the
//! quadratic cost with the smallest admissible slack; with `Md = 1` there are no hard rows).
//! The solve alone, the problem built once.
//!
//! `cargo bench -p cdcr-core --bench peer_pso`

use std::hint::black_box;

use argmin::core::{CostFunction, Error, Executor};
use argmin::solver::particleswarm::ParticleSwarm;
use cdcr_core::cost::QpProblem;
use cdcr_core::solver::{PsoSettings, PsoSolver, QpsoSettings, QpsoSolver, Solver};
use cdcr_core::trajectory::Task;
use criterion::{Criterion, criterion_group, criterion_main};

mod common;

/// The step's problem as argmin's cost function.
struct Step(QpProblem);

impl CostFunction for Step {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, x: &Self::Param) -> Result<f64, Error> {
        Ok(self.0.cost(x))
    }
}

fn bench(c: &mut Criterion) {
    let qp = common::problem(&Task::Circle, 10);
    let (particles, iterations) = (50, 50);
    let mut group = c.benchmark_group("peer_pso/circle_k10");
    group.bench_function("argmin_particle_swarm", |b| {
        b.iter(|| {
            let solver = ParticleSwarm::new((qp.lower.clone(), qp.upper.clone()), particles);
            let result = Executor::new(Step(qp.clone()), solver)
                .configure(|state| state.max_iters(iterations))
                .run()
                .expect("argmin runs");
            black_box(result.state().get_best_cost())
        });
    });
    let mut pso = PsoSolver::new(PsoSettings::default(), 7);
    group.bench_function("cdcr_pso", |b| {
        b.iter(|| black_box(pso.solve(black_box(&qp), None).expect("pso").cost));
    });
    let mut qpso = QpsoSolver::new(QpsoSettings::default(), 7);
    group.bench_function("cdcr_qpso", |b| {
        b.iter(|| black_box(qpso.solve(black_box(&qp), None).expect("qpso").cost));
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
