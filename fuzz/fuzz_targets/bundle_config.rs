//! config.json bytes -> a validated bundle config: errors, never panics.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(config) = lps::bundle::parse_config(bytes, std::path::Path::new("fuzz/config.json")) {
        // A config that validates must also survive what loading does with it next.
        let _ = config.model.feat_size();
        let _ = serde_json::to_string(&config);
    }
});
