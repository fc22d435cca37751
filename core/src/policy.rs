//! The one policy for bad input, shared by every reader (datasets, MAT, KF-GINS text, CSV,
//! scenario and sensor files, estimator settings, preprocessing steps, the CSV outputs that
//! `report` and `export` read) and by the simulator's validation.
//!
//! **Structural errors are fatal**, with one line that names the file and the line, key,
//! field, record or byte offset: a file that cannot be parsed; a length, count or dimension
//! that disagrees with the data it describes; a damaged chunk (CRC mismatch); a value out of
//! range for its unit (a latitude beyond 90 deg, degrees where radians belong, a sigma that
//! is not positive, a lever arm beyond [`MAX_LEVER_ARM_M`], an IMU slower than
//! [`MIN_IMU_RATE_HZ`] or faster than [`MAX_RATE_HZ`], a height outside
//! [`crate::earth::MIN_HEIGHT`, `crate::earth::MAX_HEIGHT`]). Nothing already written is
//! replaced by a run that fails (outputs are written as `*.partial` and renamed at the end).
//!
//! **A single outlier sample in a stream is refused, counted and bridged at run time**: a NaN
//! or absurd IMU sample or measurement inside an otherwise good dataset is passed through by
//! the dataset reader (its chunk's CRC says the bytes are what was written), and the
//! estimator refuses it with a counted reason (`summary.txt`, `innovations.csv`); an IMU
//! sample refused is bridged over its real interval by the next one. Importers refuse a
//! non-finite row at import (the text formats have no CRC, so a NaN row there is taken as a
//! structural error in that file, named by its line), because a dataset written from it would
//! carry the bad value on. A finite but absurd IMU sample (above 1000 g, or a rate above 40
//! rad/s) is kept when it is isolated, for the estimator to refuse, count and bridge; in more
//! than 1 % of the samples it is a unit mistake in the file, and fatal.
//!
//! **Damage to an index or a copy is a warning**: a damaged MCAP summary, footer, message
//! index or chunk time range does not change any record read; the readers report it (naming
//! the part and byte offset) and go on.
//!
//! The simulator refuses what the estimator would refuse, at the scenario's line and key: a
//! scenario is checked against the same limits before anything is simulated.
//!
//! Error messages are one line each: no cause repeated, and every field taken from a file is
//! shortened by [`clip`] before it is shown.

use std::borrow::Cow;

/// Largest lever arm of a sensor relative to the IMU [m] (a ship is a few hundred metres
/// long; a larger value is a unit mistake).
pub const MAX_LEVER_ARM_M: f64 = 1000.0;
/// Lowest IMU rate [Hz]: the strapdown refuses intervals above 1 s
/// ([`crate::strapdown::MAX_DT`]).
pub const MIN_IMU_RATE_HZ: f64 = 1.0 / crate::strapdown::MAX_DT;
/// Highest rate a sensor or the IMU may have [Hz].
pub const MAX_RATE_HZ: f64 = 10_000.0;
/// Longest text from a file shown in an error [characters].
pub const CLIP_CHARS: usize = 80;

/// `s` shortened for an error message: at most [`CLIP_CHARS`] characters, with control
/// characters escaped, and `... (N bytes)` when cut.
pub fn clip(s: &str) -> Cow<'_, str> {
    let short = s.chars().count() <= CLIP_CHARS;
    if short && !s.chars().any(char::is_control) {
        return Cow::Borrowed(s);
    }
    let mut out: String = s
        .chars()
        .take(CLIP_CHARS)
        .flat_map(|c| {
            if c.is_control() {
                c.escape_default().collect::<Vec<_>>()
            } else {
                vec![c]
            }
        })
        .collect();
    if !short {
        out.push_str(&format!("... ({} bytes)", s.len()));
    }
    Cow::Owned(out)
}

/// Check a sensor name: 1 to 64 characters, no control characters, no `,` or `"` (names are
/// CSV fields and column-name prefixes). Anything else is allowed, so the HTML report must
/// (and does) escape it.
pub fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.chars().count() > 64 {
        return Err("a sensor name has 1 to 64 characters".into());
    }
    if name.chars().any(|c| c.is_control() || c == ',' || c == '"') {
        return Err("a sensor name has no control characters, `,` or `\"`".into());
    }
    Ok(())
}

/// Fastest velocity a state or measurement may have [m/s] (above orbital speed; beyond it a
/// unit mistake such as mm/s is likely).
pub const MAX_SPEED_MPS: f64 = 12_000.0;

/// A number as an error message shows it: in full in the usual range, in exponent form
/// outside 1e-3 .. 1e7 (a value of 1e300 had been printed as its 301 digits).
pub fn show_number(x: f64) -> String {
    if x != 0.0 && x.is_finite() && !(1e-3..1e7).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// The range of a GNSS velocity sigma, in every importer and on the command line [m/s]: down
/// to 0.1 mm/s (a receiver's best is about 1 cm/s), up to 100 m/s.
pub const MIN_VELOCITY_SIGMA_MPS: f64 = 1e-4;
/// See [`MIN_VELOCITY_SIGMA_MPS`].
pub const MAX_VELOCITY_SIGMA_MPS: f64 = 100.0;

/// Whether a GNSS velocity sigma is within [`MIN_VELOCITY_SIGMA_MPS`] ..
/// [`MAX_VELOCITY_SIGMA_MPS`] (NaN is not).
pub fn velocity_sigma_ok(s: f64) -> bool {
    (MIN_VELOCITY_SIGMA_MPS..=MAX_VELOCITY_SIGMA_MPS).contains(&s)
}

/// Whether a lever arm is finite and within [`MAX_LEVER_ARM_M`].
pub fn lever_arm_ok(l: &[f64; 3]) -> bool {
    l.iter().all(|x| x.is_finite())
        && l.iter().map(|x| x * x).sum::<f64>().sqrt() <= MAX_LEVER_ARM_M
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clip_shortens_long_fields_and_escapes_control_characters() {
        assert_eq!(clip("abc"), "abc");
        let long = "x".repeat(100_000_000 / 1000);
        let c = clip(&long);
        assert!(c.len() < 120, "{}", c.len());
        assert!(c.ends_with("... (100000 bytes)"), "{c}");
        assert_eq!(clip("a\nb\u{1b}[31m"), "a\\nb\\u{1b}[31m");
    }

    #[test]
    fn lever_arm_limits() {
        assert!(lever_arm_ok(&[1.0, -2.0, 0.5]));
        assert!(!lever_arm_ok(&[1e9, 0.0, 0.0]));
        assert!(!lever_arm_ok(&[f64::NAN, 0.0, 0.0]));
    }
}
