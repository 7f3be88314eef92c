//! Runs from cdcr's CSV files: the core's step log (`cdcr run --csv`, header
//! [`cdcr_core::experiment::CSV_HEADER`]) and the bridge's samples (`GET /runs/{id}.csv`,
//! header `k,t_s,wall_s,…`), told apart by their first column; and the run JSON beside them.

use std::collections::HashMap;

use cdcr_core::experiment::{ExperimentConfig, RunLog, StepRecord};

use crate::ExportError;
use crate::record::{LoopTiming, RunInfo, RunRecord, Sample, SolverStep, samples_of};

/// A CSV of numbers with a header, read by column name.
struct Table<'a> {
    columns: HashMap<&'a str, usize>,
    rows: Vec<(usize, Vec<&'a str>)>,
}

impl<'a> Table<'a> {
    fn parse(text: &'a str) -> Result<Self, ExportError> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let (_, header) = lines.next().ok_or_else(|| ExportError::Csv {
            line: 1,
            reason: "empty file".into(),
        })?;
        let columns: HashMap<&str, usize> = header
            .split(',')
            .enumerate()
            .map(|(i, name)| (name.trim(), i))
            .collect();
        let rows = lines
            .map(|(i, line)| (i + 1, line.split(',').map(str::trim).collect()))
            .collect();
        Ok(Self { columns, rows })
    }

    fn has(&self, name: &str) -> bool {
        self.columns.contains_key(name)
    }

    /// The cell of `name` in `row`: `None` if the column is missing or the cell empty.
    fn optional(&self, row: &(usize, Vec<&str>), name: &str) -> Result<Option<f64>, ExportError> {
        let Some(&i) = self.columns.get(name) else {
            return Ok(None);
        };
        match row.1.get(i).copied().unwrap_or("") {
            "" => Ok(None),
            cell => cell.parse().map(Some).map_err(|_| ExportError::Csv {
                line: row.0,
                reason: format!("{name} = {cell:?} is not a number"),
            }),
        }
    }

    fn number(&self, row: &(usize, Vec<&str>), name: &str) -> Result<f64, ExportError> {
        self.optional(row, name)?.ok_or_else(|| ExportError::Csv {
            line: row.0,
            reason: format!("no {name}"),
        })
    }

    fn numbers<const N: usize>(
        &self,
        row: &(usize, Vec<&str>),
        names: [&str; N],
    ) -> Result<[f64; N], ExportError> {
        let mut out = [0.0; N];
        for (o, name) in out.iter_mut().zip(names) {
            *o = self.number(row, name)?;
        }
        Ok(out)
    }

    /// All of `names`, or `None` if any cell is empty.
    fn all_or_none<const N: usize>(
        &self,
        row: &(usize, Vec<&str>),
        names: [&str; N],
    ) -> Result<Option<[f64; N]>, ExportError> {
        let mut out = [0.0; N];
        for (o, name) in out.iter_mut().zip(names) {
            match self.optional(row, name)? {
                Some(v) => *o = v,
                None => return Ok(None),
            }
        }
        Ok(Some(out))
    }
}

pub(crate) fn state_columns(prefix: &str) -> [String; 5] {
    ["x_cm", "y_cm", "z_cm", "theta_rad", "alpha_rad"].map(|c| format!("{prefix}{c}"))
}

fn names(columns: &[String; 5]) -> [&str; 5] {
    [
        columns[0].as_str(),
        columns[1].as_str(),
        columns[2].as_str(),
        columns[3].as_str(),
        columns[4].as_str(),
    ]
}

pub(crate) const CABLES: [&str; 4] = ["dl1_cm", "dl2_cm", "dl3_cm", "dl4_cm"];
pub(crate) const TARGETS: [&str; 4] = ["target1_cm", "target2_cm", "target3_cm", "target4_cm"];

/// A run from one of cdcr's CSV files, with its JSON (`json`: an `ExperimentConfig` as
/// `cdcr run --print-config` prints it, or the bridge's `GET /runs/{id}.json`), if given.
///
/// The core's CSV is a simulated run: measured is its estimate, truth its state; it has no
/// clock, so its times start at 0. The bridge's starts at its `started_at` (from the JSON, or
/// else the first sample's wall clock).
///
/// # Errors
/// [`ExportError::Csv`] for a file that is not one of cdcr's CSVs or has a bad cell,
/// [`ExportError::Config`] for a JSON that is neither.
pub fn from_csv(text: &str, json: Option<&str>) -> Result<RunRecord, ExportError> {
    let table = Table::parse(text)?;
    let (mut info, config) = match json {
        Some(json) => parse_run_json(json)?,
        None => (RunInfo::default(), None),
    };
    let mut record = if table.has("step") && table.has("time_s") {
        core_csv(&table, config.as_ref())?
    } else if table.has("k") && table.has("t_s") {
        let record = bridge_csv(&table)?;
        if json.is_none() {
            info.started_at = record.info.started_at;
        }
        RunRecord {
            info: RunInfo {
                source: "bridge-csv".into(),
                period: if info.period > 0.0 {
                    info.period
                } else {
                    record.info.period
                },
                ..info
            },
            config: config.clone(),
            ..record
        }
    } else {
        return Err(ExportError::Csv {
            line: 1,
            reason: "not a cdcr CSV: the header starts neither with step,time_s (cdcr run \
                     --csv) nor with k,t_s (the bridge's /runs/{id}.csv)"
                .into(),
        });
    };
    if record.config.is_none() {
        record.config = config;
    }
    record.add_start_and_end_events();
    Ok(record)
}

/// Reads `cdcr run --print-config`'s JSON or the bridge's `GET /runs/{id}.json` (a run's
/// summary and its `config`): what it says of the run, and the configuration.
///
/// # Errors
/// [`ExportError::Config`] for JSON that is neither.
pub fn parse_run_json(text: &str) -> Result<(RunInfo, Option<ExperimentConfig>), ExportError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| ExportError::Config(e.to_string()))?;
    if let (Some(config), Some(started_at)) = (value.get("config"), value.get("started_at")) {
        let config = ExperimentConfig::from_json(&config.to_string())
            .map_err(|e| ExportError::Config(format!("the run's config: {e}")))?;
        let text = |key: &str| value.get(key).and_then(|v| v.as_str()).map(str::to_owned);
        let info = RunInfo {
            source: "bridge-csv".into(),
            id: value.get("id").and_then(serde_json::Value::as_i64),
            task: text("task"),
            controller: text("controller"),
            rig: text("rig"),
            status: text("status"),
            period: value
                .get("period")
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(config.period),
            steps: value.get("steps").and_then(serde_json::Value::as_u64),
            started_at: started_at.as_f64().unwrap_or(0.0),
            ended_at: value.get("ended_at").and_then(serde_json::Value::as_f64),
            mean_error_cm: value
                .get("mean_error_cm")
                .and_then(serde_json::Value::as_f64),
        };
        Ok((info, Some(config)))
    } else {
        let config =
            ExperimentConfig::from_json(text).map_err(|e| ExportError::Config(e.to_string()))?;
        let info = RunInfo {
            task: Some(config.task.name().to_owned()),
            controller: Some(config.controller.name().to_owned()),
            period: config.period,
            ..RunInfo::default()
        };
        Ok((info, Some(config)))
    }
}

fn core_csv(table: &Table, config: Option<&ExperimentConfig>) -> Result<RunRecord, ExportError> {
    let reference = state_columns("ref_");
    let truth = state_columns("");
    let estimate = state_columns("est_");
    let mut records = Vec::with_capacity(table.rows.len());
    for row in &table.rows {
        records.push(StepRecord {
            time: table.number(row, "time_s")?,
            reference: table.numbers(row, names(&reference))?,
            state: table.numbers(row, names(&truth))?,
            estimate: table.numbers(row, names(&estimate))?,
            control: table.numbers(row, ["theta_dot_rad_s", "alpha_dot_rad_s"])?,
            cables: table.numbers(row, CABLES)?,
            cost: table.number(row, "cost")?,
            slack: table.optional(row, "slack")?.unwrap_or(0.0),
            iterations: table.number(row, "iterations")? as u32,
            fallback: table.optional(row, "fallback")?.is_some_and(|f| f != 0.0),
            solver_time: table.optional(row, "solver_time_us")?.unwrap_or(0.0) * 1e-6,
        });
    }
    let period = match (config, records.get(1)) {
        (Some(config), _) => config.period,
        (None, Some(second)) => second.time - records[0].time,
        (None, None) => 0.0,
    };
    let log = RunLog { period, records };
    let mut record = match config {
        Some(config) => {
            let mut record = RunRecord::from_simulation(config, &log, 0.0);
            record.events.clear();
            record
        }
        None => {
            let samples = samples_of(&log);
            let mean = (!samples.is_empty())
                .then(|| samples.iter().map(|s| s.error_cm).sum::<f64>() / samples.len() as f64);
            RunRecord {
                info: RunInfo {
                    period,
                    status: Some("completed".into()),
                    ended_at: samples.last().map(|s| s.t + period),
                    mean_error_cm: mean,
                    ..RunInfo::default()
                },
                config: None,
                samples,
                events: Vec::new(),
            }
        }
    };
    record.info.source = "core-csv".into();
    if table.has("solver_time_us") {
        return Ok(record);
    }
    // Without `--csv-timing` the core's CSV has no solver time: say so rather than plot zeros.
    for s in &mut record.samples {
        s.solver.time_us = f64::NAN;
    }
    Ok(record)
}

fn bridge_csv(table: &Table) -> Result<RunRecord, ExportError> {
    let reference = state_columns("ref_");
    let estimate = state_columns("est_");
    let truth = state_columns("true_");
    let mut samples = Vec::with_capacity(table.rows.len());
    let mut first_wall = None;
    for row in &table.rows {
        let t = table.number(row, "t_s")?;
        if first_wall.is_none() {
            first_wall = table.optional(row, "wall_s")?.map(|w| w - t);
        }
        samples.push(Sample {
            k: table.number(row, "k")? as u64,
            t,
            reference: table.numbers(row, names(&reference))?,
            measured: table.numbers(row, names(&estimate))?,
            truth: table.all_or_none(row, names(&truth))?,
            predicted: None,
            control: table.numbers(row, ["theta_dot_rad_s", "alpha_dot_rad_s"])?,
            cables: table.numbers(row, CABLES)?,
            cable_targets: table.all_or_none(row, TARGETS)?,
            error_cm: table.number(row, "error_cm")?,
            solver: SolverStep {
                time_us: table.number(row, "solver_us")?,
                iterations: table.number(row, "iterations")? as u32,
                cost: table.number(row, "cost")?,
                slack: None,
                fallback: None,
            },
            timing: match (
                table.optional(row, "late_us")?,
                table.optional(row, "busy_us")?,
                table.optional(row, "deadline_misses")?,
            ) {
                (Some(late_us), Some(busy_us), Some(misses)) => Some(LoopTiming {
                    late_us,
                    busy_us,
                    deadline_misses: misses as u64,
                }),
                _ => None,
            },
        });
    }
    let period = match samples.as_slice() {
        [a, b, ..] => (b.t - a.t) / (b.k.saturating_sub(a.k).max(1)) as f64,
        _ => 0.0,
    };
    Ok(RunRecord {
        info: RunInfo {
            source: "bridge-csv".into(),
            period,
            started_at: first_wall.unwrap_or(0.0),
            ..RunInfo::default()
        },
        config: None,
        samples,
        events: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdcr_core::experiment::{ControllerSpec, no_clock, run};
    use cdcr_core::plant::PlantConfig;
    use cdcr_core::trajectory::Task;

    fn config() -> ExperimentConfig {
        let mut config = ExperimentConfig::paper(
            Task::Circle,
            ControllerSpec::from_name("mpc").unwrap(),
            PlantConfig::lab(),
            3,
        );
        config.duration = 1.0;
        config
    }

    #[test]
    fn the_cores_csv_reads_back_as_its_run() {
        let config = config();
        let (log, metrics) = run(&config, &mut no_clock).unwrap();
        let direct = RunRecord::from_simulation(&config, &log, 0.0);
        let read = from_csv(&log.to_csv(true), Some(&config.to_json())).unwrap();
        assert_eq!(read.samples.len(), direct.samples.len());
        assert_eq!(read.info.source, "core-csv");
        assert_eq!(read.info.mean_error_cm, Some(metrics.mean_error_cm));
        for (a, b) in read.samples.iter().zip(&direct.samples) {
            assert_eq!(a.reference, b.reference);
            assert_eq!(a.measured, b.measured);
            assert_eq!(a.truth, b.truth);
            assert_eq!(a.cables, b.cables);
        }
        // Without the JSON, and without the timing column.
        let bare = from_csv(&log.to_csv(false), None).unwrap();
        assert!(bare.config.is_none());
        assert!(bare.samples[0].solver.time_us.is_nan());
        assert!((bare.info.period - config.period).abs() < 1e-12);
    }

    #[test]
    fn the_bridges_csv_and_json_read_back() {
        let header = "k,t_s,wall_s,rig_time_s,ref_x_cm,ref_y_cm,ref_z_cm,ref_theta_rad,\
ref_alpha_rad,est_x_cm,est_y_cm,est_z_cm,est_theta_rad,est_alpha_rad,true_x_cm,true_y_cm,\
true_z_cm,true_theta_rad,true_alpha_rad,theta_dot_rad_s,alpha_dot_rad_s,dl1_cm,dl2_cm,dl3_cm,\
dl4_cm,target1_cm,target2_cm,target3_cm,target4_cm,error_cm,solver_us,iterations,cost,late_us,\
busy_us,deadline_misses";
        let row = |k: u32, truth: &str| {
            format!(
                "{k},{},{},0,1,2,3,0.1,0.2,1,2,3,0.1,0.2,{truth},0.5,-0.5,0.1,0,-0.1,0,0.1,0,\
                 -0.1,0,0.75,120,30,2.5,10,200,0",
                f64::from(k) * 0.05,
                1.0e9 + f64::from(k) * 0.05 + 0.001
            )
        };
        let csv = format!(
            "{header}\n{}\n{}\n",
            row(0, "1,2,3,0.1,0.2"),
            row(1, ",,,,")
        );
        let record = from_csv(&csv, None).unwrap();
        assert_eq!(record.samples.len(), 2);
        assert!(record.samples[0].truth.is_some() && record.samples[1].truth.is_none());
        assert!((record.info.started_at - (1.0e9 + 0.001)).abs() < 1e-6);
        assert!((record.info.period - 0.05).abs() < 1e-12);
        assert_eq!(record.samples[1].timing.map(|t| t.busy_us), Some(200.0));
        let detail = serde_json::json!({
            "id": 4, "task": "circle", "controller": "mpc", "rig": "sim", "period": 0.05,
            "steps": 20, "samples": 2, "started_at": 1.0e9, "ended_at": 1.0e9 + 0.1,
            "status": "estopped", "mean_error_cm": 0.75,
            "config": serde_json::from_str::<serde_json::Value>(&config().to_json()).unwrap(),
        });
        let record = from_csv(&csv, Some(&detail.to_string())).unwrap();
        assert_eq!(record.info.id, Some(4));
        assert_eq!(record.info.started_at, 1.0e9);
        assert_eq!(record.config, Some(config()));
        assert_eq!(record.events.last().unwrap().kind, "run_finished");
        assert_eq!(record.events.last().unwrap().level(), 3);
    }

    #[test]
    fn other_files_are_refused_with_the_line() {
        assert!(matches!(
            from_csv("a,b\n1,2\n", None),
            Err(ExportError::Csv { line: 1, .. })
        ));
        let bad = format!(
            "{},solver_time_us\n0,zero\n",
            cdcr_core::experiment::CSV_HEADER
        );
        match from_csv(&bad, None) {
            Err(ExportError::Csv { line, reason }) => {
                assert_eq!(line, 2);
                assert!(reason.contains("time_s"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            from_csv("step,time_s\n", Some("{")),
            Err(ExportError::Config(_))
        ));
    }
}
