//! `aidnav strapdown-check`: a short run within its bars, nonsense durations refused.

use super::aidnav;

#[test]
fn short_run_is_within_the_bars() {
    let out = aidnav(&["strapdown-check", "--hours", "0.05", "--strict"]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(out.status.success(), "{text}");
    assert_eq!(text.matches(" ok").count(), 4, "{text}");
}

#[test]
fn refuses_nonsense_durations() {
    let out = aidnav(&["strapdown-check", "--hours", "-1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8(out.stderr).unwrap().contains("--hours"));
}
