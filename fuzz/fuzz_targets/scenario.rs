//! The scenario parser: arbitrary text through `Scenario::from_toml` (TOML, typed fields,
//! semantic checks); whatever parses must serialise and parse back.
#![no_main]

use std::path::Path;

use endotwin::scenario::Scenario;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let file = Path::new("fuzz/scenario.toml");
    match Scenario::from_toml(text, file) {
        Ok(s) => {
            let again = Scenario::from_toml(&s.to_toml(), file).expect("a parsed scenario serialises to a valid one");
            assert_eq!(again.to_toml(), s.to_toml());
            let _ = s.control_period_ns();
            let _ = s.physics_substeps();
        }
        Err(e) => {
            let m = e.to_string();
            assert!(m.starts_with("fuzz/scenario.toml"), "one error naming the file: {m}");
        }
    }
});
