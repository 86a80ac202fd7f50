//! A robot configuration (`endotwin robot --config robot.toml`): a scenario with a
//! `[hardware]` table ([`crate::hardware`]). The controller, the depth source, the safety
//! supervisor, the goal, the motor limits, the camera's model and the scope's datasheet are
//! the scenario's own tables, read by [`Scenario::from_toml`] with its checks and its one
//! `file:line: field` error; `[hardware]` names the devices. `endotwin emulate SCENARIO`
//! writes one for its emulated devices: the same scenario, so that the robot runs the
//! controller `endotwin run` ran. See `config/robot.example.toml`.

use std::path::Path;

use endotwin_controller::shape::ElasticModel;
use endotwin_hal::CameraIntrinsics;

use crate::hardware::HardwareConfig;
use crate::scenario::{line_of_field, DepthSource, Scenario, ScenarioError};

/// A scenario with its `[hardware]`, checked for the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotConfig {
    /// The scenario (controller, depth, safety, goal, motors, camera, wheels, endoscope).
    pub scenario: Scenario,
    /// Its `[hardware]` table.
    pub hardware: HardwareConfig,
    /// The camera's intrinsics: `hardware.camera.intrinsics`, or the ideal camera of the
    /// scenario's `[camera]`.
    pub intrinsics: CameraIntrinsics,
    /// The scope's elastic model, from `[endoscope]` ([`Scenario::elastic_model`]).
    pub endoscope: ElasticModel,
    /// The twin's tables the file holds, which the robot does not read (`endotwin robot`
    /// names them).
    pub ignored_tables: Vec<String>,
}

/// The tables of a scenario the robot reads, in file order (the others are the twin's).
pub const ROBOT_TABLES: &[&str] = &[
    "name",
    "seed",
    "goal",
    "safety",
    "endoscope",
    "wheels",
    "camera",
    "motors",
    "controller",
    "shape_sensing",
    "depth",
    "hardware",
];

impl RobotConfig {
    /// Parses and checks robot.toml text; `file` names it in errors.
    pub fn from_toml(text: &str, file: &Path) -> Result<Self, ScenarioError> {
        let err = |field: &str, message: String| ScenarioError {
            file: file.to_path_buf(),
            line: line_of_field(text, field),
            field: Some(field.to_string()),
            message,
        };
        let scenario = Scenario::from_toml(text, file)?;
        let Some(hardware) = scenario.hardware.clone() else {
            return Err(ScenarioError {
                file: file.to_path_buf(),
                line: None,
                field: Some("hardware".into()),
                message: "a robot configuration is a scenario with a [hardware] table (the motors, FBG interrogator and camera); see config/robot.example.toml".into(),
            });
        };
        if scenario.depth.source == DepthSource::Oracle {
            return Err(err(
                "depth.source",
                "`oracle` (the renderer's truth) does not exist on a robot: use `shading` or `vden`".into(),
            ));
        }
        let safety = &scenario.safety;
        if safety.lost_lumen_stop_insertion_s > safety.lost_lumen_timeout_s {
            return Err(err(
                "safety.lost_lumen_stop_insertion_s",
                "must not exceed safety.lost_lumen_timeout_s".into(),
            ));
        }
        let missed_s = hardware.watchdog.max_missed_motor_reads as f64 / scenario.twin.camera.fps;
        let timeout_s = scenario.safety.supervisor.motor_timeout_s;
        if timeout_s <= missed_s {
            return Err(err(
                "safety.supervisor.motor_timeout_s",
                format!(
                    "{timeout_s} s would halt before hardware.watchdog.max_missed_motor_reads = {} steps ({missed_s:.3} s at {} Hz) are ridden through; raise it or lower the count",
                    hardware.watchdog.max_missed_motor_reads, scenario.twin.camera.fps
                ),
            ));
        }
        let intrinsics = match &hardware.camera.intrinsics {
            Some(k) => k.clone(),
            None => endotwin_sim::render::lens::intrinsics_from_config(&scenario.twin.camera)
                .map_err(|e| err("camera", e.to_string()))?,
        };
        let endoscope = scenario.elastic_model();
        let ignored_tables = text
            .parse::<toml::Table>()
            .map(|t| {
                t.keys()
                    .filter(|k| !ROBOT_TABLES.contains(&k.as_str()))
                    .cloned()
                    .collect()
            })
            .unwrap_or_default();
        Ok(Self {
            scenario,
            hardware,
            intrinsics,
            endoscope,
            ignored_tables,
        })
    }

    /// Reads and checks a robot.toml.
    pub fn load(file: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(file).map_err(|e| ScenarioError {
            file: file.to_path_buf(),
            line: None,
            field: None,
            message: format!("cannot read the robot configuration: {e}"),
        })?;
        Self::from_toml(&text, file)
    }

    /// The control period in integer nanoseconds of control time (1 / `camera.fps`).
    pub fn period_ns(&self) -> u64 {
        self.scenario.control_period_ns().max(1)
    }

    /// The elastic energy above which the robot's own energy guard stops insertion, J: the
    /// supervisor's `energy_slow_fraction` of `safety.max_elastic_energy_j` (one threshold
    /// for both).
    pub fn stop_insertion_energy_j(&self) -> f64 {
        let s = &self.scenario.safety;
        s.supervisor.energy_slow_fraction * s.max_elastic_energy_j
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::CameraKind;

    const EXAMPLE: &str = include_str!("../config/robot.example.toml");

    fn parse(text: &str) -> Result<RobotConfig, ScenarioError> {
        RobotConfig::from_toml(text, Path::new("r.toml"))
    }

    #[test]
    fn example_parses_as_a_scenario_with_hardware() {
        let c = parse(EXAMPLE).unwrap();
        assert_eq!(c.scenario.depth.source, DepthSource::Shading);
        assert_eq!(c.hardware.motors.ids, [1, 2, 3]);
        assert_eq!(c.hardware.camera.kind, CameraKind::Mjpeg);
        assert_eq!(c.period_ns(), 33_333_333);
        assert_eq!(c.endoscope.sensed_length_m, 1.0);
        assert_eq!(c.scenario.goal.insertion_m, Some(0.5));
        assert!(c.ignored_tables.is_empty(), "{:?}", c.ignored_tables);
        let with_twin = format!("{EXAMPLE}\n[physics]\n\n[faults]\n");
        let mut ignored = parse(&with_twin).unwrap().ignored_tables;
        ignored.sort();
        assert_eq!(ignored, ["faults", "physics"]);
        // The same file is a scenario `endotwin run` accepts (it ignores [hardware]).
        let s = Scenario::from_toml(EXAMPLE, Path::new("r.toml")).unwrap();
        assert_eq!(s.controller, c.scenario.controller);
        // Without a measured calibration the controller assumes the twin's ideal camera.
        let cut = EXAMPLE.find("# The camera's measured calibration").unwrap();
        let end = EXAMPLE.find("[hardware.watchdog]").unwrap();
        let ideal = format!("{}{}", &EXAMPLE[..cut], &EXAMPLE[end..]);
        let c2 = parse(&ideal).unwrap();
        let twin =
            endotwin_sim::render::lens::intrinsics_from_config(&c2.scenario.twin.camera).unwrap();
        assert_eq!(c2.intrinsics, twin);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let bad = EXAMPLE.replace("time_scale = 1.0", "time_scale = 1.0\nbogus = 1");
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.starts_with("r.toml:") && e.contains("bogus"), "{e}");
        let bad = EXAMPLE.replace("time_scale = 1.0", "time_scale = -2.0");
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("hardware.clock.time_scale"));
        assert!(e.line.is_some(), "{e}");
        let bad = EXAMPLE.replace("source = \"shading\"", "source = \"oracle\"");
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.contains("depth.source") && e.contains("oracle"), "{e}");
        // A scenario without [hardware] is no robot configuration.
        let cut = EXAMPLE.find("[hardware.clock]").unwrap();
        let e = parse(&EXAMPLE[..cut]).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("hardware"), "{e}");
        // The scenario's own checks apply: a wrong [motors] limit is named as in a scenario.
        let bad = EXAMPLE.replace(
            "velocity_max = [1.5, 1.5, 0.03]",
            "velocity_max = [1.5, 0.0, 0.03]",
        );
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("motors.velocity_max"), "{e}");
        let bad = EXAMPLE.replace(
            "lost_lumen_stop_insertion_s = 2.0",
            "lost_lumen_stop_insertion_s = 20.0",
        );
        let e = parse(&bad).unwrap_err();
        assert_eq!(
            e.field.as_deref(),
            Some("safety.lost_lumen_stop_insertion_s"),
            "{e}"
        );
        let bad = EXAMPLE.replace(
            "url = \"http://10.0.0.60:8080/stream\"",
            "url = \"rtsp://cam/1\"",
        );
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("hardware.camera.url"), "{e}");
        assert!(e.line.is_some(), "{e}");
    }

    #[test]
    fn supervisor_section_is_read_and_checked() {
        let c = parse(EXAMPLE).unwrap();
        assert_eq!(c.scenario.safety.supervisor.vision_hold_s, 0.5);
        let limits = c.scenario.safety_limits();
        assert_eq!(
            (limits.max_insertion_speed_m_s, limits.max_deflection_rad),
            (0.02, 2.0)
        );
        assert!((c.stop_insertion_energy_j() - 0.4).abs() < 1e-12);
        let tuned = EXAMPLE.replace("vision_hold_s = 0.5", "vision_hold_s = 0.25");
        assert_eq!(
            parse(&tuned)
                .unwrap()
                .scenario
                .safety
                .supervisor
                .vision_hold_s,
            0.25
        );
        let bad = EXAMPLE.replace(
            "degraded_insertion_scale = 0.5",
            "degraded_insertion_scale = 3.0",
        );
        let e = parse(&bad).unwrap_err();
        assert_eq!(
            e.field.as_deref(),
            Some("safety.supervisor.degraded_insertion_scale"),
            "{e}"
        );
        assert!(e.line.is_some(), "{e}");
        let bad = EXAMPLE.replace(
            "stall_detect_s = 0.5",
            "stall_detect_s = 0.5\nbogus_s = 1.0",
        );
        let e = parse(&bad).unwrap_err().to_string();
        assert!(e.contains("bogus_s"), "{e}");
        let bad = EXAMPLE.replace("max_missed_motor_reads = 3", "max_missed_motor_reads = 300");
        let e = parse(&bad).unwrap_err();
        assert_eq!(
            e.field.as_deref(),
            Some("safety.supervisor.motor_timeout_s"),
            "{e}"
        );
    }
}
