//! The ready-made scenarios and sensor specifications of `config/`, built into the library so
//! that they work from any directory.

/// `(name, text)` of every ready-made scenario.
pub const SCENARIOS: &[(&str, &str)] = &[
    (
        "paper-fig3",
        include_str!("../../../config/scenarios/paper-fig3.toml"),
    ),
    (
        "paper-fig5",
        include_str!("../../../config/scenarios/paper-fig5.toml"),
    ),
    (
        "paper-fig6",
        include_str!("../../../config/scenarios/paper-fig6.toml"),
    ),
    (
        "paper-sec321",
        include_str!("../../../config/scenarios/paper-sec321.toml"),
    ),
    (
        "auv-survey",
        include_str!("../../../config/scenarios/auv-survey.toml"),
    ),
    (
        "north-pole",
        include_str!("../../../config/scenarios/north-pole.toml"),
    ),
    (
        "equator-circumnavigation",
        include_str!("../../../config/scenarios/equator-circumnavigation.toml"),
    ),
    (
        "auv-24h",
        include_str!("../../../config/scenarios/auv-24h.toml"),
    ),
    (
        "stationary-alignment",
        include_str!("../../../config/scenarios/stationary-alignment.toml"),
    ),
    (
        "usbl-wild-points",
        include_str!("../../../config/scenarios/usbl-wild-points.toml"),
    ),
    (
        "car-gnss",
        include_str!("../../../config/scenarios/car-gnss.toml"),
    ),
];

/// `(name, text)` of every ready-made sensor specification.
pub const SENSORS: &[(&str, &str)] = &[
    (
        "nav-grade-imu",
        include_str!("../../../config/sensors/nav-grade-imu.toml"),
    ),
    (
        "tactical-mems-imu",
        include_str!("../../../config/sensors/tactical-mems-imu.toml"),
    ),
    (
        "dvl-600khz",
        include_str!("../../../config/sensors/dvl-600khz.toml"),
    ),
    ("usbl", include_str!("../../../config/sensors/usbl.toml")),
    ("gnss", include_str!("../../../config/sensors/gnss.toml")),
    (
        "pressure-depth",
        include_str!("../../../config/sensors/pressure-depth.toml"),
    ),
    (
        "compass",
        include_str!("../../../config/sensors/compass.toml"),
    ),
    ("zupt", include_str!("../../../config/sensors/zupt.toml")),
];

/// A ready-made sensor specification by name: `(file label, text)`.
pub fn sensor_spec(name: &str) -> Option<(String, String)> {
    SENSORS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(n, t)| (format!("config/sensors/{n}.toml"), (*t).to_owned()))
}

/// A ready-made scenario by name: `(file label, text)`.
pub fn scenario(name: &str) -> Option<(String, &'static str)> {
    SCENARIOS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(n, t)| (format!("config/scenarios/{n}.toml"), *t))
}

/// Parse a ready-made scenario.
pub fn load(
    name: &str,
) -> Option<Result<super::scenario::Scenario, super::scenario::ScenarioError>> {
    let (file, text) = scenario(name)?;
    Some(super::scenario::Scenario::parse(
        super::scenario::Source::new(&file, text),
        &sensor_spec,
    ))
}
