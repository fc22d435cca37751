//! `aidnav position`: conversions at the pole and bad arguments.

use super::{aidnav, aidnav_err};

#[test]
fn converts_the_north_pole() {
    let out = aidnav(&[
        "position",
        "--lat-deg",
        "90",
        "--lon-deg",
        "-180",
        "--h-m",
        "-11000",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("lat_deg            90.000000000000"),
        "{text}"
    );
    assert!(text.contains("h_m                -11000.000000"), "{text}");
    // ECEF z at the pole, 11 km below the ellipsoid: b - 11000.
    assert!(text.contains("6345752.314245]"), "{text}");
}

#[test]
fn ecef_round_trip_through_the_cli() {
    let out = aidnav(&["position", "--ecef-m", "4517590.878", "-4517590.878", "0"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("lon_deg            -45.000000000000"),
        "{text}"
    );
}

#[test]
fn bad_input_names_the_argument() {
    let err = aidnav_err(&["position", "--ecef-m", "0", "0", "0"]);
    assert!(
        err.contains("invalid --ecef-m") && err.contains("Earth's centre"),
        "{err}"
    );

    let err = aidnav_err(&[
        "position",
        "--lat-deg",
        "10",
        "--lon-deg",
        "0",
        "--h-m",
        "-500000",
    ]);
    assert!(err.contains("outside the supported range"), "{err}");

    let out = aidnav(&["position", "--lat-deg", "10"]);
    assert_eq!(out.status.code(), Some(2));
}
